//! Incremental steps as a delta grows (a probe, not a test): builds the
//! scaling bench's `N`x collection (cached as `query_probe`'s), then
//! applies steps that each add one new take (two sample clips back to
//! back, as the incremental bench uploads) and remove one earlier clip,
//! and prints the time of `Delta::apply` and of encoding the whole delta
//! every `EVERY` steps, so a step's cost can be read against the delta's
//! size. `PROBE_CHECK=1` also checks, after every step, that what the
//! step kept derived is what a derivation from scratch gives.
//!
//! ```text
//! cargo run --release --example delta_probe -- 16 /tmp/probe-16x 400
//! ```

#[path = "../tests/support/data.rs"]
#[allow(dead_code)]
mod data;

#[path = "support/cached_index.rs"]
mod cached_index;

use std::path::Path;
use std::time::Instant;

use motiondb::core::index::Delta;

const EVERY: usize = 50;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let times: usize = args.get(1).and_then(|v| v.parse().ok()).unwrap_or(16);
    let cache = Path::new(args.get(2).map_or("/tmp/probe-cache", String::as_str)).to_owned();
    let steps: usize = args.get(3).and_then(|v| v.parse().ok()).unwrap_or(400);
    let sample = data::bandai_clips();
    let index = cached_index::cached_index(&sample, times, &cache);
    let frame_time = |_: usize| 1.0 / 30.0;
    // `PROBE_CHECK=1`: after every step, check what it kept derived
    // against a derivation from scratch (slow).
    let check = std::env::var_os("PROBE_CHECK").is_some();
    let mut delta = Delta::empty(&index);
    let mut applied = Vec::new();
    let t0 = Instant::now();
    for k in 0..steps {
        let (a, b) = (
            &sample[k * 7 % sample.len()],
            &sample[(k * 7 + 101) % sample.len()],
        );
        let mut take = a.clone();
        take.motion.extend_from_slice(&b.motion);
        take.frames = a.frames + b.frames;
        let removes = [k * 13 % index.clips()];
        let t = Instant::now();
        delta = delta
            .apply(&index, &[&take], &removes, &frame_time)
            .unwrap();
        applied.push(t.elapsed().as_secs_f64() * 1e3);
        if check {
            delta.check_derived(&index).unwrap();
        }
        if (k + 1) % EVERY == 0 {
            let t = Instant::now();
            let bytes = delta.to_bytes();
            let encode = t.elapsed().as_secs_f64() * 1e3;
            let window = &mut applied[k + 1 - EVERY..=k].to_vec();
            window.sort_by(f64::total_cmp);
            // FNV-1a of the whole delta: a change to the step that should
            // not change what it computes keeps this.
            let digest = bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
                (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3)
            });
            println!(
                "steps {:4}: delta {digest:016x}; apply p50 {:6.1} ms, max {:6.1} ms; whole delta {:5.1} MB encoded in {:5.1} ms; {:.0} s so far",
                k + 1,
                window[EVERY / 2],
                window[EVERY - 1],
                bytes.len() as f64 / 1e6,
                encode,
                t0.elapsed().as_secs_f64()
            );
        }
    }
}
