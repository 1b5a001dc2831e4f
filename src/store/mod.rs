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
//! data on disk. Multi-key writes are one sled transaction, so a crash
//! leaves either all of a write or none of it.

mod keys;
pub mod migrations;

use serde::{Deserialize, Serialize};
use sha2::Digest;
use sled::Transactional;
use sled::transaction::{ConflictableTransactionError, TransactionError, TransactionalTree};

use crate::core::bvh::{Channel, Clip, Joint, Skeleton, SkeletonDifference};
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
        StoreError::Corrupt(e.to_string())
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
    pub name: String,
    pub created_at: String,
    pub settings: serde_json::Value,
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
    pub sha256: String,
    pub built_at: String,
    pub build_seconds: f64,
    /// The incremental generation served on top of this one (the clips
    /// added and removed since it was built), if any. Absent in records
    /// written before incremental generations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delta: Option<DeltaPointer>,
}

/// Where an incremental generation's delta lives: chunks like a full
/// generation's, numbered from the same counter.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DeltaPointer {
    pub generation: u64,
    /// The collection's clip revision the delta brings the index to.
    pub revision: u64,
    pub bytes: u64,
    pub chunks: u32,
    pub sha256: String,
    pub built_at: String,
    pub build_seconds: f64,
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
    pub id: u64,
    pub name: String,
    pub frames: u64,
    pub frame_time: f64,
    pub joints: u64,
    pub duration_s: f64,
    pub sha256: String,
    pub created_at: String,
    pub bytes: u64,
}

/// A clip about to be stored: the caller has parsed and hashed it, and
/// tried to map its skeleton onto the canonical body.
pub struct NewClip {
    pub name: String,
    pub bytes: bytes::Bytes,
    pub clip: Clip,
    pub sha256: [u8; 32],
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

/// Whether a collection with these stored settings holds one skeleton
/// (`IndexSettings::single_rig`). Settings that do not read (they were
/// checked when stored) count as single-rig, the stricter rule.
pub fn single_rig(settings: &serde_json::Value) -> bool {
    crate::core::index::IndexSettings::from_json(settings).map_or(true, |s| s.single_rig())
}

/// The joint overrides of a collection's settings (`rig`), if any.
pub fn rig_overrides(settings: &serde_json::Value) -> Option<crate::core::rig::Overrides> {
    crate::core::index::IndexSettings::from_json(settings)
        .ok()
        .map(|s| s.rig)
        .filter(|o| !o.is_empty())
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
        Ok(Store {
            meta: db.open_tree(TREE_META)?,
            collections: db.open_tree(TREE_COLLECTIONS)?,
            clips: db.open_tree(TREE_CLIPS)?,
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

    pub fn collection(&self, name: &str) -> Result<Option<CollectionRecord>, StoreError> {
        match self.collections.get(name.as_bytes())? {
            None => Ok(None),
            Some(v) => Ok(Some(serde_json::from_slice(&v)?)),
        }
    }

    pub fn collections(&self) -> Result<Vec<CollectionRecord>, StoreError> {
        self.collections
            .iter()
            .values()
            .map(|v| Ok(serde_json::from_slice(&v?)?))
            .collect()
    }

    /// Creates the collection, or replaces the settings of an existing one.
    /// Answers the record and whether it was created. Single-rig settings
    /// (`IndexSettings::single_rig`) for a collection that holds clips of
    /// several skeletons answer `MixedRigs`, changing nothing.
    pub async fn put_collection(
        &self,
        name: &str,
        settings: Option<serde_json::Value>,
    ) -> Result<(CollectionRecord, bool), StoreError> {
        let out = (&self.meta, &self.collections)
            .transaction(|(meta, colls)| {
                let (mut rec, created) = match read_collection(colls, name)? {
                    Some(rec) => (rec, false),
                    None => (new_collection(meta, name)?, true),
                };
                if let Some(s) = &settings {
                    if rec.mixed_rigs && single_rig(s) {
                        return abort(Abort::MixedRigs);
                    }
                    rec.settings = s.clone();
                }
                write_collection(colls, &rec)?;
                Ok((rec, created))
            })
            .map_err(from_tx)?;
        self.flush().await?;
        Ok(out)
    }

    /// Deletes the collection and every clip in it. Answers false when it
    /// did not exist.
    pub async fn delete_collection(&self, name: &str) -> Result<bool, StoreError> {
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
                    colls.remove(name.as_bytes())?;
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
                break;
            }
        }
        self.flush().await?;
        Ok(true)
    }

    // ---- clips -------------------------------------------------------

    /// Stores all of `new` in one transaction, or none of them. Creates the
    /// collection (default settings) when missing. A clip whose bytes are
    /// already stored answers `Existing` and is not written again. When the
    /// collection's settings are single-rig (`IndexSettings::single_rig`),
    /// a clip whose skeleton differs from the collection's aborts the whole
    /// batch; otherwise a clip whose skeleton does not map onto the
    /// canonical body does (`NewClip::unmapped`). The collection record
    /// keeps the first clip's skeleton either way.
    pub async fn insert_clips(
        &self,
        collection: &str,
        new: Vec<NewClip>,
    ) -> Result<Vec<Inserted>, StoreError> {
        let collection = collection.to_owned();
        // The transaction copies every clip's bytes (up to the body limit):
        // run it where blocking is allowed, then flush without blocking.
        let out = self
            .blocking(move |s| s.insert_clips_tx(&collection, &new))
            .await?;
        self.flush().await?;
        Ok(out)
    }

    fn insert_clips_tx(
        &self,
        collection: &str,
        new: &[NewClip],
    ) -> Result<Vec<Inserted>, StoreError> {
        let poses: Vec<Vec<u8>> = new.iter().map(|n| codec::encode_clip(&n.clip)).collect();
        let skeletons: Vec<StoredSkeleton> = new
            .iter()
            .map(|n| StoredSkeleton::from_skeleton(&n.clip.skeleton))
            .collect();
        let created_at = now_rfc3339();
        (
            &self.meta,
            &self.collections,
            &self.clips,
            &self.clip_bvh,
            &self.clip_pose,
            &self.clip_sha,
        )
            .transaction(|(meta, colls, clips, bvh, pose, sha)| {
                let mut rec = match read_collection(colls, collection)? {
                    Some(rec) => rec,
                    None => new_collection(meta, collection)?,
                };
                let single_rig = single_rig(&rec.settings);
                let mut results = Vec::with_capacity(new.len());
                for (i, n) in new.iter().enumerate() {
                    if let (false, Some(message)) = (single_rig, &n.unmapped) {
                        return abort(Abort::Unmapped {
                            index: i,
                            message: message.clone(),
                        });
                    }
                    match &rec.skeleton {
                        None => rec.skeleton = Some(skeletons[i].clone()),
                        Some(s) if s.fingerprint == skeletons[i].fingerprint => {}
                        Some(_) if !single_rig => rec.mixed_rigs = true,
                        Some(s) => {
                            let theirs = s
                                .to_skeleton()
                                .or_else(|e| abort(Abort::Corrupt(e.to_string())))?;
                            let difference = theirs
                                .first_difference(&n.clip.skeleton)
                                .unwrap_or_else(|| SkeletonDifference {
                                    joint: n
                                        .clip
                                        .skeleton
                                        .joints
                                        .first()
                                        .map(|j| j.name.clone())
                                        .unwrap_or_default(),
                                    reason: "skeleton fingerprints differ".into(),
                                });
                            return abort(Abort::Skeleton {
                                index: i,
                                difference,
                            });
                        }
                    }
                    let skey = sha_key(rec.id, &n.sha256);
                    if let Some(id) = sha.get(skey)? {
                        let id = decode_u64(&id).ok_or_else(|| {
                            ConflictableTransactionError::Abort(Abort::Corrupt("sha index".into()))
                        })?;
                        let m = clips.get(clip_key(rec.id, id))?.ok_or_else(|| {
                            ConflictableTransactionError::Abort(Abort::Corrupt(
                                "sha index points at no clip".into(),
                            ))
                        })?;
                        let m: ClipMeta = serde_json::from_slice(&m)
                            .or_else(|e| abort(Abort::Corrupt(e.to_string())))?;
                        results.push(Inserted::Existing(m));
                        continue;
                    }
                    let id = next_id(meta, KEY_NEXT_CLIP_ID)?;
                    let m = ClipMeta {
                        id,
                        name: n.name.clone(),
                        frames: n.clip.frames as u64,
                        frame_time: n.clip.frame_time,
                        joints: n.clip.skeleton.joints.len() as u64,
                        duration_s: n.clip.duration_s(),
                        sha256: hex::encode(n.sha256),
                        created_at: created_at.clone(),
                        bytes: n.bytes.len() as u64,
                    };
                    let key = clip_key(rec.id, id);
                    clips.insert(
                        &key,
                        serde_json::to_vec(&m).or_else(|e| abort(Abort::Corrupt(e.to_string())))?,
                    )?;
                    insert_chunks(bvh, &key, &n.bytes)?;
                    insert_chunks(pose, &key, &poses[i])?;
                    sha.insert(&skey[..], &id.to_be_bytes())?;
                    rec.clips += 1;
                    rec.frames += m.frames;
                    rec.revision += 1;
                    results.push(Inserted::Created(m));
                }
                write_collection(colls, &rec)?;
                Ok(results)
            })
            .map_err(from_tx)
    }

    /// One page of a collection's clips in id (upload) order, and the total.
    pub fn list_clips(
        &self,
        rec: &CollectionRecord,
        limit: usize,
        offset: usize,
    ) -> Result<Vec<ClipMeta>, StoreError> {
        self.clips
            .scan_prefix(collection_prefix(rec.id))
            .values()
            .skip(offset)
            .take(limit)
            .map(|v| Ok(serde_json::from_slice(&v?)?))
            .collect()
    }

    /// One page of the clips whose name contains `needle` (case ignored),
    /// in upload order, and how many match in all. Reads every clip's
    /// metadata: names have no index of their own.
    pub fn find_clips(
        &self,
        rec: &CollectionRecord,
        needle: &str,
        limit: usize,
        offset: usize,
    ) -> Result<(Vec<ClipMeta>, u64), StoreError> {
        let needle = needle.to_lowercase();
        let mut page = Vec::new();
        let mut total = 0usize;
        for v in self.clips.scan_prefix(collection_prefix(rec.id)).values() {
            let meta: ClipMeta = serde_json::from_slice(&v?)?;
            if !meta.name.to_lowercase().contains(&needle) {
                continue;
            }
            if total >= offset && page.len() < limit {
                page.push(meta);
            }
            total += 1;
        }
        Ok((page, u64::try_from(total).unwrap_or(u64::MAX)))
    }

    pub fn clip_meta(
        &self,
        rec: &CollectionRecord,
        id: u64,
    ) -> Result<Option<ClipMeta>, StoreError> {
        match self.clips.get(clip_key(rec.id, id))? {
            None => Ok(None),
            Some(v) => Ok(Some(serde_json::from_slice(&v)?)),
        }
    }

    /// The ids of the collection's clips, ascending (upload order), read
    /// from the keys alone: an incremental step asks which clips came and
    /// went, and decoding every clip's metadata for that costs tens of
    /// milliseconds at 20,000 clips.
    pub fn clip_ids(&self, rec: &CollectionRecord) -> Result<Vec<u64>, StoreError> {
        self.clips
            .scan_prefix(collection_prefix(rec.id))
            .keys()
            .map(|k| {
                let k = k?;
                clip_of_key(&k).ok_or_else(|| StoreError::Corrupt("clip key length".into()))
            })
            .collect()
    }

    /// Whether the clip is stored (no decoding: a query asks this for every
    /// clip it shows when the collection changed since its index was built).
    pub fn clip_exists(&self, rec: &CollectionRecord, id: u64) -> Result<bool, StoreError> {
        Ok(self.clips.contains_key(clip_key(rec.id, id))?)
    }

    /// The original bytes, exactly as uploaded (their length checked
    /// against the metadata).
    pub fn clip_bvh(&self, rec: &CollectionRecord, id: u64) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(meta) = self.clip_meta(rec, id)? else {
            return Ok(None);
        };
        let key = clip_key(rec.id, id);
        self.read_clip_value(&self.clip_bvh, &key, |bytes| {
            if bytes.len() as u64 == meta.bytes {
                Ok(bytes)
            } else {
                Err(StoreError::Corrupt(format!(
                    "clip {id:016x} has {} bytes stored, its metadata says {}",
                    bytes.len(),
                    meta.bytes
                )))
            }
        })
    }

    pub fn clip(&self, rec: &CollectionRecord, id: u64) -> Result<Option<StoredClip>, StoreError> {
        let Some(meta) = self.clip_meta(rec, id)? else {
            return Ok(None);
        };
        let clip = self.read_clip_value(&self.clip_pose, &clip_key(rec.id, id), |p| {
            Ok(codec::decode_clip(&p)?)
        })?;
        Ok(clip.map(|clip| StoredClip { meta, clip }))
    }

    /// Every clip of the collection, in id order. sled has no snapshots: a
    /// caller that needs a consistent set compares the collection's
    /// `revision` before and after reading.
    pub fn all_clips(&self, rec: &CollectionRecord) -> Result<Vec<StoredClip>, StoreError> {
        let prefix = collection_prefix(rec.id);
        let mut out = Vec::new();
        for item in self.clips.scan_prefix(prefix) {
            let (k, m) = item?;
            let key = stored_clip_key(&k)?;
            let Some(clip) =
                self.read_clip_value(&self.clip_pose, &key, |p| Ok(codec::decode_clip(&p)?))?
            else {
                continue;
            };
            out.push(StoredClip {
                meta: serde_json::from_slice(&m)?,
                clip,
            });
        }
        Ok(out)
    }

    /// Reads a clip's chunked value (`clip_bvh` or `clip_pose`) and checks
    /// it. sled has no snapshots, so a clip deleted while it was read can
    /// come back cut short: that reads as `None`, like a deleted clip (ids
    /// are never reused, so a clip whose metadata is gone stays gone). A
    /// value that fails its check while the clip is still there is damage.
    fn read_clip_value<T>(
        &self,
        tree: &sled::Tree,
        key: &[u8; 16],
        check: impl FnOnce(Vec<u8>) -> Result<T, StoreError>,
    ) -> Result<Option<T>, StoreError> {
        match read_chunks(tree, key).and_then(|value| value.map(check).transpose()) {
            Err(StoreError::Corrupt(_)) if !self.clips.contains_key(key)? => Ok(None),
            other => other,
        }
    }

    /// Removes a clip. Answers false when it did not exist.
    pub async fn delete_clip(&self, collection: &str, id: u64) -> Result<bool, StoreError> {
        let removed = (
            &self.collections,
            &self.clips,
            &self.clip_bvh,
            &self.clip_pose,
            &self.clip_sha,
        )
            .transaction(|(colls, clips, bvh, pose, sha)| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(false);
                };
                let key = clip_key(rec.id, id);
                let Some(m) = clips.remove(&key)? else {
                    return Ok(false);
                };
                let m: ClipMeta =
                    serde_json::from_slice(&m).or_else(|e| abort(Abort::Corrupt(e.to_string())))?;
                remove_chunks(bvh, &key)?;
                remove_chunks(pose, &key)?;
                let mut digest = [0u8; 32];
                if hex::decode_to_slice(&m.sha256, &mut digest).is_ok() {
                    sha.remove(&sha_key(rec.id, &digest)[..])?;
                }
                rec.clips = rec.clips.saturating_sub(1);
                rec.frames = rec.frames.saturating_sub(m.frames);
                rec.revision += 1;
                if rec.clips == 0 {
                    // An empty collection takes the skeleton of its next upload.
                    rec.skeleton = None;
                    rec.mixed_rigs = false;
                }
                write_collection(colls, &rec)?;
                Ok(true)
            })
            .map_err(from_tx)?;
        if removed {
            self.flush().await?;
        }
        Ok(removed)
    }
}

impl Store {
    // ---- index generations -------------------------------------------

    /// Stores `data` as a new index generation of the collection, built from
    /// clip `revision`, and makes it current. The chunks are written and
    /// flushed before one transaction moves the pointer, so a crash at any
    /// point leaves the previous generation current. Older generations'
    /// chunks are removed afterwards. Answers `None` when the collection was
    /// deleted meanwhile (its chunks are removed again).
    pub async fn write_generation(
        &self,
        collection: &str,
        revision: u64,
        build_seconds: f64,
        data: Vec<u8>,
    ) -> Result<Option<IndexPointer>, StoreError> {
        let name = collection.to_owned();
        let written = self.blocking(move |s| s.write_chunks(&name, data)).await?;
        let Some(WrittenChunks {
            collection_id: id,
            generation,
            chunks,
            bytes,
            sha256,
        }) = written
        else {
            return Ok(None);
        };
        self.flush().await?;
        let pointer = IndexPointer {
            generation,
            revision,
            bytes,
            chunks,
            sha256,
            built_at: now_rfc3339(),
            build_seconds,
            delta: None,
        };
        let switched = self
            .collections
            .transaction(|colls| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(false);
                };
                rec.index = Some(pointer.clone());
                write_collection(colls, &rec)?;
                Ok(true)
            })
            .map_err(from_tx)?;
        self.flush().await?;
        let rec = self.collection(collection)?.filter(|r| r.id == id);
        // Tens of thousands of keys at 64x: off the runtime's threads.
        self.blocking(move |s| s.remove_unused_generations_of(id, rec.as_ref()))
            .await?;
        self.flush().await?;
        Ok(switched.then_some(pointer))
    }

    fn write_chunks(
        &self,
        collection: &str,
        data: Vec<u8>,
    ) -> Result<Option<WrittenChunks>, StoreError> {
        // Hand out the generation number first, so two builds never share one.
        let reserved = self
            .collections
            .transaction(|colls| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(None);
                };
                rec.last_generation += 1;
                write_collection(colls, &rec)?;
                Ok(Some((rec.id, rec.last_generation)))
            })
            .map_err(from_tx)?;
        let Some((id, generation)) = reserved else {
            return Ok(None);
        };
        // One insert at a time, not one batch: a sled batch (or
        // transaction) holds sled's process-wide write lock while it runs,
        // and every read waits, the searches' included; a 64x generation
        // is 70,000 chunks. The chunks need no atomicity of their own: the
        // pointer's transaction publishes them.
        let mut chunks = 0u32;
        for (i, chunk) in data.chunks(CHUNK).enumerate() {
            let n = u32::try_from(i).map_err(|_| StoreError::Corrupt("index too large".into()))?;
            self.index
                .insert(&index_chunk_key(id, generation, n)[..], chunk)?;
            chunks = n + 1;
        }
        let sha256 = hex::encode(sha2::Sha256::digest(&data));
        Ok(Some(WrittenChunks {
            collection_id: id,
            generation,
            chunks,
            bytes: data.len() as u64,
            sha256,
        }))
    }

    /// The current generation's bytes, checked against the stored length and
    /// SHA-256; `None` when the collection has no index.
    pub fn read_generation(&self, rec: &CollectionRecord) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(p) = &rec.index else { return Ok(None) };
        self.read_chunks_of(rec.id, p.generation, p.chunks, p.bytes, &p.sha256)
            .map(Some)
    }

    /// Stores `data` as the incremental generation served on top of full
    /// generation `base` at clip `revision`, and makes it current: chunks
    /// written and flushed, then one transaction moves the pointer's delta,
    /// so a crash leaves the previous delta (or none) current. Answers
    /// `None` (and removes the chunks) when the collection is gone or its
    /// current full generation is no longer `base` (a full build swapped
    /// in meanwhile).
    pub async fn write_delta(
        &self,
        collection: &str,
        base: u64,
        revision: u64,
        build_seconds: f64,
        data: Vec<u8>,
    ) -> Result<Option<DeltaPointer>, StoreError> {
        let name = collection.to_owned();
        let written = self.blocking(move |s| s.write_chunks(&name, data)).await?;
        let Some(w) = written else {
            return Ok(None);
        };
        self.flush().await?;
        let pointer = DeltaPointer {
            generation: w.generation,
            revision,
            bytes: w.bytes,
            chunks: w.chunks,
            sha256: w.sha256,
            built_at: now_rfc3339(),
            build_seconds,
        };
        // `Ok(replaced)`: switched, from the incremental generation
        // `replaced` (if any); `Err(())`: not switched.
        let switched = self
            .collections
            .transaction(|colls| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(Err(()));
                };
                let replaced = match rec.index.as_mut() {
                    Some(p) if p.generation == base => {
                        p.delta.replace(pointer.clone()).map(|d| d.generation)
                    }
                    _ => return Ok(Err(())),
                };
                write_collection(colls, &rec)?;
                Ok(Ok(replaced))
            })
            .map_err(from_tx)?;
        self.flush().await?;
        // Only the one generation this write made unused goes: a scan of
        // every chunk key of the collection (a full generation of a large
        // library is tens of thousands) would cost each step more than the
        // step itself. What a crash leaves behind goes at the next start
        // (`remove_orphan_generations`) or the next full build.
        let unused = match switched {
            Ok(replaced) => replaced,
            Err(()) => Some(w.generation),
        };
        if let Some(g) = unused {
            self.blocking(move |s| s.remove_generation(w.collection_id, g))
                .await?;
        }
        Ok(switched.is_ok().then_some(pointer))
    }

    /// Removes the chunks of generation `generation` of collection `id`.
    fn remove_generation(&self, id: u64, generation: u64) -> Result<(), StoreError> {
        self.remove_chunks(|_| true, &generation_prefix(id, generation))
            .map(drop)
    }

    /// Removes the index chunks under `prefix` that `doomed` names, one at
    /// a time for the reason `write_chunks` gives (unused chunks need no
    /// atomicity either: no pointer names them).
    fn remove_chunks(
        &self,
        doomed: impl Fn(&[u8]) -> bool,
        prefix: &[u8],
    ) -> Result<usize, StoreError> {
        let mut removed = 0;
        for item in self.index.scan_prefix(prefix).keys() {
            let k = item?;
            if doomed(&k) {
                self.index.remove(k)?;
                removed += 1;
            }
        }
        Ok(removed)
    }

    /// The current incremental generation's bytes, checked like a full
    /// generation's; `None` when the current generation is a full one.
    pub fn read_delta(&self, rec: &CollectionRecord) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(d) = rec.index.as_ref().and_then(|p| p.delta.as_ref()) else {
            return Ok(None);
        };
        self.read_chunks_of(rec.id, d.generation, d.chunks, d.bytes, &d.sha256)
            .map(Some)
    }

    fn read_chunks_of(
        &self,
        id: u64,
        generation: u64,
        chunks: u32,
        bytes: u64,
        sha256: &str,
    ) -> Result<Vec<u8>, StoreError> {
        let mut data = Vec::with_capacity(usize::try_from(bytes).unwrap_or(0).min(1 << 30));
        for n in 0..chunks {
            let chunk = self
                .index
                .get(index_chunk_key(id, generation, n))?
                .ok_or_else(|| {
                    StoreError::Corrupt(format!("generation {generation} lacks chunk {n}"))
                })?;
            data.extend_from_slice(&chunk);
        }
        if data.len() as u64 != bytes || hex::encode(sha2::Sha256::digest(&data)) != sha256 {
            return Err(StoreError::Corrupt(format!(
                "generation {generation} does not match its checksum"
            )));
        }
        Ok(data)
    }

    /// Removes index chunks that no collection's pointer names: left by a
    /// crash mid-build, or by a deleted collection. Run at start-up.
    pub fn remove_orphan_generations(&self) -> Result<usize, StoreError> {
        let records = self.collections()?;
        let removed = self.remove_chunks(
            |k| {
                let coll = decode_u64(k.get(..8).unwrap_or(&[])).unwrap_or(u64::MAX);
                let generation = generation_of_chunk_key(k);
                !records.iter().any(|r| {
                    r.id == coll && generation.is_some_and(|g| current_generations(r).contains(&g))
                })
            },
            &[],
        )?;
        self.db.flush()?;
        Ok(removed)
    }

    /// Removes the chunks of collection `id` except those of `rec`'s current
    /// generation (all of them when the collection is gone).
    fn remove_unused_generations_of(
        &self,
        id: u64,
        rec: Option<&CollectionRecord>,
    ) -> Result<(), StoreError> {
        let current = rec.map(current_generations).unwrap_or_default();
        self.remove_chunks(
            |k| generation_of_chunk_key(k).is_none_or(|g| !current.contains(&g)),
            &collection_prefix(id),
        )?;
        Ok(())
    }
}

/// The generations whose chunks a collection's pointer names: the full
/// one and the incremental one on top of it.
fn current_generations(rec: &CollectionRecord) -> Vec<u64> {
    rec.index
        .iter()
        .flat_map(|p| std::iter::once(p.generation).chain(p.delta.as_ref().map(|d| d.generation)))
        .collect()
}

fn read_collection(colls: &TransactionalTree, name: &str) -> TxResult<Option<CollectionRecord>> {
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

fn new_collection(meta: &TransactionalTree, name: &str) -> TxResult<CollectionRecord> {
    Ok(CollectionRecord::empty(
        next_id(meta, KEY_NEXT_COLLECTION_ID)?,
        name,
    ))
}

impl CollectionRecord {
    /// A collection created now: default settings, no clips, no index.
    fn empty(id: u64, name: &str) -> CollectionRecord {
        CollectionRecord {
            id,
            name: name.to_owned(),
            created_at: now_rfc3339(),
            settings: serde_json::Value::Object(Default::default()),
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

/// A key read back from `clips`, which must be a `clip_key`.
fn stored_clip_key(k: &[u8]) -> Result<[u8; 16], StoreError> {
    k.try_into()
        .map_err(|_| StoreError::Corrupt("clip key length".into()))
}

/// Writes `value` as the chunks of `key` (`keys::clip_chunk_key`, at most
/// `CHUNK` bytes each), inside the caller's transaction. An empty value
/// is one empty chunk, so that it reads back as stored.
fn insert_chunks(tree: &TransactionalTree, key: &[u8; 16], value: &[u8]) -> TxResult<()> {
    let mut chunks = value.chunks(CHUNK);
    let first = chunks.next().unwrap_or_default();
    for (n, chunk) in std::iter::once(first).chain(chunks).enumerate() {
        let n = u32::try_from(n)
            .or_else(|_| abort(Abort::Corrupt("value too large to store".into())))?;
        tree.insert(&clip_chunk_key(key, n)[..], chunk)?;
    }
    Ok(())
}

/// Removes every chunk of `key`, inside the caller's transaction. Chunks
/// are numbered from 0 without gaps, so the first missing one is the end.
fn remove_chunks(tree: &TransactionalTree, key: &[u8; 16]) -> TxResult<()> {
    for n in 0..=u32::MAX {
        if tree.remove(&clip_chunk_key(key, n)[..])?.is_none() {
            break;
        }
    }
    Ok(())
}

/// The chunks of `key` read back in order and put together; `None` when
/// there are none. A gap in their numbers is damage.
fn read_chunks(tree: &sled::Tree, key: &[u8; 16]) -> Result<Option<Vec<u8>>, StoreError> {
    let mut value = Vec::new();
    let mut count = 0u32;
    for item in tree.scan_prefix(key) {
        let (k, chunk) = item?;
        if chunk_of_clip_chunk_key(&k) != Some(count) {
            return Err(StoreError::Corrupt(format!(
                "chunk {count} of a clip value is missing"
            )));
        }
        value.extend_from_slice(&chunk);
        count += 1;
    }
    Ok((count > 0).then_some(value))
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

/// A generation's chunks, written and not yet pointed at.
struct WrittenChunks {
    collection_id: u64,
    generation: u64,
    chunks: u32,
    bytes: u64,
    sha256: String,
}
