//! The skeleton as a tree with bone lengths (OFFSET norms), and the
//! structural mapping: limbs found from the tree's shape alone, sides from
//! side words or from the pose. Bone lengths do not depend on the pose, so
//! the limbs found do not either; only left/right (and, in `mod.rs`, the up
//! axis) read the pose.

use super::{Assignment, CanonicalJoint as C, JOINT_COUNT, Poses, SideSource, names};
use crate::core::bvh::Skeleton;

pub(crate) struct Tree<'a> {
    skeleton: &'a Skeleton,
    parent: Vec<Option<usize>>,
    children: Vec<Vec<usize>>,
    depth: Vec<usize>,
    /// |OFFSET| of each joint: the length of the bone from its parent.
    len: Vec<f64>,
    /// Bone length from the joint's root down to the joint.
    dist: Vec<f64>,
    /// The longest End Site of the joint (0 without one).
    site: Vec<f64>,
    /// Bones shorter than this are taken as zero: the joint sits at its
    /// parent's point (CMU's `LHipJoint`, iClone's twist bones).
    eps: f64,
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

impl<'a> Tree<'a> {
    pub fn new(skeleton: &'a Skeleton) -> Tree<'a> {
        let n = skeleton.joints.len();
        // Only a parent before the joint counts (the parser guarantees it).
        let parent: Vec<Option<usize>> = skeleton
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| j.parent.filter(|&p| p < i))
            .collect();
        let mut children = vec![Vec::new(); n];
        let mut depth = vec![0; n];
        let mut dist = vec![0.0; n];
        let len: Vec<f64> = skeleton.joints.iter().map(|j| norm(j.offset)).collect();
        for i in 0..n {
            if let Some(p) = parent[i] {
                children[p].push(i);
                depth[i] = depth[p] + 1;
                dist[i] = dist[p] + len[i];
            }
        }
        let site = skeleton
            .joints
            .iter()
            .map(|j| j.end_sites.iter().map(|&e| norm(e)).fold(0.0, f64::max))
            .collect();
        let longest = len.iter().copied().fold(0.0, f64::max);
        Tree {
            skeleton,
            parent,
            children,
            depth,
            len,
            dist,
            site,
            eps: 1e-3 * longest,
        }
    }

    pub fn name(&self, j: usize) -> &str {
        self.skeleton.joints.get(j).map_or("?", |j| j.name.as_str())
    }

    pub fn len(&self) -> usize {
        self.parent.len()
    }

    pub fn depth(&self, j: usize) -> usize {
        self.depth[j]
    }

    /// `a` is `b` or one of its ancestors.
    pub fn is_ancestor(&self, a: usize, b: usize) -> bool {
        let mut at = Some(b);
        while let Some(j) = at {
            if j == a {
                return true;
            }
            if self.depth[j] < self.depth[a] {
                return false;
            }
            at = self.parent[j];
        }
        false
    }

    pub fn is_strict_ancestor(&self, a: usize, b: usize) -> bool {
        a != b && self.is_ancestor(a, b)
    }

    /// The lowest common ancestor; `None` across two ROOTs.
    pub fn lca(&self, a: usize, b: usize) -> Option<usize> {
        let (mut a, mut b) = (a, b);
        while self.depth[a] > self.depth[b] {
            a = self.parent[a]?;
        }
        while self.depth[b] > self.depth[a] {
            b = self.parent[b]?;
        }
        while a != b {
            a = self.parent[a]?;
            b = self.parent[b]?;
        }
        Some(a)
    }

    /// The joints from `a` down to `b`, both included; empty when `a` is not
    /// an ancestor of `b`.
    pub fn path(&self, a: usize, b: usize) -> Vec<usize> {
        if !self.is_ancestor(a, b) {
            return Vec::new();
        }
        let mut out = vec![b];
        let mut at = b;
        while at != a {
            match self.parent[at] {
                Some(p) => {
                    out.push(p);
                    at = p;
                }
                None => return Vec::new(),
            }
        }
        out.reverse();
        out
    }

    /// Bone length along the tree between `a` and `b`.
    pub fn path_length(&self, a: usize, b: usize) -> f64 {
        match self.lca(a, b) {
            Some(l) => self.dist[a] + self.dist[b] - 2.0 * self.dist[l],
            None => f64::NAN,
        }
    }

    /// `j` lies at the point of its ancestor `a`: every bone between is
    /// shorter than `eps`.
    pub fn same_point(&self, a: usize, j: usize) -> bool {
        let path = self.path(a, j);
        !path.is_empty() && path.iter().skip(1).all(|&k| self.len[k] < self.eps)
    }

    /// The distinct points along the path from `a` down to `b`: (first joint
    /// at the point, bone length from `a`). The first point is `a`'s.
    fn points(&self, a: usize, b: usize) -> Vec<(usize, f64)> {
        let mut out: Vec<(usize, f64)> = Vec::new();
        for (i, &j) in self.path(a, b).iter().enumerate() {
            if i == 0 || self.len[j] >= self.eps {
                out.push((j, self.dist[j] - self.dist[a]));
            }
        }
        out
    }

    /// The spine: of the points strictly between the pelvis' and the
    /// chest's, the one nearest half-way along the bones.
    pub fn spine_between(&self, pelvis: usize, chest: usize) -> Option<usize> {
        let pts = self.points(pelvis, chest);
        if pts.len() < 3 {
            return None;
        }
        let half = pts[pts.len() - 1].1 / 2.0;
        pts[1..pts.len() - 1]
            .iter()
            .min_by(|x, y| (x.1 - half).abs().total_cmp(&(y.1 - half).abs()))
            .map(|p| p.0)
    }

    /// The neck: the first point past the chest's on the way to the head,
    /// when it is not the head's own point.
    pub fn first_point_after(&self, chest: usize, head: usize) -> Option<usize> {
        let pts = self.points(chest, head);
        (pts.len() >= 3).then(|| pts[1].0)
    }

    fn leaves(&self) -> Vec<usize> {
        (0..self.len())
            .filter(|&j| self.children[j].is_empty())
            .collect()
    }

    /// Bone length from the root to the farthest point of leaf `j` (its End
    /// Site when it has one).
    fn leaf_reach(&self, j: usize) -> f64 {
        self.dist[j] + self.site[j]
    }
}

/// The structural mapping of the limbs and head, and where the sides came
/// from. An `Err` says what the tree lacks.
pub(crate) fn assign(
    skeleton: &Skeleton,
    tree: &Tree,
    poses: &Poses,
) -> Result<(Assignment, SideSource), String> {
    let ends = limb_ends(tree)?;
    let (chest, head_leaf, arm_leaves, leg_leaves, legs_at) = split_ends(tree, &ends)?;

    let leg = |leaf: usize| -> Result<[Option<usize>; 4], String> {
        let (k, pts) = longest_pair(tree, legs_at, leaf)
            .ok_or_else(|| format!("the leg ending at {} is too short", tree.name(leaf)))?;
        Ok([
            Some(pts[k]),
            Some(pts[k + 1]),
            Some(pts[k + 2]),
            pts.get(k + 3).copied(),
        ])
    };
    let arm = |leaf: usize| -> Result<[Option<usize>; 4], String> {
        let (k, pts) = longest_pair(tree, chest, leaf)
            .ok_or_else(|| format!("the arm ending at {} is too short", tree.name(leaf)))?;
        let clavicle = (k >= 2).then(|| pts[k - 1]);
        Ok([clavicle, Some(pts[k]), Some(pts[k + 1]), Some(pts[k + 2])])
    };
    let legs = [leg(leg_leaves[0])?, leg(leg_leaves[1])?];
    let arms = [arm(arm_leaves[0])?, arm(arm_leaves[1])?];
    let head = head_of(tree, chest, head_leaf);

    // Which leg, which arm is left.
    let hint = |chain: &[Option<usize>; 4]| -> i32 {
        chain
            .iter()
            .flatten()
            .map(|&j| names::side_hint(&skeleton.joints[j].name))
            .sum()
    };
    let (legs_swap, arms_swap, sides) = {
        let (l0, l1) = (hint(&legs[0]), hint(&legs[1]));
        let (a0, a1) = (hint(&arms[0]), hint(&arms[1]));
        let by_names = |h0: i32, h1: i32| (h0 != h1).then_some(h0 < h1);
        match (by_names(l0, l1), by_names(a0, a1)) {
            (Some(ls), Some(asw)) => (ls, asw, SideSource::Names),
            _ => match pose_sides(poses, &legs, &arms, head) {
                Some((ls, asw)) => (ls, asw, SideSource::Pose),
                None => (false, false, SideSource::Guess),
            },
        }
    };
    let (left_leg, right_leg) = if legs_swap {
        (legs[1], legs[0])
    } else {
        (legs[0], legs[1])
    };
    let (left_arm, right_arm) = if arms_swap {
        (arms[1], arms[0])
    } else {
        (arms[0], arms[1])
    };

    let mut a: Assignment = [None; JOINT_COUNT];
    let put = |a: &mut Assignment, cs: [C; 4], js: [Option<usize>; 4]| {
        for (c, j) in cs.into_iter().zip(js) {
            a[c.index()] = j;
        }
    };
    put(
        &mut a,
        [C::LeftHip, C::LeftKnee, C::LeftAnkle, C::LeftToe],
        left_leg,
    );
    put(
        &mut a,
        [C::RightHip, C::RightKnee, C::RightAnkle, C::RightToe],
        right_leg,
    );
    put(
        &mut a,
        [
            C::LeftClavicle,
            C::LeftUpperArm,
            C::LeftForearm,
            C::LeftHand,
        ],
        left_arm,
    );
    put(
        &mut a,
        [
            C::RightClavicle,
            C::RightUpperArm,
            C::RightForearm,
            C::RightHand,
        ],
        right_arm,
    );
    a[C::Head.index()] = Some(head);
    Ok((a, sides))
}

/// Five leaves by farthest-point sampling along the bones: first the leaf
/// farthest from the root, then each time the leaf farthest from the tree
/// spanned so far. A body's hands, feet and head come out before any finger,
/// toe or twist bone: those branch off close to a limb end already taken.
fn limb_ends(tree: &Tree) -> Result<Vec<usize>, String> {
    let leaves = tree.leaves();
    let mut on_tree = vec![false; tree.len()];
    let mut ends: Vec<usize> = Vec::new();
    let min_gap = tree.eps * 10.0;
    for _ in 0..5 {
        let mut best: Option<(f64, usize)> = None;
        for &leaf in &leaves {
            if ends.contains(&leaf) {
                continue;
            }
            // Deepest spanned ancestor; the whole reach on the first round.
            let mut at = Some(leaf);
            let mut attach = None;
            while let Some(j) = at {
                if on_tree[j] {
                    attach = Some(j);
                    break;
                }
                at = tree.parent[j];
            }
            let gap = match (ends.is_empty(), attach) {
                (true, _) => tree.leaf_reach(leaf),
                (false, Some(a)) => tree.leaf_reach(leaf) - tree.dist[a],
                (false, None) => continue,
            };
            if best.is_none_or(|(g, _)| gap > g) {
                best = Some((gap, leaf));
            }
        }
        match best {
            Some((gap, leaf)) if gap > min_gap || ends.is_empty() => {
                ends.push(leaf);
                let mut at = Some(leaf);
                while let Some(j) = at {
                    on_tree[j] = true;
                    at = tree.parent[j];
                }
            }
            _ => break,
        }
    }
    if ends.len() < 5 {
        return Err(format!(
            "found {} limb end{} ({}); a body has five (two hands, two feet, the head)",
            ends.len(),
            if ends.len() == 1 { "" } else { "s" },
            ends.iter()
                .map(|&j| tree.name(j))
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    Ok(ends)
}

/// Splits five limb ends into arms + head (the three that meet at one
/// joint, the chest, which is not above where the other two meet) and legs.
/// Returns (chest, head leaf, arm leaves, leg leaves, where the legs meet).
#[allow(clippy::type_complexity)]
fn split_ends(
    tree: &Tree,
    ends: &[usize],
) -> Result<(usize, usize, [usize; 2], [usize; 2], usize), String> {
    for x in 0..5 {
        for y in x + 1..5 {
            for z in y + 1..5 {
                let (a, b, c) = (ends[x], ends[y], ends[z]);
                let Some(meet) = tree.lca(a, b) else { continue };
                if tree.lca(a, c) != Some(meet) || tree.lca(b, c) != Some(meet) {
                    continue;
                }
                let rest: Vec<usize> = (0..5)
                    .filter(|i| ![x, y, z].contains(i))
                    .map(|i| ends[i])
                    .collect();
                let Some(legs_at) = tree.lca(rest[0], rest[1]) else {
                    continue;
                };
                if legs_at == meet || tree.is_ancestor(meet, legs_at) {
                    continue;
                }
                // The head: the shortest of the three from the chest.
                let mut three = [a, b, c];
                three.sort_by(|&p, &q| {
                    let (dp, dq) = (tree.leaf_reach(p), tree.leaf_reach(q));
                    dp.total_cmp(&dq).then(p.cmp(&q))
                });
                let head = three[0];
                let mut arms = [three[1], three[2]];
                arms.sort_unstable();
                let mut legs = [rest[0], rest[1]];
                legs.sort_unstable();
                return Ok((meet, head, arms, legs, legs_at));
            }
        }
    }
    Err(format!(
        "the limb ends {} do not meet as two legs, two arms and a head",
        ends.iter()
            .map(|&j| tree.name(j))
            .collect::<Vec<_>>()
            .join(", ")
    ))
}

/// Along the limb from `from` (excluded) to `leaf`, the two consecutive
/// bones with the largest total length: the thigh and shin, or the upper arm
/// and forearm. Returns the index `k` of the point where the first of them
/// starts and the points (first joint at each distinct point; point 0 is
/// `from`'s). `k >= 1`: two limbs never start at the same joint.
fn longest_pair(tree: &Tree, from: usize, leaf: usize) -> Option<(usize, Vec<usize>)> {
    let pts = tree.points(from, leaf);
    if pts.len() < 4 {
        return None;
    }
    let seg = |i: usize| pts[i + 1].1 - pts[i].1;
    let k = (1..pts.len() - 2).max_by(|&i, &j| {
        (seg(i) + seg(i + 1))
            .total_cmp(&(seg(j) + seg(j + 1)))
            // On a tie, the joint nearer the body.
            .then(j.cmp(&i))
    })?;
    Some((k, pts.into_iter().map(|p| p.0).collect()))
}

/// The head: where the head chain's branches (eyes, jaw, a head-top joint)
/// part, moved up to the first joint at that point.
fn head_of(tree: &Tree, chest: usize, head_leaf: usize) -> usize {
    let path = tree.path(chest, head_leaf);
    let Some(&branch) = path.get(1) else {
        return head_leaf;
    };
    let mut leaves = Vec::new();
    let mut stack = vec![branch];
    while let Some(j) = stack.pop() {
        if tree.children[j].is_empty() {
            leaves.push(j);
        }
        stack.extend(&tree.children[j]);
    }
    let mut head = leaves
        .iter()
        .try_fold(head_leaf, |acc, &l| tree.lca(acc, l))
        .unwrap_or(head_leaf);
    while head != branch && tree.len[head] < tree.eps {
        match tree.parent[head] {
            Some(p) => head = p,
            None => break,
        }
    }
    head
}

/// Sides from the pose: per frame, forward is the mean direction from the
/// ankles to the toes (the ankle's End Site when the leg has no toe; none
/// when that runs along the shin, and then the direction the knees bend)
/// with the up component removed, left is `up x forward`. Returns whether to swap
/// the legs and the arms, or `None` when the pose does not tell.
fn pose_sides(
    poses: &Poses,
    legs: &[[Option<usize>; 4]; 2],
    arms: &[[Option<usize>; 4]; 2],
    head: usize,
) -> Option<(bool, bool)> {
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let (h0, h1) = (legs[0][0]?, legs[1][0]?);
    let (ank0, ank1) = (legs[0][2]?, legs[1][2]?);
    let (u0, u1) = (arms[0][1]?, arms[1][1]?);
    let mut leg_score = 0.0;
    let mut arm_score = 0.0;
    let mut scale = 0.0;
    for (p, tips) in poses.frames.iter().zip(&poses.tips) {
        let feet_mid = [
            0.5 * (p[ank0][0] + p[ank1][0]),
            0.5 * (p[ank0][1] + p[ank1][1]),
            0.5 * (p[ank0][2] + p[ank1][2]),
        ];
        let up_v = sub(p[head], feet_mid);
        let up_n = dot(up_v, up_v).sqrt();
        if up_n.is_nan() || up_n <= 0.0 {
            continue;
        }
        let up = [up_v[0] / up_n, up_v[1] / up_n, up_v[2] / up_n];
        let mut fwd = [0.0; 3];
        let mut knees = [0.0; 3];
        for leg in legs {
            let (hip, knee, ankle) = (leg[0]?, leg[1]?, leg[2]?);
            let toe = match leg[3] {
                Some(t) => Some(p[t]),
                None => tips[ankle],
            };
            // A foot tip along the shin (an End Site pointing down, as in
            // bvhio) says nothing about facing.
            let shin = sub(p[ankle], p[knee]);
            if let Some(toe) = toe {
                let d = sub(toe, p[ankle]);
                let cos = dot(d, shin) / (dot(d, d) * dot(shin, shin)).sqrt();
                if cos.abs() < 0.8 {
                    for k in 0..3 {
                        fwd[k] += d[k];
                    }
                }
            }
            // Knees bend forward: the knee ahead of the hip-ankle line.
            for k in 0..3 {
                knees[k] += p[knee][k] - 0.5 * (p[hip][k] + p[ankle][k]);
            }
        }
        if dot(fwd, fwd) < 1e-12 * dot(shin_scale(p, legs), shin_scale(p, legs)) {
            fwd = knees;
        }
        let along = dot(fwd, up);
        for k in 0..3 {
            fwd[k] -= along * up[k];
        }
        let left = cross(up, fwd);
        let hips = sub(p[h0], p[h1]);
        leg_score += dot(hips, left);
        scale += dot(hips, hips).sqrt() * dot(left, left).sqrt();
        arm_score += dot(sub(p[u0], p[u1]), hips);
    }
    // Leg 0 is left when its hip lies towards `left`.
    if scale.is_nan() || scale <= 0.0 || leg_score.abs() < 0.05 * scale {
        return None;
    }
    let legs_swap = leg_score < 0.0;
    // Arm 0 is on the side of the leg that turned out left.
    let arm0_on_leg0_side = arm_score > 0.0;
    let arms_swap = arm0_on_leg0_side == legs_swap;
    if arm_score == 0.0 {
        return None;
    }
    Some((legs_swap, arms_swap))
}

/// A length to compare foot directions with: the first leg's shin.
fn shin_scale(p: &[[f64; 3]], legs: &[[Option<usize>; 4]; 2]) -> [f64; 3] {
    match (legs[0][1], legs[0][2]) {
        (Some(k), Some(a)) => [p[a][0] - p[k][0], p[a][1] - p[k][1], p[a][2] - p[k][2]],
        _ => [0.0; 3],
    }
}
