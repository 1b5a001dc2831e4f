//! Whatever clip the parser accepts holds its invariants and comes back
//! equal through the writer: `parse(write(parse(bytes))) == parse(bytes)`.

#![no_main]

use libfuzzer_sys::fuzz_target;
use motiondb::core::bvh::{ParseLimits, parse, write};

fuzz_target!(|data: &[u8]| {
    let limits = ParseLimits::default();
    let Ok(clip) = parse(data, &limits) else { return };
    assert_eq!(clip.motion.len(), clip.frames * clip.skeleton.channel_count);
    assert!(clip.frame_time.is_finite() && clip.frame_time > 0.0);
    let text = write(&clip);
    match parse(text.as_bytes(), &limits) {
        Ok(again) => assert!(again == clip, "the rewritten clip differs:\n{text}"),
        Err(e) => panic!("the rewritten clip is rejected: {e}\n{text}"),
    }
});
