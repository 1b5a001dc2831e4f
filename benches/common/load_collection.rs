//! Requests to the load bench's collection (`load`), for `benches/load.rs`,
//! which stores it, and `benches/incremental.rs`, which runs on a folder it
//! stored.

use std::path::{Path, PathBuf};

/// The sample clips' files, in name order: the order the collection's
/// clips were uploaded in and the queries are sent in.
pub fn sample_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("bandai-sample")
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    files
}

pub async fn status(http: &reqwest::Client, base: &str) -> serde_json::Value {
    http.get(format!("{base}/collections/load/index"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

pub async fn delete(http: &reqwest::Client, base: &str, id: &str) {
    let r = http
        .delete(format!("{base}/collections/load/clips/{id}"))
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "delete {id}: {}", r.status());
}

/// Deletes the clips whose names start with `prefix`, so a kept data
/// folder holds the same collection for the next run; answers how many.
pub async fn delete_named(http: &reqwest::Client, base: &str, prefix: &str) -> usize {
    let mut deleted = 0;
    loop {
        let page: serde_json::Value = http
            .get(format!(
                "{base}/collections/load/clips?name={prefix}&limit=1000"
            ))
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap_or_default();
        let Some(clips) = page["clips"].as_array().filter(|c| !c.is_empty()) else {
            return deleted;
        };
        for c in clips {
            delete(http, base, c["id"].as_str().expect("a clip id")).await;
            deleted += 1;
        }
    }
}
