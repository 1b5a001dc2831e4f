//! Parser throughput on the 350 Bandai sample files (74 MB): all files are
//! read into memory first, then parsed one after another on one thread,
//! several times; prints MB/s and files/s, best and median.
//!
//! Run: `cargo bench --bench parse` (release profile). An optional argument
//! names another folder of .bvh files.
//!
//! Wall time is what a user sees but is inflated when other processes share
//! the cores, so the thread's own CPU time (Linux schedstat) is printed too.

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use motiondb::core::bvh::{ParseLimits, parse};

const RUNS: usize = 7;

/// Parser throughput on a folder of .bvh files.
#[derive(Parser)]
struct Args {
    /// Folder of .bvh files (default: ../shared/data/bandai-sample).
    dir: Option<PathBuf>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn main() {
    let dir = Args::parse().dir.unwrap_or_else(|| {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample")
    });
    let mut paths: Vec<PathBuf> = match std::fs::read_dir(&dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
            .collect(),
        Err(e) => {
            eprintln!("cannot read the data folder {}: {e}", dir.display());
            std::process::exit(1);
        }
    };
    paths.sort();
    let files: Vec<Vec<u8>> = paths
        .iter()
        .map(|p| std::fs::read(p).unwrap_or_else(|e| panic!("cannot read {}: {e}", p.display())))
        .collect();
    let bytes: usize = files.iter().map(Vec::len).sum();
    let limits = ParseLimits::default();

    let mut seconds = Vec::with_capacity(RUNS);
    let mut cpu_seconds = Vec::with_capacity(RUNS);
    let mut frames = 0usize;
    for _ in 0..RUNS {
        frames = 0;
        let cpu_start = thread_cpu_seconds();
        let start = Instant::now();
        for (file, path) in files.iter().zip(&paths) {
            match parse(file, &limits) {
                Ok(clip) => frames += std::hint::black_box(clip).frames,
                Err(e) => panic!("{}: {e}", path.display()),
            }
        }
        seconds.push(start.elapsed().as_secs_f64());
        if let (Some(a), Some(b)) = (cpu_start, thread_cpu_seconds()) {
            cpu_seconds.push(b - a);
        }
    }
    seconds.sort_by(f64::total_cmp);
    cpu_seconds.sort_by(f64::total_cmp);
    let best = seconds[0];
    let median = seconds[RUNS / 2];
    let mb = bytes as f64 / 1e6;
    let n = files.len() as f64;
    println!(
        "parsed {} files, {:.1} MB, {frames} frames, {RUNS} runs on one thread",
        files.len(),
        mb
    );
    println!(
        "best:   {:7.1} MB/s  {:8.1} files/s  ({:.3} s)",
        mb / best,
        n / best,
        best
    );
    println!(
        "median: {:7.1} MB/s  {:8.1} files/s  ({:.3} s)",
        mb / median,
        n / median,
        median
    );
    if let (Some(&best), Some(&median)) =
        (cpu_seconds.first(), cpu_seconds.get(cpu_seconds.len() / 2))
    {
        println!(
            "cpu time, best:   {:7.1} MB/s  {:8.1} files/s  ({:.3} s)",
            mb / best,
            n / best,
            best
        );
        println!(
            "cpu time, median: {:7.1} MB/s  {:8.1} files/s  ({:.3} s)",
            mb / median,
            n / median,
            median
        );
    }
}

/// This thread's time on a CPU, from `/proc/thread-self/schedstat` (first
/// field, nanoseconds); `None` where that file does not exist.
fn thread_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = text.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}
