//! Disk space: replaced index generations and deleted clips do not stay on
//! disk. sled 0.34 never deletes the files it keeps for large log messages
//! (`blobs/`), so the store keeps index chunks and clip chunks small; this
//! holds the folder to a small size after many generations, and after many
//! large clips uploaded and deleted.

use motiondb::core::bvh;
use motiondb::domain::{ClipId, CollectionName, Digest};
use motiondb::store::{Inserted, NewClip, Store};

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

/// What sled keeps in blob files: the files it never deletes.
fn blob_bytes(dir: &std::path::Path) -> u64 {
    let blobs = dir.join("blobs");
    if blobs.is_dir() {
        folder_bytes(&blobs)
    } else {
        0
    }
}

/// The collection every test here uses.
fn space() -> CollectionName {
    CollectionName::parse("space").expect("a valid name")
}

/// The bytes of collection `name`'s current full generation.
fn current_generation(store: &Store, name: &CollectionName) -> Vec<u8> {
    let rec = store.collection(name).expect("read").expect("collection");
    store
        .read_generation(&rec)
        .expect("read generation")
        .expect("current")
}

/// A store in a fresh temporary data folder (`data` inside the returned
/// directory) with one empty collection.
async fn store_with_collection(name: &CollectionName) -> (tempfile::TempDir, Store) {
    let tmp = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&tmp.path().join("data")).expect("store opens");
    store.put_collection(name, None).await.expect("collection");
    (tmp, store)
}

#[tokio::test]
async fn forty_replaced_generations_leave_the_folder_near_the_size_of_one() {
    const GENERATION: usize = 4 << 20;
    let (tmp, store) = store_with_collection(&space()).await;
    let dir = tmp.path().join("data");
    for g in 0..40u8 {
        let data = vec![g; GENERATION];
        let pointer = store
            .write_generation(&space(), 0, 0.0, data)
            .await
            .expect("write");
        assert!(pointer.is_some(), "generation {g} switched in");
    }
    assert_eq!(current_generation(&store, &space()), vec![39u8; GENERATION]);
    let bytes = folder_bytes(&dir);
    let blob_bytes = blob_bytes(&dir);
    println!(
        "40 generations of 4 MiB: data folder {} KiB, of which blobs/ {} KiB",
        bytes >> 10,
        blob_bytes >> 10
    );
    // With 1 MiB chunks the folder held 329 MiB here; with 64 KiB chunks
    // about 42, 24 of them in blob files (32 after 120 generations); with
    // 4 KiB chunks about 34 and no blob file: the current generation and
    // log garbage that sled's segment cleaner has not reclaimed yet.
    assert_eq!(
        blob_bytes, 0,
        "no index chunk, and no tree node holding them, is written as a blob"
    );
    assert!(
        bytes < 80 << 20,
        "the data folder holds {} MiB after 40 generations of 4 MiB",
        bytes >> 20
    );
}

#[tokio::test]
async fn forty_incremental_generations_on_one_base_leave_the_folder_near_the_size_of_one() {
    const GENERATION: usize = 4 << 20;
    let (tmp, store) = store_with_collection(&space()).await;
    let dir = tmp.path().join("data");
    let base = store
        .write_generation(&space(), 0, 0.0, vec![255u8; GENERATION])
        .await
        .expect("write")
        .expect("switched in");
    for g in 0..40u8 {
        let pointer = store
            .write_delta(&space(), base.generation, None, 0, 0.0, vec![g; GENERATION])
            .await
            .expect("write delta");
        assert!(pointer.is_some(), "delta {g} switched in");
    }
    // A delta on a base that is no longer current is not switched in, and
    // its chunks do not stay.
    let stale = store
        .write_delta(
            &space(),
            base.generation + 1000,
            None,
            0,
            0.0,
            vec![7u8; GENERATION],
        )
        .await
        .expect("write delta");
    assert!(stale.is_none());
    let rec = store
        .collection(&space())
        .expect("read")
        .expect("collection");
    assert_eq!(
        store
            .read_delta(&rec)
            .expect("read delta")
            .expect("current"),
        vec![vec![39u8; GENERATION]]
    );
    assert_eq!(
        current_generation(&store, &space()),
        vec![255u8; GENERATION]
    );
    let bytes = folder_bytes(&dir);
    println!(
        "a base and 41 incremental generations of 4 MiB: data folder {} KiB",
        bytes >> 10
    );
    assert!(
        bytes < 80 << 20,
        "the data folder holds {} MiB after 41 incremental generations of 4 MiB",
        bytes >> 20
    );
}

/// The `count` largest clips of the Bandai sample (each well above sled's
/// blob threshold), parsed and hashed the way an upload is.
fn largest_sample_clips(count: usize) -> Vec<NewClip> {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
    let mut files: Vec<(u64, std::path::PathBuf)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| {
            panic!(
                "the data folder {} is missing ({e}): this test needs the shared BVH data (see shared/data/README.md)",
                dir.display()
            )
        })
        .map(|e| {
            let path = e.expect("entry").path();
            (std::fs::metadata(&path).expect("metadata").len(), path)
        })
        .collect();
    files.sort();
    files
        .iter()
        .rev()
        .take(count)
        .map(|(_, path)| {
            let bytes = std::fs::read(path).expect("read clip");
            let clip =
                bvh::parse(&bytes, &bvh::ParseLimits::default()).expect("sample clip parses");
            NewClip {
                name: path
                    .file_name()
                    .expect("file name")
                    .to_string_lossy()
                    .into_owned(),
                sha256: Digest::of(&bytes),
                bytes: bytes.into(),
                clip,
                unmapped: None,
            }
        })
        .collect()
}

fn copies(clips: &[NewClip]) -> Vec<NewClip> {
    clips
        .iter()
        .map(|c| NewClip {
            name: c.name.clone(),
            bytes: c.bytes.clone(),
            clip: c.clip.clone(),
            sha256: c.sha256,
            unmapped: c.unmapped.clone(),
        })
        .collect()
}

#[tokio::test]
async fn large_clips_uploaded_and_deleted_many_times_leave_the_folder_near_the_size_of_one_round() {
    const ROUNDS: usize = 30;
    let clips = largest_sample_clips(8);
    let round_bytes: u64 = clips.iter().map(|c| c.bytes.len() as u64).sum();
    assert!(
        clips.iter().all(|c| c.bytes.len() > 128 << 10),
        "every clip is above sled's blob threshold"
    );
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path().join("data");
    let store = Store::open(&dir).expect("store opens");
    for round in 0..ROUNDS {
        let inserted = store
            .insert_clips(&space(), copies(&clips))
            .await
            .expect("insert");
        let ids: Vec<ClipId> = inserted
            .iter()
            .map(|i| match i {
                Inserted::Created(m) => m.id,
                Inserted::Existing(m) => panic!("round {round}: clip {} was still stored", m.name),
            })
            .collect();
        let rec = store
            .collection(&space())
            .expect("read")
            .expect("collection");
        for (id, clip) in ids.iter().zip(&clips) {
            let stored = store
                .clip_bvh(&rec, *id)
                .expect("read bvh")
                .expect("stored");
            assert!(
                stored[..] == clip.bytes[..],
                "round {round}: clip {id} reads back"
            );
        }
        // Half of the rounds delete clip by clip, half the whole collection.
        if round % 2 == 0 {
            for id in ids {
                assert!(store.delete_clip(&space(), id).await.expect("delete clip"));
            }
        } else {
            assert!(
                store
                    .delete_collection(&space())
                    .await
                    .expect("delete collection")
            );
        }
    }
    store.flush_now().expect("flush");
    let bytes = folder_bytes(&dir);
    let blob_bytes = blob_bytes(&dir);
    println!(
        "{ROUNDS} rounds of {} clips ({} KiB of BVH a round): data folder {} KiB, of which blobs/ {} KiB",
        clips.len(),
        round_bytes >> 10,
        bytes >> 10,
        blob_bytes >> 10
    );
    // With each clip value stored whole the folder held 274 MiB here, all
    // but 0.5 of them in blob files; with 64 KiB chunks 78 MiB (62 in
    // blobs, 96 after 60 rounds); with 4 KiB chunks about 30 and no blob
    // file: log segments that sled's cleaner has not reclaimed yet.
    assert_eq!(
        blob_bytes, 0,
        "no clip chunk, and no tree node holding them, is written as a blob"
    );
    assert!(
        bytes < 64 << 20,
        "the data folder holds {} MiB after {ROUNDS} rounds of {} KiB of clips uploaded and deleted",
        bytes >> 20,
        round_bytes >> 10
    );
}

#[tokio::test]
async fn a_delta_grows_by_records_and_a_whole_one_replaces_them_all() {
    const RECORD: usize = 64 << 10;
    let (tmp, store) = store_with_collection(&space()).await;
    let dir = tmp.path().join("data");
    let base = store
        .write_generation(&space(), 0, 0.0, vec![255u8; RECORD])
        .await
        .expect("write")
        .expect("switched in");
    let name = space();
    let write = |extends: Option<u64>, fill: u8| {
        store.write_delta(&name, base.generation, extends, 0, 0.0, vec![fill; RECORD])
    };
    let read = || {
        let rec = store
            .collection(&space())
            .expect("read")
            .expect("collection");
        store
            .read_delta(&rec)
            .expect("read delta")
            .expect("current")
    };
    let mut last = write(None, 0).await.expect("write").expect("switched in");
    for fill in 1..4u8 {
        last = write(Some(last.last.generation), fill)
            .await
            .expect("write")
            .expect("appended");
        assert_eq!(last.earlier.len(), usize::from(fill));
    }
    let records = read();
    assert_eq!(
        records,
        (0..4u8).map(|f| vec![f; RECORD]).collect::<Vec<_>>(),
        "the records read back oldest first"
    );
    // A record that follows another delta than the current one is not
    // switched in, and its chunks do not stay.
    assert!(
        write(Some(last.last.generation + 1000), 9)
            .await
            .expect("write")
            .is_none()
    );
    assert_eq!(read(), records);
    // Many rounds of whole deltas and appends: the folder stays near the
    // size of one round, so every replaced record's chunks are gone.
    for round in 0..30u8 {
        let mut last = write(None, round).await.expect("write").expect("whole");
        for _ in 0..3 {
            last = write(Some(last.last.generation), round)
                .await
                .expect("write")
                .expect("appended");
        }
    }
    assert_eq!(read().len(), 4);
    let bytes = folder_bytes(&dir);
    println!(
        "120 delta records of 64 KiB, 4 current: data folder {} KiB",
        bytes >> 10
    );
    assert!(
        bytes < 24 << 20,
        "the data folder holds {} MiB after 120 records of 64 KiB",
        bytes >> 20
    );
}
