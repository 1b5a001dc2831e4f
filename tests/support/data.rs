//! The real BVH files of `../shared/data` (see its README).

use std::path::{Path, PathBuf};

/// `../shared/data/{sub}` next to the project; fails loudly when missing.
pub fn shared_data(sub: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(sub);
    assert!(
        p.is_dir(),
        "test data folder {} is missing: these tests need ../shared/data next to the project",
        p.display()
    );
    p
}

pub fn bandai(n: usize) -> Vec<(String, Vec<u8>)> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(shared_data("bandai-sample"))
        .expect("read bandai-sample")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    names.sort();
    names
        .into_iter()
        .take(n)
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).expect("read clip"),
            )
        })
        .collect()
}

pub fn corpus(name: &str) -> Vec<u8> {
    std::fs::read(shared_data("bvh-corpus").join(name)).expect("read corpus file")
}
