//! Properties over damaged and generated inputs: truncated, spliced,
//! byte-flipped and line-shuffled versions of small corpus files always give
//! an error or a clip, never a panic, and any clip they give survives
//! `write` + `parse` unchanged; random valid clips with arbitrary finite
//! floats round-trip bit for bit.

use std::path::Path;

use motiondb::core::bvh::{Channel, Clip, Joint, ParseLimits, Skeleton, parse, write};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config;

/// Small files with different layouts (spaces, tabs, blank lines, rotation
/// before position channels, one and several frames).
const SMALL: [&str; 5] = [
    "bvh_anim__test_simple.bvh",
    "pybvh__full_precision_frame_time.bvh",
    "pybvh__rotation_first_root.bvh",
    "bvhio__example.bvh",
    "pybvh__standard_skeleton.bvh",
];

fn small_files() -> Vec<Vec<u8>> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bvh-corpus");
    assert!(
        dir.is_dir(),
        "the data folder {} is missing (see shared/data/README.md)",
        dir.display()
    );
    SMALL
        .iter()
        .map(|f| std::fs::read(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}")))
        .collect()
}

fn config() -> Config {
    // No regression files written into the source tree.
    Config {
        cases: 1000,
        failure_persistence: None,
        ..Config::default()
    }
}

/// Whatever the parser makes of `bytes` must be an error or a clip that
/// holds its invariants and comes back unchanged through the writer.
fn check(bytes: &[u8]) -> Result<(), TestCaseError> {
    let Ok(clip) = parse(bytes, &ParseLimits::default()) else {
        return Ok(());
    };
    prop_assert_eq!(clip.motion.len(), clip.frames * clip.skeleton.channel_count);
    prop_assert!(clip.frames > 0 && clip.frame_time > 0.0 && clip.frame_time.is_finite());
    prop_assert!(clip.motion.iter().all(|v| v.is_finite()));
    let again = parse(write(&clip).as_bytes(), &ParseLimits::default());
    prop_assert!(again.is_ok(), "rewritten clip rejected: {:?}", again.err());
    prop_assert!(again.ok() == Some(clip));
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn a_truncated_file_is_an_error_or_a_clip_never_a_panic(file in 0..SMALL.len(), cut in any::<Index>()) {
        let files = small_files();
        let bytes = &files[file];
        check(&bytes[..cut.index(bytes.len() + 1)])?;
    }

    #[test]
    fn two_spliced_files_are_an_error_or_a_clip_never_a_panic(
        a in 0..SMALL.len(), b in 0..SMALL.len(), i in any::<Index>(), j in any::<Index>()
    ) {
        let files = small_files();
        let (x, y) = (&files[a], &files[b]);
        let mut spliced = x[..i.index(x.len() + 1)].to_vec();
        spliced.extend_from_slice(&y[j.index(y.len() + 1)..]);
        check(&spliced)?;
    }

    #[test]
    fn byte_flipped_files_are_an_error_or_a_clip_never_a_panic(
        file in 0..SMALL.len(),
        flips in prop::collection::vec((any::<Index>(), prop_oneof![
            any::<u8>(),
            // Bytes that keep the damage plausible, so some cases parse.
            prop::sample::select(b"0123456789.-+eE \t\r\n{}:".to_vec()),
        ]), 1..6)
    ) {
        let files = small_files();
        let mut bytes = files[file].clone();
        for (at, byte) in flips {
            let i = at.index(bytes.len());
            bytes[i] = byte;
        }
        check(&bytes)?;
    }

    #[test]
    fn files_with_lines_dropped_or_repeated_are_an_error_or_a_clip_never_a_panic(
        file in 0..SMALL.len(), line in any::<Index>(), repeat in any::<bool>()
    ) {
        let files = small_files();
        let mut lines: Vec<&[u8]> = files[file].split_inclusive(|&b| b == b'\n').collect();
        let k = line.index(lines.len());
        if repeat {
            lines.insert(k, lines[k]);
        } else {
            lines.remove(k);
        }
        check(&lines.concat())?;
    }

    #[test]
    fn random_clips_with_arbitrary_finite_floats_round_trip_bit_for_bit(clip in clip_strategy()) {
        let text = write(&clip);
        let again = parse(text.as_bytes(), &ParseLimits::default());
        prop_assert!(again.is_ok(), "{:?}\n{}", again.as_ref().err(), text);
        let again = again.unwrap();
        prop_assert_eq!(&again.skeleton, &clip.skeleton);
        prop_assert_eq!(again.frame_time.to_bits(), clip.frame_time.to_bits());
        let bits = |c: &Clip| c.motion.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        prop_assert_eq!(bits(&again), bits(&clip));
    }
}

/// Any finite f32, weighted towards the awkward ones: subnormals, the
/// extremes, negative zero, and the 8-9 digit values where f32 ties live.
fn value() -> impl Strategy<Value = f32> {
    prop_oneof![
        prop::num::f32::NORMAL | prop::num::f32::SUBNORMAL | prop::num::f32::ZERO,
        Just(-0.0f32),
        Just(f32::MAX),
        Just(f32::MIN_POSITIVE),
        (-1000.0f32..1000.0),
        (0u32..100_000_000).prop_map(|m| m as f32 / 1e6),
    ]
}

fn offset_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        prop::num::f64::NORMAL | prop::num::f64::SUBNORMAL | prop::num::f64::ZERO,
        (-100.0f64..100.0),
    ]
}

/// A random hierarchy (parents before children), random channel subsets in
/// random orders, random End Sites, and random frames.
fn clip_strategy() -> impl Strategy<Value = Clip> {
    let joint = (
        any::<Index>(),
        prop::sample::subsequence(Channel::ALL.to_vec(), 0..=6).prop_shuffle(),
        [offset_value(), offset_value(), offset_value()],
        prop::collection::vec([offset_value(), offset_value(), offset_value()], 0..2),
        any::<bool>(),
    );
    (
        prop::collection::vec(joint, 1..8),
        1usize..5,
        0.0001f64..1.0,
    )
        .prop_flat_map(|(joints, frames, frame_time)| {
            let mut start = 0;
            // The open chain of blocks: a joint's parent must be on it, or
            // the joints would not be in the depth-first order of a file.
            let mut path: Vec<usize> = Vec::new();
            let joints: Vec<Joint> = joints
                .into_iter()
                .enumerate()
                .map(|(i, (parent, channels, offset, end_sites, is_root))| {
                    let parent = if i == 0 || is_root && i % 3 == 0 {
                        path.clear();
                        None
                    } else {
                        let k = parent.index(path.len());
                        path.truncate(k + 1);
                        Some(path[k])
                    };
                    path.push(i);
                    let j = Joint {
                        name: format!("joint:{i} x"),
                        parent,
                        offset,
                        channel_start: start,
                        channels,
                        end_sites,
                    };
                    start += j.channels.len();
                    j
                })
                .collect();
            // At least one channel, or there is nothing to write frames of.
            let mut joints = joints;
            if start == 0 {
                joints[0].channels.push(Channel::Yrotation);
                for j in joints.iter_mut().skip(1) {
                    j.channel_start += 1;
                }
                start = 1;
            }
            let skeleton = Skeleton {
                joints,
                channel_count: start,
            };
            prop::collection::vec(value(), frames * start).prop_map(move |motion| Clip {
                skeleton: skeleton.clone(),
                frame_time,
                motion,
                frames,
            })
        })
}
