//! The background index builder and the indexes being served.
//!
//! Threading contract: one worker task per service (`run`) owns building.
//! Any handler may call `mark_stale` (after its write is committed and
//! flushed) and `current`; neither blocks. A build reads the collection's
//! clips, runs the pipeline on the blocking pool under `catch_unwind`,
//! writes the index to the store as a new generation and only then swaps
//! the served index, so queries always see a complete generation. A failed
//! or panicking build is recorded in the status and the previous
//! generation keeps serving. Rebuilds are coalesced: a collection is queued
//! once however many changes arrive, and the worker waits `debounce` after
//! the last change before building.

use std::collections::{HashMap, VecDeque};
use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

use super::metrics::Histogram;
use crate::core::bvh::Clip;
use crate::core::index::{self, Index, IndexSettings, Stage};
use crate::store::Store;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Empty,
    Queued,
    Building,
    Ready,
    Failed,
}

impl State {
    pub const ALL: [State; 5] = [
        State::Empty,
        State::Queued,
        State::Building,
        State::Ready,
        State::Failed,
    ];

    /// The name in the index status, the metrics and error messages.
    pub fn as_str(self) -> &'static str {
        match self {
            State::Empty => "empty",
            State::Queued => "queued",
            State::Building => "building",
            State::Ready => "ready",
            State::Failed => "failed",
        }
    }
}

impl serde::Serialize for State {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

/// What `GET /collections/{c}/index` shows, besides the served index.
#[derive(Debug, Clone)]
pub struct Status {
    pub state: State,
    pub stage: Option<&'static str>,
    pub progress: f64,
    pub last_error: Option<String>,
    pub builds: u64,
}

impl Default for Status {
    fn default() -> Self {
        Status {
            state: State::Empty,
            stage: None,
            progress: 0.0,
            last_error: None,
            builds: 0,
        }
    }
}

/// Builds since start-up, for `/metrics`: they outlive a deleted
/// collection's status, so the counters never go back.
#[derive(Debug, Clone, Default)]
pub struct BuildTotals {
    pub succeeded: u64,
    pub failed: u64,
    /// Seconds of each successful build (pipeline and stored generation).
    pub seconds: Histogram,
}

/// A served index and what maps its clip positions to stored clips.
pub struct Served {
    pub generation: u64,
    pub revision: u64,
    pub built_at: String,
    pub build_seconds: f64,
    /// The most heap the build needed above what the server held when it
    /// started (`None` for a generation loaded at start-up, or without the
    /// counting allocator).
    pub peak_bytes: Option<u64>,
    /// Store ids of the index's clips, in index order.
    pub clip_ids: Vec<u64>,
    pub names: Vec<String>,
    pub index: Index,
}

/// The stored form of a generation: ids and names, then the index bytes.
fn encode_generation(ids: &[u64], names: &[String], index: &Index) -> Vec<u8> {
    let header = serde_json::to_vec(&(ids, names)).unwrap_or_default();
    let mut out = Vec::with_capacity(8 + header.len());
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&index.to_bytes());
    out
}

fn decode_generation(bytes: &[u8]) -> Result<(Vec<u64>, Vec<String>, Index), String> {
    let n = bytes.get(..8).ok_or("truncated generation")?;
    let n = usize::try_from(u64::from_le_bytes(n.try_into().map_err(|_| "header")?))
        .map_err(|_| "header")?;
    let header = bytes
        .get(8..8usize.saturating_add(n))
        .ok_or("truncated generation header")?;
    let (ids, names): (Vec<u64>, Vec<String>) =
        serde_json::from_slice(header).map_err(|e| e.to_string())?;
    let index = Index::from_bytes(&bytes[8 + n..]).map_err(|e| e.to_string())?;
    if ids.len() != index.clips() || names.len() != ids.len() {
        return Err("generation header does not match its index".into());
    }
    Ok((ids, names, index))
}

pub struct Indexer {
    store: Store,
    queue: Mutex<VecDeque<String>>,
    status: Mutex<HashMap<String, Status>>,
    served: RwLock<HashMap<String, Arc<Served>>>,
    totals: Mutex<BuildTotals>,
    last_change: Mutex<Instant>,
    wake: Notify,
    debounce: Duration,
}

/// What one worker step did.
#[derive(Debug, PartialEq)]
pub enum Outcome {
    Built {
        collection: String,
        generation: u64,
    },
    Failed {
        collection: String,
        error: String,
    },
    /// Too few clips to index, or the collection is gone.
    Skipped {
        collection: String,
    },
    /// Clips changed while they were read: queued again.
    Requeued {
        collection: String,
    },
}

impl Indexer {
    /// Loads every collection's current generation and serves it at once;
    /// collections whose clips changed since (or that never got an index)
    /// are queued.
    pub fn start(store: Store, debounce: Duration) -> Arc<Indexer> {
        let ix = Arc::new(Indexer {
            store,
            queue: Mutex::new(VecDeque::new()),
            status: Mutex::new(HashMap::new()),
            served: RwLock::new(HashMap::new()),
            totals: Mutex::new(BuildTotals::default()),
            last_change: Mutex::new(Instant::now()),
            wake: Notify::new(),
            debounce,
        });
        if let Err(e) = ix.store.remove_orphan_generations() {
            tracing::warn!(%e, "could not remove orphan index generations");
        }
        let records = ix.store.collections().unwrap_or_default();
        for rec in records {
            let mut stale = rec.clips >= index::MIN_CLIPS as u64;
            if let Some(p) = &rec.index {
                match ix
                    .store
                    .read_generation(&rec)
                    .map_err(|e| e.to_string())
                    .and_then(|b| b.ok_or_else(|| "missing".to_owned()))
                    .and_then(|b| decode_generation(&b))
                {
                    Ok((clip_ids, names, index)) => {
                        // Stale too when it was built with other settings
                        // than the collection's now read as: after an
                        // upgrade that changed a preset (the default
                        // preset's move to the canonical body), the old
                        // generation serves until its rebuild is done.
                        let current = IndexSettings::from_json(&rec.settings).ok();
                        stale = p.revision != rec.revision
                            || current.is_some_and(|s| s != *index.settings());
                        let served = Served {
                            generation: p.generation,
                            revision: p.revision,
                            built_at: p.built_at.clone(),
                            build_seconds: p.build_seconds,
                            peak_bytes: None,
                            clip_ids,
                            names,
                            index,
                        };
                        ix.served
                            .write()
                            .unwrap_or_else(|e| e.into_inner())
                            .insert(rec.name.clone(), Arc::new(served));
                        ix.set_status(&rec.name, |s| s.state = State::Ready);
                    }
                    Err(e) => {
                        tracing::warn!(collection = %rec.name, %e, "stored index does not load; rebuilding")
                    }
                }
            }
            if stale {
                ix.mark_stale(&rec.name);
            }
        }
        ix
    }

    fn set_status(&self, name: &str, f: impl FnOnce(&mut Status)) {
        let mut map = self.status.lock().unwrap_or_else(|e| e.into_inner());
        f(map.entry(name.to_owned()).or_default());
    }

    pub fn status(&self, name: &str) -> Status {
        self.status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
            .cloned()
            .unwrap_or_default()
    }

    pub fn build_totals(&self) -> BuildTotals {
        self.totals
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    pub fn current(&self, name: &str) -> Option<Arc<Served>> {
        self.served
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
            .cloned()
    }

    /// Queues a rebuild of `name` (once, however often it is called) and
    /// wakes the worker. Call it after the change is durable.
    pub fn mark_stale(&self, name: &str) {
        {
            let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
            if !q.iter().any(|n| n == name) {
                q.push_back(name.to_owned());
            }
        }
        *self.last_change.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
        self.set_status(name, |s| {
            if s.state != State::Building {
                s.state = State::Queued;
            }
        });
        self.wake.notify_one();
    }

    /// Forgets a deleted collection.
    pub fn forget(&self, name: &str) {
        self.queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .retain(|n| n != name);
        self.served
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .remove(name);
        self.status
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(name);
    }

    /// The worker: waits for work, lets a burst of changes settle, builds.
    pub async fn run(self: Arc<Self>) {
        loop {
            if self
                .queue
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .is_empty()
            {
                self.wake.notified().await;
            }
            // Debounce: wait until no change arrived for `debounce`.
            loop {
                let since = self
                    .last_change
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .elapsed();
                if since >= self.debounce {
                    break;
                }
                tokio::time::sleep(self.debounce - since).await;
            }
            if let Some(outcome) = self.try_execute_task().await {
                tracing::info!(?outcome, "index task");
            }
        }
    }

    /// Builds the first queued collection, if any: one step of the worker,
    /// callable from tests.
    pub async fn try_execute_task(self: &Arc<Self>) -> Option<Outcome> {
        let name = self
            .queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop_front()?;
        Some(self.build(&name).await)
    }

    async fn build(self: &Arc<Self>, name: &str) -> Outcome {
        let skipped = Outcome::Skipped {
            collection: name.to_owned(),
        };
        let Ok(Some(rec)) = self.store.collection(name) else {
            return skipped;
        };
        // From here to the stored generation: what the build needs.
        let watch = super::allocator::PeakWatch::start();
        let clips = match self.store.all_clips(&rec) {
            Ok(c) => c,
            Err(e) => return self.fail(name, e.to_string()),
        };
        // sled has no snapshots: a read is consistent when the revision did
        // not move while it ran.
        match self.store.collection(name) {
            Ok(Some(after)) if after.revision == rec.revision => {}
            Ok(Some(_)) => {
                self.mark_stale(name);
                return Outcome::Requeued {
                    collection: name.to_owned(),
                };
            }
            _ => return skipped,
        }
        if clips.len() < index::MIN_CLIPS {
            self.set_status(name, |s| {
                s.state = if self.current(name).is_some() {
                    State::Ready
                } else {
                    State::Empty
                };
            });
            return skipped;
        }
        let settings = match IndexSettings::from_json(&rec.settings).and_then(|s| s.check()) {
            Ok(s) => s,
            Err(e) => return self.fail(name, e.to_string()),
        };
        self.set_status(name, |s| {
            s.state = State::Building;
            s.stage = Some(Stage::Features.name());
            s.progress = 0.0;
        });
        let ids: Vec<u64> = clips.iter().map(|c| c.meta.id).collect();
        let names: Vec<String> = clips.iter().map(|c| c.meta.name.clone()).collect();
        let this = Arc::clone(self);
        let coll = name.to_owned();
        let started = Instant::now();
        let built = tokio::task::spawn_blocking(move || {
            let refs: Vec<&Clip> = clips.iter().map(|c| &c.clip).collect();
            let progress = |stage: Stage, p: f64| {
                this.set_status(&coll, |s| {
                    s.stage = Some(stage.name());
                    s.progress = p;
                })
            };
            std::panic::catch_unwind(AssertUnwindSafe(|| {
                index::build(&refs, &settings, &progress)
            }))
        })
        .await;
        let index = match built {
            Ok(Ok(Ok(index))) => index,
            Ok(Ok(Err(e))) => return self.fail(name, e.to_string()),
            Ok(Err(_)) => return self.fail(name, "the index build panicked".into()),
            Err(e) => return self.fail(name, format!("the index build task failed: {e}")),
        };
        let seconds = started.elapsed().as_secs_f64();
        let bytes = encode_generation(&ids, &names, &index);
        let pointer = match self
            .store
            .write_generation(name, rec.revision, seconds, bytes)
            .await
        {
            Ok(Some(p)) => p,
            Ok(None) => return skipped,
            Err(e) => return self.fail(name, e.to_string()),
        };
        let served = Served {
            generation: pointer.generation,
            revision: pointer.revision,
            built_at: pointer.built_at,
            build_seconds: seconds,
            peak_bytes: watch.peak_bytes().map(|b| b as u64),
            clip_ids: ids,
            names,
            index,
        };
        self.served
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_owned(), Arc::new(served));
        // The build's matrices (and, unless a query still holds it, the
        // replaced generation) are free now: hand their pages back.
        super::allocator::release_freed_memory();
        let queued_again = self
            .queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .any(|n| n == name);
        self.set_status(name, |s| {
            s.state = if queued_again {
                State::Queued
            } else {
                State::Ready
            };
            s.stage = None;
            s.progress = 1.0;
            s.last_error = None;
            s.builds += 1;
        });
        {
            let mut t = self.totals.lock().unwrap_or_else(|e| e.into_inner());
            t.succeeded += 1;
            t.seconds.observe(seconds);
        }
        Outcome::Built {
            collection: name.to_owned(),
            generation: pointer.generation,
        }
    }

    fn fail(&self, name: &str, error: String) -> Outcome {
        tracing::warn!(collection = name, %error, "index build failed; the previous generation keeps serving");
        self.set_status(name, |s| {
            s.state = State::Failed;
            s.stage = None;
            s.last_error = Some(error.clone());
        });
        self.totals.lock().unwrap_or_else(|e| e.into_inner()).failed += 1;
        Outcome::Failed {
            collection: name.to_owned(),
            error,
        }
    }
}
