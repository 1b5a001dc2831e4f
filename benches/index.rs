//! Index build and query speed on the Bandai sample (not a test).
//!
//! ```text
//! cargo bench --bench index                  # build (per stage) and query
//! cargo bench --bench index -- --scaling     # also 1x, 4x, 16x, 64x the sample
//! cargo bench --bench index -- --scaling --sizes 1,4   # chosen sizes only
//! ```
//!
//! Scaling copies the sample with small random angle noise (so no two
//! frames are equal) and builds each size in a child process, so each
//! size's peak memory (VmHWM) is its own. For each size it prints the build
//! time per stage, the peak memory after the build, the stored index's
//! size, the median and p99 of 200 queries (sample clips drawn with a
//! seed, each leaving its own stored copy out, as `similar` does; spelled
//! out as far as a default search shows, `SERVED_DEPTH`), the same on one
//! thread (the server runs each query on one: `service::compute`), and the
//! candidate stage's recall of the full scan's top 10: the share of the
//! clips that `Scan::Full` ranks in the top 10 that the served query also
//! ranks in its top 10.

#[path = "../tests/support/data.rs"]
#[allow(dead_code)]
mod data;

#[path = "common/cpu.rs"]
mod cpu;

use std::time::Instant;

use clap::Parser;
use cpu::cpu_seconds;
use motiondb::core::bvh::Clip;
use motiondb::core::index::{Depth, IndexSettings, Preset, Scan, build};
use rand::{Rng, SeedableRng};

/// What a default search (`limit` 10, `members` 10) asks of a query.
const SERVED_DEPTH: Depth = Depth::Top {
    sets: 10,
    clips: 100,
};

/// The server's allocator, so that build and query figures are those of
/// `motiondb serve`.
#[global_allocator]
static ALLOC: motiondb::service::allocator::Counting = motiondb::service::allocator::Counting;

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The default settings, with the JSON overrides of `MOTIONDB_BENCH_SETTINGS`
/// when set (to measure a change before making it the default).
fn settings() -> IndexSettings {
    match std::env::var("MOTIONDB_BENCH_SETTINGS") {
        Ok(json) => IndexSettings::from_json(&serde_json::from_str(&json).expect("settings JSON"))
            .expect("valid settings"),
        Err(_) => IndexSettings::preset(Preset::Default),
    }
}

fn build_once(clips: &[Clip]) -> (motiondb::core::index::Index, f64) {
    let refs: Vec<&Clip> = clips.iter().collect();
    let settings = settings().check().unwrap();
    let t = Instant::now();
    let index = build(&refs, &settings, &|_, _| {}).unwrap();
    (index, t.elapsed().as_secs_f64())
}

/// The value `pct` percent of the way up `v` (sorting it): `v[len * pct / 100]`.
fn percentile(v: &mut [f64], pct: usize) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() * pct / 100]
}

fn median(v: &mut [f64]) -> f64 {
    percentile(v, 50)
}

/// Index build and query speed on the Bandai sample.
#[derive(Parser)]
struct Args {
    /// Builds of the sample (fewer when profiling queries).
    #[arg(long, default_value_t = 3)]
    builds: usize,
    /// Rounds of every sample clip as a query.
    #[arg(long, default_value_t = 2)]
    query_rounds: usize,
    /// Also the scaling table: each size in its own process.
    #[arg(long)]
    scaling: bool,
    /// The sizes of the scaling table, in copies of the sample.
    #[arg(long, value_delimiter = ',', default_values_t = [1, 4, 16, 64])]
    sizes: Vec<usize>,
    /// One size of the scaling table (the child process's own flag).
    #[arg(long, hide = true)]
    child_scale: Option<usize>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn main() {
    let args = Args::parse();
    if let Some(times) = args.child_scale {
        child_scale(times);
        return;
    }
    let clips = data::bandai_clips();
    let frames: usize = clips.iter().map(|c| c.frames).sum();
    println!(
        "index build, default settings, {} clips, {frames} frames, {} threads",
        clips.len(),
        rayon::current_num_threads()
    );
    let mut totals = Vec::new();
    let mut last = None;
    for run in 0..args.builds.max(1) {
        let (index, secs) = build_once(&clips);
        let stages: Vec<String> = index
            .stats()
            .seconds
            .iter()
            .map(|(n, s)| format!("{n} {s:.2}"))
            .collect();
        println!("  run {run}: {secs:.2} s  ({})", stages.join(", "));
        totals.push(secs);
        last = Some(index);
    }
    println!("build: median {:.2} s", median(&mut totals));

    let index = last.unwrap();
    // The 117-frame query of the issue: the clip whose length is nearest.
    let q = clips.iter().min_by_key(|c| c.frames.abs_diff(117)).unwrap();
    let mut times = Vec::new();
    for _ in 0..200 {
        let t = Instant::now();
        let a = index.query(q, None).unwrap();
        times.push(t.elapsed().as_secs_f64() * 1e3);
        assert!(!a.clips.is_empty());
    }
    let p90 = percentile(&mut times.clone(), 90);
    println!(
        "query ({} frames, {} sets): median {:.2} ms, p90 {p90:.2} ms",
        q.frames,
        index.sets().len(),
        median(&mut times)
    );

    // Every sample clip as a query, one after another: the per-query CPU
    // cost a loaded server pays (the load bench's clients send these).
    let mut times = Vec::new();
    let mut stages: Vec<(&str, f64)> = Vec::new();
    let rounds = args.query_rounds;
    let cpu0 = cpu_seconds();
    for _ in 0..rounds {
        for c in &clips {
            let t = Instant::now();
            let a = index.query(c, None).unwrap();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            assert!(!a.clips.is_empty());
            for (i, (name, s)) in a.seconds.iter().enumerate() {
                match stages.get_mut(i) {
                    Some(st) => st.1 += s,
                    None => stages.push((name, *s)),
                }
            }
        }
    }
    let cpu = (cpu_seconds() - cpu0) * 1e3 / times.len() as f64;
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let per: Vec<String> = stages
        .iter()
        .map(|(n, s)| format!("{n} {:.2}", s * 1e3 / times.len() as f64))
        .collect();
    println!(
        "query, every sample clip: median {:.2} ms, mean {mean:.2} ms, CPU {cpu:.2} ms ({} ms)",
        median(&mut times),
        per.join(", ")
    );

    if args.scaling {
        println!("scaling (child process per size)");
        println!(
            "size\tclips\tframes\tbuild_s\tstages\tpeak_MiB\tindex_MiB\tquery_p50_ms\tquery_p99_ms\tone_thread_p50_ms\tone_thread_p99_ms\tfull_p50_ms\trecall@10\tsets\tscored_sets"
        );
        let exe = std::env::current_exe().unwrap();
        for times in &args.sizes {
            let out = std::process::Command::new(&exe)
                .args(["--child-scale", &times.to_string()])
                .output()
                .unwrap();
            print!("{}", String::from_utf8_lossy(&out.stdout));
            if !out.status.success() {
                eprintln!("{}", String::from_utf8_lossy(&out.stderr));
            }
        }
    }
}

/// One size of the scaling table, in its own process.
fn child_scale(times: usize) {
    let sample = data::bandai_clips();
    let clips = data::noisy_copies(&sample, times);
    drop(sample);
    let frames: usize = clips.iter().map(|c| c.frames).sum();
    let (index, secs) = build_once(&clips);
    let peak = peak_rss_mib();
    let stages: Vec<String> = index
        .stats()
        .seconds
        .iter()
        .map(|(n, s)| format!("{n}={s:.1}"))
        .collect();
    let bytes = index.to_bytes().len() as f64 / (1024.0 * 1024.0);
    // 200 queries: sample clips (the first copy is the sample itself),
    // drawn with a seed; each leaves its own stored copy out.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let n_sample = clips.len() / times;
    let n_clips = clips.len();
    // A server holds the index, not the clips it was built from: keep only
    // the sample (the queries) and give the rest back, so queries run in a
    // process of the served size, not beside gigabytes of freed clips.
    let mut clips = clips;
    clips.truncate(n_sample);
    clips.shrink_to_fit();
    motiondb::service::allocator::release_freed_memory();
    let queries: Vec<usize> = (0..200).map(|_| rng.gen_range(0..n_sample)).collect();
    let mut served = Vec::new();
    let mut full = Vec::new();
    let (mut kept, mut total, mut scored) = (0usize, 0usize, 0usize);
    let mut stage_ms: Vec<(&str, f64)> = Vec::new();
    for &q in &queries {
        let t = Instant::now();
        let a = index
            .query_ranked(&clips[q], Some(q), Scan::Candidates, SERVED_DEPTH)
            .unwrap();
        served.push(t.elapsed().as_secs_f64() * 1e3);
        scored += a.candidates.unwrap_or(index.sets().len());
        for (i, (name, s)) in a.seconds.iter().enumerate() {
            match stage_ms.get_mut(i) {
                Some(st) => st.1 += s * 1e3 / queries.len() as f64,
                None => stage_ms.push((name, s * 1e3 / queries.len() as f64)),
            }
        }
        let t = Instant::now();
        let f = index.query_with(&clips[q], Some(q), Scan::Full).unwrap();
        full.push(t.elapsed().as_secs_f64() * 1e3);
        let top: Vec<usize> = a.clips.iter().take(10).map(|h| h.clip).collect();
        for h in f.clips.iter().take(10) {
            total += 1;
            kept += usize::from(top.contains(&h.clip));
        }
    }
    // The same queries as the server runs them: each alone on one thread.
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a pool of one thread");
    let mut single: Vec<f64> = one.install(|| {
        queries
            .iter()
            .map(|&q| {
                let t = Instant::now();
                index
                    .query_ranked(&clips[q], Some(q), Scan::Candidates, SERVED_DEPTH)
                    .unwrap();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect()
    });
    let single_p99 = percentile(&mut single.clone(), 99);
    let p99 = percentile(&mut served.clone(), 99);
    println!(
        "{times}x\t{}\t{frames}\t{secs:.1}\t{}\t{peak:.0}\t{bytes:.0}\t{:.2}\t{p99:.2}\t{:.2}\t{single_p99:.2}\t{:.2}\t{:.4}\t{}\t{:.0}",
        n_clips,
        stages.join(","),
        median(&mut served),
        median(&mut single),
        median(&mut full),
        kept as f64 / total.max(1) as f64,
        index.sets().len(),
        scored as f64 / queries.len() as f64,
    );
    let per: Vec<String> = stage_ms
        .iter()
        .map(|(n, s)| format!("{n} {s:.2}"))
        .collect();
    println!("\tquery stages (mean ms): {}", per.join(", "));
}
