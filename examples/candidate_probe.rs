//! Why the candidate stage misses a full-scan top-10 clip (a probe, not a
//! test): builds the scaling bench's `N`x collection and, for each miss,
//! prints where the clip's best set ranked in the full scan and where its
//! best word rank was.
//!
//! ```text
//! cargo run --release --example candidate_probe -- 16
//! ```

#[path = "../tests/support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::Clip;
use motiondb::core::index::{IndexSettings, Scan, build};
use rand::{Rng, SeedableRng};

fn main() {
    let times: usize = std::env::args()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(16);
    let names: Vec<String> = data::bandai(usize::MAX)
        .into_iter()
        .map(|(name, _)| name)
        .collect();
    let sample = data::bandai_clips();
    let clips = data::noisy_copies(&sample, times);
    let settings = match std::env::var("MOTIONDB_BENCH_SETTINGS") {
        Ok(j) => IndexSettings::from_json(&serde_json::from_str(&j).unwrap()).unwrap(),
        Err(_) => IndexSettings::default(),
    };
    let limit = settings.candidates.clips;
    let refs: Vec<&Clip> = clips.iter().collect();
    let index = build(&refs, &settings.check().unwrap(), &|_, _| {}).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut kept, mut total) = (0, 0);
    for _ in 0..60 {
        let q = rng.gen_range(0..sample.len());
        let a = index.query(&clips[q], Some(q)).unwrap();
        let f = index.query_with(&clips[q], Some(q), Scan::Full).unwrap();
        let words = index
            .word_candidates(&a.string, usize::MAX, Some(q))
            .unwrap();
        let top: Vec<usize> = a.clips.iter().take(10).map(|h| h.clip).collect();
        let set_rank = |s: usize| f.sets.iter().position(|h| h.set == s).unwrap();
        for (pos, h) in f.clips.iter().take(10).enumerate() {
            total += 1;
            if top.contains(&h.clip) {
                kept += 1;
                continue;
            }
            let wr = words.iter().position(|&c| c == h.clip);
            let best_set_words = index
                .sets()
                .iter()
                .enumerate()
                .filter(|(_, s)| s.members.contains(&h.clip))
                .map(|(i, s)| {
                    let best = s
                        .members
                        .iter()
                        .filter_map(|m| words.iter().position(|c| c == m))
                        .min();
                    (set_rank(i), best)
                })
                .collect::<Vec<_>>();
            let head_pos = f.clips.iter().position(|x| x.clip == h.clip).unwrap();
            println!(
                "q {q} ({}): full #{pos} clip {} (copy of {}) words rank {wr:?} (limit {limit}); its sets (full rank, best member word rank): {best_set_words:?}; brought by set at full rank {}, dtw {:?}",
                names[q],
                h.clip,
                h.clip % sample.len(),
                set_rank(h.set),
                f.clips[head_pos].dtw
            );
        }
    }
    println!("recall {:.4}", kept as f64 / total as f64);
}
