//! What the store keeps in memory of each collection: its record and its
//! clips' ids, equal to what sled holds after every committed write.
//!
//! Why: every search reads its collection's record, and while changes are
//! pending asks whether each clip it shows is still stored. In sled those
//! reads wait for any running transaction (a transaction holds a
//! process-wide lock that every read takes), and a transaction can stall
//! for the log's segment work; with uploads arriving, searches spent a
//! third of their time so. From memory they wait for nothing.
//!
//! Invariant: a write method of the store updates this after its
//! transaction commits, while it holds `writes`, so updates are applied in
//! commit order and a reader never sees a record older than one it saw.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Mutex, MutexGuard, RwLock};

use super::{CollectionRecord, StoreError, keys};
use crate::domain::{ClipId, CollectionName};

struct Cached {
    record: CollectionRecord,
    ids: BTreeSet<ClipId>,
}

pub(super) struct Memory {
    collections: RwLock<BTreeMap<CollectionName, Cached>>,
    writes: Mutex<()>,
}

impl Memory {
    /// Every collection's record and clip ids, read from the trees.
    pub(super) fn load(collections: &sled::Tree, clips: &sled::Tree) -> Result<Memory, StoreError> {
        let mut by_id: BTreeMap<u64, Cached> = BTreeMap::new();
        for v in collections.iter().values() {
            let record: CollectionRecord = serde_json::from_slice(&v?)?;
            by_id.insert(
                record.id,
                Cached {
                    record,
                    ids: BTreeSet::new(),
                },
            );
        }
        for k in clips.iter().keys() {
            let k = k?;
            let collection = keys::decode_u64(k.get(..8).unwrap_or(&[]))
                .ok_or_else(|| StoreError::Corrupt("clip key length".into()))?;
            let clip = keys::clip_of_key(&k)
                .ok_or_else(|| StoreError::Corrupt("clip key length".into()))?;
            // A clip of no collection (none is left by a delete, which is one
            // transaction) would be unreachable anyway.
            if let Some(c) = by_id.get_mut(&collection) {
                c.ids.insert(ClipId(clip));
            }
        }
        let collections = by_id
            .into_values()
            .map(|c| (c.record.name.clone(), c))
            .collect();
        Ok(Memory {
            collections: RwLock::new(collections),
            writes: Mutex::new(()),
        })
    }

    /// Held by a write from before its transaction until its update here.
    pub(super) fn writing(&self) -> MutexGuard<'_, ()> {
        self.writes.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<CollectionName, Cached>> {
        self.collections.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, BTreeMap<CollectionName, Cached>> {
        self.collections.write().unwrap_or_else(|e| e.into_inner())
    }

    pub(super) fn record(&self, name: &CollectionName) -> Option<CollectionRecord> {
        self.read().get(name).map(|c| c.record.clone())
    }

    /// Every record, by name.
    pub(super) fn records(&self) -> Vec<CollectionRecord> {
        self.read().values().map(|c| c.record.clone()).collect()
    }

    /// Whether clip `id` of the collection `rec` names is stored (false
    /// when the name is now another collection's).
    pub(super) fn has_clip(&self, rec: &CollectionRecord, id: ClipId) -> bool {
        self.read()
            .get(&rec.name)
            .is_some_and(|c| c.record.id == rec.id && c.ids.contains(&id))
    }

    /// The collection's clip ids, ascending.
    pub(super) fn clip_ids(&self, rec: &CollectionRecord) -> Vec<ClipId> {
        self.read()
            .get(&rec.name)
            .filter(|c| c.record.id == rec.id)
            .map(|c| c.ids.iter().copied().collect())
            .unwrap_or_default()
    }

    /// A committed record, its clips unchanged (a new collection has none).
    pub(super) fn put(&self, record: CollectionRecord) {
        self.changed(record, &[], None);
    }

    /// A committed record with clips `added` stored and `removed` gone.
    pub(super) fn changed(
        &self,
        record: CollectionRecord,
        added: &[ClipId],
        removed: Option<ClipId>,
    ) {
        let mut all = self.write();
        let c = all.entry(record.name.clone()).or_insert_with(|| Cached {
            record: record.clone(),
            ids: BTreeSet::new(),
        });
        if c.record.id != record.id {
            // The name is a new collection's.
            c.ids.clear();
        }
        c.ids.extend(added.iter().copied());
        if let Some(r) = removed {
            c.ids.remove(&r);
        }
        c.record = record;
    }

    pub(super) fn forget(&self, name: &CollectionName) {
        self.write().remove(name);
    }
}
