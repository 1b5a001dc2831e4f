//! The store: the only module that imports sled.
//!
//! A collection holds clips of every skeleton that maps onto the canonical
//! body (`core::rig`), or of one skeleton when its settings are
//! skeleton-bound (`IndexSettings::single_rig`: the paper preset). Each
//! clip is kept three ways,
//! written together in one transaction: its original bytes (`clip_bvh`,
//! exactly as uploaded: the source of truth, everything else can be rebuilt
//! from it), its metadata (`clips`) and its parsed pose data (`clip_pose`).
//! `clip_sha` maps a content hash to the clip so a re-upload finds it.
//! Original bytes and pose data are stored in chunks (`CHUNK`), so
//! that deleting a clip frees its space (sled keeps large values in blob
//! files that it never deletes).
//!
//! Durability contract: every public write method returns only after
//! `flush_async` has completed, so a caller that answers 2xx after it has
//! data on disk. A write of clips or records is one sled transaction, so
//! a crash leaves either all of it or none of it; an index generation's
//! chunks are written key by key (a sled transaction or batch stalls every
//! other sled call of the process while it runs) and published by one
//! small transaction of the collection's record.
//!
//! Here: the records and collections; `clips`: clip values and their
//! chunks; `generations`: index generations and deltas.

mod clips;
pub mod format;
mod generations;
mod keys;
mod memory;
pub mod migrations;

use serde::{Deserialize, Serialize};
use sled::Transactional;
use sled::transaction::{ConflictableTransactionError, TransactionError, TransactionalTree};

use crate::core::bvh::{Channel, Clip, Joint, Skeleton, SkeletonDifference};
use crate::core::index::CollectionSettings;
use crate::domain::{ClipId, CollectionName, Digest};
use clips::{insert_chunks, remove_chunks, stored_clip_key};
use keys::*;

use crate::core::bvh::binary as codec;
pub use codec::CodecError;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("storage failure: {0}")]
    Sled(#[from] sled::Error),
    #[error(transparent)]
    Migration(#[from] migrations::MigrationError),
    #[error("stored record is damaged: {0}")]
    Corrupt(String),
    #[error("store task failed: {0}")]
    Task(String),
    #[error("clip {index} has a different skeleton than the collection: joint {}: {}", .difference.joint, .difference.reason)]
    SkeletonMismatch {
        index: usize,
        difference: SkeletonDifference,
    },
    /// A clip whose skeleton does not map onto the canonical body, for a
    /// collection that needs it to (`NewClip::unmapped`).
    #[error("clip {index}: {message}")]
    Unmapped { index: usize, message: String },
    #[error(
        "the collection holds clips of several skeletons: single-rig settings (skeleton-bound features, the paper preset) need one"
    )]
    MixedRigs,
}

impl From<CodecError> for StoreError {
    fn from(e: CodecError) -> Self {
        StoreError::Corrupt(format!("stored data is damaged: {e}"))
    }
}

impl From<serde_json::Error> for StoreError {
    fn from(e: serde_json::Error) -> Self {
        StoreError::Corrupt(e.to_string())
    }
}

/// A collection as stored. `revision` grows with every change to its clips,
/// so an index built at revision r is stale when the record says r' > r.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CollectionRecord {
    pub id: u64,
    pub name: CollectionName,
    pub created_at: String,
    pub settings: CollectionSettings,
    pub skeleton: Option<StoredSkeleton>,
    pub clips: u64,
    pub frames: u64,
    pub revision: u64,
    /// The current index generation (schema version 2; absent before).
    #[serde(default)]
    pub index: Option<IndexPointer>,
    /// The last generation number handed out for this collection.
    #[serde(default)]
    pub last_generation: u64,
    /// The collection took a clip whose skeleton differs from `skeleton`
    /// (the first clip's), which only settings that are not single-rig
    /// allow; such a collection refuses single-rig settings until it is
    /// emptied. Absent in records written before (they held one skeleton).
    #[serde(default)]
    pub mixed_rigs: bool,
}

/// Where a collection's current index lives and what it was built from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct IndexPointer {
    pub generation: u64,
    /// The collection's clip revision the index was built from.
    pub revision: u64,
    pub bytes: u64,
    pub chunks: u32,
    pub sha256: Digest,
    pub built_at: String,
    pub build_seconds: f64,
    /// The incremental generation served on top of this one (the clips
    /// added and removed since it was built), if any. Absent in records
    /// written before incremental generations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta: Option<DeltaPointer>,
}

/// Where an incremental generation's delta lives: records of chunks like a
/// full generation's, numbered from the same counter. The last record is
/// this pointer's own; `earlier` are the ones before it, oldest first: a
/// whole delta, then each later step's changes (`Delta::diff_bytes`), so a
/// step writes what it changed, not the whole delta again.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DeltaPointer {
    /// This pointer's own record, the last (its fields stored inline, as
    /// before records were chained).
    #[serde(flatten)]
    pub last: DeltaRecord,
    /// The collection's clip revision the delta brings the index to.
    pub revision: u64,
    pub built_at: String,
    pub build_seconds: f64,
    /// Absent in pointers written before records were chained (one
    /// record, the whole delta).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub earlier: Vec<DeltaRecord>,
}

/// One record of a delta: where its chunks are and their checksum.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DeltaRecord {
    pub generation: u64,
    pub bytes: u64,
    pub chunks: u32,
    pub sha256: Digest,
}

impl DeltaPointer {
    /// The records of the delta, oldest first.
    pub fn records(&self) -> impl Iterator<Item = DeltaRecord> + '_ {
        self.earlier
            .iter()
            .chain(std::iter::once(&self.last))
            .cloned()
    }
}

/// Size of one stored chunk of an index generation, and of a clip's
/// original bytes or pose data (schema version 3, `keys::clip_chunk_key`).
/// sled 0.34 writes every log message larger than about 128 KiB (segment
/// size / 4) to its own file under `blobs/` and does not delete that file
/// when the value is removed (sled issue #786). A message is a value, or a
/// tree node rewritten whole with all its values: a leaf holds up to 17
/// entries before it splits (a few more just after a merge), so a full leaf
/// of chunks must stay below the threshold. 1 MiB index chunks left every
/// replaced generation on disk (7.8 GB after 300 generations of 8 MiB);
/// 64 KiB and 8 KiB chunks still sent full leaves to blob files, more with
/// every round of uploads and deletes (`tests/store_space.rs`); 4 KiB
/// chunks (24 of them make 98 KiB) write none, and live in the log, whose
/// segments sled reclaims. Until version 2 clip values were one value each,
/// so every deleted clip above the threshold stayed on disk. Generations
/// stored with other chunk sizes still read: a pointer counts chunks, not
/// bytes; so do clip values, put together from all of their chunks.
const CHUNK: usize = 4 << 10;

/// The part of a skeleton that decides whether two clips are comparable:
/// names, parents and channels (offsets differ between performers).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StoredSkeleton {
    pub fingerprint: String,
    pub joints: Vec<StoredJoint>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct StoredJoint {
    pub name: String,
    pub parent: Option<usize>,
    pub channels: Vec<String>,
}

impl StoredSkeleton {
    pub fn from_skeleton(s: &Skeleton) -> Self {
        StoredSkeleton {
            fingerprint: s.fingerprint(),
            joints: s
                .joints
                .iter()
                .map(|j| StoredJoint {
                    name: j.name.clone(),
                    parent: j.parent,
                    channels: j.channels.iter().map(|c| c.name().to_owned()).collect(),
                })
                .collect(),
        }
    }

    /// The skeleton with zero offsets, for comparisons that ignore offsets.
    pub fn to_skeleton(&self) -> Result<Skeleton, StoreError> {
        let mut joints = Vec::with_capacity(self.joints.len());
        let mut start = 0;
        for j in &self.joints {
            let channels = j
                .channels
                .iter()
                .map(|c| {
                    Channel::from_name(c).ok_or_else(|| StoreError::Corrupt(format!("channel {c}")))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let n = channels.len();
            joints.push(Joint {
                name: j.name.clone(),
                parent: j.parent,
                offset: [0.0; 3],
                channels,
                channel_start: start,
                end_sites: vec![],
            });
            start += n;
        }
        Ok(Skeleton {
            joints,
            channel_count: start,
        })
    }
}

/// What the service shows of a clip.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ClipMeta {
    pub id: ClipId,
    pub name: String,
    pub frames: u64,
    pub frame_time: f64,
    pub joints: u64,
    pub duration_s: f64,
    pub sha256: Digest,
    pub created_at: String,
    pub bytes: u64,
}

/// A clip about to be stored: the caller has parsed and hashed it, and
/// tried to map its skeleton onto the canonical body.
pub struct NewClip {
    pub name: String,
    pub bytes: bytes::Bytes,
    pub clip: Clip,
    pub sha256: Digest,
    /// Why the skeleton does not map onto the canonical body (the
    /// `RigError` message), `None` when it maps. A collection whose
    /// settings are not single-rig refuses such a clip.
    pub unmapped: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Inserted {
    Created(ClipMeta),
    /// The same bytes were already in the collection: nothing was written.
    Existing(ClipMeta),
}

impl Inserted {
    pub fn meta(&self) -> &ClipMeta {
        match self {
            Inserted::Created(m) | Inserted::Existing(m) => m,
        }
    }
}

/// One stored clip, read back whole.
pub struct StoredClip {
    pub meta: ClipMeta,
    pub clip: Clip,
}

#[derive(Clone)]
pub struct Store {
    db: sled::Db,
    meta: sled::Tree,
    collections: sled::Tree,
    clips: sled::Tree,
    clip_bvh: sled::Tree,
    clip_pose: sled::Tree,
    clip_sha: sled::Tree,
    index: sled::Tree,
    memory: std::sync::Arc<memory::Memory>,
}

/// Errors raised inside a transaction closure (aborts, not retries).
enum Abort {
    Skeleton {
        index: usize,
        difference: SkeletonDifference,
    },
    Unmapped {
        index: usize,
        message: String,
    },
    MixedRigs,
    Corrupt(String),
}

type TxResult<T> = Result<T, ConflictableTransactionError<Abort>>;

fn abort<T>(a: Abort) -> TxResult<T> {
    Err(ConflictableTransactionError::Abort(a))
}

fn from_tx(e: TransactionError<Abort>) -> StoreError {
    match e {
        TransactionError::Abort(Abort::Skeleton { index, difference }) => {
            StoreError::SkeletonMismatch { index, difference }
        }
        TransactionError::Abort(Abort::Unmapped { index, message }) => {
            StoreError::Unmapped { index, message }
        }
        TransactionError::Abort(Abort::MixedRigs) => StoreError::MixedRigs,
        TransactionError::Abort(Abort::Corrupt(s)) => StoreError::Corrupt(s),
        TransactionError::Storage(e) => StoreError::Sled(e),
    }
}

fn now_rfc3339() -> String {
    time::OffsetDateTime::now_utc()
        .format(&time::format_description::well_known::Rfc3339)
        .unwrap_or_else(|_| "1970-01-01T00:00:00Z".to_owned())
}

impl Store {
    /// Opens (or creates) the data folder and brings its layout up to date.
    pub fn open(path: &std::path::Path) -> Result<Store, StoreError> {
        let db = sled::Config::new()
            .path(path)
            .mode(sled::Mode::HighThroughput)
            .open()?;
        migrations::migrate(&db)?;
        let collections = db.open_tree(TREE_COLLECTIONS)?;
        let clips = db.open_tree(TREE_CLIPS)?;
        let memory = std::sync::Arc::new(memory::Memory::load(&collections, &clips)?);
        let meta = db.open_tree(TREE_META)?;
        // One small write and flush before the store serves anything.
        // Without it, on the 64x bench folder (10 GB) the first
        // incremental step after a start spent 1.7-2.3 s in one flush
        // (sled's `SegmentAccountant::stabilize` in the profile) in 6 runs
        // of 6; with it 1.6-22 ms in 5 of 5 (docs/PERFORMANCE.md). Why an
        // early write prevents that is not understood. What it writes, the
        // time the folder was last opened, nothing reads yet.
        meta.insert(KEY_LAST_OPEN, now_rfc3339().as_bytes())?;
        db.flush()?;
        Ok(Store {
            meta,
            collections,
            clips,
            memory,
            clip_bvh: db.open_tree(TREE_CLIP_BVH)?,
            clip_pose: db.open_tree(TREE_CLIP_POSE)?,
            clip_sha: db.open_tree(TREE_CLIP_SHA)?,
            index: db.open_tree(TREE_INDEX)?,
            db,
        })
    }

    pub fn schema_version(&self) -> Result<u32, StoreError> {
        let v = self
            .meta
            .get(KEY_SCHEMA_VERSION)?
            .ok_or_else(|| StoreError::Corrupt("no schema_version".into()))?;
        let b: [u8; 4] = v
            .as_ref()
            .try_into()
            .map_err(|_| StoreError::Corrupt("schema_version".into()))?;
        Ok(u32::from_be_bytes(b))
    }

    /// A blocking flush, for shutdown.
    pub fn flush_now(&self) -> Result<(), StoreError> {
        self.db.flush()?;
        Ok(())
    }

    async fn flush(&self) -> Result<(), StoreError> {
        self.db.flush_async().await?;
        Ok(())
    }

    /// Runs `work` where blocking is allowed, for the store's long calls
    /// (large transactions and batches) from async code.
    async fn blocking<T, F>(&self, work: F) -> Result<T, StoreError>
    where
        T: Send + 'static,
        F: FnOnce(&Store) -> Result<T, StoreError> + Send + 'static,
    {
        let this = self.clone();
        tokio::task::spawn_blocking(move || work(&this))
            .await
            .map_err(|e| StoreError::Task(e.to_string()))?
    }

    // ---- collections -------------------------------------------------

    /// The collection's record as last committed (from memory: see
    /// `memory.rs`).
    pub fn collection(
        &self,
        name: &CollectionName,
    ) -> Result<Option<CollectionRecord>, StoreError> {
        Ok(self.memory.record(name))
    }

    /// Every collection's record, by name.
    pub fn collections(&self) -> Result<Vec<CollectionRecord>, StoreError> {
        Ok(self.memory.records())
    }

    /// Creates the collection, or replaces the settings of an existing one.
    /// Answers the record and whether it was created. Single-rig settings
    /// (`IndexSettings::single_rig`) for a collection that holds clips of
    /// several skeletons answer `MixedRigs`, changing nothing.
    pub async fn put_collection(
        &self,
        name: &CollectionName,
        settings: Option<CollectionSettings>,
    ) -> Result<(CollectionRecord, bool), StoreError> {
        let writing = self.memory.writing();
        let out = (&self.meta, &self.collections)
            .transaction(|(meta, colls)| {
                let (mut rec, created) = match read_collection(colls, name)? {
                    Some(rec) => (rec, false),
                    None => (new_collection(meta, name)?, true),
                };
                if let Some(s) = &settings {
                    if rec.mixed_rigs && s.single_rig() {
                        return abort(Abort::MixedRigs);
                    }
                    rec.settings = s.clone();
                }
                write_collection(colls, &rec)?;
                Ok((rec, created))
            })
            .map_err(from_tx)?;
        self.memory.put(out.0.clone());
        drop(writing);
        self.flush().await?;
        Ok(out)
    }

    /// Deletes the collection and every clip in it. Answers false when it
    /// did not exist.
    pub async fn delete_collection(&self, name: &CollectionName) -> Result<bool, StoreError> {
        // The keys are listed outside the transaction (it cannot scan); a
        // clip stored meanwhile, or the collection made anew, would be left
        // behind, so the transaction starts over when the record moved.
        loop {
            let Some(rec) = self.collection(name)? else {
                return Ok(false);
            };
            let prefix = collection_prefix(rec.id);
            let clip_keys: Vec<[u8; 16]> = self
                .clips
                .scan_prefix(prefix)
                .keys()
                .map(|k| stored_clip_key(&k?))
                .collect::<Result<_, StoreError>>()?;
            let sha_keys: Vec<sled::IVec> = self
                .clip_sha
                .scan_prefix(prefix)
                .keys()
                .collect::<Result<_, _>>()?;
            let chunk_keys: Vec<sled::IVec> = self
                .index
                .scan_prefix(prefix)
                .keys()
                .collect::<Result<_, _>>()?;
            let writing = self.memory.writing();
            let deleted = (
                &self.collections,
                &self.clips,
                &self.clip_bvh,
                &self.clip_pose,
                &self.clip_sha,
                &self.index,
            )
                .transaction(|(colls, clips, bvh, pose, sha, index)| {
                    let now = read_collection(colls, name)?;
                    if now.as_ref().map(|r| (r.id, r.revision)) != Some((rec.id, rec.revision)) {
                        return Ok(false);
                    }
                    for k in &chunk_keys {
                        index.remove(k)?;
                    }
                    colls.remove(name.as_str().as_bytes())?;
                    for k in &clip_keys {
                        clips.remove(&k[..])?;
                        remove_chunks(bvh, k)?;
                        remove_chunks(pose, k)?;
                    }
                    for k in &sha_keys {
                        sha.remove(k)?;
                    }
                    Ok(true)
                })
                .map_err(from_tx)?;
            if deleted {
                self.memory.forget(name);
                break;
            }
            drop(writing);
        }
        self.flush().await?;
        Ok(true)
    }
}

fn read_collection(
    colls: &TransactionalTree,
    name: &CollectionName,
) -> TxResult<Option<CollectionRecord>> {
    match colls.get(name.as_bytes())? {
        None => Ok(None),
        Some(v) => serde_json::from_slice(&v)
            .map(Some)
            .or_else(|e| abort(Abort::Corrupt(e.to_string()))),
    }
}

fn write_collection(colls: &TransactionalTree, rec: &CollectionRecord) -> TxResult<()> {
    let v = serde_json::to_vec(rec).or_else(|e| abort(Abort::Corrupt(e.to_string())))?;
    colls.insert(rec.name.as_bytes(), v)?;
    Ok(())
}

fn new_collection(meta: &TransactionalTree, name: &CollectionName) -> TxResult<CollectionRecord> {
    Ok(CollectionRecord::empty(
        next_id(meta, KEY_NEXT_COLLECTION_ID)?,
        name,
    ))
}

impl CollectionRecord {
    /// A collection created now: default settings, no clips, no index.
    fn empty(id: u64, name: &CollectionName) -> CollectionRecord {
        CollectionRecord {
            id,
            name: name.to_owned(),
            created_at: now_rfc3339(),
            settings: CollectionSettings::default(),
            skeleton: None,
            clips: 0,
            frames: 0,
            revision: 0,
            index: None,
            last_generation: 0,
            mixed_rigs: false,
        }
    }
}

/// Counters live in `meta` and move inside the transaction, so ids are
/// dense and never reused, even by an aborted batch's retry.
fn next_id(meta: &TransactionalTree, key: &[u8]) -> TxResult<u64> {
    let current = match meta.get(key)? {
        None => 1,
        Some(v) => decode_u64(&v).ok_or_else(|| {
            ConflictableTransactionError::Abort(Abort::Corrupt("id counter".into()))
        })?,
    };
    meta.insert(key, &(current + 1).to_be_bytes())?;
    Ok(current)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `Store::open` writes (and flushes) the time it opened the folder
    /// before it serves anything: the warm-up write of the comment there.
    #[test]
    fn opening_a_folder_records_when_it_was_opened() {
        let tmp = tempfile::tempdir().unwrap();
        let read = |s: &Store| {
            let v = s
                .meta
                .get(KEY_LAST_OPEN)
                .unwrap()
                .expect("last_open written");
            String::from_utf8(v.to_vec()).unwrap()
        };
        // Every open writes it again (an RFC 3339 time in UTC).
        for _ in 0..2 {
            let at = read(&Store::open(tmp.path()).unwrap());
            assert!(
                at.len() >= 20 && at.contains('T') && at.ends_with('Z'),
                "{at}"
            );
        }
    }
}
