//! Forward kinematics: joint and End Site positions from a clip's channel
//! values, and the heading-free, root-relative positions the pose features
//! are built from. Pure arithmetic over a checked `Clip`; never parses, never
//! allocates per joint per frame (one scratch pose is reused over frames).
//!
//! Convention (standard BVH, column vectors): a joint's local transform is a
//! translation followed by its rotations multiplied in the order the
//! CHANNELS line lists them (`Zrotation Xrotation Yrotation` gives
//! `Rz * Rx * Ry`), angles in degrees; `world = parent_world * local`.
//!
//! Position channels REPLACE the matching component of the OFFSET (axis by
//! axis; an axis without a position channel keeps its offset), on roots and
//! on other joints alike. Evidence from the shared data:
//! - Bandai sample (every joint has 6 channels): on all 350 files, every
//!   joint below `Hips` has position values equal to its OFFSET within 1e-5
//!   in every frame. Adding them would double every bone; replacing keeps
//!   bone lengths equal to the offsets. `Hips` carries the root motion
//!   (y about 80 cm, a hip height) while its OFFSET is an unrelated
//!   constant (e.g. `4.59 91.49 -427.2`), and `joint_Root` is all zeros.
//! - Corpus roots with a non-zero OFFSET (`bvh-toolbox__walk01`:
//!   offset y 103.511, first frame y 103.511; PyMO: offset y 35.42, frame y
//!   35.55) hold absolute positions too: adding would put the hips at twice
//!   their height. Blender's importer reads root positions the same way.
//!
//! The corpus has position channels only on roots, so there the two
//! conventions differ only through those root offsets.

use super::model::{Clip, Skeleton};

/// Row-major 3x3 rotation, `m[row][col]`.
type Mat = [[f64; 3]; 3];

const IDENTITY: Mat = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The world positions of every joint in frame `frame`, in joint order.
///
/// # Panics
/// When `frame >= clip.frames`, like slice indexing.
pub fn world_positions(clip: &Clip, frame: usize) -> Vec<[f64; 3]> {
    posed(clip, frame).pos
}

/// The pose of one frame; panics when `frame >= clip.frames`.
fn posed(clip: &Clip, frame: usize) -> Pose {
    assert!(
        frame < clip.frames,
        "frame {frame} out of range for a clip of {} frames",
        clip.frames
    );
    let rig = Rig::new(&clip.skeleton);
    let mut pose = Pose::new(rig.joints.len());
    rig.pose(frame_values(clip, frame), &mut pose);
    pose
}

/// The world positions of every End Site in frame `frame`: joints in order,
/// each joint's End Sites in order.
///
/// # Panics
/// When `frame >= clip.frames`, like slice indexing.
pub fn end_site_positions(clip: &Clip, frame: usize) -> Vec<[f64; 3]> {
    let pose = posed(clip, frame);
    let mut out = Vec::new();
    push_end_sites(&clip.skeleton, &pose, &mut out);
    out.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// World positions of all joints in all frames, row-major
/// `(frames, joints * 3)`.
pub fn all_positions(clip: &Clip) -> Vec<f64> {
    let rig = Rig::new(&clip.skeleton);
    let n = rig.joints.len();
    let mut pose = Pose::new(n);
    let mut out = Vec::with_capacity(clip.frames.saturating_mul(n * 3));
    for f in 0..clip.frames {
        rig.pose(frame_values(clip, f), &mut pose);
        out.extend(pose.pos.iter().flatten());
    }
    out
}

/// World positions of all End Sites in all frames, row-major
/// `(frames, end_sites * 3)`, End Sites ordered as in `end_site_positions`.
pub fn all_end_site_positions(clip: &Clip) -> Vec<f64> {
    let rig = Rig::new(&clip.skeleton);
    let sites: usize = clip.skeleton.joints.iter().map(|j| j.end_sites.len()).sum();
    let mut pose = Pose::new(rig.joints.len());
    let mut out = Vec::with_capacity(clip.frames.saturating_mul(sites * 3));
    for f in 0..clip.frames {
        rig.pose(frame_values(clip, f), &mut pose);
        push_end_sites(&clip.skeleton, &pose, &mut out);
    }
    out
}

/// Joint and End Site world positions of the listed frames, row-major
/// `(frames, joints * 3)` and `(frames, end_sites * 3)`; frames past the
/// clip are left out. A player that shows every n-th frame poses only
/// those, rather than all of them (`all_positions`) and throwing most away.
pub fn positions_of_frames(
    clip: &Clip,
    frames: impl IntoIterator<Item = usize>,
) -> (Vec<f64>, Vec<f64>) {
    let rig = Rig::new(&clip.skeleton);
    let mut pose = Pose::new(rig.joints.len());
    let (mut joints, mut sites) = (Vec::new(), Vec::new());
    for f in frames.into_iter().filter(|&f| f < clip.frames) {
        rig.pose(frame_values(clip, f), &mut pose);
        joints.extend(pose.pos.iter().flatten());
        push_end_sites(&clip.skeleton, &pose, &mut sites);
    }
    (joints, sites)
}

/// Forward kinematics of some joints only: those listed as wanted, and the
/// first End Site of those listed as wanted with their site, frame by frame
/// with one scratch pose. A joint that nothing wanted descends from is
/// skipped, and so is the rotation of a joint whose rotation nothing reads
/// (a leaf whose site is not wanted): a rig with fingers and face joints
/// (Mixamo's 65, iClone's) poses little more than its canonical joints,
/// and no `(frames, joints * 3)` array of every joint is ever held. The
/// positions are those of `all_positions`, bit for bit (the same
/// arithmetic in the same order on the joints it poses).
pub struct PartialPoser {
    rig: Rig,
    /// Per joint: its position is read (itself or a descendant wanted).
    position: Vec<bool>,
    /// Per joint: its world rotation is read (a wanted child or site).
    rotation: Vec<bool>,
    /// Per joint, its first End Site's offset, when that site is wanted.
    site: Vec<Option<[f64; 3]>>,
    pose: Pose,
}

impl PartialPoser {
    /// For `skeleton`, posing the joints of `joints` and the first End Site
    /// of each joint in `sites` (a joint without End Sites has none).
    /// Indices past the skeleton are ignored.
    pub fn new(skeleton: &Skeleton, joints: &[usize], sites: &[usize]) -> PartialPoser {
        let rig = Rig::new(skeleton);
        let n = rig.joints.len();
        let mut position = vec![false; n];
        let mut rotation = vec![false; n];
        let mut site = vec![None; n];
        for &j in sites {
            if let Some(offset) = skeleton.joints.get(j).and_then(|x| x.end_sites.first()) {
                site[j] = Some(*offset);
                rotation[j] = true;
            }
        }
        // Wanted joints and the owners of wanted sites, then their
        // ancestors: a joint's parent precedes it (`RigJoint::parent`), so
        // one pass from the last joint to the first closes the set.
        for &j in joints.iter().chain(sites) {
            if let Some(p) = position.get_mut(j) {
                *p = true;
            }
        }
        for i in (0..n).rev() {
            if position[i]
                && let Some(p) = rig.joints[i].parent
            {
                position[p] = true;
                rotation[p] = true;
            }
        }
        PartialPoser {
            pose: Pose::new(n),
            rig,
            position,
            rotation,
            site,
        }
    }

    /// Poses frame `f` of `clip` (the clip of the skeleton given to `new`).
    pub fn pose(&mut self, clip: &Clip, f: usize) {
        let frame = frame_values(clip, f);
        self.rig
            .pose_some(frame, &mut self.pose, &self.position, &self.rotation);
    }

    /// Joint `j`'s world position in the last posed frame; meaningful for
    /// the joints `new` was given (and their ancestors).
    pub fn position(&self, j: usize) -> [f64; 3] {
        self.pose.pos.get(j).copied().unwrap_or([0.0; 3])
    }

    /// The world position of joint `j`'s first End Site in the last posed
    /// frame, when `new` was given it and it has one.
    pub fn site(&self, j: usize) -> Option<[f64; 3]> {
        let offset = (*self.site.get(j)?)?;
        Some(site_position(&self.pose.rot[j], self.pose.pos[j], offset))
    }
}

/// The joint whose position and heading `positions_in_root_frame` measures
/// from: the first joint, going down from the first ROOT through joints with
/// a single child joint, that has two or more child joints (the pelvis). The
/// Bandai rig's ROOT `joint_Root` is a motionless placeholder above `Hips`,
/// which carries the motion; CMU-style rigs branch at the ROOT itself. When
/// the chain never branches, the ROOT. 0 for a skeleton without joints.
pub fn body_root(skeleton: &Skeleton) -> usize {
    let joints = &skeleton.joints;
    let Some(root) = joints.iter().position(|j| j.parent.is_none()) else {
        return 0;
    };
    // (child count, first child) per joint.
    let mut children = vec![(0usize, 0usize); joints.len()];
    for (i, j) in joints.iter().enumerate() {
        if let Some(c) = j.parent.and_then(|p| children.get_mut(p)) {
            if c.0 == 0 {
                c.1 = i;
            }
            c.0 += 1;
        }
    }
    let mut at = root;
    // Each step goes to a later joint (parents precede children), so this
    // ends within joints.len() steps.
    for _ in 0..joints.len() {
        match children.get(at) {
            Some(&(1, child)) if child > at => at = child,
            Some(&(n, _)) if n >= 2 => return at,
            _ => return root,
        }
    }
    root
}

/// The heading of the body root in every frame: its world rotation's twist
/// about the vertical Y axis, in radians in (-pi, pi].
pub fn headings(clip: &Clip) -> Vec<f64> {
    let rig = Rig::new(&clip.skeleton);
    let r = body_root(&clip.skeleton);
    let mut pose = Pose::new(rig.joints.len());
    (0..clip.frames)
        .map(|f| {
            rig.pose(frame_values(clip, f), &mut pose);
            pose.rot.get(r).map_or(0.0, yaw)
        })
        .collect()
}

/// Joint positions relative to the body root (`body_root`), with the body
/// root's heading removed, in every frame: row-major `(frames, joints * 3)`.
///
/// The heading is the twist about world Y of the body root's world rotation
/// (swing-twist decomposition), so turning the whole performance about the
/// vertical axis, or moving it, leaves the result unchanged, while tilting
/// the pelvis does not. It needs no choice of a "forward" bone axis, which
/// differs between rigs. Y is BVH's up axis; a Z-up file (the iClone rig)
/// gets a well-defined but not a heading-free result.
///
/// One FK pass per frame with a reused scratch pose: about 30 multiply-adds
/// per joint and three `sin_cos`, so the 55,617 Bandai frames take a few
/// tens of milliseconds.
pub fn positions_in_root_frame(clip: &Clip) -> Vec<f64> {
    let rig = Rig::new(&clip.skeleton);
    let n = rig.joints.len();
    let r = body_root(&clip.skeleton);
    let mut pose = Pose::new(n);
    let mut out = Vec::with_capacity(clip.frames.saturating_mul(n * 3));
    for f in 0..clip.frames {
        rig.pose(frame_values(clip, f), &mut pose);
        let (Some(rot), Some(&origin)) = (pose.rot.get(r), pose.pos.get(r)) else {
            continue;
        };
        let (s, c) = yaw(rot).sin_cos();
        for p in &pose.pos {
            let d = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
            // Ry(-heading) * d, written out.
            out.extend([c * d[0] - s * d[2], d[1], s * d[0] + c * d[2]]);
        }
    }
    out
}

/// The twist angle about Y of rotation `m`: for its quaternion (w, x, y, z)
/// that is `2 atan2(y, w)`, and `m02 - m20 = 4wy`, `1 + trace = 4w^2`.
/// At the singular case (a half turn about a horizontal axis) atan2(0, 0)
/// gives 0 rather than failing.
fn yaw(m: &Mat) -> f64 {
    2.0 * (m[0][2] - m[2][0]).atan2(1.0 + m[0][0] + m[1][1] + m[2][2])
}

/// The values of frame `f`, or an empty slice for a frame past the motion
/// (only a hand-built, inconsistent clip has one; its channels then read 0).
fn frame_values(clip: &Clip, f: usize) -> &[f32] {
    let width = clip.skeleton.channel_count;
    let start = f.saturating_mul(width);
    clip.motion
        .get(start..start.saturating_add(width))
        .unwrap_or_default()
}

fn push_end_sites(skeleton: &Skeleton, pose: &Pose, out: &mut Vec<f64>) {
    for (j, joint) in skeleton.joints.iter().enumerate() {
        let (Some(rot), Some(&base)) = (pose.rot.get(j), pose.pos.get(j)) else {
            continue;
        };
        for &site in &joint.end_sites {
            out.extend(site_position(rot, base, site));
        }
    }
}

/// The world position of an End Site at `offset` from a joint at `base`
/// with world rotation `rot`.
fn site_position(rot: &Mat, base: [f64; 3], offset: [f64; 3]) -> [f64; 3] {
    let d = mul_vec(rot, offset);
    [base[0] + d[0], base[1] + d[1], base[2] + d[2]]
}

/// The skeleton's channel layout resolved once, so the per-frame loop only
/// reads values and multiplies.
struct Rig {
    joints: Vec<RigJoint>,
}

struct RigJoint {
    /// Only a parent that precedes the joint (a parsed skeleton guarantees
    /// it); anything else is treated as a ROOT rather than read out of order.
    parent: Option<usize>,
    offset: [f64; 3],
    /// Frame column of the X, Y, Z position channel, where present.
    position: [Option<usize>; 3],
    /// (axis, frame column) of each rotation channel, in file order.
    rotations: Vec<(usize, usize)>,
}

impl Rig {
    fn new(skeleton: &Skeleton) -> Self {
        let joints = skeleton
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| {
                let mut position = [None; 3];
                let mut rotations = Vec::with_capacity(3);
                for (k, ch) in j.channels.iter().enumerate() {
                    let column = j.channel_start.saturating_add(k);
                    if ch.is_rotation() {
                        rotations.push((ch.axis(), column));
                    } else if let Some(slot) = position.get_mut(ch.axis()) {
                        *slot = Some(column);
                    }
                }
                RigJoint {
                    parent: j.parent.filter(|&p| p < i),
                    offset: j.offset,
                    position,
                    rotations,
                }
            })
            .collect();
        Self { joints }
    }

    /// World rotation and position of every joint for one frame's values.
    fn pose(&self, frame: &[f32], pose: &mut Pose) {
        let value = |column: usize| f64::from(frame.get(column).copied().unwrap_or(0.0));
        for (i, j) in self.joints.iter().enumerate() {
            Self::pose_joint(j, i, pose, value, true);
        }
    }

    /// `pose` for the joints whose `position` is set, their rotations only
    /// where `rotation` is set (both per joint; a parent of a posed joint
    /// has both). The others keep what they held.
    fn pose_some(&self, frame: &[f32], pose: &mut Pose, position: &[bool], rotation: &[bool]) {
        let value = |column: usize| f64::from(frame.get(column).copied().unwrap_or(0.0));
        for (i, j) in self.joints.iter().enumerate() {
            if position[i] {
                Self::pose_joint(j, i, pose, value, rotation[i]);
            }
        }
    }

    /// Joint `i`'s world position, and its world rotation when `rotate`,
    /// from its parent's (already posed).
    #[inline(always)]
    fn pose_joint(
        j: &RigJoint,
        i: usize,
        pose: &mut Pose,
        value: impl Fn(usize) -> f64,
        rotate: bool,
    ) {
        // `parent < i` (see RigJoint), so its entry is already this frame's.
        let (parent_rot, parent_pos) = match j.parent {
            Some(p) => (pose.rot[p], pose.pos[p]),
            None => (IDENTITY, [0.0; 3]),
        };
        let mut t = j.offset;
        for (axis, column) in j.position.iter().enumerate() {
            if let Some(c) = column {
                t[axis] = value(*c);
            }
        }
        let d = mul_vec(&parent_rot, t);
        pose.pos[i] = [
            parent_pos[0] + d[0],
            parent_pos[1] + d[1],
            parent_pos[2] + d[2],
        ];
        if !rotate {
            return;
        }
        let mut r = parent_rot;
        for &(axis, column) in &j.rotations {
            rotate_columns(&mut r, axis, value(column).to_radians());
        }
        pose.rot[i] = r;
    }
}

/// Scratch world transforms, one per joint.
struct Pose {
    rot: Vec<Mat>,
    pos: Vec<[f64; 3]>,
}

impl Pose {
    fn new(n: usize) -> Self {
        Self {
            rot: vec![IDENTITY; n],
            pos: vec![[0.0; 3]; n],
        }
    }
}

fn mul_vec(m: &Mat, v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// `m = m * R_axis(angle)`: right-multiplying by an elementary rotation
/// mixes two columns, `b = axis + 1` and `d = axis + 2` (mod 3):
/// `col_b' = c col_b + s col_d`, `col_d' = c col_d - s col_b`.
fn rotate_columns(m: &mut Mat, axis: usize, angle: f64) {
    let (s, c) = angle.sin_cos();
    let (b, d) = ((axis + 1) % 3, (axis + 2) % 3);
    for row in m.iter_mut() {
        let (xb, xd) = (row[b], row[d]);
        row[b] = c * xb + s * xd;
        row[d] = c * xd - s * xb;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    #[test]
    fn rotating_columns_matches_the_elementary_matrices() {
        let v = [1.0, 2.0, 3.0];
        let mut rx = IDENTITY;
        rotate_columns(&mut rx, 0, std::f64::consts::FRAC_PI_2);
        assert!(close(mul_vec(&rx, v), [1.0, -3.0, 2.0]));
        let mut ry = IDENTITY;
        rotate_columns(&mut ry, 1, std::f64::consts::FRAC_PI_2);
        assert!(close(mul_vec(&ry, v), [3.0, 2.0, -1.0]));
        let mut rz = IDENTITY;
        rotate_columns(&mut rz, 2, std::f64::consts::FRAC_PI_2);
        assert!(close(mul_vec(&rz, v), [-2.0, 1.0, 3.0]));
    }

    fn mat_mul(a: &Mat, b: &Mat) -> Mat {
        let mut out = [[0.0; 3]; 3];
        for (r, row) in out.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = (0..3).map(|k| a[r][k] * b[k][c]).sum();
            }
        }
        out
    }

    #[test]
    fn turning_any_pose_about_world_y_adds_the_turn_to_its_yaw() {
        let mut tilted = IDENTITY;
        rotate_columns(&mut tilted, 2, 0.7);
        rotate_columns(&mut tilted, 0, 0.3);
        rotate_columns(&mut tilted, 1, 0.2);
        let base = yaw(&tilted);
        for deg in [-170.0_f64, -90.0, -10.0, 0.0, 35.0, 120.0, 179.0] {
            let mut turn = IDENTITY;
            rotate_columns(&mut turn, 1, deg.to_radians());
            assert!((yaw(&turn) - deg.to_radians()).abs() < 1e-12, "{deg}");
            let turned = mat_mul(&turn, &tilted);
            let diff = yaw(&turned) - base - deg.to_radians();
            let wrapped = (diff + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(wrapped.abs() < 1e-12, "{deg}: {diff}");
        }
    }
}
