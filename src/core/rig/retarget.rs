//! A test tool: rewrite a clip onto another rig while keeping its motion.
//! The copy has other joint names (Mixamo, CMU or iClone style), extra
//! joints (fingers, toe and head ends, twist bones, CMU's `LHipJoint`,
//! iClone's `RL_BoneRoot`), bones scaled by one factor in 0.8-1.25, other
//! Euler orders per joint, and a rest-pose offset rotation per joint that
//! its angles compensate; the iClone style is also Z-up. Seeded: the same
//! options give the same clip.
//!
//! The maths. Give each target joint `j` a constant rest rotation `C_j`:
//! its world frame is `F'_j = Q W_j C_j`, with `W_j` the source joint's
//! world rotation and `Q` the turn from the source's up axis to the
//! target's. Then the target's local rotation is
//! `C_parent^T L_j C_j` (`L_j` the source's local rotation), its OFFSET is
//! `s C_parent^T o_j`, and every world position is `s Q` times the
//! source's: the canonical positions (`canonical_positions`, divided by the
//! scale and turned Y-up) are the source's up to rounding (f32 angles). A
//! joint inserted between two source joints, or an extra joint, has a
//! constant local rotation `K` and counts as part of its parent's frame
//! (`C_parent K`). The angles of each joint are read back from its local
//! rotation matrix in its new channel order (`euler_from_rotation`).
//!
//! Not kept: position channels below the root. The target writes each
//! joint's OFFSET (scaled, rotated) instead; the Bandai rig's per-joint
//! position values equal their OFFSETs within 1e-5, which bounds the
//! difference.

use rand::{Rng, SeedableRng};

use super::rotation::{
    IDENTITY, Mat3, axis_rotation, euler_from_rotation, joint_rotation, mul, mul_vec,
    rotation_from_euler, transpose,
};
use super::{CanonicalJoint as C, RigMapping, UpAxis};
use crate::core::bvh::{Channel, Clip, Joint, Skeleton};

/// Whose joint names (and extra joints) the copy gets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NameStyle {
    /// `mixamorig:LeftUpLeg`..., fingers, `HeadTop_End`, `LeftToe_End`, eyes.
    Mixamo,
    /// `LeftUpLeg` under `LHipJoint`, `LowerBack`, `Neck1`, `LThumb`...
    Cmu,
    /// `CC_Base_L_Thigh`... under `RL_BoneRoot`, twist bones, Z-up.
    Iclone,
}

impl NameStyle {
    pub const ALL: [NameStyle; 3] = [NameStyle::Mixamo, NameStyle::Cmu, NameStyle::Iclone];

    /// The up axis of the copy.
    pub fn up_axis(self) -> UpAxis {
        match self {
            NameStyle::Iclone => UpAxis::Z,
            _ => UpAxis::Y,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RetargetOptions {
    pub style: NameStyle,
    pub seed: u64,
    /// The factor every bone is scaled by; `None` draws one in 0.8-1.25.
    pub bone_scale: Option<f64>,
    /// Each rest-pose offset rotation is three Euler angles drawn in
    /// `[-rest_degrees, rest_degrees]`; 0 keeps the source's rest frames.
    pub rest_degrees: f64,
    /// A random Euler order per joint; otherwise ZXY (BVH's usual).
    pub shuffle_orders: bool,
    /// Fingers, toe and head ends, twist bones, inserted joints, a wrapping
    /// root (iClone). Their rotations are constant.
    pub extra_joints: bool,
}

impl RetargetOptions {
    /// Everything on: random scale, 60-degree rest offsets, random orders,
    /// extra joints.
    pub fn new(style: NameStyle, seed: u64) -> RetargetOptions {
        RetargetOptions {
            style,
            seed,
            bone_scale: None,
            rest_degrees: 60.0,
            shuffle_orders: true,
            extra_joints: true,
        }
    }
}

/// The rewritten clip and what was done to it.
#[derive(Debug, Clone, PartialEq)]
pub struct Retargeted {
    pub clip: Clip,
    /// Every bone's length times this is the copy's.
    pub bone_scale: f64,
    pub up_axis: UpAxis,
    /// For each joint of the copy, the source joint it stands for (`None`
    /// for an inserted or extra joint).
    pub source_joint: Vec<Option<usize>>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RetargetError {
    #[error("the mapping was made for {mapped} joints, the clip has {actual}")]
    SkeletonMismatch { mapped: usize, actual: usize },
    #[error("the clip has {0} ROOTs; the tool rewrites one-body clips")]
    Roots(usize),
    #[error("bone scale {0} is not a positive finite factor")]
    Scale(f64),
}

/// A joint of the copy being built.
struct Node {
    name: String,
    parent: Option<usize>,
    kind: Kind,
    /// The joint's frame relative to its anchor source joint's frame:
    /// `C_j` for a source joint, `R_rel(parent) K` for an inserted or
    /// extra joint. Unused for the wrapping root.
    rest: Mat3,
    offset: [f64; 3],
    order: [usize; 3],
    end_sites: Vec<[f64; 3]>,
}

enum Kind {
    /// Stands for this source joint.
    Source(usize),
    /// Constant local rotation (inserted or extra joint): these angles in
    /// `order`.
    Fixed([f64; 3]),
    /// iClone's `RL_BoneRoot`: a motionless root in world axes.
    Wrapper,
}

/// An inserted joint: between `parent`'s joint and the listed children.
struct Insert {
    name: &'static str,
    parent: C,
    children: &'static [C],
}

/// A chain of extra joints hanging from `parent`; each bone is `alpha`
/// times the source OFFSET of `reference`, in the parent's frame.
struct Extra {
    parent: C,
    reference: C,
    chain: &'static [(&'static str, f64)],
}

/// Names of the 13 distinct roles: pelvis, spine, chest, neck, head,
/// clavicle, upper arm, forearm, hand, hip, knee, ankle, toe. `{Side}` is
/// `Left`/`Right`, `{S}` is `L`/`R`.
struct Style {
    prefix: &'static str,
    roles: [&'static str; 13],
    inserts: &'static [Insert],
    extras: &'static [Extra],
    wrapper: Option<&'static str>,
}

const MIXAMO: Style = Style {
    prefix: "mixamorig:",
    roles: [
        "Hips",
        "Spine",
        "Spine2",
        "Neck",
        "Head",
        "{Side}Shoulder",
        "{Side}Arm",
        "{Side}ForeArm",
        "{Side}Hand",
        "{Side}UpLeg",
        "{Side}Leg",
        "{Side}Foot",
        "{Side}ToeBase",
    ],
    inserts: &[Insert {
        name: "Spine1",
        parent: C::Spine,
        children: &[C::Chest],
    }],
    extras: &[
        Extra {
            parent: C::Head,
            reference: C::Head,
            chain: &[("HeadTop_End", 1.5)],
        },
        Extra {
            parent: C::Head,
            reference: C::Head,
            chain: &[("{Side}Eye", 0.8)],
        },
        Extra {
            parent: C::LeftToe,
            reference: C::LeftToe,
            chain: &[("{Side}Toe_End", 0.8)],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[
                ("{Side}HandThumb1", 0.2),
                ("{Side}HandThumb2", 0.15),
                ("{Side}HandThumb3", 0.12),
            ],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[
                ("{Side}HandIndex1", 0.45),
                ("{Side}HandIndex2", 0.15),
                ("{Side}HandIndex3", 0.12),
            ],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[
                ("{Side}HandMiddle1", 0.45),
                ("{Side}HandMiddle2", 0.16),
                ("{Side}HandMiddle3", 0.13),
            ],
        },
    ],
    wrapper: None,
};

const CMU: Style = Style {
    prefix: "",
    roles: [
        "Hips",
        "Spine",
        "Spine1",
        "Neck",
        "Head",
        "{Side}Shoulder",
        "{Side}Arm",
        "{Side}ForeArm",
        "{Side}Hand",
        "{Side}UpLeg",
        "{Side}Leg",
        "{Side}Foot",
        "{Side}ToeBase",
    ],
    inserts: &[
        Insert {
            name: "LHipJoint",
            parent: C::Pelvis,
            children: &[C::LeftHip],
        },
        Insert {
            name: "RHipJoint",
            parent: C::Pelvis,
            children: &[C::RightHip],
        },
        Insert {
            name: "LowerBack",
            parent: C::Pelvis,
            children: &[C::Spine],
        },
        Insert {
            name: "Neck1",
            parent: C::Neck,
            children: &[C::Head],
        },
    ],
    extras: &[
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[("{Side}FingerBase", 0.0), ("{Side}HandIndex1", 0.2)],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[("{S}Thumb", 0.15)],
        },
    ],
    wrapper: None,
};

const ICLONE: Style = Style {
    prefix: "CC_Base_",
    roles: [
        "Hip",
        "Waist",
        "Spine02",
        "NeckTwist01",
        "Head",
        "{S}_Clavicle",
        "{S}_Upperarm",
        "{S}_Forearm",
        "{S}_Hand",
        "{S}_Thigh",
        "{S}_Calf",
        "{S}_Foot",
        "{S}_ToeBase",
    ],
    inserts: &[
        Insert {
            name: "Pelvis",
            parent: C::Pelvis,
            children: &[C::LeftHip, C::RightHip],
        },
        Insert {
            name: "Spine01",
            parent: C::Spine,
            children: &[C::Chest],
        },
        Insert {
            name: "NeckTwist02",
            parent: C::Neck,
            children: &[C::Head],
        },
    ],
    extras: &[
        Extra {
            parent: C::LeftHip,
            reference: C::LeftKnee,
            chain: &[("{S}_ThighTwist01", 0.5)],
        },
        Extra {
            parent: C::LeftKnee,
            reference: C::LeftAnkle,
            chain: &[("{S}_CalfTwist01", 0.5)],
        },
        Extra {
            parent: C::LeftUpperArm,
            reference: C::LeftForearm,
            chain: &[("{S}_UpperarmTwist01", 0.5)],
        },
        Extra {
            parent: C::LeftForearm,
            reference: C::LeftHand,
            chain: &[("{S}_ForearmTwist01", 0.5)],
        },
        Extra {
            parent: C::LeftToe,
            reference: C::LeftToe,
            chain: &[("{S}_BigToe1", 0.5)],
        },
        Extra {
            parent: C::Head,
            reference: C::Head,
            chain: &[("{S}_Eye", 0.9)],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[
                ("{S}_Thumb1", 0.2),
                ("{S}_Thumb2", 0.15),
                ("{S}_Thumb3", 0.12),
            ],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[
                ("{S}_Index1", 0.45),
                ("{S}_Index2", 0.15),
                ("{S}_Index3", 0.12),
            ],
        },
        Extra {
            parent: C::LeftHand,
            reference: C::LeftHand,
            chain: &[("{S}_Mid1", 0.45), ("{S}_Mid2", 0.16), ("{S}_Mid3", 0.13)],
        },
    ],
    wrapper: Some("RL_BoneRoot"),
};

fn style(s: NameStyle) -> &'static Style {
    match s {
        NameStyle::Mixamo => &MIXAMO,
        NameStyle::Cmu => &CMU,
        NameStyle::Iclone => &ICLONE,
    }
}

/// The role index (into `Style::roles`) and whether the joint is on the
/// right.
fn role(c: C) -> (usize, bool) {
    let i = c.index();
    match i {
        0..=4 => (i, false),
        5..=8 => (i, false),
        9..=12 => (i - 4, true),
        13..=16 => (i - 4, false),
        _ => (i - 8, true),
    }
}

fn sided(template: &str, right: bool) -> String {
    let (long, short) = if right { ("Right", "R") } else { ("Left", "L") };
    template.replace("{Side}", long).replace("{S}", short)
}

/// Of a joint set, whether it mirrors for the right side (`{Side}`/`{S}`
/// or a left canonical joint).
fn is_sided(c: C) -> bool {
    c.mirrored() != c
}

/// Rewrites `source` (mapped by `mapping`) onto a rig of `options.style`.
pub fn retarget(
    source: &Clip,
    mapping: &RigMapping,
    options: &RetargetOptions,
) -> Result<Retargeted, RetargetError> {
    let sk = &source.skeleton;
    let n = sk.joints.len();
    if mapping.skeleton_joints != n || mapping.joints.iter().flatten().any(|&j| j >= n) {
        return Err(RetargetError::SkeletonMismatch {
            mapped: mapping.skeleton_joints,
            actual: n,
        });
    }
    let roots: Vec<usize> = (0..n).filter(|&j| sk.joints[j].parent.is_none()).collect();
    if roots.len() != 1 {
        return Err(RetargetError::Roots(roots.len()));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(options.seed);
    let scale = match options.bone_scale {
        Some(s) => s,
        None => rng.gen_range(0.8..=1.25),
    };
    if !(scale.is_finite() && scale > 0.0) {
        return Err(RetargetError::Scale(scale));
    }
    let st = style(options.style);
    let up = options.style.up_axis();
    // Source up -> target up.
    let to_z = axis_rotation(0, std::f64::consts::FRAC_PI_2);
    let q = match (mapping.up_axis, up) {
        (UpAxis::Y, UpAxis::Z) => to_z,
        (UpAxis::Z, UpAxis::Y) => transpose(&to_z),
        _ => IDENTITY,
    };

    let mut children = vec![Vec::new(); n];
    for (i, j) in sk.joints.iter().enumerate() {
        if let Some(p) = j.parent.filter(|&p| p < i) {
            children[p].push(i);
        }
    }
    let role_of = |j: usize| C::ALL.into_iter().find(|&c| mapping.joint(c) == Some(j));
    // A motionless, unmapped root with one child (Bandai's `joint_Root`)
    // is dropped: its child becomes the top joint.
    let mut top = roots[0];
    let r = &sk.joints[top];
    let still = source
        .motion
        .chunks(sk.channel_count.max(1))
        .all(|f| (0..r.channels.len()).all(|c| f.get(r.channel_start + c) == Some(&0.0)));
    if role_of(top).is_none() && children[top].len() == 1 && r.offset == [0.0; 3] && still {
        top = children[top][0];
    }

    let mut b = Builder {
        sk,
        st,
        options,
        rng,
        scale,
        q,
        nodes: Vec::new(),
        children: &children,
        role_of: &role_of,
        mapping,
    };
    let wrapper = match (options.extra_joints, st.wrapper) {
        (true, Some(name)) => {
            b.nodes.push(Node {
                name: name.to_string(),
                parent: None,
                kind: Kind::Wrapper,
                rest: IDENTITY,
                offset: [0.0; 3],
                order: [2, 1, 0],
                end_sites: Vec::new(),
            });
            Some(0)
        }
        _ => None,
    };
    b.add_source(top, wrapper);
    let Builder { nodes, .. } = b;

    // Skeleton of the copy.
    let mut joints = Vec::with_capacity(nodes.len());
    let mut width = 0;
    for (i, node) in nodes.iter().enumerate() {
        let positions = matches!(node.kind, Kind::Wrapper) || is_top(&nodes, i);
        let mut channels = Vec::with_capacity(6);
        if positions {
            channels.extend([Channel::Xposition, Channel::Yposition, Channel::Zposition]);
        }
        channels.extend(node.order.iter().map(|&a| rotation_channel(a)));
        joints.push(Joint {
            name: node.name.clone(),
            parent: node.parent,
            offset: node.offset,
            channel_start: width,
            end_sites: node.end_sites.clone(),
            channels,
        });
        width += joints[i].channels.len();
    }
    let skeleton = Skeleton {
        joints,
        channel_count: width,
    };

    // Motion.
    let mut motion = Vec::with_capacity(source.frames * width);
    let mut local = vec![IDENTITY; n];
    for f in 0..source.frames {
        let values = source.frame(f);
        for (j, joint) in sk.joints.iter().enumerate() {
            local[j] = joint_rotation(joint, values);
        }
        for (i, node) in nodes.iter().enumerate() {
            let out = &skeleton.joints[i];
            match node.kind {
                Kind::Wrapper => motion.extend([0.0f32; 6]),
                Kind::Fixed(angles) => motion.extend(angles.map(|a| a as f32)),
                Kind::Source(j) => {
                    let m = if is_top(&nodes, i) {
                        let t = translation(&sk.joints[j], values);
                        let p = mul_vec(&q, t);
                        motion.extend(p.map(|x| (x * scale) as f32));
                        mul(&mul(&q, &local[j]), &node.rest)
                    } else {
                        let parent_rest = node.parent.map_or(IDENTITY, |p| nodes[p].rest);
                        mul(&mul(&transpose(&parent_rest), &local[j]), &node.rest)
                    };
                    let angles = euler_from_rotation(node.order, &m);
                    motion.extend(angles.map(|a| a as f32));
                }
            }
            debug_assert_eq!(
                motion.len(),
                f * width + out.channel_start + out.channels.len()
            );
        }
    }
    let source_joint = nodes
        .iter()
        .map(|n| match n.kind {
            Kind::Source(j) => Some(j),
            _ => None,
        })
        .collect();
    Ok(Retargeted {
        clip: Clip {
            skeleton,
            frame_time: source.frame_time,
            motion,
            frames: source.frames,
        },
        bone_scale: scale,
        up_axis: up,
        source_joint,
    })
}

/// The top source joint: the root, or the wrapper's child.
fn is_top(nodes: &[Node], i: usize) -> bool {
    matches!(nodes[i].kind, Kind::Source(_))
        && nodes[i]
            .parent
            .is_none_or(|p| matches!(nodes[p].kind, Kind::Wrapper))
}

fn rotation_channel(axis: usize) -> Channel {
    [Channel::Xrotation, Channel::Yrotation, Channel::Zrotation][axis]
}

/// A joint's translation in one frame: its OFFSET with the position
/// channels replacing components (as `fk` reads them).
fn translation(joint: &Joint, values: &[f32]) -> [f64; 3] {
    let mut t = joint.offset;
    for (i, ch) in joint.channels.iter().enumerate() {
        if !ch.is_rotation()
            && let Some(&v) = values.get(joint.channel_start + i)
        {
            t[ch.axis()] = f64::from(v);
        }
    }
    t
}

struct Builder<'a, F: Fn(usize) -> Option<C>> {
    sk: &'a Skeleton,
    st: &'static Style,
    options: &'a RetargetOptions,
    rng: rand_chacha::ChaCha8Rng,
    scale: f64,
    q: Mat3,
    nodes: Vec<Node>,
    children: &'a [Vec<usize>],
    role_of: &'a F,
    mapping: &'a RigMapping,
}

impl<F: Fn(usize) -> Option<C>> Builder<'_, F> {
    fn order(&mut self) -> [usize; 3] {
        if !self.options.shuffle_orders {
            return [2, 0, 1];
        }
        super::rotation::EULER_ORDERS[self.rng.gen_range(0..6)]
    }

    fn rest_rotation(&mut self) -> Mat3 {
        let d = self.options.rest_degrees;
        if d <= 0.0 {
            return IDENTITY;
        }
        let order = self.order();
        rotation_from_euler(order, self.angles_within(d))
    }

    /// Three Euler angles drawn in `[-d, d]`.
    fn angles_within(&mut self, d: f64) -> [f64; 3] {
        [
            self.rng.gen_range(-d..=d),
            self.rng.gen_range(-d..=d),
            self.rng.gen_range(-d..=d),
        ]
    }

    fn parent_rest(&self, parent: Option<usize>) -> Mat3 {
        match parent {
            Some(p) if !matches!(self.nodes[p].kind, Kind::Wrapper) => self.nodes[p].rest,
            _ => IDENTITY,
        }
    }

    fn name_of(&self, j: usize) -> String {
        match (self.role_of)(j) {
            Some(c) => {
                let (r, right) = role(c);
                format!("{}{}", self.st.prefix, sided(self.st.roles[r], right))
            }
            None => {
                let clean: String = self.sk.joints[j]
                    .name
                    .chars()
                    .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
                    .collect();
                format!("{}Extra{j}{clean}", self.st.prefix)
            }
        }
    }

    /// Adds source joint `j` under node `parent`, then its subtree.
    fn add_source(&mut self, j: usize, parent: Option<usize>) {
        let joint = &self.sk.joints[j];
        let rest = self.rest_rotation();
        let top = parent.is_none_or(|p| matches!(self.nodes[p].kind, Kind::Wrapper));
        // The top joint's OFFSET is in world axes (its position channels
        // replace it anyway); below, in the parent's rest frame.
        let turn = if top {
            self.q
        } else {
            transpose(&self.parent_rest(parent))
        };
        let offset = scaled(self.scale, mul_vec(&turn, joint.offset));
        let end_sites = joint
            .end_sites
            .iter()
            .map(|&e| scaled(self.scale, mul_vec(&transpose(&rest), e)))
            .collect();
        let order = self.order();
        let name = self.name_of(j);
        let me = self.nodes.len();
        self.nodes.push(Node {
            name,
            parent,
            kind: Kind::Source(j),
            rest,
            offset,
            order,
            end_sites,
        });
        let role = (self.role_of)(j);
        let mut kids: Vec<usize> = self.children[j].clone();
        if self.options.extra_joints {
            // Inserts are listed per side (`LHipJoint`, `RHipJoint`).
            for ins in self.st.inserts.iter().filter(|i| role == Some(i.parent)) {
                let adopted: Vec<usize> = kids
                    .iter()
                    .copied()
                    .filter(|&k| (self.role_of)(k).is_some_and(|r| ins.children.contains(&r)))
                    .collect();
                if adopted.is_empty() {
                    continue;
                }
                let name = format!("{}{}", self.st.prefix, ins.name);
                let holder = self.add_fixed(name, me, [0.0; 3], false);
                kids.retain(|k| !adopted.contains(k));
                for k in adopted {
                    self.add_source(k, Some(holder));
                }
            }
        }
        for k in kids {
            self.add_source(k, Some(me));
        }
        if self.options.extra_joints
            && let Some(c) = role
        {
            for ex in self.st.extras {
                for right in [false, true] {
                    let want = |x: C| if right { x.mirrored() } else { x };
                    if want(ex.parent) != c {
                        continue;
                    }
                    let sided_chain = ex.chain.iter().any(|(n, _)| n.contains('{'));
                    if right && !sided_chain && !is_sided(ex.parent) {
                        continue;
                    }
                    let reference = self
                        .mapping
                        .joint(want(ex.reference))
                        .map_or([0.0; 3], |r| self.sk.joints[r].offset);
                    let mut at = me;
                    for (k, &(name, alpha)) in ex.chain.iter().enumerate() {
                        let v = reference.map(|x| x * alpha);
                        let last = k + 1 == ex.chain.len();
                        let name = format!("{}{}", self.st.prefix, sided(name, right));
                        at = self.add_fixed(name, at, v, last);
                    }
                }
            }
        }
    }

    /// Adds a joint with a constant rotation under node `parent`, `v` (in
    /// the anchor source joint's frame) from it; with an End Site half as
    /// long again when `leaf`.
    fn add_fixed(&mut self, name: String, parent: usize, v: [f64; 3], leaf: bool) -> usize {
        let order = self.order();
        let d = self.options.rest_degrees.min(30.0);
        let angles = if d > 0.0 {
            self.angles_within(d)
        } else {
            [0.0; 3]
        };
        let k = rotation_from_euler(order, angles);
        let pr = self.parent_rest(Some(parent));
        let rest = mul(&pr, &k);
        let offset = scaled(self.scale, mul_vec(&transpose(&pr), v));
        let end_sites = if leaf {
            vec![scaled(0.5 * self.scale, mul_vec(&transpose(&rest), v))]
        } else {
            Vec::new()
        };
        self.nodes.push(Node {
            name,
            parent: Some(parent),
            kind: Kind::Fixed(angles),
            rest,
            offset,
            order,
            end_sites,
        });
        self.nodes.len() - 1
    }
}

fn scaled(s: f64, v: [f64; 3]) -> [f64; 3] {
    [s * v[0], s * v[1], s * v[2]]
}
