//! Runs the evaluation harness on a folder of labelled BVH files, the same
//! code path as `motiondb eval`:
//!
//! ```text
//! cargo run --release --example eval -- /work/shared/data/bandai-sample \
//!     --label-field 2 --fine-label-field 3 [--methods dtw,descriptor] \
//!     [--folds 5] [--max-queries N] [--seed 0] [--json out.json]
//! ```
//!
//! Bandai Namco Research Motion Dataset (CC BY-NC 4.0) when run on the
//! shared sample: name it with any numbers you publish.

use std::path::PathBuf;
use std::process::ExitCode;

use motiondb::evaluate::{EvalOptions, run};

fn parse_args() -> Result<EvalOptions, String> {
    let mut opts = EvalOptions::default();
    let mut dir = None;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        let mut value = |name: &str| args.next().ok_or_else(|| format!("{name} needs a value"));
        let number =
            |name: &str, v: String| v.parse::<usize>().map_err(|e| format!("{name} {v:?}: {e}"));
        match arg.as_str() {
            "--label-field" => {
                opts.label_field = Some(number("--label-field", value("--label-field")?)?)
            }
            "--label-regex" => opts.label_regex = Some(value("--label-regex")?),
            "--fine-label-field" => {
                opts.fine_label_field =
                    Some(number("--fine-label-field", value("--fine-label-field")?)?)
            }
            "--methods" => {
                opts.methods = value("--methods")?.split(',').map(str::to_owned).collect()
            }
            "--folds" => opts.folds = number("--folds", value("--folds")?)?,
            "--max-queries" => {
                opts.max_queries = Some(number("--max-queries", value("--max-queries")?)?)
            }
            "--seed" => {
                let v = value("--seed")?;
                opts.seed = v.parse().map_err(|e| format!("--seed {v:?}: {e}"))?;
            }
            "--json" => opts.json = Some(PathBuf::from(value("--json")?)),
            other if other.starts_with("--") => return Err(format!("unknown flag {other}")),
            other => dir = Some(PathBuf::from(other)),
        }
    }
    opts.dir =
        dir.ok_or("usage: eval DIR --label-field N [--fine-label-field N] [--methods a,b] ...")?;
    Ok(opts)
}

fn main() -> ExitCode {
    let opts = match parse_args() {
        Ok(o) => o,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::from(2);
        }
    };
    match run(&opts) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
