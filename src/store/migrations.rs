//! Versions of the key layout. `migrations/` at the project root holds one
//! file per version describing it; `MIGRATIONS` holds the code that brings a
//! data folder from the previous version to that one. A test checks that
//! both lists agree, so a layout change cannot ship without its description.

use super::keys::{KEY_SCHEMA_VERSION, TREE_CLIP_BVH, TREE_CLIP_POSE, TREE_META};

pub struct Migration {
    pub version: u32,
    /// The file name in `migrations/`, without extension.
    pub name: &'static str,
    apply: fn(&sled::Db) -> Result<(), MigrationError>,
}

pub const MIGRATIONS: &[Migration] = &[
    Migration {
        version: 1,
        name: "0001_initial_layout",
        apply: initial_layout,
    },
    Migration {
        version: 2,
        name: "0002_index_generations",
        apply: index_generations,
    },
    Migration {
        version: 3,
        name: "0003_clip_chunks",
        apply: clip_chunks,
    },
];

pub fn latest_version() -> u32 {
    MIGRATIONS.last().map_or(0, |m| m.version)
}

#[derive(Debug, thiserror::Error)]
pub enum MigrationError {
    #[error(
        "the data folder has schema version {found}, newer than this build's {supported}: run a newer motiondb"
    )]
    Newer { found: u32, supported: u32 },
    #[error("the schema_version key holds {0} bytes, not 4")]
    BadVersionKey(usize),
    #[error("a stored clip cannot be migrated: {0}")]
    Corrupt(String),
    #[error(transparent)]
    Sled(#[from] sled::Error),
}

/// Reads `schema_version` (absent on a fresh folder: 0) and applies every
/// later step in order, writing the new version after each one so that a
/// crash between steps resumes where it stopped.
pub fn migrate(db: &sled::Db) -> Result<u32, MigrationError> {
    let meta = db.open_tree(TREE_META)?;
    let mut current = match meta.get(KEY_SCHEMA_VERSION)? {
        None => 0,
        Some(v) => u32::from_be_bytes(
            v.as_ref()
                .try_into()
                .map_err(|_| MigrationError::BadVersionKey(v.len()))?,
        ),
    };
    let supported = latest_version();
    if current > supported {
        return Err(MigrationError::Newer {
            found: current,
            supported,
        });
    }
    let pending: Vec<&Migration> = MIGRATIONS.iter().filter(|m| m.version > current).collect();
    for m in pending {
        tracing::info!(
            version = m.version,
            name = m.name,
            "applying store migration"
        );
        (m.apply)(db)?;
        meta.insert(KEY_SCHEMA_VERSION, &m.version.to_be_bytes())?;
        db.flush()?;
        current = m.version;
    }
    Ok(current)
}

/// Version 1 needs no data moved: it only has to exist. Opening the trees
/// makes them visible to tools that list a data folder's trees.
fn initial_layout(db: &sled::Db) -> Result<(), MigrationError> {
    for name in super::keys::TREES_V1 {
        db.open_tree(name)?;
    }
    Ok(())
}

/// Version 2 adds the tree of index chunks. Collection records gain an
/// optional `index` pointer, which version-1 records lack and decode as
/// "no index yet" (`#[serde(default)]`), so no record is rewritten.
fn index_generations(db: &sled::Db) -> Result<(), MigrationError> {
    db.open_tree(super::keys::TREE_INDEX)?;
    Ok(())
}

/// Version 3 cuts every clip's original bytes (`clip_bvh`) and pose data
/// (`clip_pose`) into chunks (`keys::clip_chunk_key`). A version-2 value has
/// the 16-byte clip key; each is rewritten as chunks and removed in one
/// transaction, so a crash leaves every value whole in one layout or the
/// other, and running again moves only what is left. The version moves to
/// 3 only after this returns.
///
/// The blob files of the values moved stay on disk: sled never deletes
/// them (see `CHUNK`), and nothing but sled may touch its files.
fn clip_chunks(db: &sled::Db) -> Result<(), MigrationError> {
    for name in [TREE_CLIP_BVH, TREE_CLIP_POSE] {
        let tree = db.open_tree(name)?;
        let mut moved = 0usize;
        // Chunk keys are 20 bytes, so a version-2 key (16) is never one.
        for item in tree.iter().keys() {
            let k = item?;
            let Ok(key) = <[u8; 16]>::try_from(k.as_ref()) else {
                continue;
            };
            chunk_value(&tree, &key)?;
            moved += 1;
        }
        tracing::info!(tree = name, values = moved, "clip values cut into chunks");
    }
    Ok(())
}

/// Replaces the version-2 value under `key` with its chunks, in one
/// transaction; nothing when the value is not there (already moved).
fn chunk_value(tree: &sled::Tree, key: &[u8; 16]) -> Result<(), MigrationError> {
    tree.transaction(|t| {
        let Some(value) = t.remove(&key[..])? else {
            return Ok(());
        };
        super::insert_chunks(t, key, &value)
    })
    .map_err(|e| match super::from_tx(e) {
        super::StoreError::Sled(e) => MigrationError::Sled(e),
        other => MigrationError::Corrupt(other.to_string()),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_migrations_folder_and_the_code_list_the_same_versions() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations");
        let mut files: Vec<String> = std::fs::read_dir(&dir)
            .expect("migrations/ folder")
            .map(|e| e.expect("entry").path())
            .filter(|p| p.is_file())
            .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
            .collect();
        files.sort();
        let code: Vec<String> = MIGRATIONS.iter().map(|m| m.name.to_owned()).collect();
        assert_eq!(
            files, code,
            "one file in migrations/ per step in MIGRATIONS, same names, same order"
        );
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(
                m.version as usize,
                i + 1,
                "versions are 1, 2, 3, ... in order"
            );
            assert!(
                m.name.starts_with(&format!("{:04}_", m.version)),
                "{} is numbered by its version",
                m.name
            );
        }
    }

    #[test]
    fn a_fresh_folder_is_brought_to_the_latest_version_and_a_newer_one_is_refused() {
        let tmp = tempfile::tempdir().unwrap();
        let db = sled::Config::new()
            .path(tmp.path())
            .temporary(true)
            .open()
            .unwrap();
        assert_eq!(migrate(&db).unwrap(), latest_version());
        assert_eq!(
            migrate(&db).unwrap(),
            latest_version(),
            "running again is a no-op"
        );
        db.open_tree(TREE_META)
            .unwrap()
            .insert(KEY_SCHEMA_VERSION, &(latest_version() + 1).to_be_bytes())
            .unwrap();
        assert!(matches!(migrate(&db), Err(MigrationError::Newer { .. })));
    }
}

#[cfg(test)]
mod version_2_folders {
    //! A data folder written by version 2 opens at version 3 and reads the
    //! same bytes. The folder is written with raw sled calls in the version-2
    //! layout (`migrations/0001_initial_layout.md`: one value per clip in
    //! `clip_bvh` and `clip_pose`), the way `insert_clips_tx` wrote it.

    use sha2::Digest as _;

    use super::*;
    use crate::core::bvh::{self, binary as codec};
    use crate::domain::{ClipId, CollectionName, Digest};
    use crate::store::keys::*;
    use crate::store::{CHUNK, ClipMeta, CollectionRecord, Store, StoredSkeleton};

    /// What version 2 stored of one clip.
    struct OldClip {
        id: u64,
        bvh: Vec<u8>,
        pose: Vec<u8>,
    }

    /// The largest clip of the Bandai sample (about 600 KiB), a middle one
    /// and one of the smallest (51 KiB).
    const FILES: [&str; 3] = [
        "dataset-2_walk_elderly_004.bvh",
        "dataset-2_walk_masculine_005.bvh",
        "dataset-2_raise-up-left-hand_active_001.bvh",
    ];

    fn write_version_2_folder(path: &std::path::Path) -> Vec<OldClip> {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
        let db = sled::Config::new().path(path).open().unwrap();
        for m in &MIGRATIONS[..2] {
            (m.apply)(&db).unwrap();
        }
        let meta = db.open_tree(TREE_META).unwrap();
        meta.insert(KEY_SCHEMA_VERSION, &2u32.to_be_bytes())
            .unwrap();
        let (colls, clips, bvh_tree, pose_tree, sha_tree) = (
            db.open_tree(TREE_COLLECTIONS).unwrap(),
            db.open_tree(TREE_CLIPS).unwrap(),
            db.open_tree(TREE_CLIP_BVH).unwrap(),
            db.open_tree(TREE_CLIP_POSE).unwrap(),
            db.open_tree(TREE_CLIP_SHA).unwrap(),
        );
        let mut rec = CollectionRecord::empty(1, &CollectionName::parse("old").unwrap());
        let mut out = Vec::new();
        for (i, file) in FILES.iter().enumerate() {
            let bytes = std::fs::read(dir.join(file)).unwrap_or_else(|e| {
                panic!(
                    "{file}: {e}: this test needs the shared BVH data (see shared/data/README.md)"
                )
            });
            let clip = bvh::parse(&bytes, &bvh::ParseLimits::default()).unwrap();
            let sha: [u8; 32] = sha2::Sha256::digest(&bytes).into();
            let id = i as u64 + 1;
            let m = ClipMeta {
                id: ClipId(id),
                name: (*file).to_owned(),
                frames: clip.frames as u64,
                frame_time: clip.frame_time,
                joints: clip.skeleton.joints.len() as u64,
                duration_s: clip.duration_s(),
                sha256: Digest::of(&bytes),
                created_at: rec.created_at.clone(),
                bytes: bytes.len() as u64,
            };
            let pose = codec::encode_clip(&clip);
            let key = clip_key(rec.id, id);
            clips.insert(key, serde_json::to_vec(&m).unwrap()).unwrap();
            bvh_tree.insert(key, bytes.as_slice()).unwrap();
            pose_tree.insert(key, pose.as_slice()).unwrap();
            sha_tree
                .insert(&sha_key(rec.id, &sha)[..], &id.to_be_bytes())
                .unwrap();
            rec.skeleton
                .get_or_insert_with(|| StoredSkeleton::from_skeleton(&clip.skeleton));
            rec.clips += 1;
            rec.frames += m.frames;
            rec.revision += 1;
            out.push(OldClip {
                id,
                bvh: bytes,
                pose,
            });
        }
        colls
            .insert(b"old", serde_json::to_vec(&rec).unwrap())
            .unwrap();
        meta.insert(KEY_NEXT_COLLECTION_ID, &2u64.to_be_bytes())
            .unwrap();
        meta.insert(KEY_NEXT_CLIP_ID, &(out.len() as u64 + 1).to_be_bytes())
            .unwrap();
        db.flush().unwrap();
        out
    }

    /// Every value of `tree` is a chunk: a 20-byte key, at most `CHUNK`
    /// bytes. Answers how many there are.
    fn all_chunked(tree: &sled::Tree) -> usize {
        tree.iter()
            .map(|item| {
                let (k, v) = item.unwrap();
                assert!(
                    chunk_of_clip_chunk_key(&k).is_some(),
                    "a key of {} bytes is left",
                    k.len()
                );
                assert!(v.len() <= CHUNK, "a chunk of {} bytes", v.len());
            })
            .count()
    }

    fn assert_reads_as_written(store: &Store, old: &[OldClip]) {
        assert_eq!(store.schema_version().unwrap(), 3);
        let rec = store
            .collection(&CollectionName::parse("old").unwrap())
            .unwrap()
            .expect("collection");
        for c in old {
            let meta = store
                .clip_meta(&rec, ClipId(c.id))
                .unwrap()
                .expect("metadata");
            let bvh = store
                .clip_bvh(&rec, ClipId(c.id))
                .unwrap()
                .expect("original bytes");
            assert!(
                bvh == c.bvh,
                "clip {}: the original bytes read back unchanged",
                c.id
            );
            assert_eq!(
                Digest::of(&bvh),
                meta.sha256,
                "clip {}: the bytes match their SHA-256",
                c.id
            );
            let stored = store.clip(&rec, ClipId(c.id)).unwrap().expect("pose data");
            assert!(
                codec::encode_clip(&stored.clip) == c.pose,
                "clip {}: the pose data reads back unchanged",
                c.id
            );
        }
        let all = store.all_clips(&rec).unwrap();
        assert_eq!(
            all.iter().map(|s| s.meta.id.0).collect::<Vec<_>>(),
            old.iter().map(|c| c.id).collect::<Vec<_>>()
        );
        for (s, c) in all.iter().zip(old) {
            assert!(
                codec::encode_clip(&s.clip) == c.pose,
                "clip {}: all_clips reads the same pose data",
                c.id
            );
        }
        let expected =
            |f: fn(&OldClip) -> usize| old.iter().map(|c| f(c).div_ceil(CHUNK)).sum::<usize>();
        assert_eq!(all_chunked(&store.clip_bvh), expected(|c| c.bvh.len()));
        assert_eq!(all_chunked(&store.clip_pose), expected(|c| c.pose.len()));
    }

    #[tokio::test]
    async fn a_version_2_folder_opens_at_version_3_with_the_same_bytes_and_deletes_free_every_chunk()
     {
        let tmp = tempfile::tempdir().unwrap();
        let old = write_version_2_folder(tmp.path());
        assert!(
            old.iter()
                .all(|c| c.bvh.len() > CHUNK && c.pose.len() > CHUNK),
            "every value takes several chunks"
        );
        let store = Store::open(tmp.path()).unwrap();
        assert_reads_as_written(&store, &old);
        let rec = store
            .collection(&CollectionName::parse("old").unwrap())
            .unwrap()
            .unwrap();

        assert!(
            store
                .delete_clip(&CollectionName::parse("old").unwrap(), ClipId(old[0].id))
                .await
                .unwrap()
        );
        assert!(
            store.clip_bvh(&rec, ClipId(old[0].id)).unwrap().is_none()
                && store.clip(&rec, ClipId(old[0].id)).unwrap().is_none()
        );
        assert!(
            store
                .delete_collection(&CollectionName::parse("old").unwrap())
                .await
                .unwrap()
        );
        assert_eq!(
            store.clip_bvh.len() + store.clip_pose.len(),
            0,
            "no chunk is left after the deletes"
        );
    }

    #[test]
    fn a_migration_cut_short_by_a_crash_finishes_on_the_next_open() {
        let tmp = tempfile::tempdir().unwrap();
        let old = write_version_2_folder(tmp.path());
        {
            // As if the process died during the migration: the first clip's
            // bytes are in chunks, the rest in the version-2 layout, and the
            // version still says 2.
            let db = sled::Config::new().path(tmp.path()).open().unwrap();
            chunk_value(
                &db.open_tree(TREE_CLIP_BVH).unwrap(),
                &clip_key(1, old[0].id),
            )
            .unwrap();
            db.flush().unwrap();
        }
        let store = Store::open(tmp.path()).unwrap();
        assert_reads_as_written(&store, &old);
        drop(store);
        {
            // Finished but not yet recorded: running the step again moves nothing.
            let db = sled::Config::new().path(tmp.path()).open().unwrap();
            db.open_tree(TREE_META)
                .unwrap()
                .insert(KEY_SCHEMA_VERSION, &2u32.to_be_bytes())
                .unwrap();
            db.flush().unwrap();
        }
        assert_reads_as_written(&Store::open(tmp.path()).unwrap(), &old);
    }
}
