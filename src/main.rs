//! The `motiondb` command line: `serve` runs the HTTP service; `eval` and
//! `bench` measure retrieval quality and speed on a folder of clips;
//! `import` and `export` move a folder of BVH files in and out of a server.

use clap::{Parser, Subcommand};

use motiondb::config::{LogFormat, ServeArgs};
use motiondb::service::{Application, shutdown_signal, telemetry};
use tracing_subscriber::util::SubscriberInitExt;

/// Counts heap bytes so each index build reports its peak (`peak_bytes`).
#[global_allocator]
static ALLOC: motiondb::service::allocator::Counting = motiondb::service::allocator::Counting;

#[derive(Parser)]
#[command(
    name = "motiondb",
    version,
    about = "A motion-capture database that finds BVH clips by what they look like"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve(ServeArgs),
    /// Measure retrieval quality and recognition rate on a labelled folder of BVH files.
    Eval(EvalArgs),
    /// Upload every .bvh file below a folder into a collection (skipping what is already there).
    Import(motiondb::client::ImportArgs),
    /// Write every original file of a collection into a folder.
    Export(motiondb::client::ExportArgs),
}

#[derive(clap::Args)]
struct EvalArgs {
    /// Folder of .bvh files (read in file-name order).
    dir: std::path::PathBuf,
    /// 1-based `_`-separated field of the file name holding the label.
    #[arg(long, required_unless_present = "label_regex")]
    label_field: Option<usize>,
    /// A regular expression whose one capture group is the label.
    #[arg(long, conflicts_with = "label_field")]
    label_regex: Option<String>,
    /// 1-based field holding the fine label (e.g. the style), for p10_fine and cross-style figures.
    #[arg(long)]
    fine_label_field: Option<usize>,
    /// Methods to run, comma separated (default: all): default, paper, pca, mds, dtw, descriptor, le, ...
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    #[arg(long, default_value_t = 5)]
    folds: usize,
    /// Evaluate a stratified subset of this many queries.
    #[arg(long)]
    max_queries: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    json: Option<std::path::PathBuf>,
    /// Overrides of the default index settings as JSON, e.g. '{"clusters": {"k": 60}}'.
    #[arg(long)]
    settings: Option<String>,
    /// Evaluate segment search instead: seeded synthetic long takes of the
    /// clips, one query per label x fine-label cell (methods: default,
    /// subsequence-dtw).
    #[arg(long)]
    segments: bool,
    /// With --segments: the takes and N - 1 noisy copies of them, for query
    /// times in a larger library (24 on the Bandai sample is about 10 hours).
    #[arg(long, default_value_t = 1)]
    scale: usize,
}

fn init_tracing(format: LogFormat) {
    telemetry::log_subscriber(format, telemetry::env_filter(), std::io::stderr).init();
}

fn main() -> std::process::ExitCode {
    if let Err(missing) = cpu_has_build_features() {
        eprintln!(
            "motiondb: this binary was built for CPUs with {missing}, which this CPU lacks; \
             build it for this CPU with RUSTFLAGS=\"-C target-cpu=native\" cargo build --release"
        );
        return std::process::ExitCode::from(2);
    }
    let cli = Cli::parse();
    match cli.command {
        Command::Import(args) => motiondb::client::run_import(args),
        Command::Export(args) => motiondb::client::run_export(args),
        Command::Eval(a) => {
            let settings = match a.settings.as_deref().map(serde_json::from_str) {
                None => motiondb::core::index::IndexSettings::default(),
                Some(Err(e)) => {
                    eprintln!("motiondb eval: --settings is not JSON: {e}");
                    return std::process::ExitCode::from(2);
                }
                Some(Ok(v)) => match motiondb::core::index::IndexSettings::from_json(&v) {
                    Ok(s) => s,
                    Err(e) => {
                        eprintln!("motiondb eval: --settings: {e}");
                        return std::process::ExitCode::from(2);
                    }
                },
            };
            let opts = motiondb::evaluate::EvalOptions {
                dir: a.dir,
                label_field: a.label_field,
                label_regex: a.label_regex,
                fine_label_field: a.fine_label_field,
                methods: a.methods,
                folds: a.folds,
                max_queries: a.max_queries,
                seed: a.seed,
                json: a.json,
                settings,
                segments: a.segments,
                scale: a.scale,
            };
            if opts.segments {
                let stdout = std::io::stdout();
                return match motiondb::evaluate::run_segments(&opts, &mut stdout.lock()) {
                    Ok(_) => std::process::ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("motiondb eval: {e}");
                        std::process::ExitCode::FAILURE
                    }
                };
            }
            match motiondb::evaluate::run(&opts) {
                Ok(_) => std::process::ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("motiondb eval: {e}");
                    std::process::ExitCode::FAILURE
                }
            }
        }
        Command::Serve(args) => {
            motiondb::service::allocator::counting_installed();
            init_tracing(args.log_format);
            let config = match args.check() {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("motiondb: {e}");
                    return std::process::ExitCode::from(2);
                }
            };
            let rt = match tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt,
                Err(e) => {
                    eprintln!("motiondb: cannot start the runtime: {e}");
                    return std::process::ExitCode::FAILURE;
                }
            };
            rt.block_on(async move {
                let app = match Application::build(config).await {
                    Ok(a) => a,
                    Err(e) => {
                        eprintln!("motiondb: {e}");
                        return std::process::ExitCode::FAILURE;
                    }
                };
                tracing::info!(addr = %app.local_addr(), "motiondb listening");
                match app.run_until(shutdown_signal()).await {
                    Ok(()) => std::process::ExitCode::SUCCESS,
                    Err(e) => {
                        eprintln!("motiondb: {e}");
                        std::process::ExitCode::FAILURE
                    }
                }
            })
        }
    }
}

/// The CPU features the build assumes (`.cargo/config.toml` builds for
/// x86-64-v3) that this CPU lacks: without the check the first such
/// instruction would end the process with SIGILL and no word why.
fn cpu_has_build_features() -> Result<(), String> {
    #[cfg(target_arch = "x86_64")]
    {
        let missing: Vec<&str> = [
            (
                "avx2",
                cfg!(target_feature = "avx2"),
                std::arch::is_x86_feature_detected!("avx2"),
            ),
            (
                "fma",
                cfg!(target_feature = "fma"),
                std::arch::is_x86_feature_detected!("fma"),
            ),
            (
                "bmi2",
                cfg!(target_feature = "bmi2"),
                std::arch::is_x86_feature_detected!("bmi2"),
            ),
        ]
        .into_iter()
        .filter(|&(_, built, present)| built && !present)
        .map(|(name, _, _)| name)
        .collect();
        if !missing.is_empty() {
            return Err(missing.join(", "));
        }
    }
    Ok(())
}
