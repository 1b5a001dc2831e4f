//! The canonical body: any parsed BVH skeleton mapped onto 21 canonical
//! joints, so clips from different rigs (CMU, Mixamo, iClone/CC, Bandai,
//! Xsens, Biped, SMPL-style...) can be compared joint for joint.
//!
//! Owns the mapping (`map_clip`, `map_skeleton`: by joint names, else by the
//! skeleton's structure, with per-collection `Overrides` winning over both),
//! the rig's up axis and body scale, and `canonical_positions` (forward
//! kinematics on the clip's own skeleton, taken at the canonical joints,
//! Y-up, divided by the leg length). `retarget` rewrites a clip onto another
//! rig with the same motion, for tests and benchmarks. Pure: no IO, and no
//! knowledge of features, indexes or the store.
//!
//! How a mapping is made:
//! - **Names** (`names.rs`): each joint name is normalised (namespace and
//!   known prefixes such as `mixamorig:`, `CC_Base_`, `Bip01` dropped,
//!   case, separators and camel case ignored), its side read from `Left`,
//!   `L`, `_L`, `l_`..., and its body word looked up (`UpLeg`, `Thigh`,
//!   `Hip`, `Knee`, `Calf`, `Shin`...). Ambiguous words are resolved per side:
//!   `Shoulder` is the upper arm when a `Collar`/`Clavicle` exists on that
//!   side, else the clavicle when an `Arm` exists; `Hip` is the thigh unless
//!   an `UpLeg`/`Thigh` exists (CMU's `LHipJoint` is never the thigh: it
//!   sits at the pelvis, and `LeftUpLeg` below it carries the thigh's
//!   rotation); `Foot` is the toe when an `Ankle` exists (SMPL). Among
//!   several joints of one word the one nearest the root wins (`LeftWrist`
//!   over CMU's `lhand`).
//! - **Structure** (`structure.rs`), when the names do not give every
//!   required joint: the five limb ends are found by farthest-point sampling
//!   on the tree (bone lengths from the offsets), the junction where three
//!   of them meet is the chest (arms and head; the head is the shortest of
//!   the three), the other two are the legs; along each limb the two
//!   longest consecutive bones are the thigh and shin (upper arm and
//!   forearm). Left and right come from side tokens in the names when there
//!   are any, else from the pose (the character's left is `up x forward`,
//!   forward from ankle to toe, or the way the knees bend when the foot
//!   points along the shin), else a documented guess (`SideSource`).
//! - In both modes the trunk is derived the same way: chest = the joint
//!   where the two arms meet, pelvis = where the legs and the chest meet,
//!   spine = the joint between them nearest half-way, neck = the first joint
//!   past the chest towards the head (joints at the same point as their
//!   parent are one point).
//!
//! Geometry: the zero-rotation pose of many rigs is not a body pose (the
//! Bandai and iClone rigs point every bone along a local axis), so
//! `map_clip` reads the up axis and the sides from sampled frames of the
//! motion. `map_skeleton` has only the zero pose; it falls back to the
//! pelvis' offset for the up axis, and its structural sides may be guesses.

mod names;
pub mod retarget;
mod rotation;
mod structure;

use std::collections::BTreeMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use crate::core::bvh::{Clip, PartialPoser, Skeleton, positions_of_frames};

pub use retarget::{NameStyle, RetargetError, RetargetOptions, Retargeted, retarget};
pub use rotation::{Mat3, euler_from_rotation, joint_rotation, rotation_from_euler};

/// The canonical body, pelvis first. Each side has a clavicle, upper arm
/// (the shoulder joint), forearm (elbow), hand (wrist), hip (the thigh's
/// root: the joint whose rotation turns the thigh), knee, ankle and toe.
///
/// Required: pelvis, chest, head and both sides' upper arm, forearm, hand,
/// hip, knee and ankle. Optional: spine, neck, clavicles and toes; where one
/// is missing `canonical_positions` puts a stand-in (see there).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CanonicalJoint {
    Pelvis,
    Spine,
    Chest,
    Neck,
    Head,
    LeftClavicle,
    LeftUpperArm,
    LeftForearm,
    LeftHand,
    RightClavicle,
    RightUpperArm,
    RightForearm,
    RightHand,
    LeftHip,
    LeftKnee,
    LeftAnkle,
    LeftToe,
    RightHip,
    RightKnee,
    RightAnkle,
    RightToe,
}

/// How many canonical joints there are (the width of a canonical pose).
pub const JOINT_COUNT: usize = 21;

impl CanonicalJoint {
    /// Every canonical joint, in index order.
    pub const ALL: [CanonicalJoint; JOINT_COUNT] = [
        CanonicalJoint::Pelvis,
        CanonicalJoint::Spine,
        CanonicalJoint::Chest,
        CanonicalJoint::Neck,
        CanonicalJoint::Head,
        CanonicalJoint::LeftClavicle,
        CanonicalJoint::LeftUpperArm,
        CanonicalJoint::LeftForearm,
        CanonicalJoint::LeftHand,
        CanonicalJoint::RightClavicle,
        CanonicalJoint::RightUpperArm,
        CanonicalJoint::RightForearm,
        CanonicalJoint::RightHand,
        CanonicalJoint::LeftHip,
        CanonicalJoint::LeftKnee,
        CanonicalJoint::LeftAnkle,
        CanonicalJoint::LeftToe,
        CanonicalJoint::RightHip,
        CanonicalJoint::RightKnee,
        CanonicalJoint::RightAnkle,
        CanonicalJoint::RightToe,
    ];

    /// The stable snake_case name (the serde name too).
    pub fn as_str(self) -> &'static str {
        match self {
            CanonicalJoint::Pelvis => "pelvis",
            CanonicalJoint::Spine => "spine",
            CanonicalJoint::Chest => "chest",
            CanonicalJoint::Neck => "neck",
            CanonicalJoint::Head => "head",
            CanonicalJoint::LeftClavicle => "left_clavicle",
            CanonicalJoint::LeftUpperArm => "left_upper_arm",
            CanonicalJoint::LeftForearm => "left_forearm",
            CanonicalJoint::LeftHand => "left_hand",
            CanonicalJoint::RightClavicle => "right_clavicle",
            CanonicalJoint::RightUpperArm => "right_upper_arm",
            CanonicalJoint::RightForearm => "right_forearm",
            CanonicalJoint::RightHand => "right_hand",
            CanonicalJoint::LeftHip => "left_hip",
            CanonicalJoint::LeftKnee => "left_knee",
            CanonicalJoint::LeftAnkle => "left_ankle",
            CanonicalJoint::LeftToe => "left_toe",
            CanonicalJoint::RightHip => "right_hip",
            CanonicalJoint::RightKnee => "right_knee",
            CanonicalJoint::RightAnkle => "right_ankle",
            CanonicalJoint::RightToe => "right_toe",
        }
    }

    pub fn from_name(s: &str) -> Option<CanonicalJoint> {
        CanonicalJoint::ALL.into_iter().find(|c| c.as_str() == s)
    }

    /// The position in `ALL` (and in a canonical pose).
    pub fn index(self) -> usize {
        self as usize
    }

    pub fn is_required(self) -> bool {
        !matches!(
            self,
            CanonicalJoint::Spine
                | CanonicalJoint::Neck
                | CanonicalJoint::LeftClavicle
                | CanonicalJoint::RightClavicle
                | CanonicalJoint::LeftToe
                | CanonicalJoint::RightToe
        )
    }

    /// The same joint on the other side (itself on the midline).
    pub fn mirrored(self) -> CanonicalJoint {
        let i = self.index();
        match i {
            5..=8 | 13..=16 => CanonicalJoint::ALL[i + 4],
            9..=12 | 17..=20 => CanonicalJoint::ALL[i - 4],
            _ => self,
        }
    }
}

impl fmt::Display for CanonicalJoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How the mapping was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MappingMethod {
    /// Every required joint from the name tables.
    Names,
    /// From the tree's shape (the names did not give every required joint).
    Structure,
    /// At least one joint came from the collection's `Overrides`.
    Override,
}

impl MappingMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            MappingMethod::Names => "names",
            MappingMethod::Structure => "structure",
            MappingMethod::Override => "override",
        }
    }
}

/// The world axis that points up in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UpAxis {
    Y,
    Z,
}

impl UpAxis {
    pub fn as_str(self) -> &'static str {
        match self {
            UpAxis::Y => "y",
            UpAxis::Z => "z",
        }
    }

    /// A file position turned Y-up: Z-up `(x, y, z)` becomes `(x, z, -y)`
    /// (a quarter turn about X, so handedness and left/right are kept).
    pub fn to_y_up(self, p: [f64; 3]) -> [f64; 3] {
        match self {
            UpAxis::Y => p,
            UpAxis::Z => [p[0], p[2], -p[1]],
        }
    }

    /// The unit up vector in file coordinates.
    pub fn vector(self) -> [f64; 3] {
        match self {
            UpAxis::Y => [0.0, 1.0, 0.0],
            UpAxis::Z => [0.0, 0.0, 1.0],
        }
    }
}

/// A guess at the rig's origin, from its joint names only (it never
/// changes the mapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RigFamily {
    Bandai,
    Cmu,
    Mixamo,
    IcloneCc,
    Biped,
    Xsens,
    Smpl,
    /// MotionBuilder / HumanIK names without a namespace (`LeftUpLeg`,
    /// `LeftArm`): LaFAN1, PyMO exports, un-prefixed Mixamo.
    MotionBuilder,
    Unknown,
}

impl RigFamily {
    pub fn as_str(self) -> &'static str {
        match self {
            RigFamily::Bandai => "bandai",
            RigFamily::Cmu => "cmu",
            RigFamily::Mixamo => "mixamo",
            RigFamily::IcloneCc => "iclone/cc",
            RigFamily::Biped => "biped",
            RigFamily::Xsens => "xsens",
            RigFamily::Smpl => "smpl",
            RigFamily::MotionBuilder => "motionbuilder",
            RigFamily::Unknown => "unknown",
        }
    }
}

/// Where left and right came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SideSource {
    /// Side words in the joint names (`Left`, `L_`, `_R`...).
    Names,
    /// The pose: the left hip lies towards `up x forward`, forward being
    /// the direction from the ankles to the toes (or the knees' bend).
    Pose,
    /// Nothing told: the limb that comes first in the file is called left.
    Guess,
}

impl SideSource {
    pub fn as_str(self) -> &'static str {
        match self {
            SideSource::Names => "names",
            SideSource::Pose => "pose",
            SideSource::Guess => "guess",
        }
    }
}

/// A skeleton mapped onto the canonical body.
#[derive(Debug, Clone, PartialEq)]
pub struct RigMapping {
    /// The skeleton joint of each canonical joint (`CanonicalJoint::index`);
    /// `None` only for optional joints.
    pub joints: [Option<usize>; JOINT_COUNT],
    pub method: MappingMethod,
    pub up_axis: UpAxis,
    /// The body scale in file units: the mean over both legs of the bone
    /// lengths (OFFSET norms) from hip to ankle.
    pub scale: f64,
    pub family: RigFamily,
    pub sides: SideSource,
    /// Joints of the skeleton this mapping was made for.
    pub skeleton_joints: usize,
}

impl RigMapping {
    pub fn joint(&self, c: CanonicalJoint) -> Option<usize> {
        self.joints[c.index()]
    }

    /// Canonical joint -> the skeleton joint's name, for display.
    pub fn joint_names<'a>(
        &self,
        skeleton: &'a Skeleton,
    ) -> Vec<(CanonicalJoint, Option<&'a str>)> {
        CanonicalJoint::ALL
            .iter()
            .map(|&c| {
                let name = self
                    .joint(c)
                    .and_then(|j| skeleton.joints.get(j))
                    .map(|j| j.name.as_str());
                (c, name)
            })
            .collect()
    }
}

/// Per-collection corrections: canonical joint -> skeleton joint name
/// (exact). An override wins over names and structure; the joints it does
/// not name are still found by names or structure, and the trunk (pelvis,
/// chest, spine, neck) is derived again from the corrected limbs unless it
/// is overridden too. JSON: `{"left_hip": "Bip01 L Thigh", ...}`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Overrides {
    pub joints: BTreeMap<CanonicalJoint, String>,
}

impl Overrides {
    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }
}

/// Why a skeleton does not map.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RigError {
    #[error(
        "the skeleton does not map onto a human body: {}",
        unmapped(missing, detail)
    )]
    Unmapped {
        /// The required canonical joints the names did not find (empty when
        /// the names found them all but they do not form a body).
        missing: Vec<CanonicalJoint>,
        /// What the structural search found instead.
        detail: String,
    },
    #[error("override for {canonical}: the skeleton has no joint named {joint:?}")]
    UnknownOverrideJoint {
        canonical: CanonicalJoint,
        joint: String,
    },
    #[error("the mapping is not a body: {0}")]
    Inconsistent(String),
    #[error("the mapping was made for {mapped} joints, the clip has {actual}")]
    SkeletonMismatch { mapped: usize, actual: usize },
}

fn unmapped(missing: &[CanonicalJoint], detail: &str) -> String {
    if missing.is_empty() {
        return detail.to_string();
    }
    let list: Vec<&str> = missing.iter().map(|c| c.as_str()).collect();
    format!("{} not found by names ({detail})", list.join(", "))
}

/// Maps a clip's skeleton, reading geometry (up axis, sides when the names
/// do not tell) from up to 16 evenly spaced frames of its motion. What the
/// service should call on upload.
pub fn map_clip(clip: &Clip, overrides: Option<&Overrides>) -> Result<RigMapping, RigError> {
    let frames: Vec<usize> = sample_frames(clip.frames, 16);
    let (joints, sites) = positions_of_frames(clip, frames.iter().copied());
    let poses = Poses::from_flat(&clip.skeleton, &joints, &sites);
    map_with(&clip.skeleton, &poses, overrides)
}

/// Maps a skeleton with the zero-rotation pose (offsets only) as its only
/// geometry: right for rigs whose zero pose is a standing body (CMU,
/// Mixamo, most MotionBuilder exports); for others (Bandai, iClone) the up
/// axis falls back to the direction of the pelvis' offset and structural
/// sides may be guesses. Prefer `map_clip` when there is motion.
pub fn map_skeleton(
    skeleton: &Skeleton,
    overrides: Option<&Overrides>,
) -> Result<RigMapping, RigError> {
    let pose = zero_pose(skeleton);
    let tips = skeleton
        .joints
        .iter()
        .zip(&pose)
        .map(|(j, p)| {
            j.end_sites
                .first()
                .map(|e| [p[0] + e[0], p[1] + e[1], p[2] + e[2]])
        })
        .collect();
    let poses = Poses {
        frames: vec![pose],
        tips: vec![tips],
    };
    map_with(skeleton, &poses, overrides)
}

/// Canonical joint positions of every frame: row-major `(frames,
/// JOINT_COUNT)`, one forward-kinematics pass per frame on the clip's own
/// skeleton, turned Y-up (`UpAxis::to_y_up`) and divided by
/// `mapping.scale`, in the file's world frame (root motion and heading
/// kept).
///
/// Stand-ins for optional joints the skeleton lacks: spine = midpoint of
/// pelvis and chest, neck = midpoint of chest and head, clavicle = midpoint
/// of chest and upper arm, toe = the ankle's first End Site, or the ankle
/// itself when it has none.
pub fn canonical_positions(clip: &Clip, mapping: &RigMapping) -> Result<Vec<[f64; 3]>, RigError> {
    let skeleton = &clip.skeleton;
    let n = skeleton.joints.len();
    if n != mapping.skeleton_joints
        || mapping.joints.iter().flatten().any(|&j| j >= n)
        || CanonicalJoint::ALL
            .iter()
            .any(|c| c.is_required() && mapping.joint(*c).is_none())
    {
        return Err(RigError::SkeletonMismatch {
            mapped: mapping.skeleton_joints,
            actual: n,
        });
    }
    use CanonicalJoint as C;
    // Only the mapped joints are read, and for a toe the rig lacks, its
    // ankle's first End Site (its stand-in): only they and their ancestors
    // are posed.
    let mapped: Vec<usize> = C::ALL.iter().filter_map(|&c| mapping.joint(c)).collect();
    let toe_stand_ins: Vec<(C, C, usize)> =
        [(C::LeftToe, C::LeftAnkle), (C::RightToe, C::RightAnkle)]
            .into_iter()
            .filter(|&(toe, _)| mapping.joint(toe).is_none())
            .filter_map(|(toe, ankle)| Some((toe, ankle, mapping.joint(ankle)?)))
            .collect();
    let ankles: Vec<usize> = toe_stand_ins.iter().map(|&(_, _, a)| a).collect();
    let mut poser = PartialPoser::new(skeleton, &mapped, &ankles);
    let inv = 1.0 / mapping.scale;
    let mut out = Vec::with_capacity(clip.frames.saturating_mul(JOINT_COUNT));
    for f in 0..clip.frames {
        poser.pose(clip, f);
        let mut pose = [[0.0; 3]; JOINT_COUNT];
        for c in CanonicalJoint::ALL {
            if let Some(j) = mapping.joint(c) {
                pose[c.index()] = poser.position(j);
            }
        }
        let mid = |a: CanonicalJoint, b: CanonicalJoint, pose: &[[f64; 3]; JOINT_COUNT]| {
            let (p, q) = (pose[a.index()], pose[b.index()]);
            [
                0.5 * (p[0] + q[0]),
                0.5 * (p[1] + q[1]),
                0.5 * (p[2] + q[2]),
            ]
        };
        let stand_ins = [
            (C::Spine, C::Pelvis, C::Chest),
            (C::Neck, C::Chest, C::Head),
            (C::LeftClavicle, C::Chest, C::LeftUpperArm),
            (C::RightClavicle, C::Chest, C::RightUpperArm),
        ];
        for (c, a, b) in stand_ins {
            if mapping.joint(c).is_none() {
                pose[c.index()] = mid(a, b, &pose);
            }
        }
        for &(toe, ankle, a) in &toe_stand_ins {
            pose[toe.index()] = poser.site(a).unwrap_or(pose[ankle.index()]);
        }
        out.extend(pose.iter().map(|&p| {
            let q = mapping.up_axis.to_y_up(p);
            [q[0] * inv, q[1] * inv, q[2] * inv]
        }));
    }
    Ok(out)
}

/// Joint positions of a few poses, `frames[f][joint]`, and the position of
/// each joint's first End Site, `tips[f][joint]`.
pub(crate) struct Poses {
    pub frames: Vec<Vec<[f64; 3]>>,
    pub tips: Vec<Vec<Option<[f64; 3]>>>,
}

impl Poses {
    /// From `positions_of_frames`' flat joint and End Site positions.
    fn from_flat(skeleton: &Skeleton, joints: &[f64], sites: &[f64]) -> Poses {
        let n = skeleton.joints.len();
        let n_sites: usize = skeleton.joints.iter().map(|j| j.end_sites.len()).sum();
        let mut first = Vec::with_capacity(n);
        let mut s = 0;
        for j in &skeleton.joints {
            first.push((!j.end_sites.is_empty()).then_some(s));
            s += j.end_sites.len();
        }
        let mut poses = Poses {
            frames: Vec::new(),
            tips: Vec::new(),
        };
        if n == 0 {
            return poses;
        }
        for (f, jp) in joints.chunks_exact(n * 3).enumerate() {
            poses
                .frames
                .push(jp.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect());
            let sp = sites
                .get(f * n_sites * 3..(f + 1) * n_sites * 3)
                .unwrap_or_default();
            poses.tips.push(
                first
                    .iter()
                    .map(|o| {
                        o.and_then(|i| sp.get(3 * i..3 * i + 3))
                            .map(|p| [p[0], p[1], p[2]])
                    })
                    .collect(),
            );
        }
        poses
    }
}

/// Up to `k` frame indices spread evenly over `0..frames`.
fn sample_frames(frames: usize, k: usize) -> Vec<usize> {
    if frames <= k {
        return (0..frames).collect();
    }
    (0..k).map(|i| i * (frames - 1) / (k - 1)).collect()
}

/// World positions with every rotation zero and the OFFSETs as
/// translations.
fn zero_pose(skeleton: &Skeleton) -> Vec<[f64; 3]> {
    let mut pos: Vec<[f64; 3]> = Vec::with_capacity(skeleton.joints.len());
    for (i, j) in skeleton.joints.iter().enumerate() {
        let base = j.parent.filter(|&p| p < i).map_or([0.0; 3], |p| pos[p]);
        pos.push([
            base[0] + j.offset[0],
            base[1] + j.offset[1],
            base[2] + j.offset[2],
        ]);
    }
    pos
}

/// The limb joints (and head) of a candidate mapping, before the trunk is
/// derived. Index by `CanonicalJoint::index`; trunk entries are ignored.
pub(crate) type Assignment = [Option<usize>; JOINT_COUNT];

fn map_with(
    skeleton: &Skeleton,
    poses: &Poses,
    overrides: Option<&Overrides>,
) -> Result<RigMapping, RigError> {
    let tree = structure::Tree::new(skeleton);
    let forced = resolve_overrides(skeleton, overrides)?;
    let family = names::family(skeleton);

    let mut by_names = names::assign(skeleton, &tree);
    apply(&mut by_names, &forced);
    let names_missing = missing_limbs(&by_names);
    let mut chosen: Option<(Assignment, MappingMethod, SideSource)> = None;
    let mut names_problem = None;
    if names_missing.is_empty() {
        match finish(&tree, by_names, &forced) {
            Ok(full) => {
                chosen = Some((
                    full,
                    method(&forced, MappingMethod::Names),
                    SideSource::Names,
                ))
            }
            Err(e) => names_problem = Some(e),
        }
    }
    let mut detail = String::new();
    if chosen.is_none() {
        let structural = structure::assign(skeleton, &tree, poses).and_then(|(mut a, sides)| {
            apply(&mut a, &forced);
            finish(&tree, a, &forced).map(|full| (full, sides))
        });
        match structural {
            Ok((full, sides)) => {
                chosen = Some((full, method(&forced, MappingMethod::Structure), sides))
            }
            Err(e) => {
                detail = match &names_problem {
                    Some(p) => format!("names: {p}; structure: {e}"),
                    None => format!("structure: {e}"),
                }
            }
        }
    }
    let Some((joints, method, sides)) = chosen else {
        return Err(RigError::Unmapped {
            missing: names_missing,
            detail,
        });
    };
    let scale = leg_scale(&tree, &joints)?;
    let up_axis = detect_up(skeleton, &joints, poses);
    Ok(RigMapping {
        joints,
        method,
        up_axis,
        scale,
        family,
        sides,
        skeleton_joints: skeleton.joints.len(),
    })
}

fn method(forced: &Assignment, base: MappingMethod) -> MappingMethod {
    if forced.iter().any(Option::is_some) {
        MappingMethod::Override
    } else {
        base
    }
}

fn resolve_overrides(
    skeleton: &Skeleton,
    overrides: Option<&Overrides>,
) -> Result<Assignment, RigError> {
    let mut forced = [None; JOINT_COUNT];
    for (&c, name) in overrides.map(|o| &o.joints).into_iter().flatten() {
        let j = skeleton
            .joints
            .iter()
            .position(|j| j.name == *name)
            .ok_or_else(|| RigError::UnknownOverrideJoint {
                canonical: c,
                joint: name.clone(),
            })?;
        forced[c.index()] = Some(j);
    }
    Ok(forced)
}

fn apply(a: &mut Assignment, forced: &Assignment) {
    for (slot, f) in a.iter_mut().zip(forced) {
        if f.is_some() {
            *slot = *f;
        }
    }
}

/// The required limb joints (and head) that `a` lacks.
fn missing_limbs(a: &Assignment) -> Vec<CanonicalJoint> {
    use CanonicalJoint as C;
    CanonicalJoint::ALL
        .into_iter()
        .filter(|c| c.is_required() && !matches!(c, C::Pelvis | C::Chest))
        .filter(|c| a[c.index()].is_none())
        .collect()
}

/// Derives the trunk (unless overridden) and checks that the whole is a
/// body: every chain runs away from the root, the sides share no joint.
fn finish(
    tree: &structure::Tree,
    mut a: Assignment,
    forced: &Assignment,
) -> Result<Assignment, String> {
    use CanonicalJoint as C;
    let get = |a: &Assignment, c: C| a[c.index()];
    if let Some(c) = missing_limbs(&a).first() {
        return Err(format!("{c} not found"));
    }
    let need = |a: &Assignment, c: C| get(a, c).ok_or_else(|| format!("{c} not found"));
    let chest = match forced[C::Chest.index()] {
        Some(c) => c,
        None => tree
            .lca(need(&a, C::LeftUpperArm)?, need(&a, C::RightUpperArm)?)
            .ok_or("the arms are in different trees")?,
    };
    a[C::Chest.index()] = Some(chest);
    let pelvis = match forced[C::Pelvis.index()] {
        Some(p) => p,
        None => {
            let hips = tree
                .lca(need(&a, C::LeftHip)?, need(&a, C::RightHip)?)
                .ok_or("the legs are in different trees")?;
            tree.lca(hips, chest)
                .ok_or("legs and arms are in different trees")?
        }
    };
    a[C::Pelvis.index()] = Some(pelvis);
    let head = need(&a, C::Head)?;

    // Chains: each joint strictly below the one before it.
    let chains: [&[C]; 5] = [
        &[C::Pelvis, C::Chest, C::Head],
        &[
            C::Chest,
            C::LeftClavicle,
            C::LeftUpperArm,
            C::LeftForearm,
            C::LeftHand,
        ],
        &[
            C::Chest,
            C::RightClavicle,
            C::RightUpperArm,
            C::RightForearm,
            C::RightHand,
        ],
        &[C::Pelvis, C::LeftHip, C::LeftKnee, C::LeftAnkle, C::LeftToe],
        &[
            C::Pelvis,
            C::RightHip,
            C::RightKnee,
            C::RightAnkle,
            C::RightToe,
        ],
    ];
    for chain in chains {
        let mut prev: Option<(C, usize)> = None;
        for &c in chain {
            let Some(j) = get(&a, c) else { continue };
            if let Some((pc, pj)) = prev
                && !tree.is_strict_ancestor(pj, j)
            {
                return Err(format!(
                    "{c} ({}) is not below {pc} ({})",
                    tree.name(j),
                    tree.name(pj)
                ));
            }
            prev = Some((c, j));
        }
    }
    for hip in [C::LeftHip, C::RightHip] {
        if tree.is_ancestor(chest, need(&a, hip)?) {
            return Err(format!("{hip} is below the chest"));
        }
    }
    // No joint serves two limb roles.
    let mut seen = BTreeMap::new();
    for c in CanonicalJoint::ALL {
        if matches!(c, C::Pelvis | C::Chest | C::Spine | C::Neck) {
            continue;
        }
        if let Some(j) = get(&a, c)
            && let Some(other) = seen.insert(j, c)
        {
            return Err(format!("{} is both {other} and {c}", tree.name(j)));
        }
    }
    // A clavicle at the chest's own point carries no information of its
    // own (CMU's `LeftShoulder`); so both modes leave it to the stand-in.
    for clav in [C::LeftClavicle, C::RightClavicle] {
        if forced[clav.index()].is_none()
            && let Some(j) = get(&a, clav)
            && tree.same_point(chest, j)
        {
            a[clav.index()] = None;
        }
    }
    if forced[C::Spine.index()].is_none() {
        a[C::Spine.index()] = tree.spine_between(pelvis, chest);
    }
    if forced[C::Neck.index()].is_none() {
        a[C::Neck.index()] = tree.first_point_after(chest, head);
    }
    Ok(a)
}

/// Mean over the two legs of the bone lengths from hip to ankle.
fn leg_scale(tree: &structure::Tree, a: &Assignment) -> Result<f64, RigError> {
    use CanonicalJoint as C;
    let mut total = 0.0;
    for (hip, ankle) in [(C::LeftHip, C::LeftAnkle), (C::RightHip, C::RightAnkle)] {
        let (Some(h), Some(k)) = (a[hip.index()], a[ankle.index()]) else {
            return Err(RigError::Inconsistent(format!("{hip} or {ankle} missing")));
        };
        total += tree.path_length(h, k);
    }
    let scale = total / 2.0;
    if scale.is_finite() && scale > 0.0 {
        Ok(scale)
    } else {
        Err(RigError::Inconsistent(
            "the legs have zero length (all OFFSETs zero)".into(),
        ))
    }
}

/// Up: the axis (Y or Z) along which the head stands above the ankles in
/// the poses, averaged; when the poses do not say clearly (a zero pose that
/// is not a body pose), the axis of the pelvis' zero-pose position from the
/// root (the hip height), else Y.
fn detect_up(skeleton: &Skeleton, a: &Assignment, poses: &Poses) -> UpAxis {
    use CanonicalJoint as C;
    let (Some(head), Some(la), Some(ra), Some(pelvis)) = (
        a[C::Head.index()],
        a[C::LeftAnkle.index()],
        a[C::RightAnkle.index()],
        a[C::Pelvis.index()],
    ) else {
        return UpAxis::Y;
    };
    let mut u = [0.0; 3];
    for p in &poses.frames {
        for (k, x) in u.iter_mut().enumerate() {
            *x += p[head][k] - 0.5 * (p[la][k] + p[ra][k]);
        }
    }
    if let Some(axis) = clear_axis(u, true) {
        return axis;
    }
    let z = zero_pose(skeleton);
    clear_axis(z[pelvis], false).unwrap_or(UpAxis::Y)
}

/// Y or Z when that component holds at least 70 % of the vector's length
/// (and is positive when `signed`).
fn clear_axis(v: [f64; 3], signed: bool) -> Option<UpAxis> {
    let norm = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if !(norm > 0.0 && norm.is_finite()) {
        return None;
    }
    for (axis, k) in [(UpAxis::Y, 1), (UpAxis::Z, 2)] {
        let c = if signed { v[k] } else { v[k].abs() };
        if c >= 0.7 * norm {
            return Some(axis);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn canonical_names_round_trip_and_are_snake_case() {
        for (i, c) in CanonicalJoint::ALL.into_iter().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(CanonicalJoint::from_name(c.as_str()), Some(c));
            let json = serde_json::to_string(&c).unwrap();
            assert_eq!(json, format!("\"{}\"", c.as_str()));
            assert_eq!(c.mirrored().mirrored(), c);
        }
        assert_eq!(CanonicalJoint::LeftHip.mirrored(), CanonicalJoint::RightHip);
        assert_eq!(
            CanonicalJoint::RightHand.mirrored(),
            CanonicalJoint::LeftHand
        );
    }

    #[test]
    fn overrides_read_from_json() {
        let o: Overrides =
            serde_json::from_str(r#"{"left_hip": "Bip01 L Thigh", "head": "Kopf"}"#).unwrap();
        assert_eq!(o.joints[&CanonicalJoint::LeftHip], "Bip01 L Thigh");
        assert_eq!(o.joints[&CanonicalJoint::Head], "Kopf");
        assert!(serde_json::from_str::<Overrides>(r#"{"tail": "x"}"#).is_err());
    }

    #[test]
    fn z_up_turns_into_y_up_keeping_handedness() {
        assert_eq!(UpAxis::Z.to_y_up([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0]);
        // x stays x, y (forward in a Z-up file) goes to -z: a proper rotation.
        assert_eq!(UpAxis::Z.to_y_up([1.0, 2.0, 3.0]), [1.0, 3.0, -2.0]);
    }

    #[test]
    fn frames_are_sampled_evenly_with_both_ends() {
        assert_eq!(sample_frames(3, 16), vec![0, 1, 2]);
        let s = sample_frames(100, 16);
        assert_eq!((s[0], s[15], s.len()), (0, 99, 16));
    }
}
