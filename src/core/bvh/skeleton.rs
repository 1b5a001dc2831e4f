//! Skeleton identity: a fingerprint that says whether two clips' pose vectors
//! are comparable (same joint names, hierarchy and channel layout), and the
//! first difference when they are not, for error messages.
//!
//! Offsets (bone lengths) and End Sites are deliberately left out: different
//! actors captured on the same rig have different bone lengths but the same
//! channels, and they must share a collection. Owns no parsing.

use sha2::{Digest, Sha256};

use super::model::{Channel, Skeleton};

/// Why two skeletons are not the same rig, naming the first joint (in file
/// order) where they part.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkeletonDifference {
    pub joint: String,
    pub reason: String,
}

/// Bumped whenever the canonical encoding changes, so old fingerprints never
/// collide with new ones.
const ENCODING: &[u8] = b"motiondb-skeleton-v1\0";

impl Skeleton {
    /// Lower-case hex SHA-256 of a canonical encoding: the joint count, then
    /// per joint (file order) its name (length-prefixed), parent (index + 1,
    /// 0 for a ROOT) and channels (count, then one code per channel, in
    /// order). Length prefixes make the encoding unambiguous.
    pub fn fingerprint(&self) -> String {
        let mut h = Sha256::new();
        h.update(ENCODING);
        h.update(u64_bytes(self.joints.len()));
        for joint in &self.joints {
            h.update(u64_bytes(joint.name.len()));
            h.update(joint.name.as_bytes());
            h.update(u64_bytes(joint.parent.map_or(0, |p| p.saturating_add(1))));
            h.update(u64_bytes(joint.channels.len()));
            let codes: Vec<u8> = joint.channels.iter().map(|&c| channel_code(c)).collect();
            h.update(&codes);
        }
        hex::encode(h.finalize())
    }

    /// The first joint whose name, parent or channels differ from `other`'s,
    /// or the joint count when one skeleton is a prefix of the other; `None`
    /// when both have the same fingerprint.
    pub fn first_difference(&self, other: &Skeleton) -> Option<SkeletonDifference> {
        let parent_name = |s: &Skeleton, p: Option<usize>| match p.and_then(|i| s.joints.get(i)) {
            Some(j) => format!("{:?}", j.name),
            None => "none (a ROOT)".to_owned(),
        };
        for (a, b) in self.joints.iter().zip(&other.joints) {
            if a.name != b.name {
                return Some(SkeletonDifference {
                    joint: a.name.clone(),
                    reason: format!(
                        "joint name {:?} here, {:?} in the other skeleton",
                        a.name, b.name
                    ),
                });
            }
            if a.parent != b.parent {
                return Some(SkeletonDifference {
                    joint: a.name.clone(),
                    reason: format!(
                        "parent {} here, {} in the other skeleton",
                        parent_name(self, a.parent),
                        parent_name(other, b.parent)
                    ),
                });
            }
            if a.channels != b.channels {
                return Some(SkeletonDifference {
                    joint: a.name.clone(),
                    reason: format!(
                        "channels [{}] here, [{}] in the other skeleton",
                        channel_list(&a.channels),
                        channel_list(&b.channels)
                    ),
                });
            }
        }
        let (n, m) = (self.joints.len(), other.joints.len());
        if n != m {
            let first_extra = self.joints.get(m).or_else(|| other.joints.get(n));
            return Some(SkeletonDifference {
                joint: first_extra.map(|j| j.name.clone()).unwrap_or_default(),
                reason: format!("{n} joints here, {m} in the other skeleton"),
            });
        }
        None
    }
}

fn u64_bytes(n: usize) -> [u8; 8] {
    // usize is at most 64 bits on every supported target.
    u64::try_from(n).unwrap_or(u64::MAX).to_le_bytes()
}

/// Stable codes, independent of the enum's declaration order.
fn channel_code(c: Channel) -> u8 {
    match c {
        Channel::Xposition => 1,
        Channel::Yposition => 2,
        Channel::Zposition => 3,
        Channel::Xrotation => 4,
        Channel::Yrotation => 5,
        Channel::Zrotation => 6,
    }
}

fn channel_list(channels: &[Channel]) -> String {
    channels
        .iter()
        .map(|c| c.name())
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::super::model::Joint;
    use super::*;

    fn joint(name: &str, parent: Option<usize>, channels: Vec<Channel>, start: usize) -> Joint {
        Joint {
            name: name.into(),
            parent,
            offset: [1.0, 2.0, 3.0],
            channels,
            channel_start: start,
            end_sites: vec![],
        }
    }

    fn rig() -> Skeleton {
        use Channel::*;
        Skeleton {
            joints: vec![
                joint(
                    "Hips",
                    None,
                    vec![
                        Xposition, Yposition, Zposition, Zrotation, Xrotation, Yrotation,
                    ],
                    0,
                ),
                joint("Spine", Some(0), vec![Zrotation, Xrotation, Yrotation], 6),
            ],
            channel_count: 9,
        }
    }

    #[test]
    fn fingerprint_ignores_offsets_and_end_sites() {
        let a = rig();
        let mut b = rig();
        b.joints[1].offset = [9.0, 9.0, 9.0];
        b.joints[1].end_sites.push([0.0, 1.0, 0.0]);
        assert_eq!(a.fingerprint(), b.fingerprint());
        assert_eq!(a.first_difference(&b), None);
        assert_eq!(a.fingerprint().len(), 64);
    }

    #[test]
    fn a_changed_rotation_order_changes_the_fingerprint_and_is_named() {
        let a = rig();
        let mut b = rig();
        b.joints[1].channels = vec![Channel::Xrotation, Channel::Yrotation, Channel::Zrotation];
        assert_ne!(a.fingerprint(), b.fingerprint());
        let d = a.first_difference(&b).unwrap();
        assert_eq!(d.joint, "Spine");
        assert!(
            d.reason.contains("Zrotation Xrotation Yrotation"),
            "{}",
            d.reason
        );
    }

    #[test]
    fn a_renamed_or_reparented_joint_is_the_first_difference() {
        let a = rig();
        let mut b = rig();
        b.joints[1].name = "Chest".into();
        assert_eq!(a.first_difference(&b).unwrap().joint, "Spine");
        let mut c = rig();
        c.joints[1].parent = None;
        let d = a.first_difference(&c).unwrap();
        assert_eq!(d.joint, "Spine");
        assert!(d.reason.contains("parent"), "{}", d.reason);
        assert_ne!(a.fingerprint(), c.fingerprint());
    }

    #[test]
    fn an_extra_joint_is_reported_by_count() {
        let a = rig();
        let mut b = rig();
        b.joints.push(joint("Head", Some(1), vec![], 9));
        let d = a.first_difference(&b).unwrap();
        assert_eq!(d.joint, "Head");
        assert!(d.reason.contains("2 joints here, 3"), "{}", d.reason);
        assert_ne!(a.fingerprint(), b.fingerprint());
    }
}
