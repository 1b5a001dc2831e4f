//! BVH: the data model, parser, writer, skeleton fingerprint and forward
//! kinematics.

mod model;

pub use model::{Channel, Clip, Joint, Skeleton};
