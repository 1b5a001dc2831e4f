//! Joint names -> canonical joints: normalisation (namespace, known
//! prefixes, case, separators, camel case), side words, body words, and the
//! per-side resolution of ambiguous words. Also the rig family guess.

use super::structure::Tree;
use super::{Assignment, CanonicalJoint as C, JOINT_COUNT, RigFamily};
use crate::core::bvh::Skeleton;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Side {
    Left,
    Right,
}

/// What a body word says, before the per-side resolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Word {
    UpperLeg,
    /// `Hip`: the thigh, unless an `UpLeg`/`Thigh` exists on that side.
    Hip,
    Knee,
    /// `Leg`: the shin below an upper leg (Mixamo), else the upper leg.
    Leg,
    Ankle,
    /// `Foot`: the ankle, or the toe when an `Ankle` exists (SMPL).
    Foot,
    Toe,
    Clavicle,
    /// `Shoulder`: the upper arm when a `Collar`/`Clavicle` exists (CMU
    /// ASF, Xsens), else the clavicle when an `Arm` exists (Mixamo).
    Shoulder,
    UpperArm,
    Forearm,
    Hand,
    Head,
}

/// Leading tokens that name a namespace or tool, not a body part.
const PREFIXES: &[&str] = &[
    "mixamorig",
    "cc",
    "base",
    "bip01",
    "bip001",
    "bip",
    "rl",
    "joint",
    "jnt",
    "def",
    "bn",
    "sk",
    "b",
    "mch",
    "org",
];

fn word(w: &str) -> Option<Word> {
    Some(match w {
        "upleg" | "upperleg" | "thigh" | "uleg" | "femur" | "legupper" | "upperthigh" => {
            Word::UpperLeg
        }
        "hip" => Word::Hip,
        "knee" | "calf" | "lowleg" | "lowerleg" | "shin" | "lleg" | "tibia" | "leglower"
        | "crus" => Word::Knee,
        "leg" => Word::Leg,
        "ankle" => Word::Ankle,
        "foot" => Word::Foot,
        "toe" | "toes" | "toebase" | "toe0" | "forefoot" | "ball" => Word::Toe,
        "clavicle" | "collar" | "collarbone" | "clav" | "scapula" => Word::Clavicle,
        "shoulder" => Word::Shoulder,
        "upperarm" | "uparm" | "arm" | "humerus" | "armupper" => Word::UpperArm,
        "forearm" | "lowarm" | "lowerarm" | "elbow" | "radius" | "armlower" | "ulna" => {
            Word::Forearm
        }
        "hand" | "wrist" => Word::Hand,
        "head" => Word::Head,
        _ => return None,
    })
}

/// Lower-case tokens of a name: the part after the last `:` or `|`, split at
/// separators and camel-case humps (`LHipJoint` -> `l hip joint`), known
/// prefixes dropped. Digits stay with the letters before them (`Spine1`).
fn tokens(name: &str) -> Vec<String> {
    let base = name.rsplit([':', '|']).next().unwrap_or(name);
    let chars: Vec<char> = base.chars().collect();
    let mut out: Vec<String> = Vec::new();
    let mut cur = String::new();
    for (i, &c) in chars.iter().enumerate() {
        if !c.is_alphanumeric() {
            if !cur.is_empty() {
                out.push(std::mem::take(&mut cur));
            }
            continue;
        }
        if c.is_uppercase() && !cur.is_empty() {
            let prev = chars[i - 1];
            let next_lower = chars.get(i + 1).is_some_and(|n| n.is_lowercase());
            if prev.is_lowercase() || prev.is_ascii_digit() || (prev.is_uppercase() && next_lower) {
                out.push(std::mem::take(&mut cur));
            }
        }
        cur.extend(c.to_lowercase());
    }
    if !cur.is_empty() {
        out.push(cur);
    }
    while out.first().is_some_and(|t| {
        PREFIXES.contains(&t.as_str()) || t.starts_with("character") || t.starts_with("mixamorig")
    }) && out.len() > 1
    {
        out.remove(0);
    }
    if out.len() == 1 && PREFIXES.contains(&out[0].as_str()) {
        out.clear();
    }
    if out.len() > 1 && out.last().is_some_and(|t| t == "jnt") {
        out.pop();
    }
    out
}

/// The side and the body word of a joint name.
pub(crate) fn read(name: &str) -> (Option<Side>, String) {
    let mut t = tokens(name);
    let side_of = |s: &str| match s {
        "left" | "l" | "lt" => Some(Side::Left),
        "right" | "r" | "rt" => Some(Side::Right),
        _ => None,
    };
    let mut side = None;
    if t.len() > 1 {
        if let Some(s) = side_of(&t[0]) {
            side = Some(s);
            t.remove(0);
        } else if let Some(s) = t.last().and_then(|x| side_of(x)) {
            side = Some(s);
            t.pop();
        }
    }
    let mut w: String = t.concat();
    if side.is_none() {
        for (p, s) in [("left", Side::Left), ("right", Side::Right)] {
            if let Some(rest) = w.strip_prefix(p).filter(|r| !r.is_empty()) {
                side = Some(s);
                w = rest.to_string();
                break;
            }
        }
    }
    if side.is_none() {
        // `lhand`, `rthumb`: a side letter glued to a known word.
        for (p, s) in [('l', Side::Left), ('r', Side::Right)] {
            if let Some(rest) = w.strip_prefix(p)
                && (word(rest).is_some_and(|x| x != Word::Head) || rest == "thumb")
            {
                side = Some(s);
                w = rest.to_string();
                break;
            }
        }
    }
    (side, w)
}

/// +1 for a left name, -1 for a right one, 0 without a side word.
pub(crate) fn side_hint(name: &str) -> i32 {
    match read(name).0 {
        Some(Side::Left) => 1,
        Some(Side::Right) => -1,
        None => 0,
    }
}

/// The limbs and head found by names (`None` where no name matched).
pub(crate) fn assign(skeleton: &Skeleton, tree: &Tree) -> Assignment {
    let read: Vec<(Option<Side>, Option<Word>)> = skeleton
        .joints
        .iter()
        .map(|j| {
            let (s, w) = read(&j.name);
            (s, word(&w))
        })
        .collect();
    // Joints with this side and word, nearest the root first, optionally
    // only those strictly below `below`.
    let find = |side: Option<Side>, w: Word, below: Option<usize>| -> Option<usize> {
        (0..read.len())
            .filter(|&j| read[j] == (side, Some(w)))
            .filter(|&j| below.is_none_or(|b| tree.is_strict_ancestor(b, j)))
            .min_by_key(|&j| (tree.depth(j), j))
    };
    let any = |side: Side, w: Word| find(Some(side), w, None).is_some();

    let mut a: Assignment = [None; JOINT_COUNT];
    for side in [Side::Left, Side::Right] {
        let cs = |l: C| if side == Side::Left { l } else { l.mirrored() };

        let hip = find(Some(side), Word::UpperLeg, None)
            .or_else(|| find(Some(side), Word::Hip, None))
            .or_else(|| {
                (!any(side, Word::Knee))
                    .then(|| find(Some(side), Word::Leg, None))
                    .flatten()
            });
        let knee = find(Some(side), Word::Knee, hip)
            .or_else(|| find(Some(side), Word::Leg, hip).filter(|&k| Some(k) != hip));
        let ankle_word = find(Some(side), Word::Ankle, knee);
        let ankle = ankle_word.or_else(|| find(Some(side), Word::Foot, knee));
        let toe = find(Some(side), Word::Toe, ankle).or_else(|| {
            ankle_word
                .is_some()
                .then(|| find(Some(side), Word::Foot, ankle))
                .flatten()
        });

        let (upper, clavicle) = if any(side, Word::UpperArm) {
            let upper = find(Some(side), Word::UpperArm, None);
            let clav = find(Some(side), Word::Clavicle, None)
                .or_else(|| find(Some(side), Word::Shoulder, None));
            (upper, clav)
        } else {
            (
                find(Some(side), Word::Shoulder, None),
                find(Some(side), Word::Clavicle, None),
            )
        };
        let clavicle = clavicle.filter(|&c| upper.is_some_and(|u| tree.is_strict_ancestor(c, u)));
        let forearm = find(Some(side), Word::Forearm, upper);
        let hand = find(Some(side), Word::Hand, forearm);

        for (c, j) in [
            (C::LeftHip, hip),
            (C::LeftKnee, knee),
            (C::LeftAnkle, ankle),
            (C::LeftToe, toe),
            (C::LeftClavicle, clavicle),
            (C::LeftUpperArm, upper),
            (C::LeftForearm, forearm),
            (C::LeftHand, hand),
        ] {
            a[cs(c).index()] = j;
        }
    }
    a[C::Head.index()] = find(None, Word::Head, None);
    a
}

/// The rig family, from tell-tale names.
pub(crate) fn family(skeleton: &Skeleton) -> RigFamily {
    let names: Vec<String> = skeleton
        .joints
        .iter()
        .map(|j| j.name.to_ascii_lowercase())
        .collect();
    let has = |n: &str| names.iter().any(|x| x == n);
    let starts = |p: &str| names.iter().any(|x| x.starts_with(p));
    if starts("mixamorig") {
        RigFamily::Mixamo
    } else if starts("cc_base_") || has("rl_boneroot") {
        RigFamily::IcloneCc
    } else if starts("bip0") {
        RigFamily::Biped
    } else if has("joint_root") || (has("upperleg_l") && has("upperleg_r")) {
        RigFamily::Bandai
    } else if has("lhipjoint") || has("rhipjoint") {
        RigFamily::Cmu
    } else if (has("l_hip") || has("left_hip")) && has("pelvis") {
        RigFamily::Smpl
    } else if (has("leftcollar") || has("rightcollar")) && (has("lefthip") || has("righthip")) {
        RigFamily::Xsens
    } else if has("leftupleg") || has("rightupleg") {
        RigFamily::MotionBuilder
    } else {
        RigFamily::Unknown
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(name: &str) -> (Option<Side>, String) {
        read(name)
    }

    #[test]
    fn names_of_every_scheme_read_to_a_side_and_a_body_word() {
        use Side::{Left as L, Right as R};
        let cases = [
            ("mixamorig:LeftUpLeg", Some(L), "upleg"),
            ("mixamorig1:RightForeArm", Some(R), "forearm"),
            ("CC_Base_L_Thigh", Some(L), "thigh"),
            ("CC_Base_R_Upperarm", Some(R), "upperarm"),
            ("LeftUpLeg", Some(L), "upleg"),
            ("l_thigh", Some(L), "thigh"),
            ("Bip01 L Thigh", Some(L), "thigh"),
            ("Bip01 R Toe0", Some(R), "toe0"),
            ("LHipJoint", Some(L), "hipjoint"),
            ("joint_Root", None, "root"),
            ("Hips", None, "hips"),
            ("Spine1", None, "spine1"),
            ("UpperLeg_L", Some(L), "upperleg"),
            ("Toes_R", Some(R), "toes"),
            ("lhand", Some(L), "hand"),
            ("RThumb", Some(R), "thumb"),
            ("lowerback", None, "lowerback"),
            ("thigh.L", Some(L), "thigh"),
            ("L_Hip", Some(L), "hip"),
            ("leftknee", Some(L), "knee"),
            ("Character1_LeftArm", Some(L), "arm"),
            ("LeftHandIndex1", Some(L), "handindex1"),
            ("CC_Base_L_ToeBaseShareBone", Some(L), "toebasesharebone"),
            ("HeadTop_End", None, "headtopend"),
        ];
        for (name, side, word) in cases {
            assert_eq!(w(name), (side, word.to_string()), "{name}");
        }
    }

    #[test]
    fn side_words_inside_other_words_are_not_sides() {
        assert_eq!(side_hint("lowerneck"), 0);
        assert_eq!(side_hint("RL_BoneRoot"), 0);
        assert_eq!(side_hint("Rib"), 0);
    }
}
