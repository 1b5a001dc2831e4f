//! The parsed form of a BVH clip. Built by the parser (tests also build
//! small clips by hand), so every value here has passed its checks: names
//! are unique, channel layouts add up, the motion holds exactly
//! `frames * channel_count` finite values.

use std::fmt;

/// One of the six BVH channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    Xposition,
    Yposition,
    Zposition,
    Xrotation,
    Yrotation,
    Zrotation,
}

impl Channel {
    pub const ALL: [Channel; 6] = [
        Channel::Xposition,
        Channel::Yposition,
        Channel::Zposition,
        Channel::Xrotation,
        Channel::Yrotation,
        Channel::Zrotation,
    ];

    /// The channel's name as BVH spells it.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Xposition => "Xposition",
            Channel::Yposition => "Yposition",
            Channel::Zposition => "Zposition",
            Channel::Xrotation => "Xrotation",
            Channel::Yrotation => "Yrotation",
            Channel::Zrotation => "Zrotation",
        }
    }

    /// Parses a channel name; BVH files in the wild use this exact casing,
    /// but some tools write lower case, so the match ignores ASCII case.
    pub fn from_name(s: &str) -> Option<Channel> {
        Channel::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(s))
    }

    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            Channel::Xrotation | Channel::Yrotation | Channel::Zrotation
        )
    }

    /// 0, 1, 2 for the X, Y, Z axis.
    pub fn axis(self) -> usize {
        match self {
            Channel::Xposition | Channel::Xrotation => 0,
            Channel::Yposition | Channel::Yrotation => 1,
            Channel::Zposition | Channel::Zrotation => 2,
        }
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A joint of the hierarchy (ROOT or JOINT). End Sites are not joints: they
/// carry no channels and are kept as `end_sites` of their parent.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    pub name: String,
    /// Index of the parent joint in `Skeleton::joints`; `None` for a ROOT.
    pub parent: Option<usize>,
    pub offset: [f64; 3],
    /// Channels in file order (the order defines the rotation order).
    pub channels: Vec<Channel>,
    /// Index of this joint's first channel within a frame's values.
    pub channel_start: usize,
    /// Offsets of this joint's End Site blocks (usually zero or one).
    pub end_sites: Vec<[f64; 3]>,
}

/// The hierarchy: joints in file (depth-first) order, so a parent always
/// comes before its children.
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    pub joints: Vec<Joint>,
    /// Total channels per frame (sum over joints).
    pub channel_count: usize,
}

/// A whole clip: hierarchy plus motion.
#[derive(Debug, Clone, PartialEq)]
pub struct Clip {
    pub skeleton: Skeleton,
    /// Seconds per frame, positive and finite.
    pub frame_time: f64,
    /// Row-major `(frames, skeleton.channel_count)` channel values, as in
    /// the file (degrees for rotations, file units for positions).
    pub motion: Vec<f32>,
    pub frames: usize,
}

impl Clip {
    /// Frames `from..to` as a clip of their own, `to` capped at the clip's
    /// end (empty when `from` is past it).
    pub fn range(&self, from: usize, to: usize) -> Clip {
        let c = self.skeleton.channel_count;
        let to = to.min(self.frames);
        let from = from.min(to);
        Clip {
            skeleton: self.skeleton.clone(),
            frame_time: self.frame_time,
            motion: self.motion[from * c..to * c].to_vec(),
            frames: to - from,
        }
    }

    /// The values of frame `i`, one per channel.
    pub fn frame(&self, i: usize) -> &[f32] {
        let c = self.skeleton.channel_count;
        &self.motion[i * c..(i + 1) * c]
    }

    pub fn duration_s(&self) -> f64 {
        self.frames as f64 * self.frame_time
    }

    /// A copy with uniform noise in `[-degrees, degrees)` added to every
    /// rotation channel of every frame: a distinct take of the same motion,
    /// for scaling benchmarks and tests (a library of copies where no two
    /// frames are equal).
    pub fn jittered(&self, rng: &mut impl rand::Rng, degrees: f32) -> Clip {
        let mut c = self.clone();
        let rot: Vec<bool> = c
            .skeleton
            .joints
            .iter()
            .flat_map(|j| j.channels.iter().map(|ch| ch.is_rotation()))
            .collect();
        if rot.is_empty() || degrees <= 0.0 {
            return c;
        }
        for (i, v) in c.motion.iter_mut().enumerate() {
            if rot[i % rot.len()] {
                *v += rng.gen_range(-degrees..degrees);
            }
        }
        c
    }
}
