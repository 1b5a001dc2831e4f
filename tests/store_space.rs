//! Disk space: replaced index generations do not stay on disk. sled 0.34
//! never deletes the files it keeps for large values (`blobs/`), so the
//! store must keep index chunks below that size; this holds the folder to
//! a small multiple of one generation after many.

use motiondb::store::Store;

fn folder_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir)
        .expect("read data folder")
        .map(|e| {
            let e = e.expect("entry");
            let meta = e.metadata().expect("metadata");
            if meta.is_dir() {
                folder_bytes(&e.path())
            } else {
                meta.len()
            }
        })
        .sum()
}

#[tokio::test]
async fn forty_replaced_generations_leave_the_folder_near_the_size_of_one() {
    const GENERATION: usize = 4 << 20;
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path().join("data");
    let store = Store::open(&dir).expect("store opens");
    store
        .put_collection("space", None)
        .await
        .expect("collection");
    for g in 0..40u8 {
        let data = vec![g; GENERATION];
        let pointer = store
            .write_generation("space", 0, 0.0, data)
            .await
            .expect("write");
        assert!(pointer.is_some(), "generation {g} switched in");
    }
    let rec = store
        .collection("space")
        .expect("read")
        .expect("collection");
    assert_eq!(
        store
            .read_generation(&rec)
            .expect("read generation")
            .expect("current"),
        vec![39u8; GENERATION]
    );
    let bytes = folder_bytes(&dir);
    // With 1 MiB chunks the folder held 329 MiB here; with 64 KiB chunks
    // about 40: the current generation and log garbage that sled's segment
    // cleaner has not reclaimed yet.
    assert!(
        bytes < 80 << 20,
        "the data folder holds {} MiB after 40 generations of 4 MiB",
        bytes >> 20
    );
}
