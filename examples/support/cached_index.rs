//! The probes' scaling-bench index, built once per cache folder.

use std::path::Path;
use std::time::Instant;

use motiondb::core::bvh::Clip;
use motiondb::core::index::{Index, IndexSettings, build};

use super::data;

/// The index of `sample` and `times - 1` noisy copies of it (the scaling
/// bench's collection), read from `cache` or built (with the settings of
/// `MOTIONDB_BENCH_SETTINGS` when set, like the index bench) and stored
/// there. Delete the cache after a change to the build or format.
pub fn cached_index(sample: &[Clip], times: usize, cache: &Path) -> Index {
    std::fs::create_dir_all(cache).unwrap();
    let index_file = cache.join(format!("index-{times}x.bin"));
    if let Ok(bytes) = std::fs::read(&index_file) {
        return Index::from_bytes(&bytes).unwrap();
    }
    let clips = data::noisy_copies(sample, times);
    let refs: Vec<&Clip> = clips.iter().collect();
    let settings = match std::env::var("MOTIONDB_BENCH_SETTINGS") {
        Ok(j) => IndexSettings::from_json(&serde_json::from_str(&j).unwrap()).unwrap(),
        Err(_) => IndexSettings::default(),
    };
    let settings = settings.check().unwrap();
    let t = Instant::now();
    let index = build(&refs, &settings, &|_, _| {}).unwrap();
    eprintln!("built in {:.1} s", t.elapsed().as_secs_f64());
    std::fs::write(&index_file, index.to_bytes()).unwrap();
    index
}
