//! API tests against a real server on port 0 with a fresh data folder.
//! One binary of topic modules (zero-to-production's layout).

// A binary in a folder of its own finds its modules in that folder, so the
// helpers shared with other test binaries are named by path.
#[path = "../support/mod.rs"]
mod support;

mod helpers;

/// As in `motiondb serve`: builds report their peak heap (`peak_bytes`).
#[global_allocator]
static ALLOC: motiondb::service::allocator::Counting = motiondb::service::allocator::Counting;

mod auth;
mod client;
mod clips;
mod collections;
mod errors;
mod hostile;
mod incremental;
mod metrics;
mod openapi;
mod playback;
mod restart;
mod rigs;
mod search;
mod segments;
mod telemetry;
mod web;
