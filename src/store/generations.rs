//! Index generations in the store: a full generation's or a delta's
//! bytes as 4 KiB chunks under `(collection, generation, n)`, written
//! and flushed before one small transaction points the collection at
//! them, and removed when no pointer names them.

use super::*;

impl Store {
    // ---- index generations -------------------------------------------

    /// Changes the collection's record in one transaction and in memory
    /// (under the memory's write lock, so in commit order): `change` edits
    /// the record read in the transaction and answers `Some` to commit it,
    /// `None` to leave it as it is. `None` too when there is no such
    /// collection.
    fn update_record<T>(
        &self,
        collection: &CollectionName,
        change: impl Fn(&mut CollectionRecord) -> Option<T>,
    ) -> Result<Option<T>, StoreError> {
        let _writing = self.memory.writing();
        let changed = self
            .collections
            .transaction(|colls| {
                let Some(mut rec) = read_collection(colls, collection)? else {
                    return Ok(None);
                };
                let Some(out) = change(&mut rec) else {
                    return Ok(None);
                };
                write_collection(colls, &rec)?;
                Ok(Some((out, rec)))
            })
            .map_err(from_tx)?;
        Ok(changed.map(|(out, rec)| {
            self.memory.put(rec);
            out
        }))
    }

    /// Stores `data` as a new index generation of the collection, built from
    /// clip `revision`, and makes it current. The chunks are written and
    /// flushed before one transaction moves the pointer, so a crash at any
    /// point leaves the previous generation current. Older generations'
    /// chunks are removed afterwards. Answers `None` when the collection was
    /// deleted meanwhile (its chunks are removed again).
    pub async fn write_generation(
        &self,
        collection: &CollectionName,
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
            .update_record(collection, |rec| {
                rec.index = Some(pointer.clone());
                Some(())
            })?
            .is_some();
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
        collection: &CollectionName,
        data: Vec<u8>,
    ) -> Result<Option<WrittenChunks>, StoreError> {
        // Hand out the generation number first, so two builds never share one.
        let Some((id, generation)) = self.update_record(collection, |rec| {
            rec.last_generation += 1;
            Some((rec.id, rec.last_generation))
        })?
        else {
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
        let sha256 = Digest::of(&data);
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

    /// Stores `data` as a record of the collection's incremental generation
    /// on top of full generation `base`, bringing it to clip `revision`,
    /// and makes it current: written and flushed before the pointer moves,
    /// so a crash leaves the previous delta (or none) current. `extends`:
    /// the delta generation whose records `data` follows (a diff of one
    /// step), or `None` for a whole delta that replaces any before it.
    /// Answers `None` (and removes the chunks) when the collection is gone,
    /// its current full generation is no longer `base` (a full build
    /// swapped in meanwhile) or its delta is not `extends`.
    pub async fn write_delta(
        &self,
        collection: &CollectionName,
        base: u64,
        extends: Option<u64>,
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
            last: DeltaRecord {
                generation: w.generation,
                bytes: w.bytes,
                chunks: w.chunks,
                sha256: w.sha256,
            },
            revision,
            built_at: now_rfc3339(),
            build_seconds,
            earlier: Vec::new(),
        };
        // `Some((pointer, replaced))`: switched, from the delta records
        // `replaced` (those a whole delta makes unused); `None`: not.
        let switched = self.update_record(collection, |rec| {
            let p = rec.index.as_mut().filter(|p| p.generation == base)?;
            let mut next = pointer.clone();
            let replaced = match (extends, p.delta.as_ref()) {
                (None, current) => {
                    current.map_or_else(Vec::new, |d| d.records().map(|r| r.generation).collect())
                }
                (Some(g), Some(current)) if current.last.generation == g => {
                    next.earlier = current.records().collect();
                    Vec::new()
                }
                (Some(_), _) => return None,
            };
            p.delta = Some(next.clone());
            Some((next, replaced))
        })?;
        self.flush().await?;
        // Only the generations this write made unused go: a scan of every
        // chunk key of the collection (a full generation of a large library
        // is tens of thousands) would cost each step more than the step
        // itself. What a crash leaves behind goes at the next start
        // (`remove_orphan_generations`) or the next full build.
        let (pointer, unused) = match switched {
            Some((next, replaced)) => (Some(next), replaced),
            None => (None, vec![w.generation]),
        };
        if !unused.is_empty() {
            self.blocking(move |s| {
                unused
                    .iter()
                    .try_for_each(|&g| s.remove_generation(w.collection_id, g))
            })
            .await?;
        }
        Ok(pointer)
    }

    /// Removes the chunks of generation `generation` of collection `id`.
    fn remove_generation(&self, id: u64, generation: u64) -> Result<(), StoreError> {
        self.remove_index_chunks(|_| true, &generation_prefix(id, generation))
            .map(drop)
    }

    /// Removes the index chunks under `prefix` that `doomed` names, one at
    /// a time for the reason `write_chunks` gives (unused chunks need no
    /// atomicity either: no pointer names them).
    fn remove_index_chunks(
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

    /// The current incremental generation's records, oldest first, each
    /// checked like a full generation's bytes; `None` when the current
    /// generation is a full one.
    pub fn read_delta(&self, rec: &CollectionRecord) -> Result<Option<Vec<Vec<u8>>>, StoreError> {
        let Some(d) = rec.index.as_ref().and_then(|p| p.delta.as_ref()) else {
            return Ok(None);
        };
        d.records()
            .map(|r| self.read_chunks_of(rec.id, r.generation, r.chunks, r.bytes, &r.sha256))
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    }

    fn read_chunks_of(
        &self,
        id: u64,
        generation: u64,
        chunks: u32,
        bytes: u64,
        sha256: &Digest,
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
        if data.len() as u64 != bytes || Digest::of(&data) != *sha256 {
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
        let removed = self.remove_index_chunks(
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
        self.remove_index_chunks(
            |k| generation_of_chunk_key(k).is_none_or(|g| !current.contains(&g)),
            &collection_prefix(id),
        )?;
        Ok(())
    }
}

/// The generations whose chunks a collection's pointer names: the full
/// one and the records of the incremental one on top of it.
fn current_generations(rec: &CollectionRecord) -> Vec<u64> {
    rec.index
        .iter()
        .flat_map(|p| {
            let records = p
                .delta
                .iter()
                .flat_map(|d| d.records().map(|r| r.generation));
            std::iter::once(p.generation).chain(records)
        })
        .collect()
}

/// A generation's chunks, written and not yet pointed at.
struct WrittenChunks {
    collection_id: u64,
    generation: u64,
    chunks: u32,
    bytes: u64,
    sha256: Digest,
}
