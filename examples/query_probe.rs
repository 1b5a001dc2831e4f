//! Query cost at scale, quickly (a probe, not a test): builds the scaling
//! bench's `N`x collection once and keeps its index (and the full scan's
//! top 10 of every query) in a cache folder (built with the settings of
//! `MOTIONDB_BENCH_SETTINGS`, like the index bench, when set), so that a
//! change to the query path is measured in seconds instead of a build's
//! minute. Prints the median, p99 and mean per stage over the 350 sample
//! clips (each leaving its own stored copy out), the mean by fifths of
//! query length, and the candidate stage's recall of the full scan's top
//! 10. Delete the cache after a change to the build or format.
//!
//! ```text
//! cargo run --release --example query_probe -- 64 /tmp/probe-64x
//! ```

#[path = "../tests/support/data.rs"]
#[allow(dead_code)]
mod data;

#[path = "support/cached_index.rs"]
mod cached_index;

use std::path::Path;
use std::time::Instant;

use motiondb::core::index::{Depth, Scan};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let times: usize = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(64);
    let cache = Path::new(args.get(2).map_or("/tmp/probe-cache", String::as_str)).to_owned();
    let sample = data::bandai_clips();

    let index = cached_index::cached_index(&sample, times, &cache);

    // `MOTIONDB_PROBE_CANDIDATES=clips,nearest,sets`: other query-time
    // counts of the candidate stage on the cached index.
    let mut index = index;
    if let Ok(v) = std::env::var("MOTIONDB_PROBE_CANDIDATES") {
        let c: Vec<usize> = v.split(',').map(|x| x.parse().unwrap()).collect();
        index.probe_candidates(c[0], c[1], c[2]);
    }

    let full_file = cache.join(format!("full-top10-{times}x.txt"));
    let full: Vec<Vec<usize>> = match std::fs::read_to_string(&full_file) {
        Ok(text) => text
            .lines()
            .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
            .collect(),
        Err(_) => {
            let tops: Vec<Vec<usize>> = sample
                .iter()
                .enumerate()
                .map(|(q, c)| {
                    let a = index.query_with(c, Some(q), Scan::Full).unwrap();
                    a.clips.iter().take(10).map(|h| h.clip).collect()
                })
                .collect();
            let text: Vec<String> = tops
                .iter()
                .map(|t| {
                    t.iter()
                        .map(ToString::to_string)
                        .collect::<Vec<_>>()
                        .join(" ")
                })
                .collect();
            std::fs::write(&full_file, text.join("\n")).unwrap();
            tops
        }
    };

    let rounds: usize = args.get(3).and_then(|v| v.parse().ok()).unwrap_or(2);
    let mut ms = Vec::new();
    let mut stages: Vec<(&'static str, f64)> = Vec::new();
    let mut per_query: Vec<(f64, Vec<f64>)> = Vec::new();
    let mut by_length: Vec<(usize, f64)> = Vec::new();
    let (mut kept, mut total, mut scored) = (0usize, 0usize, 0usize);
    let mut differ = 0usize;
    for round in 0..rounds {
        for (q, c) in sample.iter().enumerate() {
            // Timed at a served search's depth (`limit` 10, `members` 10).
            let depth = Depth::Top {
                sets: 10,
                clips: 100,
            };
            let t = Instant::now();
            let a = index
                .query_ranked(c, Some(q), Scan::Candidates, depth)
                .unwrap();
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            by_length.push((c.frames, *ms.last().unwrap()));
            per_query.push((
                *ms.last().unwrap(),
                a.seconds.iter().map(|(_, s)| s * 1e3).collect(),
            ));
            for (i, (name, s)) in a.seconds.iter().enumerate() {
                match stages.get_mut(i) {
                    Some(st) => st.1 += s * 1e3,
                    None => stages.push((name, s * 1e3)),
                }
            }
            if round == 0 {
                // The whole answer agrees with the served depth's first 100.
                let b = index.query(c, Some(q)).unwrap();
                let ids = |x: &motiondb::core::index::Answer| -> Vec<usize> {
                    x.clips.iter().take(100).map(|h| h.clip).collect()
                };
                differ += usize::from(ids(&a) != ids(&b));
                scored += b.sets.len();
                let top: Vec<usize> = a.clips.iter().take(10).map(|h| h.clip).collect();
                for h in &full[q] {
                    total += 1;
                    kept += usize::from(top.contains(h));
                }
            }
        }
    }
    let n = ms.len() as f64;
    ms.sort_by(f64::total_cmp);
    let per: Vec<String> = stages
        .iter()
        .map(|(name, s)| format!("{name} {:.2}", s / n))
        .collect();
    println!(
        "{times}x: median {:.2} ms, p99 {:.2} ms, mean {:.2} ms; recall@10 {:.4}; sets scored {:.0}",
        ms[ms.len() / 2],
        ms[ms.len() * 99 / 100],
        ms.iter().sum::<f64>() / n,
        kept as f64 / total.max(1) as f64,
        scored as f64 / sample.len() as f64,
    );
    println!("  stages (mean ms): {}", per.join(", "));
    // The tail: where the slowest 5 % of queries spend their time.
    per_query.sort_by(|a, b| b.0.total_cmp(&a.0));
    let tail = &per_query[..(per_query.len() / 20).max(1)];
    let slow: Vec<String> = stages
        .iter()
        .enumerate()
        .map(|(i, (name, _))| {
            let sum: f64 = tail
                .iter()
                .map(|(_, s)| s.get(i).copied().unwrap_or(0.0))
                .sum();
            format!("{name} {:.2}", sum / tail.len() as f64)
        })
        .collect();
    println!("  slowest 5 % (mean ms): {}", slow.join(", "));
    // Cost against query length: the re-ranking DTW grows with the
    // square of it, the rest about linearly.
    by_length.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
    let fifths: Vec<String> = (0..5)
        .map(|f| {
            let part = &by_length[f * by_length.len() / 5..(f + 1) * by_length.len() / 5];
            let mean = part.iter().map(|x| x.1).sum::<f64>() / part.len().max(1) as f64;
            format!(
                "{}-{} frames {mean:.2}",
                part.first().map_or(0, |x| x.0),
                part.last().map_or(0, |x| x.0)
            )
        })
        .collect();
    println!(
        "  by length, fifths of the queries (mean ms): {}",
        fifths.join(", ")
    );
    println!("  answers whose first 100 clips differ at a served depth: {differ}");
}
