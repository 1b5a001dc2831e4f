//! Any bytes through the BVH parser with the service's default limits:
//! an error or a clip, never a panic, an abort or unbounded allocation.

#![no_main]

use libfuzzer_sys::fuzz_target;
use motiondb::core::bvh::{ParseLimits, parse};

fuzz_target!(|data: &[u8]| {
    let _ = parse(data, &ParseLimits::default());
});
