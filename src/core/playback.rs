//! What a player needs to draw a clip: the skeleton's joints, parents and
//! End Sites, and every joint's world position in the frames it shows.
//! Pure: a function of the clip and the frame rate asked for; the browser
//! only projects and draws what comes out of here.
//!
//! Resampling keeps real frames (every `stride`-th, the first included)
//! rather than interpolating: a blend of two poses' positions shortens
//! bones, and the players show the clip as recorded, only sparser.

use crate::core::bvh::{Clip, positions_of_frames};

/// The frame rates a client may ask for, in frames per second.
pub const MIN_FPS: u32 = 1;
pub const MAX_FPS: u32 = 240;
/// What a client gets when it does not say: enough for smooth motion on a
/// screen, and the Bandai clips' own rate, so they come unresampled.
pub const DEFAULT_FPS: u32 = 30;

/// A clip posed for playback.
#[derive(Debug, Clone, PartialEq)]
pub struct Playback {
    pub joints: Vec<String>,
    pub parents: Vec<Option<usize>>,
    /// The joint each End Site hangs from, End Sites in file order.
    pub end_site_parents: Vec<usize>,
    pub source_frames: usize,
    pub source_frame_time: f64,
    /// Every `stride`-th source frame is shown.
    pub stride: usize,
    /// Seconds between shown frames: `stride * source_frame_time`.
    pub frame_time: f64,
    /// `(frames, joints * 3)` world positions in the file's units and axes.
    pub positions: Vec<f32>,
    /// `(frames, end_sites * 3)`.
    pub end_sites: Vec<f32>,
}

impl Playback {
    pub fn frames(&self) -> usize {
        self.positions
            .len()
            .checked_div(self.joints.len() * 3)
            .unwrap_or(0)
    }
}

/// The smallest stride that brings a clip recorded every `frame_time`
/// seconds to at most `max_fps` frames per second. Frame times are written
/// rounded (`0.0333333` for 30 fps), so a rate within 0.1 % of the bound
/// counts as meeting it rather than halving the frames.
pub fn stride_for(frame_time: f64, max_fps: u32) -> usize {
    let source_fps = 1.0 / frame_time;
    let ratio = source_fps / f64::from(max_fps.max(1));
    // Float-to-integer `as` saturates: a stride beyond usize (a frame time
    // near 1e-300) becomes usize::MAX, which shows the first frame only.
    ((ratio - 1e-3).ceil() as usize).max(1)
}

/// Poses the frames of `clip` shown at no more than `max_fps`.
pub fn playback(clip: &Clip, max_fps: u32) -> Playback {
    let stride = stride_for(clip.frame_time, max_fps);
    let (positions, end_sites) = positions_of_frames(clip, (0..clip.frames).step_by(stride));
    let joints = &clip.skeleton.joints;
    Playback {
        joints: joints.iter().map(|j| j.name.clone()).collect(),
        parents: joints.iter().map(|j| j.parent).collect(),
        end_site_parents: joints
            .iter()
            .enumerate()
            .flat_map(|(i, j)| std::iter::repeat_n(i, j.end_sites.len()))
            .collect(),
        source_frames: clip.frames,
        source_frame_time: clip.frame_time,
        stride,
        frame_time: clip.frame_time * stride as f64,
        // f32 keeps about seven digits: a tenth of a millimetre on a body
        // measured in centimetres, at half the JSON of f64.
        positions: positions.into_iter().map(|v| v as f32).collect(),
        end_sites: end_sites.into_iter().map(|v| v as f32).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rounded_frame_time_at_the_bound_keeps_every_frame() {
        assert_eq!(stride_for(0.0333333, 30), 1);
        assert_eq!(stride_for(1.0 / 30.0, 30), 1);
        assert_eq!(stride_for(0.0333333, 15), 2);
        assert_eq!(stride_for(0.0333333, 29), 2);
        assert_eq!(stride_for(0.0083333, 30), 4);
        assert_eq!(stride_for(1.0 / 24.0, 30), 1);
        assert_eq!(stride_for(0.0417083750417, 1), 24);
    }

    #[test]
    fn absurd_frame_times_give_a_usable_stride() {
        assert_eq!(stride_for(1e-300, 1), usize::MAX);
        assert_eq!(stride_for(1e9, 240), 1);
    }
}
