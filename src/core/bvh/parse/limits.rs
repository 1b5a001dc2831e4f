//! What one file may declare: the bounds that keep a hostile file cheap.

/// Upper bounds on what one file may declare. Every limit is checked where
/// the file first declares the quantity, before anything is allocated for it.
/// Any value is valid (a zero limit simply rejects every file that needs one
/// of the thing), so there is no separate checked form.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseLimits {
    /// Nested `{` blocks (a ROOT's block is depth 1; End Sites count).
    pub max_depth: usize,
    /// ROOT and JOINT blocks in the hierarchy.
    pub max_joints: usize,
    /// Channels per frame, over all joints.
    pub max_channels: usize,
    /// Frames declared by `Frames:`.
    pub max_frames: usize,
    /// Frames x channels.
    pub max_values: usize,
    /// Bytes in one joint name.
    pub max_name_len: usize,
}

impl Default for ParseLimits {
    /// Generous for any real capture (the largest rigs have a few hundred
    /// joints; 200 M values is 800 MB of `f32`), small enough that a file
    /// cannot make the service allocate without bound.
    fn default() -> Self {
        Self {
            max_depth: 64,
            max_joints: 1024,
            max_channels: 6144,
            max_frames: 1_000_000,
            max_values: 200_000_000,
            max_name_len: 256,
        }
    }
}
