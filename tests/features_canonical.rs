//! Features on the canonical body (`FeatureParams.body = canonical`) on
//! real data: retargeted copies of sample clips (Mixamo, CMU and iClone
//! names, extra joints, bones scaled by 0.8-1.25, other Euler orders, rest
//! offsets, Z-up) give the source's features; a turned clip gives the same
//! features; the iClone corpus file's features stand Y-up; the layout does
//! not depend on the skeleton; the scale keeps the Bandai magnitudes. A
//! missing data folder fails the tests, never skips them.

#[path = "support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::{Clip, ParseLimits, parse};
use motiondb::core::features::{
    BONES, Body, CANONICAL_ATTACHMENTS, CANONICAL_BONE_LENGTHS, CANONICAL_REACH, FeatureError,
    FeatureParams, attachments, body_heading,
};
use motiondb::core::matrix::Rows;
use motiondb::core::rig::{
    CanonicalJoint as C, JOINT_COUNT, NameStyle, RetargetOptions, UpAxis, canonical_positions,
    map_clip, retarget,
};

fn load(folder: &str, file: &str) -> Clip {
    let path = data::shared_data(folder).join(file);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    parse(&bytes, &ParseLimits::default()).unwrap_or_else(|e| panic!("{file}: {e}"))
}

fn bandai(file: &str) -> Clip {
    load("bandai-sample", file)
}

fn canonical(clip: &Clip) -> Rows {
    FeatureParams::canonical()
        .check()
        .unwrap()
        .extract(clip)
        .unwrap()
}

fn max_abs(a: &Rows) -> f64 {
    a.as_slice().iter().map(|v| v.abs()).fold(0.0, f64::max)
}

fn max_abs_diff(a: &Rows, b: &Rows) -> f64 {
    assert_eq!((a.rows(), a.cols()), (b.rows(), b.cols()));
    a.as_slice()
        .iter()
        .zip(b.as_slice())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

const FILES: [&str; 4] = [
    "dataset-2_walk_normal_001.bvh",
    "dataset-2_run_active_003.bvh",
    "dataset-2_wave-left-hand_elderly_002.bvh",
    "dataset-2_walk-turn-right_feminine_004.bvh",
];

#[test]
fn retargeted_copies_give_the_source_s_canonical_features() {
    let mut worst: f64 = 0.0;
    for (i, file) in FILES.iter().enumerate() {
        let source = bandai(file);
        let mapping = map_clip(&source, None).unwrap();
        let expected = canonical(&source);
        assert_eq!(expected.cols(), 2 * 3 * (JOINT_COUNT + 1));
        let size = max_abs(&expected);
        for style in NameStyle::ALL {
            let r = retarget(
                &source,
                &mapping,
                &RetargetOptions::new(style, 2000 + i as u64),
            )
            .unwrap();
            assert_ne!(r.clip.skeleton.joints.len(), source.skeleton.joints.len());
            let got = canonical(&r.clip);
            let d = max_abs_diff(&got, &expected) / size;
            worst = worst.max(d);
            // f32 angles in the copy (about 1e-7 of a value) and the Bandai
            // per-joint position values (within 1e-5 cm of their OFFSETs)
            // bound the difference; velocities (0.5 s over 2 frames at
            // 30 fps) multiply it by 7.5. Measured: up to 2.2e-6.
            assert!(d < 1e-5, "{file} {style:?}: {d:e} of the largest value");
        }
    }
    eprintln!("retargeted copies: largest feature difference {worst:e} of the largest value");
}

#[test]
fn a_z_up_copy_and_the_iclone_corpus_file_give_y_up_features() {
    let source = bandai(FILES[0]);
    let mapping = map_clip(&source, None).unwrap();
    let r = retarget(
        &source,
        &mapping,
        &RetargetOptions::new(NameStyle::Iclone, 5),
    )
    .unwrap();
    assert_eq!(map_clip(&r.clip, None).unwrap().up_axis, UpAxis::Z);
    let d = max_abs_diff(&canonical(&r.clip), &canonical(&source));
    assert!(d < 1e-5 * max_abs(&canonical(&source)), "{d:e}");

    // In features, the head stands above the pelvis (y > 0) and the ankles
    // below it, in every frame of both files.
    let iclone = load("bvh-corpus", "IClone-CMU-Mocap__002_01.bvh");
    let z_up = load("bvh-corpus", "pybvh__bvh_test1.bvh");
    assert_eq!(map_clip(&z_up, None).unwrap().up_axis, UpAxis::Z);
    for (name, clip) in [
        ("iClone corpus file", &iclone),
        ("Z-up corpus file", &z_up),
        ("Z-up copy", &r.clip),
    ] {
        let f = canonical(clip);
        for row in f.iter() {
            let y = |c: C| row[3 * c.index() + 1];
            assert!(y(C::Head) > 20.0, "{name}: head at {}", y(C::Head));
            assert!(
                y(C::LeftAnkle) < -20.0 && y(C::RightAnkle) < -20.0,
                "{name}"
            );
            assert_eq!(
                row[3 * C::Pelvis.index()..3 * C::Pelvis.index() + 3],
                [0.0; 3]
            );
        }
    }
}

/// The clip turned about the world vertical by `degrees` (the Bandai
/// `joint_Root` above everything has a Yrotation channel, always 0).
fn turned(clip: &Clip, degrees: f32) -> Clip {
    let root = &clip.skeleton.joints[0];
    let y = root
        .channels
        .iter()
        .position(|c| c.name() == "Yrotation")
        .expect("a Yrotation channel on the root");
    let mut out = clip.clone();
    for f in 0..clip.frames {
        out.motion[f * clip.skeleton.channel_count + root.channel_start + y] += degrees;
    }
    out
}

#[test]
fn turning_a_clip_about_the_vertical_leaves_canonical_features_unchanged() {
    let clip = bandai(FILES[3]);
    let base = canonical(&clip);
    for turn in [37.0, -120.0, 180.0] {
        let d = max_abs_diff(&canonical(&turned(&clip, turn)), &base);
        assert!(d < 1e-6 * max_abs(&base), "turn {turn}: {d:e}");
    }
    // The heading itself turns with the clip.
    let mapping = map_clip(&clip, None).unwrap();
    let a = motiondb::core::rig::canonical_positions(&clip, &mapping).unwrap();
    let b = motiondb::core::rig::canonical_positions(&turned(&clip, 37.0), &mapping).unwrap();
    let (ha, hb) = (
        body_heading(&a[..JOINT_COUNT]),
        body_heading(&b[..JOINT_COUNT]),
    );
    let d = (hb - ha - 37f64.to_radians()).rem_euclid(std::f64::consts::TAU);
    assert!(d.min(std::f64::consts::TAU - d) < 1e-4, "{ha} {hb}");
}

#[test]
fn canonical_positions_keep_the_skeleton_positions_magnitudes_on_the_bandai_rig() {
    // The reach (longest bone chain from Hips: the leg to the toe tip) in
    // leg lengths, which CANONICAL_REACH holds.
    let clip = bandai(FILES[0]);
    let sk = &clip.skeleton;
    let norm = |o: [f64; 3]| (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
    let by_name = |n: &str| sk.joints.iter().position(|j| j.name == n).unwrap();
    let chain = |names: &[&str]| -> f64 {
        names
            .iter()
            .map(|n| norm(sk.joints[by_name(n)].offset))
            .sum()
    };
    let leg = chain(&["LowerLeg_L", "Foot_L"]);
    let reach = chain(&["UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L"]);
    let mapping = map_clip(&clip, None).unwrap();
    assert!(
        (mapping.scale - leg).abs() < 1e-2,
        "{} {leg}",
        mapping.scale
    );
    assert!(
        (reach / leg - CANONICAL_REACH).abs() < 1e-3,
        "reach {reach} leg {leg}: {}",
        reach / leg
    );
    // The same joints (all but joint_Root) in both position blocks: their
    // root-mean-square values agree within a few per cent (the headings
    // come from the hip line here and from the Hips rotation there).
    let skeleton = FeatureParams {
        body: Body::Skeleton,
        ..FeatureParams::canonical()
    }
    .check()
    .unwrap()
    .extract(&clip)
    .unwrap();
    let rms = |r: &Rows, cols: std::ops::Range<usize>| {
        let mut s = 0.0;
        let mut n = 0.0;
        for row in r.iter() {
            for v in &row[cols.clone()] {
                s += v * v;
                n += 1.0;
            }
        }
        (s / n).sqrt()
    };
    let ours = rms(&canonical(&clip), 0..3 * JOINT_COUNT);
    let theirs = rms(&skeleton, 3..3 * sk.joints.len());
    assert!(
        (ours / theirs - 1.0).abs() < 0.05,
        "{ours} against {theirs}"
    );
}

/// `CANONICAL_BONE_LENGTHS` are the Bandai rig's bones in its leg lengths,
/// so rebuilding a Bandai pose on them (`proportions`) changes nothing; a
/// rig of other proportions (the CMU walk) moves onto them.
#[test]
fn canonical_bone_lengths_are_the_bandai_rig_s_and_proportions_rebuild_other_rigs_on_them() {
    let clip = bandai(FILES[0]);
    let mapping = map_clip(&clip, None).unwrap();
    let all = canonical_positions(&clip, &mapping).unwrap();
    let len = |pose: &[[f64; 3]], (c, p): (C, C)| {
        let (a, b) = (pose[p.index()], pose[c.index()]);
        ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt()
    };
    let first: Vec<f64> = BONES.iter().map(|b| len(&all[..JOINT_COUNT], *b)).collect();
    println!("{first:.5?}");
    // The attachments are the sample's means (examples/rig_probe,
    // PROBE_ATTACHMENTS=1); one clip's mean is within a hundredth of them.
    let poses: Vec<[[f64; 3]; 6]> = all
        .chunks_exact(JOINT_COUNT)
        .filter_map(attachments)
        .collect();
    for (k, want) in CANONICAL_ATTACHMENTS.iter().enumerate() {
        for a in 0..3 {
            let mean = poses.iter().map(|p| p[k][a]).sum::<f64>() / poses.len() as f64;
            assert!(
                (mean - want[a]).abs() < 0.01,
                "attachment {k} axis {a}: {mean} against {}",
                want[a]
            );
        }
    }
    for pose in all.chunks_exact(JOINT_COUNT).step_by(17) {
        for (b, want) in BONES.iter().zip(CANONICAL_BONE_LENGTHS) {
            let got = len(pose, *b);
            assert!((got - want).abs() < 1e-4, "{b:?}: {got} against {want}");
        }
    }
    let with = |proportions: bool, clip: &Clip| {
        FeatureParams {
            proportions,
            ..FeatureParams::canonical()
        }
        .check()
        .unwrap()
        .extract(clip)
        .unwrap()
    };
    // On its own rig a pose moves only where its clavicles and hips leave
    // their mean attachment: under a degree anywhere.
    let d = max_abs_diff(&with(false, &clip), &with(true, &clip));
    assert!(d < 1.0, "a Bandai clip's features moved by {d}");
    // The CMU rig's shoulders sit twice as wide against its legs as
    // Bandai's: rebuilt, its upper arms sit where a Bandai body's do, and
    // its forearms are the Bandai length from them.
    let cmu = load("bvh-corpus", "pybvh__cmu_12_01_walk.bvh");
    let mean_of = |rows: &Rows, f: &dyn Fn(&[f64]) -> f64| {
        rows.iter().map(f).sum::<f64>() / rows.rows() as f64
    };
    let at = |r: &[f64], c: C| [r[3 * c.index()], r[3 * c.index() + 1], r[3 * c.index() + 2]];
    let width = |r: &[f64]| at(r, C::LeftUpperArm)[0] - at(r, C::RightUpperArm)[0];
    let upper_arm = |r: &[f64]| {
        let (a, b) = (at(r, C::LeftUpperArm), at(r, C::LeftForearm));
        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
    };
    let bandai_width = mean_of(&with(false, &clip), &width);
    let (own, rebuilt) = (
        mean_of(&with(false, &cmu), &width),
        mean_of(&with(true, &cmu), &width),
    );
    println!("shoulder width: bandai {bandai_width:.2}, cmu {own:.2}, rebuilt {rebuilt:.2}");
    assert!(
        (rebuilt - bandai_width).abs() < 0.1 * (own - bandai_width).abs(),
        "bandai {bandai_width}, cmu {own}, rebuilt {rebuilt}"
    );
    let unit = 180.0 / std::f64::consts::PI / CANONICAL_REACH;
    let arm = mean_of(&with(true, &cmu), &upper_arm) / unit;
    assert!((arm - CANONICAL_BONE_LENGTHS[6]).abs() < 1e-6, "{arm}");
}

/// The bone block: one unit vector per canonical bone, times the weight in
/// "degrees", after the 22 points.
#[test]
fn bone_directions_are_unit_vectors_that_do_not_depend_on_bone_lengths() {
    let clip = bandai(FILES[2]);
    let bones_only = FeatureParams {
        positions: false,
        velocities: false,
        bones: true,
        bone_weight: 0.5,
        ..FeatureParams::canonical()
    }
    .check()
    .unwrap();
    let rows = bones_only.extract(&clip).unwrap();
    assert_eq!(rows.cols(), 60);
    let unit = 0.5 * 180.0 / std::f64::consts::PI;
    for f in [0, clip.frames / 2, clip.frames - 1] {
        for b in rows.row(f).chunks_exact(3) {
            let norm = (b[0] * b[0] + b[1] * b[1] + b[2] * b[2]).sqrt();
            assert!((norm - unit).abs() < 1e-9, "frame {f}: |bone| {norm}");
        }
    }
    // With positions, they follow the 22 points; a retargeted copy (bones
    // scaled, joints renamed and added, rest offsets) has the same ones.
    let with = FeatureParams {
        bones: true,
        bone_weight: 0.5,
        ..FeatureParams::canonical()
    }
    .check()
    .unwrap();
    let all = with.extract(&clip).unwrap();
    assert_eq!(all.cols(), 2 * (66 + 60));
    assert_eq!(&all.row(7)[66..126], rows.row(7));
    let mapping = map_clip(&clip, None).unwrap();
    let copy = retarget(&clip, &mapping, &RetargetOptions::new(NameStyle::Mixamo, 7)).unwrap();
    let d = max_abs_diff(&rows, &bones_only.extract(&copy.clip).unwrap());
    assert!(
        d < 1e-3,
        "bone directions of a retargeted copy differ by {d}"
    );
}

#[test]
fn the_canonical_layout_does_not_depend_on_the_skeleton_and_refuses_angles() {
    let checked = FeatureParams::canonical().check().unwrap();
    let a = bandai(FILES[0]);
    let b = load("bvh-corpus", "bvh11__131_01.bvh");
    let la = checked.layout(&a.skeleton).unwrap();
    assert_eq!(la, checked.layout(&b.skeleton).unwrap());
    assert!(!la.skeleton_bound());
    assert_eq!(
        (la.angle_dims(), la.position_dims(), la.velocity_dims()),
        (0, 66, 66)
    );
    assert_eq!(checked.extract(&b).unwrap().cols(), 132);
    let with_angles = FeatureParams {
        angles: true,
        ..FeatureParams::canonical()
    };
    assert_eq!(with_angles.check(), Err(FeatureError::CanonicalAngles));
    // Settings recorded before the option existed read as the skeleton body.
    let old: FeatureParams = serde_json::from_str(r#"{"angles": false}"#).unwrap();
    assert_eq!(old.body, Body::Skeleton);
    let json = serde_json::to_value(FeatureParams::canonical()).unwrap();
    assert_eq!(json["body"], "canonical");
    // A skeleton that does not map answers the rig's error.
    let crab = load("bvh-corpus", "bvh_anim__test_simple.bvh");
    match checked.extract(&crab) {
        Err(FeatureError::Rig(e)) => assert!(e.to_string().contains("left_knee"), "{e}"),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_collections_joint_overrides_reach_both_feature_blocks() {
    use motiondb::core::index::IndexSettings;
    use motiondb::core::rig::{CanonicalJoint, Overrides};
    let clip = bandai("dataset-2_walk_normal_001.bvh");
    let plain = IndexSettings::default().check().unwrap();
    // Overrides that say what the names say: the same features.
    let with = |joint: CanonicalJoint, name: &str| IndexSettings {
        rig: Overrides {
            joints: [(joint, name.to_owned())].into(),
        },
        ..IndexSettings::default()
    };
    let same = with(CanonicalJoint::LeftHip, "UpperLeg_L").check().unwrap();
    assert_eq!(
        plain.features.extract(&clip).unwrap(),
        same.features.extract(&clip).unwrap()
    );
    // An override naming a joint the skeleton lacks fails the pose and the
    // re-ranking features alike: both map with the collection's overrides.
    let bad = with(CanonicalJoint::LeftHand, "NoSuchJoint")
        .check()
        .unwrap();
    assert!(bad.features.extract(&clip).is_err());
    assert!(bad.rerank.unwrap().features.extract(&clip).is_err());
}

/// `velocity_span`: a 120 fps clip's velocities are taken over 4 frames
/// each side, so at every 4th frame they equal those of the same clip kept
/// at every 4th frame (30 fps, one frame each side); without a span they
/// are taken over one frame and hold the capture's jitter.
#[test]
fn velocities_span_the_same_time_at_every_frame_rate() {
    let fast = load("bvh-corpus", "pybvh__cmu_12_01_walk.bvh");
    assert!((fast.frame_time - 1.0 / 120.0).abs() < 1e-6);
    let n_ch = fast.skeleton.channel_count;
    let kept: Vec<usize> = (0..fast.frames).step_by(4).collect();
    let slow = Clip {
        skeleton: fast.skeleton.clone(),
        frame_time: fast.frame_time * 4.0,
        motion: kept
            .iter()
            .flat_map(|&f| fast.motion[f * n_ch..(f + 1) * n_ch].iter().copied())
            .collect(),
        frames: kept.len(),
    };
    let features = |span: Option<f64>, clip: &Clip| {
        FeatureParams {
            velocity_span: span,
            ..FeatureParams::canonical()
        }
        .check()
        .unwrap()
        .extract(clip)
        .unwrap()
    };
    let span = Some(1.0 / 30.0);
    let (a, b) = (features(span, &fast), features(span, &slow));
    let half = a.cols() / 2;
    let mut worst = 0.0_f64;
    // Inside the clip (both ends are one-sided differences of other spans).
    for (k, &f) in kept.iter().enumerate().skip(1).take(kept.len() - 2) {
        for (x, y) in a.row(f).iter().zip(b.row(k)) {
            worst = worst.max((x - y).abs());
        }
    }
    assert!(worst < 1e-6, "velocities differ by {worst}");
    // One frame each side: the same positions, louder velocities.
    let one = features(None, &fast);
    let energy = |r: &Rows| {
        r.iter()
            .map(|row| row[half..].iter().map(|v| v * v).sum::<f64>())
            .sum::<f64>()
    };
    assert!(
        energy(&one) > 1.2 * energy(&a),
        "{} against {}",
        energy(&one),
        energy(&a)
    );
    assert!(
        FeatureParams {
            velocity_span: Some(0.0),
            ..FeatureParams::canonical()
        }
        .check()
        .is_err()
    );
}

/// `trajectory`: where the pelvis was and will be, in the frame's own
/// heading-free frame, so moving and turning the whole take in the room
/// changes nothing (unlike the room's `origin`); at the clip's ends the
/// points clamp to the end frame, where they sit on the pelvis.
#[test]
fn trajectory_points_follow_the_path_wherever_the_room_s_origin_is() {
    let clip = bandai(FILES[1]);
    let root = &clip.skeleton.joints[0];
    let channel = |name: &str| {
        root.channel_start + root.channels.iter().position(|c| c.name() == name).unwrap()
    };
    let mut moved = turned(&clip, 75.0);
    for f in 0..clip.frames {
        let row = f * clip.skeleton.channel_count;
        moved.motion[row + channel("Xposition")] += 250.0;
        moved.motion[row + channel("Zposition")] -= 120.0;
    }
    let with = |origin: bool, trajectory: Option<f64>| {
        FeatureParams {
            origin,
            trajectory,
            ..FeatureParams::canonical()
        }
        .check()
        .unwrap()
    };
    let path = with(false, Some(1.0));
    let (a, b) = (path.extract(&clip).unwrap(), path.extract(&moved).unwrap());
    assert_eq!(a.cols(), 2 * 3 * (JOINT_COUNT + 2));
    let d = max_abs_diff(&a, &b);
    assert!(d < 1e-6 * max_abs(&a), "moved take: {d:e}");
    let room = with(true, None);
    let d = max_abs_diff(
        &room.extract(&clip).unwrap(),
        &room.extract(&moved).unwrap(),
    );
    assert!(d > 1.0, "the origin point did not see the move: {d}");
    // Points 21 and 22: the pelvis 1 s before and after; clamped at the ends.
    let point = |row: &[f64], k: usize| row[3 * k..3 * k + 3].to_vec();
    assert_eq!(point(a.row(0), JOINT_COUNT), vec![0.0; 3]);
    assert_eq!(point(a.row(a.rows() - 1), JOINT_COUNT + 1), vec![0.0; 3]);
    let mid = a.row(a.rows() / 2);
    assert!(
        point(mid, JOINT_COUNT)
            .iter()
            .chain(&point(mid, JOINT_COUNT + 1))
            .any(|v| v.abs() > 1.0)
    );
    let backwards = FeatureParams {
        trajectory: Some(-1.0),
        ..FeatureParams::canonical()
    };
    assert!(backwards.check().is_err());
}

/// The re-ranking features with bone directions hold the pose features
/// (the same parameters without them) as columns, bit for bit, so a query
/// extracts them once for both; also across a jump (two takes joined),
/// where the velocities' one-sided rule reads the positions only.
#[test]
fn features_with_bones_hold_the_features_without_them_as_columns() {
    let pose = FeatureParams::canonical().check().unwrap();
    let bones = FeatureParams {
        bones: true,
        bone_weight: 0.5,
        ..FeatureParams::canonical()
    }
    .check()
    .unwrap();
    let some = bandai(FILES[0]);
    let (pose_layout, bones_layout) = (
        pose.layout(&some.skeleton).unwrap(),
        bones.layout(&some.skeleton).unwrap(),
    );
    let columns = bones
        .columns_of(&bones_layout, &pose, &pose_layout)
        .expect("bones on top of the pose features");
    assert_eq!(columns.len(), pose_layout.n_dims());
    let mut clips: Vec<Clip> = FILES.iter().map(|f| bandai(f)).collect();
    clips.push(load("bvh-corpus", "pybvh__cmu_12_01_walk.bvh"));
    let (a, b) = (bandai(FILES[0]), bandai(FILES[1]));
    let mut take = a.clone();
    take.motion.extend_from_slice(&b.motion);
    take.frames = a.frames + b.frames;
    clips.push(take);
    for clip in &clips {
        let want = pose.extract(clip).unwrap();
        let all = bones.extract(clip).unwrap();
        for (w, row) in want.iter().zip(all.iter()) {
            let got: Vec<f64> = columns.iter().map(|&c| row[c]).collect();
            assert!(
                w.iter().zip(&got).all(|(x, y)| x.to_bits() == y.to_bits()),
                "a frame's columns differ"
            );
        }
    }
    // Other parameters than bones alone: no columns.
    let other = FeatureParams {
        velocity_weight: 0.7,
        ..FeatureParams::canonical()
    }
    .check()
    .unwrap();
    let other_layout = other.layout(&some.skeleton).unwrap();
    assert!(
        bones
            .columns_of(&bones_layout, &other, &other_layout)
            .is_none()
    );
    assert!(pose.columns_of(&pose_layout, &pose, &pose_layout).is_none());
}
