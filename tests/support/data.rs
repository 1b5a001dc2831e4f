//! The real BVH files of `../shared/data` (see its README).

use std::path::{Path, PathBuf};

/// `../shared/data/{sub}` next to the project; fails loudly when missing.
pub fn shared_data(sub: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    assert!(
        p.is_dir(),
        "test data folder {} is missing: these tests need ../shared/data next to the project",
        p.display()
    );
    p
}

pub fn bandai(n: usize) -> Vec<(String, Vec<u8>)> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(shared_data("bandai-sample"))
        .expect("read bandai-sample")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    names.sort();
    names
        .into_iter()
        .take(n)
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).expect("read clip"),
            )
        })
        .collect()
}

pub fn corpus(name: &str) -> Vec<u8> {
    std::fs::read(shared_data("bvh-corpus").join(name)).expect("read corpus file")
}

/// The 350 sample clips, parsed, in file-name order.
pub fn bandai_clips() -> Vec<motiondb::core::bvh::Clip> {
    let limits = motiondb::core::bvh::ParseLimits::default();
    bandai(usize::MAX)
        .into_iter()
        .map(|(name, bytes)| {
            motiondb::core::bvh::parse(&bytes, &limits).unwrap_or_else(|e| panic!("{name}: {e}"))
        })
        .collect()
}

/// `times` copies of `clips` (the scaling bench's collection): the first
/// copy as given, later ones with uniform noise of +-0.5 degrees on every
/// rotation channel (seeded), so no two frames are equal.
pub fn noisy_copies(
    clips: &[motiondb::core::bvh::Clip],
    times: usize,
) -> Vec<motiondb::core::bvh::Clip> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut out = Vec::with_capacity(clips.len() * times);
    for t in 0..times {
        for c in clips {
            out.push(if t > 0 {
                c.jittered(&mut rng, 0.5)
            } else {
                c.clone()
            });
        }
    }
    out
}

/// Clips of one skeleton and frame time played back to back, as one long
/// take; the frame at which each part starts.
pub fn back_to_back(
    parts: &[&motiondb::core::bvh::Clip],
) -> (motiondb::core::bvh::Clip, Vec<usize>) {
    let first = parts[0];
    let c = first.skeleton.channel_count;
    let mut take = first.clone();
    take.motion.clear();
    let mut starts = Vec::new();
    for p in parts {
        assert_eq!(p.frame_time, first.frame_time, "one frame time");
        assert_eq!(p.skeleton.channel_count, c, "one skeleton");
        starts.push(take.motion.len() / c);
        take.motion.extend_from_slice(&p.motion);
    }
    take.frames = take.motion.len() / c;
    (take, starts)
}
