//! Clips in the store: each clip's original bytes and pose data as 4 KiB
//! chunks (`CHUNK`) with its metadata and content hash, written and
//! removed in one transaction with the collection's record.

use super::*;

impl Store {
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
        collection: &CollectionName,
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
        collection: &CollectionName,
        new: &[NewClip],
    ) -> Result<Vec<Inserted>, StoreError> {
        let poses: Vec<Vec<u8>> = new.iter().map(|n| codec::encode_clip(&n.clip)).collect();
        let skeletons: Vec<StoredSkeleton> = new
            .iter()
            .map(|n| StoredSkeleton::from_skeleton(&n.clip.skeleton))
            .collect();
        let created_at = now_rfc3339();
        let _writing = self.memory.writing();
        let (results, rec) = (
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
                let single_rig = rec.settings.single_rig();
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
                    let skey = sha_key(rec.id, n.sha256.as_bytes());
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
                        id: ClipId(id),
                        name: n.name.clone(),
                        frames: n.clip.frames as u64,
                        frame_time: n.clip.frame_time,
                        joints: n.clip.skeleton.joints.len() as u64,
                        duration_s: n.clip.duration_s(),
                        sha256: n.sha256,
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
                Ok((results, rec))
            })
            .map_err(from_tx)?;
        let created: Vec<ClipId> = results
            .iter()
            .filter_map(|r| match r {
                Inserted::Created(m) => Some(m.id),
                Inserted::Existing(_) => None,
            })
            .collect();
        self.memory.changed(rec, &created, None);
        Ok(results)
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
        id: ClipId,
    ) -> Result<Option<ClipMeta>, StoreError> {
        match self.clips.get(clip_key(rec.id, id.0))? {
            None => Ok(None),
            Some(v) => Ok(Some(serde_json::from_slice(&v)?)),
        }
    }

    /// The ids of the collection's clips, ascending (upload order), from
    /// memory: an incremental step asks which clips came and went.
    pub fn clip_ids(&self, rec: &CollectionRecord) -> Result<Vec<ClipId>, StoreError> {
        Ok(self.memory.clip_ids(rec))
    }

    /// Whether the clip is stored, from memory: a query asks this for every
    /// clip it shows when the collection changed since its index was built.
    pub fn clip_exists(&self, rec: &CollectionRecord, id: ClipId) -> Result<bool, StoreError> {
        Ok(self.memory.has_clip(rec, id))
    }

    /// The original bytes, exactly as uploaded (their length checked
    /// against the metadata).
    pub fn clip_bvh(
        &self,
        rec: &CollectionRecord,
        id: ClipId,
    ) -> Result<Option<Vec<u8>>, StoreError> {
        let Some(meta) = self.clip_meta(rec, id)? else {
            return Ok(None);
        };
        let key = clip_key(rec.id, id.0);
        self.read_clip_value(&self.clip_bvh, &key, |bytes| {
            if bytes.len() as u64 == meta.bytes {
                Ok(bytes)
            } else {
                Err(StoreError::Corrupt(format!(
                    "clip {id} has {} bytes stored, its metadata says {}",
                    bytes.len(),
                    meta.bytes
                )))
            }
        })
    }

    pub fn clip(
        &self,
        rec: &CollectionRecord,
        id: ClipId,
    ) -> Result<Option<StoredClip>, StoreError> {
        let Some(meta) = self.clip_meta(rec, id)? else {
            return Ok(None);
        };
        let clip = self.read_clip_value(&self.clip_pose, &clip_key(rec.id, id.0), |p| {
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
    pub async fn delete_clip(
        &self,
        collection: &CollectionName,
        id: ClipId,
    ) -> Result<bool, StoreError> {
        let writing = self.memory.writing();
        let removed = (
            &self.collections,
            &self.clips,
            &self.clip_bvh,
            &self.clip_pose,
            &self.clip_sha,
        )
            .transaction(|(colls, clips, bvh, pose, sha)| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(None);
                };
                let key = clip_key(rec.id, id.0);
                let Some(m) = clips.remove(&key)? else {
                    return Ok(None);
                };
                let m: ClipMeta =
                    serde_json::from_slice(&m).or_else(|e| abort(Abort::Corrupt(e.to_string())))?;
                remove_chunks(bvh, &key)?;
                remove_chunks(pose, &key)?;
                sha.remove(&sha_key(rec.id, m.sha256.as_bytes())[..])?;
                rec.clips = rec.clips.saturating_sub(1);
                rec.frames = rec.frames.saturating_sub(m.frames);
                rec.revision += 1;
                if rec.clips == 0 {
                    // An empty collection takes the skeleton of its next upload.
                    rec.skeleton = None;
                    rec.mixed_rigs = false;
                }
                write_collection(colls, &rec)?;
                Ok(Some(rec))
            })
            .map_err(from_tx)?;
        let Some(rec) = removed else {
            return Ok(false);
        };
        self.memory.changed(rec, &[], Some(id));
        drop(writing);
        self.flush().await?;
        Ok(true)
    }
}

/// A key read back from `clips`, which must be a `clip_key`.
pub(super) fn stored_clip_key(k: &[u8]) -> Result<[u8; 16], StoreError> {
    k.try_into()
        .map_err(|_| StoreError::Corrupt("clip key length".into()))
}

/// Writes `value` as the chunks of `key` (`keys::clip_chunk_key`, at most
/// `CHUNK` bytes each), inside the caller's transaction. An empty value
/// is one empty chunk, so that it reads back as stored.
pub(super) fn insert_chunks(
    tree: &TransactionalTree,
    key: &[u8; 16],
    value: &[u8],
) -> TxResult<()> {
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
pub(super) fn remove_chunks(tree: &TransactionalTree, key: &[u8; 16]) -> TxResult<()> {
    for n in 0..=u32::MAX {
        if tree.remove(&clip_chunk_key(key, n)[..])?.is_none() {
            break;
        }
    }
    Ok(())
}

/// The chunks of `key` read back in order and put together; `None` when
/// there are none. A gap in their numbers is damage.
pub(super) fn read_chunks(
    tree: &sled::Tree,
    key: &[u8; 16],
) -> Result<Option<Vec<u8>>, StoreError> {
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
