//! BVH: the data model, parser, writer, skeleton fingerprint and forward
//! kinematics. Pure: bytes in, values out; nothing here performs IO.

pub mod binary;
mod error;
pub mod fk;
mod model;
mod parse;
mod skeleton;
mod write;

pub use error::{Limit, ParseError, ParseErrorKind};
pub use fk::{
    PartialPoser, all_end_site_positions, all_positions, body_root, end_site_positions, headings,
    positions_in_root_frame, positions_of_frames, world_positions,
};
pub use model::{Channel, Clip, Joint, Skeleton};
pub use parse::{ParseLimits, parse};
pub use skeleton::SkeletonDifference;
pub use write::write;
