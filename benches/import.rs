//! Bulk import speed (not a test): `motiondb import` of many files against
//! the release server binary, end to end.
//!
//! Writes `--files` BVH files into a folder: the 350 sample clips and noisy
//! copies of them (copy i > 0 of a clip gets uniform +-0.5 degree noise on
//! every rotation channel, like `benches/index.rs`, written back with
//! `core::bvh::write`), so every file is distinct. Starts `motiondb serve`
//! as a child process on a fresh data folder (`--addr-file`, port 0), runs
//! `motiondb import` of the folder as another child, and prints files, MB,
//! seconds, MB/s, the server's peak resident memory (VmHWM) and the CPU
//! seconds of server and client.
//!
//! The rebuild debounce is an hour by default, so no index build competes
//! with the import (`--debounce-ms 1000` is the served default; a steady
//! import leaves no second without an upload, so even then a build rarely
//! starts before the import ends).
//!
//! ```text
//! cargo bench --bench import                          # 10,000 files, about 2 GB
//! cargo bench --bench import -- --files 2000 --jobs 4
//! cargo bench --bench import -- --keep /tmp/import-files   # reuse the written files
//! cargo bench --bench import -- --binary /tmp/old/motiondb # time another build
//! ```

#[path = "../tests/support/mod.rs"]
mod support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use clap::Parser;
use motiondb::core::bvh::{self, ParseLimits};
use rand::SeedableRng;
use rayon::prelude::*;

use support::process::ServerProcess;

#[derive(Parser)]
#[command(about = "Times `motiondb import` of many distinct BVH files against the server binary")]
struct Args {
    /// Files to import: the 350 sample clips, then noisy copies of them.
    #[arg(long, default_value_t = 10_000)]
    files: usize,
    /// `--jobs` of `motiondb import` (its own default when not given).
    #[arg(long)]
    jobs: Option<u16>,
    /// The server's rebuild debounce, in milliseconds.
    #[arg(long, default_value_t = 3_600_000)]
    debounce_ms: u64,
    /// Write the files into this folder and keep them; a folder that holds
    /// them already (same count) is used as it is.
    #[arg(long)]
    keep: Option<PathBuf>,
    /// The motiondb binary to time (server and client); default: this
    /// build's.
    #[arg(long)]
    binary: Option<PathBuf>,
    /// Benchmark harness flag passed by `cargo bench`.
    #[arg(long, hide = true)]
    bench: bool,
}

/// Writes file `i` of the run into `dir`: sample clip `i % 350` as it is
/// for the first copy, with seeded noise on every rotation channel after.
fn write_file(dir: &Path, samples: &[(String, Vec<u8>)], i: usize) -> u64 {
    let (name, bytes) = &samples[i % samples.len()];
    let copy = i / samples.len();
    let path = dir.join(format!("{copy:05}-{name}"));
    let text = if copy == 0 {
        bytes.clone()
    } else {
        let clip = bvh::parse(bytes, &ParseLimits::default()).expect("sample clip parses");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let clip = clip.jittered(&mut rng, 0.5);
        bvh::write(&clip).into_bytes()
    };
    std::fs::write(&path, &text).expect("write file");
    text.len() as u64
}

fn folder_of_files(dir: &Path, n: usize) -> u64 {
    let sizes = |d: &Path| -> Vec<u64> {
        std::fs::read_dir(d)
            .map(|it| {
                it.filter_map(Result::ok)
                    .filter(|e| e.path().extension().is_some_and(|x| x == "bvh"))
                    .filter_map(|e| e.metadata().ok().map(|m| m.len()))
                    .collect()
            })
            .unwrap_or_default()
    };
    let there = sizes(dir);
    if there.len() == n {
        println!("using the {n} files already in {}", dir.display());
        return there.iter().sum();
    }
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).expect("create the files' folder");
    let samples = support::data::bandai(350);
    let started = Instant::now();
    let bytes: u64 = (0..n)
        .into_par_iter()
        .map(|i| write_file(dir, &samples, i))
        .sum();
    println!(
        "wrote {n} files ({:.0} MB) into {} in {:.1} s",
        bytes as f64 / 1e6,
        dir.display(),
        started.elapsed().as_secs_f64()
    );
    bytes
}

/// CPU seconds of the children this process has waited for.
fn children_cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes into the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut u) } != 0 {
        return f64::NAN;
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    secs(u.ru_utime) + secs(u.ru_stime)
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

#[tokio::main]
async fn main() {
    let args = Args::parse();
    let binary = args
        .binary
        .clone()
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_motiondb")));
    let tmp = tempfile::tempdir().expect("temp dir");
    let files_dir = args
        .keep
        .clone()
        .unwrap_or_else(|| tmp.path().join("files"));
    let bytes = folder_of_files(&files_dir, args.files);

    let log = tmp.path().join("server.log");
    let server =
        ServerProcess::start_binary(&binary, &tmp.path().join("data"), &log, args.debounce_ms)
            .await
            .unwrap_or_else(|e| panic!("{e}"));
    let load_before = load_average();
    let mut import = Command::new(&binary);
    import
        .arg("import")
        .arg(&files_dir)
        .args(["--collection", "bench", "--server", &server.base]);
    if let Some(j) = args.jobs {
        import.args(["--jobs", &j.to_string()]);
    }
    let started = Instant::now();
    let out = import.output().expect("run motiondb import");
    let seconds = started.elapsed().as_secs_f64();
    let client_cpu = children_cpu_seconds();
    let server_cpu = server.cpu_seconds().unwrap_or(f64::NAN);
    let peak = server.peak_rss_kib().unwrap_or(0);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let builds = std::fs::read_to_string(&log)
        .unwrap_or_default()
        .matches("Built {")
        .count();
    server.kill();
    let data_bytes = dir_bytes(&tmp.path().join("data"));

    println!("{}", stdout.trim_end());
    if !out.status.success() {
        eprintln!("{}", String::from_utf8_lossy(&out.stderr));
        panic!("motiondb import failed: {}", out.status);
    }
    let stored = format!(
        "stored {}, already there 0, duplicate 0, rejected 0",
        args.files
    );
    assert!(
        stdout.contains(&stored),
        "every file is stored once (wanted {stored:?})"
    );
    println!(
        "\n| files | MB | seconds | MB/s | server peak RSS | server CPU s | client CPU s | rebuilds | data folder | load before / after |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {:.0} | {seconds:.1} | {:.1} | {:.0} MiB | {server_cpu:.1} | {client_cpu:.1} | {builds} | {:.0} MB | {load_before} / {} |",
        args.files,
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / seconds,
        peak as f64 / 1024.0,
        data_bytes as f64 / 1e6,
        load_average()
    );
    println!(
        "(debounce {} ms, jobs {}, binary {})",
        args.debounce_ms,
        args.jobs.map_or("default".to_owned(), |j| j.to_string()),
        binary.display()
    );
}

fn dir_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|it| {
            it.filter_map(Result::ok)
                .map(|e| match e.metadata() {
                    Ok(m) if m.is_dir() => dir_bytes(&e.path()),
                    Ok(m) => m.len(),
                    Err(_) => 0,
                })
                .sum()
        })
        .unwrap_or(0)
}
