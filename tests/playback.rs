//! What the players are served (`core::playback`) on every real file: the
//! frames of `all_positions` at the stride, and bone lengths equal to the
//! offsets' lengths in every shown frame, after the f32 rounding of the answer.

use std::path::{Path, PathBuf};

use motiondb::core::bvh::{Clip, ParseLimits, all_end_site_positions, all_positions, parse};
use motiondb::core::playback::{MAX_FPS, playback, stride_for};

fn files(sub: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    assert!(
        dir.is_dir(),
        "test data folder {} is missing: these tests need ../shared/data next to the project",
        dir.display()
    );
    let mut out: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    out.sort();
    out
}

fn clips() -> Vec<(String, Clip)> {
    let mut paths = files("bvh-corpus");
    paths.extend(files("bandai-sample").into_iter().step_by(35));
    paths
        .iter()
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            let clip = parse(&std::fs::read(p).unwrap(), &ParseLimits::default())
                .unwrap_or_else(|e| panic!("{name}: {e}"));
            (name, clip)
        })
        .collect()
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Row `f`'s point `i` of a row-major `(frames, width)` buffer.
fn at(values: &[f32], width: usize, f: usize, i: usize) -> [f64; 3] {
    let o = f * width + 3 * i;
    [
        f64::from(values[o]),
        f64::from(values[o + 1]),
        f64::from(values[o + 2]),
    ]
}

#[test]
fn the_shown_frames_are_every_strideth_frame_of_forward_kinematics() {
    for (name, clip) in clips() {
        let all = all_positions(&clip);
        let ends = all_end_site_positions(&clip);
        let n = clip.skeleton.joints.len() * 3;
        let sites = ends.len() / clip.frames;
        for fps in [1, 15, 30, MAX_FPS] {
            let p = playback(&clip, fps);
            let stride = stride_for(clip.frame_time, fps);
            assert_eq!(p.stride, stride);
            assert!(
                1.0 / p.frame_time <= f64::from(fps) * 1.001,
                "{name} at {fps}: {} fps",
                1.0 / p.frame_time
            );
            assert_eq!(p.frames(), clip.frames.div_ceil(stride), "{name} at {fps}");
            for k in 0..p.frames() {
                let f = k * stride;
                for (served, exact, width) in
                    [(&p.positions, &all, n), (&p.end_sites, &ends, sites)]
                {
                    for c in 0..width {
                        let want = exact[f * width + c];
                        let got = f64::from(served[k * width + c]);
                        assert!(
                            (got - want).abs() <= 1e-6 * want.abs().max(1.0),
                            "{name} at {fps} fps, frame {f}: {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn served_bones_keep_their_lengths_in_every_shown_frame() {
    for (name, clip) in clips() {
        let p = playback(&clip, MAX_FPS);
        let n = p.joints.len() * 3;
        let w = p.end_site_parents.len() * 3;
        for k in 0..p.frames() {
            let f = k * p.stride;
            let scale = (0..p.joints.len())
                .map(|j| norm(at(&p.positions, n, k, j)))
                .fold(1.0, f64::max);
            let tol = 1e-5 * scale;
            for (j, joint) in clip.skeleton.joints.iter().enumerate() {
                let Some(parent) = p.parents[j] else { continue };
                // The local translation: the OFFSET with position channels
                // replacing their axes (fk's convention).
                let mut t = joint.offset;
                for (c, ch) in joint.channels.iter().enumerate() {
                    if !ch.is_rotation() {
                        t[ch.axis()] = f64::from(clip.frame(f)[joint.channel_start + c]);
                    }
                }
                let (a, b) = (at(&p.positions, n, k, j), at(&p.positions, n, k, parent));
                let got = norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
                assert!(
                    (got - norm(t)).abs() <= tol,
                    "{name} frame {f} {}: {got} vs {}",
                    joint.name,
                    norm(t)
                );
            }
            let site_offsets = clip.skeleton.joints.iter().flat_map(|j| j.end_sites.iter());
            for (s, (offset, &parent)) in site_offsets.zip(&p.end_site_parents).enumerate() {
                let (a, b) = (at(&p.end_sites, w, k, s), at(&p.positions, n, k, parent));
                let got = norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
                assert!(
                    (got - norm(*offset)).abs() <= tol,
                    "{name} frame {f} End Site {s}: {got} vs {}",
                    norm(*offset)
                );
            }
        }
    }
}
