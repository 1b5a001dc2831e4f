//! motiondb: a motion-capture database that finds BVH clips by what they look like.
pub mod core;
