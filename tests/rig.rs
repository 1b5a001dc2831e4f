//! The canonical body (`core::rig`) on real data: every human rig of
//! ../shared/data/bvh-corpus maps, by names, with its left on the body's
//! left; the non-human files answer a clear error; the Bandai rig maps by
//! names in all 350 files; joints renamed to nonsense map by structure to the
//! same joints; overrides win; retargeted copies (other names, extra joints,
//! scaled bones, other Euler orders, rest offsets, Z-up) give the source's
//! canonical positions and survive the BVH writer. A missing data folder
//! fails the tests, never skips them.

#[path = "support/data.rs"]
#[allow(dead_code)]
mod data;

use motiondb::core::bvh::{Clip, ParseLimits, parse, positions_of_frames, write};
use motiondb::core::rig::{
    CanonicalJoint as C, JOINT_COUNT, MappingMethod, NameStyle, Overrides, RetargetOptions,
    RigError, RigFamily, RigMapping, SideSource, UpAxis, canonical_positions, joint_rotation,
    map_clip, map_skeleton, retarget,
};

fn load(folder: &str, file: &str) -> Clip {
    let path = data::shared_data(folder).join(file);
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    parse(&bytes, &ParseLimits::default()).unwrap_or_else(|e| panic!("{file}: {e}"))
}

fn corpus(file: &str) -> Clip {
    load("bvh-corpus", file)
}

fn bandai(file: &str) -> Clip {
    load("bandai-sample", file)
}

/// The human rigs of the corpus: file, family, up axis of the motion.
const HUMANS: [(&str, RigFamily, UpAxis); 16] = [
    // The hierarchy is Z-up (`CC_Base_Hip` OFFSET along Z), but the root's
    // rotation (X -90 in every frame) stands the motion up along world Y.
    (
        "IClone-CMU-Mocap__002_01.bvh",
        RigFamily::IcloneCc,
        UpAxis::Y,
    ),
    (
        "PyMO__AV_8Walk_Meredith_HVHA_Rep1.bvh",
        RigFamily::MotionBuilder,
        UpAxis::Y,
    ),
    ("bvh-python__test_freebvh.bvh", RigFamily::Mixamo, UpAxis::Y),
    (
        "bvh-python__test_mocapbank.bvh",
        RigFamily::Xsens,
        UpAxis::Y,
    ),
    (
        "bvh-toolbox__walk01.bvh",
        RigFamily::MotionBuilder,
        UpAxis::Y,
    ),
    ("bvh11__131_01.bvh", RigFamily::Cmu, UpAxis::Y),
    ("bvh11__scaled_131_01.bvh", RigFamily::Cmu, UpAxis::Y),
    ("bvhio__example.bvh", RigFamily::MotionBuilder, UpAxis::Y),
    (
        "deep-motion-editing__angry_13_000.bvh",
        RigFamily::Cmu,
        UpAxis::Y,
    ),
    (
        "deep-motion-editing__example.bvh",
        RigFamily::Cmu,
        UpAxis::Y,
    ),
    ("deep-motion-editing__rest.bvh", RigFamily::Cmu, UpAxis::Y),
    ("pybvh__bvh_test1.bvh", RigFamily::MotionBuilder, UpAxis::Z),
    ("pybvh__bvh_test2.bvh", RigFamily::Xsens, UpAxis::Y),
    // Y-up offsets, but the root turns the motion Z-up.
    ("pybvh__bvh_test3.bvh", RigFamily::MotionBuilder, UpAxis::Z),
    ("pybvh__cmu_12_01_walk.bvh", RigFamily::Cmu, UpAxis::Y),
    (
        "pybvh__standard_skeleton.bvh",
        RigFamily::MotionBuilder,
        UpAxis::Z,
    ),
];

const NOT_HUMAN: [&str; 3] = [
    "bvh_anim__test_simple.bvh",
    "pybvh__full_precision_frame_time.bvh",
    "pybvh__rotation_first_root.bvh",
];

fn at(pose: &[[f64; 3]], c: C) -> [f64; 3] {
    pose[c.index()]
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Per frame, the horizontal direction the feet point in (Y-up), from the
/// ankle to the farthest point of the foot (the toe's End Site, the toe, or
/// the ankle's End Site when it is mostly horizontal in the zero pose:
/// bvhio's point down the shin); `None` where the feet do not tell.
fn feet_forward(clip: &Clip, m: &RigMapping) -> Vec<Option<[f64; 3]>> {
    let sk = &clip.skeleton;
    let mut first_site = Vec::new();
    let mut k = 0;
    for j in &sk.joints {
        first_site.push((!j.end_sites.is_empty()).then_some(k));
        k += j.end_sites.len();
    }
    let sites = k;
    let n = sk.joints.len();
    let (jp, sp) = positions_of_frames(clip, 0..clip.frames);
    (0..clip.frames)
        .map(|f| {
            let joint = |j: usize| {
                [
                    jp[(f * n + j) * 3],
                    jp[(f * n + j) * 3 + 1],
                    jp[(f * n + j) * 3 + 2],
                ]
            };
            let site = |s: usize| {
                [
                    sp[(f * sites + s) * 3],
                    sp[(f * sites + s) * 3 + 1],
                    sp[(f * sites + s) * 3 + 2],
                ]
            };
            let mut fwd = [0.0; 3];
            for (ankle, toe) in [(C::LeftAnkle, C::LeftToe), (C::RightAnkle, C::RightToe)] {
                let a = m.joint(ankle)?;
                let tip = match m.joint(toe) {
                    Some(t) => first_site[t].map_or(joint(t), site),
                    None => {
                        let e = sk.joints[a].end_sites.first()?;
                        if e[0].hypot(e[2]) < 0.5 * e[1].abs() {
                            return None;
                        }
                        site(first_site[a]?)
                    }
                };
                let d = m.up_axis.to_y_up(sub(tip, joint(a)));
                fwd = [fwd[0] + d[0], 0.0, fwd[2] + d[2]];
            }
            (fwd[0].hypot(fwd[2]) > 0.05 * m.scale).then_some(fwd)
        })
        .collect()
}

/// Of the frames whose facing can be told (from the feet, else from the
/// knees, which bend forward), the share in which `left` lies left of
/// `right`: towards `up x forward`, up being +Y in canonical positions.
/// `None` when no frame tells.
fn share_on_the_left(
    pose: &[[f64; 3]],
    feet: &[Option<[f64; 3]>],
    left: C,
    right: C,
) -> Option<f64> {
    let (mut told, mut good) = (0usize, 0usize);
    for (p, feet) in pose.chunks_exact(JOINT_COUNT).zip(feet) {
        let fwd = match feet {
            Some(f) => *f,
            None => {
                let mut fwd = [0.0; 3];
                for (hip, knee, ankle) in [
                    (C::LeftHip, C::LeftKnee, C::LeftAnkle),
                    (C::RightHip, C::RightKnee, C::RightAnkle),
                ] {
                    let (h, k, a) = (at(p, hip), at(p, knee), at(p, ankle));
                    let d = sub(k, [(h[0] + a[0]) / 2.0, 0.0, (h[2] + a[2]) / 2.0]);
                    fwd = [fwd[0] + d[0], 0.0, fwd[2] + d[2]];
                }
                if fwd[0].hypot(fwd[2]) < 0.02 {
                    continue;
                }
                fwd
            }
        };
        // (0, 1, 0) x (fx, 0, fz) = (fz, 0, -fx)
        let left_dir = [fwd[2], 0.0, -fwd[0]];
        told += 1;
        if dot(sub(at(p, left), at(p, right)), left_dir) > 0.0 {
            good += 1;
        }
    }
    (told > 0).then(|| good as f64 / told as f64)
}

#[test]
fn every_human_rig_in_the_corpus_maps_by_names_with_its_left_on_the_left() {
    for (file, family, up) in HUMANS {
        let clip = corpus(file);
        let m = map_clip(&clip, None).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(m.method, MappingMethod::Names, "{file}");
        assert_eq!(m.sides, SideSource::Names, "{file}");
        assert_eq!(m.family, family, "{file}");
        assert_eq!(m.up_axis, up, "{file}");
        for c in C::ALL.into_iter().filter(|c| c.is_required()) {
            assert!(m.joint(c).is_some(), "{file}: {c}");
        }
        let pose = canonical_positions(&clip, &m).unwrap();
        assert_eq!(pose.len(), clip.frames * JOINT_COUNT);
        assert!(pose.iter().flatten().all(|x| x.is_finite()), "{file}");
        // Y-up and normalised: the head stands about one to two leg lengths
        // above the ankles.
        let height: f64 = pose
            .chunks_exact(JOINT_COUNT)
            .map(|p| at(p, C::Head)[1] - at(p, C::LeftAnkle)[1].min(at(p, C::RightAnkle)[1]))
            .sum::<f64>()
            / clip.frames as f64;
        assert!(
            (0.8..2.6).contains(&height),
            "{file}: head {height:.2} leg lengths up"
        );
        let feet = feet_forward(&clip, &m);
        for (l, r) in [
            (C::LeftHip, C::RightHip),
            (C::LeftUpperArm, C::RightUpperArm),
        ] {
            let share = share_on_the_left(&pose, &feet, l, r)
                .unwrap_or_else(|| panic!("{file}: no frame shows the facing"));
            assert!(
                share >= 0.9,
                "{file}: {l} left of {r} in {share:.2} of the frames"
            );
        }
    }
}

#[test]
fn the_skeleton_alone_reads_the_hierarchy_s_up_axis() {
    // Without motion only the OFFSETs tell: iClone's hierarchy is Z-up.
    let m = map_skeleton(&corpus("IClone-CMU-Mocap__002_01.bvh").skeleton, None).unwrap();
    assert_eq!((m.method, m.up_axis), (MappingMethod::Names, UpAxis::Z));
    let m = map_skeleton(&corpus("pybvh__standard_skeleton.bvh").skeleton, None).unwrap();
    assert_eq!(m.up_axis, UpAxis::Z);
    // Bandai's zero pose lies along X; the hip height (Hips' OFFSET) says Y.
    let m = map_skeleton(&bandai("dataset-2_walk_normal_001.bvh").skeleton, None).unwrap();
    assert_eq!(m.up_axis, UpAxis::Y);
}

#[test]
fn non_human_corpus_files_answer_an_error_naming_the_missing_joints() {
    for file in NOT_HUMAN {
        let clip = corpus(file);
        for result in [map_clip(&clip, None), map_skeleton(&clip.skeleton, None)] {
            match result {
                Err(e @ RigError::Unmapped { .. }) => {
                    let msg = e.to_string();
                    assert!(
                        msg.contains("left_knee") && msg.contains("right_hand"),
                        "{file}: {msg}"
                    );
                    assert!(msg.contains("limb end"), "{file}: {msg}");
                }
                other => panic!("{file}: {other:?}"),
            }
        }
    }
}

const BANDAI_JOINTS: [(C, &str); JOINT_COUNT] = [
    (C::Pelvis, "Hips"),
    (C::Spine, "Spine"),
    (C::Chest, "Chest"),
    (C::Neck, "Neck"),
    (C::Head, "Head"),
    (C::LeftClavicle, "Shoulder_L"),
    (C::LeftUpperArm, "UpperArm_L"),
    (C::LeftForearm, "LowerArm_L"),
    (C::LeftHand, "Hand_L"),
    (C::RightClavicle, "Shoulder_R"),
    (C::RightUpperArm, "UpperArm_R"),
    (C::RightForearm, "LowerArm_R"),
    (C::RightHand, "Hand_R"),
    (C::LeftHip, "UpperLeg_L"),
    (C::LeftKnee, "LowerLeg_L"),
    (C::LeftAnkle, "Foot_L"),
    (C::LeftToe, "Toes_L"),
    (C::RightHip, "UpperLeg_R"),
    (C::RightKnee, "LowerLeg_R"),
    (C::RightAnkle, "Foot_R"),
    (C::RightToe, "Toes_R"),
];

fn bandai_files() -> Vec<String> {
    let dir = data::shared_data("bandai-sample");
    let mut out: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".bvh"))
        .collect();
    out.sort();
    assert_eq!(out.len(), 350, "files in {}", dir.display());
    out
}

#[test]
fn the_bandai_rig_maps_by_names_in_every_sample_file() {
    for file in bandai_files() {
        let clip = bandai(&file);
        let m = map_clip(&clip, None).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(
            (m.method, m.family, m.up_axis),
            (MappingMethod::Names, RigFamily::Bandai, UpAxis::Y),
            "{file}"
        );
        for (c, name) in BANDAI_JOINTS {
            let j = m.joint(c).unwrap_or_else(|| panic!("{file}: {c}"));
            assert_eq!(clip.skeleton.joints[j].name, name, "{file}: {c}");
        }
        assert!((60.0..100.0).contains(&m.scale), "{file}: leg {}", m.scale);
    }
}

/// The clip with every joint renamed `J00`, `J01`...
fn renamed(clip: &Clip) -> Clip {
    let mut c = clip.clone();
    for (i, j) in c.skeleton.joints.iter_mut().enumerate() {
        j.name = format!("J{i:02}");
    }
    c
}

#[test]
fn joints_renamed_to_nonsense_map_by_structure_to_the_same_joints() {
    let mut cases: Vec<(String, Clip)> = [
        "dataset-2_walk_normal_001.bvh",
        "dataset-2_run_active_003.bvh",
    ]
    .iter()
    .map(|f| (f.to_string(), bandai(f)))
    .collect();
    for (file, _, _) in HUMANS {
        cases.push((file.to_string(), corpus(file)));
    }
    for (file, clip) in cases {
        let by_names = map_clip(&clip, None).unwrap();
        let by_shape = map_clip(&renamed(&clip), None).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert_eq!(by_shape.method, MappingMethod::Structure, "{file}");
        assert_eq!(by_shape.sides, SideSource::Pose, "{file}");
        assert_eq!(by_shape.family, RigFamily::Unknown, "{file}");
        for c in C::ALL {
            assert_eq!(
                by_shape
                    .joint(c)
                    .map(|j| clip.skeleton.joints[j].name.as_str()),
                by_names
                    .joint(c)
                    .map(|j| clip.skeleton.joints[j].name.as_str()),
                "{file}: {c}"
            );
        }
        assert_eq!(by_shape.up_axis, by_names.up_axis, "{file}");
        assert_eq!(by_shape.scale, by_names.scale, "{file}");
    }
}

#[test]
fn overrides_win_over_names_and_complete_what_structure_cannot_find() {
    let clip = bandai("dataset-2_walk_normal_001.bvh");
    let o: Overrides = serde_json::from_str(r#"{"head": "Neck", "left_toe": "Foot_L"}"#).unwrap();
    // A toe at the ankle is not below the ankle: refused, saying so.
    let err = map_clip(&clip, Some(&o)).unwrap_err();
    assert!(
        matches!(&err, RigError::Unmapped { missing, .. } if missing.is_empty()),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains("left_toe (Foot_L) is not below left_ankle (Foot_L)"),
        "{err}"
    );

    let o: Overrides = serde_json::from_str(r#"{"head": "Neck"}"#).unwrap();
    let m = map_clip(&clip, Some(&o)).unwrap();
    assert_eq!(m.method, MappingMethod::Override);
    let name = |m: &RigMapping, c: C| clip.skeleton.joints[m.joint(c).unwrap()].name.clone();
    assert_eq!(name(&m, C::Head), "Neck");
    assert_eq!(name(&m, C::LeftHip), "UpperLeg_L");
    // The neck is derived again: nothing lies between chest and this head.
    assert_eq!(m.joint(C::Neck), None);

    // Every joint by override on a skeleton whose names say nothing.
    let nonsense = renamed(&clip);
    let all: Overrides = Overrides {
        joints: BANDAI_JOINTS
            .iter()
            .map(|&(c, n)| {
                let j = clip
                    .skeleton
                    .joints
                    .iter()
                    .position(|j| j.name == n)
                    .unwrap();
                (c, nonsense.skeleton.joints[j].name.clone())
            })
            .collect(),
    };
    let m = map_clip(&nonsense, Some(&all)).unwrap();
    assert_eq!(m.method, MappingMethod::Override);
    let reference = map_clip(&clip, None).unwrap();
    assert_eq!(m.joints, reference.joints);

    let bad: Overrides = serde_json::from_str(r#"{"head": "Kopf"}"#).unwrap();
    assert_eq!(
        map_clip(&clip, Some(&bad)).unwrap_err(),
        RigError::UnknownOverrideJoint {
            canonical: C::Head,
            joint: "Kopf".into()
        }
    );
    // A two-joint skeleton maps with overrides no better than without.
    let simple = corpus("bvh_anim__test_simple.bvh");
    let o: Overrides = serde_json::from_str(r#"{"pelvis": "Base", "head": "End"}"#).unwrap();
    assert!(matches!(
        map_clip(&simple, Some(&o)),
        Err(RigError::Unmapped { .. })
    ));
}

fn max_abs_diff(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn retargeted_copies_map_by_names_and_give_the_source_s_canonical_positions() {
    let files = [
        "dataset-2_walk_normal_001.bvh",
        "dataset-2_run_active_003.bvh",
        "dataset-2_wave-left-hand_elderly_002.bvh",
        "dataset-2_raise-up-both-hands_youthful_005.bvh",
        "dataset-2_walk-turn-right_feminine_004.bvh",
    ];
    let mut worst: f64 = 0.0;
    for (i, file) in files.iter().enumerate() {
        let source = bandai(file);
        let sm = map_clip(&source, None).unwrap();
        let expected = canonical_positions(&source, &sm).unwrap();
        for style in NameStyle::ALL {
            let seed = 1000 + i as u64;
            let r = retarget(&source, &sm, &RetargetOptions::new(style, seed)).unwrap();
            assert!((0.8..=1.25).contains(&r.bone_scale));
            // Through the writer and the parser, bit for bit.
            let text = write(&r.clip);
            let back = parse(text.as_bytes(), &ParseLimits::default()).unwrap();
            assert_eq!(back, r.clip, "{file} {style:?}");
            assert!(back.skeleton.joints.len() > source.skeleton.joints.len() + 8);

            let m = map_clip(&back, None).unwrap_or_else(|e| panic!("{file} {style:?}: {e}"));
            let family = match style {
                NameStyle::Mixamo => RigFamily::Mixamo,
                NameStyle::Cmu => RigFamily::Cmu,
                NameStyle::Iclone => RigFamily::IcloneCc,
            };
            assert_eq!(
                (m.method, m.family),
                (MappingMethod::Names, family),
                "{file} {style:?}"
            );
            assert_eq!(m.up_axis, style.up_axis(), "{file} {style:?}");
            assert!((m.scale / sm.scale - r.bone_scale).abs() < 1e-9);
            let got = canonical_positions(&back, &m).unwrap();
            let d = max_abs_diff(&got, &expected);
            worst = worst.max(d);
            // Leg lengths: f32 angles and the Bandai per-joint position
            // values (within 1e-5 of the OFFSETs) bound the difference.
            assert!(d < 1e-5, "{file} {style:?}: {d:e} leg lengths");

            // Another seed: another copy, the same canonical positions.
            let r2 = retarget(&source, &sm, &RetargetOptions::new(style, seed + 7)).unwrap();
            assert_ne!(r2.clip, r.clip);
        }
    }
    eprintln!("retargeted copies: largest canonical difference {worst:e} leg lengths");
}

#[test]
fn retargeting_is_seeded() {
    let source = bandai("dataset-2_walk_normal_001.bvh");
    let sm = map_clip(&source, None).unwrap();
    let o = RetargetOptions::new(NameStyle::Cmu, 5);
    assert_eq!(
        retarget(&source, &sm, &o).unwrap(),
        retarget(&source, &sm, &o).unwrap()
    );
}

#[test]
fn euler_order_changes_keep_every_local_rotation_matrix() {
    // No rest offsets, no extra joints, unit scale: each joint of the copy
    // must turn exactly as its source joint, in whatever order it now has.
    let source = bandai("dataset-2_wave-both-hands_masculine_001.bvh");
    let sm = map_clip(&source, None).unwrap();
    for style in NameStyle::ALL {
        let options = RetargetOptions {
            bone_scale: Some(1.0),
            rest_degrees: 0.0,
            extra_joints: false,
            ..RetargetOptions::new(style, 3)
        };
        let r = retarget(&source, &sm, &options).unwrap();
        let mut orders_changed = 0;
        let mut worst: f64 = 0.0;
        for (t, s) in r.source_joint.iter().enumerate() {
            let Some(s) = *s else { continue };
            let (tj, sj) = (&r.clip.skeleton.joints[t], &source.skeleton.joints[s]);
            let rot = |j: &motiondb::core::bvh::Joint| -> Vec<_> {
                j.channels
                    .iter()
                    .filter(|c| c.is_rotation())
                    .copied()
                    .collect()
            };
            if rot(tj) != rot(sj) {
                orders_changed += 1;
            }
            if tj.parent.is_none() && style == NameStyle::Iclone {
                continue; // turned Z-up on purpose
            }
            for f in 0..source.frames {
                let a = joint_rotation(tj, r.clip.frame(f));
                let b = joint_rotation(sj, source.frame(f));
                for k in 0..9 {
                    worst = worst.max((a[k / 3][k % 3] - b[k / 3][k % 3]).abs());
                }
            }
        }
        assert!(
            orders_changed >= 10,
            "{style:?}: {orders_changed} orders changed"
        );
        // f32 angles: about 1e-7 per entry.
        assert!(worst < 2e-6, "{style:?}: {worst:e}");
    }
}
