//! The pure core: BVH, features and every stage of the retrieval pipeline.
//! Nothing under this module performs IO, spawns tasks or touches sled;
//! everything is a function of its inputs (and an explicit seed).

pub mod bvh;
pub mod cluster;
pub mod codec;
pub mod embed;
pub mod eval;
pub mod features;
pub mod hmm;
pub mod index;
pub mod matrix;
pub mod nearest;
pub mod playback;
pub mod rig;
pub mod segments;
pub mod seqdist;
pub mod sets;
pub mod strings;
pub mod words;
