//! Every real file of ../shared/data parses, agrees with its own header (read
//! by an independent line scan here), round-trips through `write` bit for
//! bit, and has bone lengths that forward kinematics keeps in every frame;
//! plus hand-computed FK for all six rotation orders and the position-channel
//! convention. A missing data folder fails the test, never skips it.

use std::path::{Path, PathBuf};

use motiondb::core::bvh::{
    Channel, Clip, ParseLimits, PartialPoser, all_end_site_positions, all_positions, body_root,
    end_site_positions, headings, parse, positions_in_root_frame, world_positions, write,
};
use rand::{Rng, SeedableRng};

fn data_dir(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(name);
    assert!(
        dir.is_dir(),
        "the data folder {} is missing: these tests need the shared BVH data (see shared/data/README.md)",
        dir.display()
    );
    dir
}

/// (file name, bytes) of every .bvh file in the folder, sorted by name.
fn files(name: &str, expected_count: usize) -> Vec<(String, Vec<u8>)> {
    let dir = data_dir(name);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "bvh"))
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    out.sort();
    assert_eq!(
        out.len(),
        expected_count,
        "{} .bvh files in {}",
        out.len(),
        dir.display()
    );
    out
}

fn corpus() -> Vec<(String, Vec<u8>)> {
    files("bvh-corpus", 19)
}

fn bandai() -> Vec<(String, Vec<u8>)> {
    files("bandai-sample", 350)
}

fn parse_ok(name: &str, bytes: &[u8]) -> Clip {
    parse(bytes, &ParseLimits::default()).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// What a file says about itself, read line by line without the parser.
#[derive(Debug, PartialEq)]
struct Header {
    joints: usize,
    channels: usize,
    frames: usize,
    frame_time: f64,
    frame_lines: usize,
    first_line_values: usize,
}

fn scan_header(bytes: &[u8]) -> Header {
    let text = String::from_utf8_lossy(bytes);
    let mut lines = text.lines();
    let (mut joints, mut channels) = (0, 0);
    for line in lines.by_ref() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("ROOT" | "JOINT") => joints += 1,
            Some("CHANNELS") => channels += words.next().unwrap().parse::<usize>().unwrap(),
            Some("MOTION") => break,
            _ => {}
        }
    }
    let mut frames = None;
    let mut frame_time = None;
    for line in lines.by_ref() {
        let line = line.trim();
        if let Some(rest) = line.strip_prefix("Frames:") {
            frames = Some(rest.trim().parse::<usize>().unwrap());
        } else if let Some(rest) = line.strip_prefix("Frame Time:") {
            frame_time = Some(rest.trim().parse::<f64>().unwrap());
            break;
        }
    }
    let values: Vec<usize> = lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().count())
        .collect();
    Header {
        joints,
        channels,
        frames: frames.expect("a Frames: line"),
        frame_time: frame_time.expect("a Frame Time: line"),
        frame_lines: values.len(),
        first_line_values: values.first().copied().unwrap_or(0),
    }
}

fn check_against_header(name: &str, bytes: &[u8]) {
    let clip = parse_ok(name, bytes);
    let h = scan_header(bytes);
    assert_eq!(clip.skeleton.joints.len(), h.joints, "{name}: joints");
    assert_eq!(clip.skeleton.channel_count, h.channels, "{name}: channels");
    assert_eq!(clip.frames, h.frames, "{name}: frames");
    assert_eq!(clip.frames, h.frame_lines, "{name}: frame lines");
    assert_eq!(
        clip.skeleton.channel_count, h.first_line_values,
        "{name}: values on the first frame line"
    );
    assert_eq!(clip.frame_time, h.frame_time, "{name}: frame time");
    assert_eq!(
        clip.motion.len(),
        clip.frames * clip.skeleton.channel_count,
        "{name}: motion length"
    );
    let mut start = 0;
    for j in &clip.skeleton.joints {
        assert_eq!(j.channel_start, start, "{name}: {}", j.name);
        start += j.channels.len();
    }
}

#[test]
fn every_corpus_file_parses_and_agrees_with_its_own_header() {
    for (name, bytes) in corpus() {
        check_against_header(&name, &bytes);
    }
}

#[test]
fn every_bandai_file_parses_and_agrees_with_its_own_header() {
    let mut frames = 0;
    for (name, bytes) in bandai() {
        check_against_header(&name, &bytes);
        let clip = parse_ok(&name, &bytes);
        assert_eq!(clip.skeleton.joints.len(), 22, "{name}");
        assert_eq!(
            clip.skeleton
                .joints
                .iter()
                .map(|j| j.end_sites.len())
                .sum::<usize>(),
            5,
            "{name}"
        );
        frames += clip.frames;
    }
    assert_eq!(frames, 55_617);
}

#[test]
fn the_corpus_files_show_the_features_the_readme_lists() {
    let by_name = |n: &str| {
        let (name, bytes) = corpus().into_iter().find(|(f, _)| f == n).unwrap();
        parse_ok(&name, &bytes)
    };
    assert_eq!(by_name("bvh11__131_01.bvh").frame_time, 0.0083333);
    assert_eq!(
        by_name("pybvh__full_precision_frame_time.bvh").frame_time,
        0.0417083750417
    );
    assert_eq!(
        by_name("bvh-python__test_freebvh.bvh").skeleton.joints[0].name,
        "mixamorig:Hips"
    );
    let first_root = by_name("pybvh__rotation_first_root.bvh");
    assert_eq!(
        first_root.skeleton.joints[0].channels[0],
        Channel::Zrotation
    );
    assert_eq!(
        first_root.skeleton.joints[0].channels[3],
        Channel::Xposition
    );
    // "CMU clip, ZYX and ZXY mixed in one file".
    let orders: std::collections::HashSet<Vec<Channel>> = by_name("bvh11__131_01.bvh")
        .skeleton
        .joints
        .iter()
        .map(|j| {
            j.channels
                .iter()
                .copied()
                .filter(|c| c.is_rotation())
                .collect()
        })
        .collect();
    assert!(orders.len() >= 2, "{orders:?}");
}

fn check_round_trip(name: &str, bytes: &[u8]) {
    let clip = parse_ok(name, bytes);
    let text = write(&clip);
    assert!(!text.contains('\r'), "{name}: the writer uses LF");
    let again = parse(text.as_bytes(), &ParseLimits::default())
        .unwrap_or_else(|e| panic!("{name} rewritten: {e}"));
    assert_eq!(again.skeleton, clip.skeleton, "{name}: skeleton");
    assert_eq!(again.frames, clip.frames, "{name}");
    assert_eq!(
        again.frame_time.to_bits(),
        clip.frame_time.to_bits(),
        "{name}: frame time"
    );
    assert_eq!(again.motion.len(), clip.motion.len(), "{name}");
    let differing = clip
        .motion
        .iter()
        .zip(&again.motion)
        .filter(|(a, b)| a.to_bits() != b.to_bits())
        .count();
    assert_eq!(
        differing, 0,
        "{name}: values not bit-identical after write + parse"
    );
    assert_eq!(again.skeleton.fingerprint(), clip.skeleton.fingerprint());
}

#[test]
fn every_corpus_file_round_trips_through_write_bit_for_bit() {
    for (name, bytes) in corpus() {
        check_round_trip(&name, &bytes);
    }
}

#[test]
fn every_bandai_file_round_trips_through_write_bit_for_bit() {
    for (name, bytes) in bandai() {
        check_round_trip(&name, &bytes);
    }
}

#[test]
fn all_bandai_clips_share_one_skeleton_fingerprint() {
    let mut prints = std::collections::HashSet::new();
    for (name, bytes) in bandai() {
        prints.insert(parse_ok(&name, &bytes).skeleton.fingerprint());
    }
    assert_eq!(prints.len(), 1);
}

/// A joint's local translation under the convention of `fk`: the OFFSET,
/// with each axis that has a position channel replaced by its value.
fn local_translation(clip: &Clip, joint: usize, frame: usize) -> [f64; 3] {
    let j = &clip.skeleton.joints[joint];
    let mut t = j.offset;
    for (k, ch) in j.channels.iter().enumerate() {
        if !ch.is_rotation() {
            t[ch.axis()] = f64::from(clip.frame(frame)[j.channel_start + k]);
        }
    }
    t
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    norm([a[0] - b[0], a[1] - b[1], a[2] - b[2]])
}

/// Rotations preserve length, so every bone's world length equals the length
/// of its local translation, and every End Site's that of its offset.
fn check_bone_lengths(name: &str, clip: &Clip) {
    let n = clip.skeleton.joints.len();
    let pos = all_positions(clip);
    let ends = all_end_site_positions(clip);
    let sites: usize = clip.skeleton.joints.iter().map(|j| j.end_sites.len()).sum();
    assert_eq!(pos.len(), clip.frames * n * 3);
    assert_eq!(ends.len(), clip.frames * sites * 3);
    for f in 0..clip.frames {
        let row = &pos[f * n * 3..(f + 1) * n * 3];
        let p = |j: usize| &row[j * 3..j * 3 + 3];
        let scale = row.iter().fold(1.0_f64, |m, v| m.max(v.abs()));
        for (j, joint) in clip.skeleton.joints.iter().enumerate() {
            let Some(parent) = joint.parent else { continue };
            let expected = norm(local_translation(clip, j, f));
            let got = dist(p(j), p(parent));
            assert!(
                (got - expected).abs() <= 1e-9 * scale,
                "{name} frame {f} {}: {got} vs {expected}",
                joint.name
            );
        }
        let mut s = 0;
        for (j, joint) in clip.skeleton.joints.iter().enumerate() {
            for site in &joint.end_sites {
                let e = &ends[(f * sites + s) * 3..(f * sites + s) * 3 + 3];
                let got = dist(e, p(j));
                assert!(
                    (got - norm(*site)).abs() <= 1e-9 * scale,
                    "{name} frame {f} End Site of {}",
                    joint.name
                );
                s += 1;
            }
        }
    }
}

/// `PartialPoser` on random sets of joints and End Site owners gives the
/// full pass's positions bit for bit, on every corpus rig (fingers, end
/// joints, odd channel orders) and a few Bandai clips.
#[test]
fn posing_some_joints_gives_the_full_passes_bits() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let clips = corpus()
        .into_iter()
        .chain(bandai().into_iter().step_by(50))
        .map(|(name, bytes)| (name.clone(), parse_ok(&name, &bytes)));
    let mut checked = 0;
    for (name, clip) in clips {
        let n = clip.skeleton.joints.len();
        let all = all_positions(&clip);
        let all_sites = all_end_site_positions(&clip);
        let n_sites: usize = clip.skeleton.joints.iter().map(|j| j.end_sites.len()).sum();
        let first_site: Vec<usize> = clip
            .skeleton
            .joints
            .iter()
            .scan(0, |s, j| {
                let at = *s;
                *s += j.end_sites.len();
                Some(at)
            })
            .collect();
        for _ in 0..4 {
            let joints: Vec<usize> = (0..n).filter(|_| rng.gen_bool(0.3)).collect();
            let sites: Vec<usize> = (0..n).filter(|_| rng.gen_bool(0.2)).collect();
            let mut poser = PartialPoser::new(&clip.skeleton, &joints, &sites);
            for f in (0..clip.frames).step_by(clip.frames.div_ceil(7).max(1)) {
                poser.pose(&clip, f);
                for &j in &joints {
                    let want = &all[(f * n + j) * 3..(f * n + j) * 3 + 3];
                    let got = poser.position(j);
                    assert!(
                        got.iter()
                            .zip(want)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "{name}: joint {j} frame {f}: {got:?} against {want:?}"
                    );
                }
                for &j in &sites {
                    let got = poser.site(j);
                    if clip.skeleton.joints[j].end_sites.is_empty() {
                        assert_eq!(got, None, "{name}: joint {j} has no End Site");
                        continue;
                    }
                    let k = f * n_sites + first_site[j];
                    let want = &all_sites[k * 3..k * 3 + 3];
                    let got = got.expect("a wanted site");
                    assert!(
                        got.iter()
                            .zip(want)
                            .all(|(a, b)| a.to_bits() == b.to_bits()),
                        "{name}: site of joint {j} frame {f}"
                    );
                }
            }
            checked += 1;
        }
    }
    assert!(checked > 40, "{checked} clip subsets checked");
}

#[test]
fn forward_kinematics_keeps_every_corpus_bone_length_in_every_frame() {
    for (name, bytes) in corpus() {
        check_bone_lengths(&name, &parse_ok(&name, &bytes));
    }
}

#[test]
fn forward_kinematics_keeps_every_bandai_bone_length_in_every_frame() {
    for (name, bytes) in bandai() {
        let clip = parse_ok(&name, &bytes);
        check_bone_lengths(&name, &clip);
        // Below Hips the position channels repeat the OFFSETs, so with the
        // replacing convention the bone lengths are the offsets' lengths
        // (adding them would double every bone).
        for (j, joint) in clip.skeleton.joints.iter().enumerate().skip(2) {
            for f in 0..clip.frames {
                let t = local_translation(&clip, j, f);
                let d = dist(&t, &joint.offset);
                assert!(
                    d < 1e-4,
                    "{name} frame {f} {}: position channels {t:?} vs offset {:?}",
                    joint.name,
                    joint.offset
                );
            }
        }
    }
}

#[test]
fn the_bandai_root_is_a_motionless_placeholder_and_hips_carries_the_motion() {
    let (name, bytes) = &bandai()[0];
    let clip = parse_ok(name, bytes);
    assert_eq!(clip.skeleton.joints[0].name, "joint_Root");
    assert_eq!(clip.skeleton.joints[1].name, "Hips");
    assert!((0..clip.frames).all(|f| clip.frame(f)[..6].iter().all(|&v| v == 0.0)));
    assert_eq!(body_root(&clip.skeleton), 1);
    // With the replacing convention Hips is at hip height (~80 cm), not at
    // OFFSET + channels (~171 cm).
    let hips_y = world_positions(&clip, 0)[1][1];
    assert!((60.0..100.0).contains(&hips_y), "{hips_y}");
}

#[test]
fn the_body_root_is_the_first_branching_joint() {
    for (file, expected) in [
        ("bvh11__131_01.bvh", "Hips"),
        ("IClone-CMU-Mocap__002_01.bvh", "CC_Base_Hip"),
        ("pybvh__full_precision_frame_time.bvh", "Hips"),
        ("bvh_anim__test_simple.bvh", "Base"),
    ] {
        let (name, bytes) = corpus().into_iter().find(|(f, _)| f == file).unwrap();
        let clip = parse_ok(&name, &bytes);
        assert_eq!(
            clip.skeleton.joints[body_root(&clip.skeleton)].name,
            expected,
            "{file}"
        );
    }
}

/// A two-joint clip: root A with position channels and the rotation order
/// given, child B at OFFSET (1, 2, 3) with an End Site at (0, 0, 1).
fn two_joint_clip(order: [&str; 3], frames: &[[f32; 6]]) -> Clip {
    let mut text = format!(
        "HIERARCHY\nROOT A\n{{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition {}rotation {}rotation {}rotation\n\
         \tJOINT B\n\t{{\n\t\tOFFSET 1 2 3\n\t\tCHANNELS 0\n\t\tEnd Site\n\t\t{{\n\t\t\tOFFSET 0 0 1\n\t\t}}\n\t}}\n}}\n\
         MOTION\nFrames: {}\nFrame Time: 0.1\n",
        order[0],
        order[1],
        order[2],
        frames.len()
    );
    for f in frames {
        text += &f
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(" ");
        text.push('\n');
    }
    parse(text.as_bytes(), &ParseLimits::default()).unwrap()
}

#[track_caller]
fn assert_close(got: [f64; 3], expected: [f64; 3]) {
    let d = dist(&got, &expected);
    assert!(d < 1e-12, "got {got:?}, expected {expected:?}");
}

#[test]
fn a_two_joint_clip_gives_hand_computed_positions_for_all_six_rotation_orders() {
    // By hand, for v = (x, y, z): Rx(90) v = (x, -z, y), Ry(90) v = (z, y, -x),
    // Rz(90) v = (-y, x, z). With all three angles 90 the local rotation is
    // R1 * R2 * R3 in the listed order, so v is turned by R3 first:
    // e.g. XYZ: (1,2,3) -Rz-> (-2,1,3) -Ry-> (3,1,2) -Rx-> (3,-2,1).
    // The End Site (0,0,1) below B turns the same way (B has no rotation).
    let single = |axis: &str| match axis {
        "X" => [1.0, -3.0, 2.0],
        "Y" => [3.0, 2.0, -1.0],
        _ => [-2.0, 1.0, 3.0],
    };
    let cases: [([&str; 3], [f64; 3], [f64; 3]); 6] = [
        (["X", "Y", "Z"], [3.0, -2.0, 1.0], [1.0, 0.0, 0.0]),
        (["X", "Z", "Y"], [-2.0, 1.0, 3.0], [0.0, 0.0, 1.0]),
        (["Y", "X", "Z"], [1.0, -3.0, 2.0], [0.0, -1.0, 0.0]),
        (["Y", "Z", "X"], [2.0, 1.0, -3.0], [0.0, 0.0, -1.0]),
        (["Z", "X", "Y"], [-1.0, 3.0, 2.0], [0.0, 1.0, 0.0]),
        (["Z", "Y", "X"], [3.0, 2.0, -1.0], [1.0, 0.0, 0.0]),
    ];
    for (order, child, end) in cases {
        let clip = two_joint_clip(
            order,
            &[
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                [10.0, 20.0, 30.0, 90.0, 90.0, 90.0],
                [0.0, 0.0, 0.0, 90.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 90.0, 0.0],
                [0.0, 0.0, 0.0, 0.0, 0.0, 90.0],
            ],
        );
        let at = |f| world_positions(&clip, f);
        assert_close(at(0)[0], [0.0, 0.0, 0.0]);
        assert_close(at(0)[1], [1.0, 2.0, 3.0]);
        assert_close(end_site_positions(&clip, 0)[0], [1.0, 2.0, 4.0]);

        let root = [10.0, 20.0, 30.0];
        let plus = |a: [f64; 3], b: [f64; 3]| [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
        assert_close(at(1)[0], root);
        assert_close(at(1)[1], plus(root, child));
        assert_close(
            end_site_positions(&clip, 1)[0],
            plus(plus(root, child), end),
        );

        // One channel at a time: the angle in column k turns about order[k].
        for (k, axis) in order.iter().enumerate() {
            assert_close(at(2 + k)[1], single(axis));
        }
        // all_positions agrees with the per-frame function.
        let all = all_positions(&clip);
        assert_eq!(&all[6..12], at(1).as_flattened());
    }
}

#[test]
fn position_channels_replace_the_offset_axis_by_axis() {
    let text = "HIERARCHY\nROOT A\n{\n\tOFFSET 100 200 300\n\tCHANNELS 3 Xposition Yposition Zposition\n\
                \tJOINT B\n\t{\n\t\tOFFSET 1 2 3\n\t\tCHANNELS 3 Xposition Yposition Zposition\n\
                \t\tJOINT C\n\t\t{\n\t\t\tOFFSET 1 2 3\n\t\t\tCHANNELS 1 Yposition\n\t\t\tEnd Site\n\t\t\t{\n\
                \t\t\t\tOFFSET 0 0 0\n\t\t\t}\n\t\t}\n\t}\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n5 6 7 4 5 6 70\n";
    let clip = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
    let p = world_positions(&clip, 0);
    // The root's channels are its absolute position, not OFFSET + channels.
    assert_close(p[0], [5.0, 6.0, 7.0]);
    // B's channels (4, 5, 6) replace its offset (1, 2, 3).
    assert_close(p[1], [9.0, 11.0, 13.0]);
    // C keeps x and z of its offset and takes y = 70.
    assert_close(p[2], [10.0, 81.0, 16.0]);
}

/// A small rig whose root lists Yrotation first, so adding to that channel
/// turns the whole pose about world Y.
fn turnable_clip(frames: &[Vec<f32>]) -> Clip {
    let mut text = String::from(
        "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation\n",
    );
    for (name, offset) in [
        ("LeftLeg", "3 -2 0"),
        ("RightLeg", "-3 -2 0"),
        ("Spine", "0 5 1"),
    ] {
        text += &format!(
            "\tJOINT {name}\n\t{{\n\t\tOFFSET {offset}\n\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n\
             \t\tJOINT {name}End\n\t\t{{\n\t\t\tOFFSET 0 -4 2\n\t\t\tCHANNELS 3 Xrotation Zrotation Yrotation\n\
             \t\t\tEnd Site\n\t\t\t{{\n\t\t\t\tOFFSET 0 -1 0\n\t\t\t}}\n\t\t}}\n\t}}\n"
        );
    }
    text += &format!("}}\nMOTION\nFrames: {}\nFrame Time: 0.1\n", frames.len());
    for f in frames {
        text += &f
            .iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(" ");
        text.push('\n');
    }
    parse(text.as_bytes(), &ParseLimits::default()).unwrap()
}

#[test]
fn positions_in_the_root_frame_ignore_where_the_actor_stands_and_faces() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut frames = Vec::new();
    for _ in 0..20 {
        let pose: Vec<f32> = (0..24).map(|_| rng.gen_range(-80.0..80.0)).collect();
        let mut turned = pose.clone();
        turned[0] += 250.0;
        turned[2] -= 40.0;
        turned[3] += rng.gen_range(-170.0..170.0);
        let mut tilted = pose.clone();
        tilted[4] += 30.0;
        frames.extend([pose, turned, tilted]);
    }
    let clip = turnable_clip(&frames);
    let n = clip.skeleton.joints.len();
    assert_eq!(body_root(&clip.skeleton), 0);
    let rel = positions_in_root_frame(&clip);
    let world = all_positions(&clip);
    assert_eq!(rel.len(), clip.frames * n * 3);
    let row = |v: &[f64], f: usize| v[f * n * 3..(f + 1) * n * 3].to_vec();
    let max_diff = |a: Vec<f64>, b: Vec<f64>| {
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    for i in 0..20 {
        let (pose, turned, tilted) = (3 * i, 3 * i + 1, 3 * i + 2);
        assert!(
            max_diff(row(&world, pose), row(&world, turned)) > 1.0,
            "the turn moved the pose in the world"
        );
        assert!(
            max_diff(row(&rel, pose), row(&rel, turned)) < 1e-9,
            "frame {turned}"
        );
        assert!(
            max_diff(row(&rel, pose), row(&rel, tilted)) > 0.1,
            "a tilt is not a heading"
        );
        // The body root sits at the origin; heights are world heights minus its height.
        assert!(row(&rel, pose)[..3].iter().all(|v| v.abs() < 1e-12));
        for j in 0..n {
            let (r, w) = (row(&rel, pose), row(&world, pose));
            assert!((r[j * 3 + 1] - (w[j * 3 + 1] - w[1])).abs() < 1e-9);
        }
    }
    // A pure turn about Y is read back as the heading.
    let mut facing: Vec<f32> = vec![0.0; 24];
    facing[3] = 35.0;
    let h = headings(&turnable_clip(&[facing]));
    assert!((h[0] - 35f64.to_radians()).abs() < 1e-6, "{h:?}");
}

#[test]
fn positions_in_the_root_frame_run_cheaply_over_all_bandai_frames() {
    let clips: Vec<Clip> = bandai().iter().map(|(n, b)| parse_ok(n, b)).collect();
    let start = std::time::Instant::now();
    let mut values = 0;
    for clip in &clips {
        let rel = positions_in_root_frame(clip);
        // Hips, the body root, is at the origin of its own frame.
        assert!(
            rel.chunks_exact(22 * 3)
                .all(|row| row[3..6].iter().all(|v| v.abs() < 1e-9))
        );
        values += rel.len();
    }
    assert_eq!(values, 55_617 * 22 * 3);
    let seconds = start.elapsed().as_secs_f64();
    // Generous for an unoptimised, shared machine; a release build takes
    // tens of milliseconds.
    assert!(seconds < 20.0, "{seconds} s");
}
