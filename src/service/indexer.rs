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
//!
//! Incremental generations (issue 16): a queued collection whose served
//! index was built with its current settings is brought up to date without
//! a rebuild. The worker compares the stored clip ids with the served ones,
//! reads only the added clips, and `Delta::apply` adds and removes them on
//! the blocking pool; the delta is written to the store as its own small
//! generation on top of the full one (`Store::write_delta`) and only then
//! served. A full build runs when there is no index, the settings changed,
//! a rebuild was asked for, or when it pays (`full_build_due`); the worker
//! runs it as a task of its own, so incremental steps go on meanwhile
//! against the old base, and the finished build is swapped in like any
//! generation (the changes it missed follow as an incremental step on it).

use std::collections::{HashMap, VecDeque};
use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

use super::compute::PoolError;
use super::metrics::Histogram;
use crate::core::bvh::Clip;
use crate::core::index::{self, Answer, Delta, Depth, Index, IndexError, Scan, Stage};
use crate::domain::{ClipId, CollectionName};
use crate::store::Store;
use crate::store::format::{
    GenerationHeader, decode_delta, decode_generation, encode_delta_record, encode_generation,
};

/// A full rebuild is due when the clips added and removed since the last
/// full build exceed this share of the clips it was built from: then
/// landmarks, pose clusters and sets have drifted enough from the library
/// to pay for one (at 64x a rebuild costs minutes of both cores).
pub const REBUILD_SHARE: f64 = 0.10;
/// ... or after this many incremental steps, whatever their size: each step
/// rewrites the whole delta record.
pub const REBUILD_STEPS: u64 = 500;

/// The debounce of an incremental step (the configured one when shorter).
pub const INCREMENTAL_DEBOUNCE: Duration = Duration::from_millis(100);

/// The most clips one incremental step takes past the rule: a larger
/// batch waits for a full build.
pub const INCREMENTAL_BATCH: usize = 64;

/// A delta is stored as a whole record and then one record per step (its
/// own changes) until it has this many; the next step stores it whole
/// again. A step then writes about `1/DELTA_RECORDS` of the delta on
/// average instead of all of it (at 64x the sample, after 250 steps, the
/// whole delta is some 8 MB), and a start-up replays at most this many.
pub const DELTA_RECORDS: usize = 16;

/// Whether changes to an index of `base_clips` clips call for a full build.
pub fn full_build_due(base_clips: usize, changes: usize, steps: u64) -> bool {
    changes as f64 > REBUILD_SHARE * base_clips as f64 || steps >= REBUILD_STEPS
}

/// How many more changes an index of `base_clips` clips takes before a
/// full build is due.
pub fn changes_until_full(base_clips: usize, changes: usize) -> usize {
    ((REBUILD_SHARE * base_clips as f64).floor() as usize).saturating_sub(changes)
}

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
    /// Full builds since start-up.
    pub builds: u64,
    /// Incremental steps since start-up.
    pub incremental_steps: u64,
    /// A full build is running (incremental steps go on meanwhile).
    pub full_building: bool,
}

impl Default for Status {
    fn default() -> Self {
        Status {
            state: State::Empty,
            stage: None,
            progress: 0.0,
            last_error: None,
            builds: 0,
            incremental_steps: 0,
            full_building: false,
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

/// A served index and what maps its clip positions to stored clips: a full
/// generation (`base`, with an empty delta) or an incremental one on top
/// of it.
#[derive(Clone)]
pub struct Served {
    /// The generation answers name: the delta's when there is one.
    pub generation: u64,
    /// The full generation under it.
    pub base_generation: u64,
    /// The clip revision the served answers reflect.
    pub revision: u64,
    /// The clip revision the full generation was built from.
    pub base_revision: u64,
    pub built_at: String,
    /// When the full generation was built.
    pub base_built_at: String,
    pub build_seconds: f64,
    /// The most heap the build needed above what the server held when it
    /// started (`None` for a generation loaded at start-up, or without the
    /// counting allocator).
    pub peak_bytes: Option<u64>,
    /// Store ids of the index's clips, in index order: the full
    /// generation's, then those the delta added (removed ones included).
    pub clip_ids: Vec<ClipId>,
    pub names: Vec<String>,
    /// The frame times of the full generation's clips, in index order.
    pub frame_times: Arc<Vec<f64>>,
    /// The full generation's index, shared by the incremental ones on it.
    pub index: Arc<Index>,
    pub delta: Arc<Delta>,
    /// The stored records `delta` is read from (0: none, a full one).
    pub delta_records: usize,
}

impl Served {
    /// The same index, current at clip `revision`.
    fn at_revision(&self, revision: u64) -> Served {
        Served {
            revision,
            ..self.clone()
        }
    }

    /// The query of the served generation (base and delta), spelled out
    /// to `depth`.
    pub fn query(
        &self,
        clip: &Clip,
        exclude: Option<usize>,
        depth: Depth,
    ) -> Result<Answer, IndexError> {
        if self.delta.steps() == 0 {
            self.index
                .query_ranked(clip, exclude, Scan::Candidates, depth)
        } else {
            self.delta
                .query_ranked(&self.index, clip, exclude, Scan::Candidates, depth)
        }
    }

    /// "full" or "incremental".
    pub fn kind(&self) -> &'static str {
        if self.delta.steps() == 0 {
            "full"
        } else {
            "incremental"
        }
    }

    /// Clips the served generation answers with.
    pub fn clips(&self) -> usize {
        self.delta.alive()
    }

    /// Sets the served generation answers with.
    pub fn sets(&self) -> usize {
        self.delta.live_sets()
    }

    /// Clips added and removed since the full generation was built.
    pub fn changes(&self) -> usize {
        self.delta.added() + self.delta.removed()
    }

    fn full(
        pointer: &crate::store::IndexPointer,
        GenerationHeader {
            clip_ids,
            names,
            frame_times,
        }: GenerationHeader,
        index: Index,
        peak_bytes: Option<u64>,
    ) -> Served {
        let delta = Arc::new(Delta::empty(&index));
        Served {
            generation: pointer.generation,
            base_generation: pointer.generation,
            revision: pointer.revision,
            base_revision: pointer.revision,
            built_at: pointer.built_at.clone(),
            base_built_at: pointer.built_at.clone(),
            build_seconds: pointer.build_seconds,
            peak_bytes,
            clip_ids,
            names,
            frame_times: Arc::new(frame_times),
            index: Arc::new(index),
            delta,
            delta_records: 0,
        }
    }
}

/// The frame times of clips `ids` as the store holds them (1/30 s for one
/// it no longer does): for a generation stored without them.
fn stored_frame_times(
    store: &Store,
    rec: &crate::store::CollectionRecord,
    ids: &[ClipId],
) -> Vec<f64> {
    let listed = store.list_clips(rec, usize::MAX, 0).unwrap_or_else(|e| {
        tracing::warn!(collection = %rec.name, %e, "could not read the clips' frame times; taking 1/30 s");
        Vec::new()
    });
    let stored: HashMap<ClipId, f64> = listed.into_iter().map(|m| (m.id, m.frame_time)).collect();
    ids.iter()
        .map(|id| stored.get(id).copied().unwrap_or(1.0 / 30.0))
        .collect()
}

pub struct Indexer {
    store: Store,
    queue: Mutex<VecDeque<CollectionName>>,
    status: Mutex<HashMap<CollectionName, Status>>,
    served: RwLock<HashMap<CollectionName, Arc<Served>>>,
    totals: Mutex<BuildTotals>,
    last_change: Mutex<Instant>,
    wake: Notify,
    debounce: Duration,
    /// Collections whose next step is a full build (asked for, or due).
    full_wanted: Mutex<std::collections::HashSet<CollectionName>>,
    /// Collections with a full build running as its own task.
    full_running: Mutex<std::collections::HashSet<CollectionName>>,
    /// One generation written at a time: a write removes the chunks no
    /// pointer names, which must not include another write's.
    writing: tokio::sync::Mutex<()>,
    /// Where full builds run, from reading the clips to encoding the
    /// generation.
    builds: BuildPool,
}

/// The threads of full builds: a rayon pool of their own, apart from the
/// query pools and from the global pool that incremental steps use, at a
/// lower priority (a higher nice value) than searches. A full build at 64x
/// the sample keeps both cores busy for a minute; at the same priority
/// the searches meanwhile got half the machine (wrk, 8 clients: 221/s,
/// p99 68 ms, against 437/s and 35 ms without a build), at nice 10 they
/// keep most of it (324/s, p99 46 ms), and an idle server still builds at
/// full speed. Under searches without pause a build then takes longer,
/// while incremental steps (at normal priority: a new clip is searchable
/// in well under a second) keep the served index current.
pub struct BuildPool {
    pool: rayon::ThreadPool,
}

impl BuildPool {
    /// `threads` 0: one per core; `nice` is applied on Linux (elsewhere
    /// the threads run at the process's priority).
    pub fn new(threads: usize, nice: i32) -> BuildPool {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("build-{i}"))
            .start_handler(move |_| lower_priority(nice))
            .build()
            .expect("the build pool starts");
        BuildPool { pool }
    }

    /// Runs `work` on the pool, off the async runtime, and waits for it.
    async fn run<T, F>(&self, work: F) -> Result<T, String>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        super::compute::on_pool(&self.pool, work, || {})
            .await
            .map_err(|e| match e {
                PoolError::Panicked(_) => "panicked".to_owned(),
                PoolError::Lost(e) => e,
            })
    }
}

/// The whole delta of `served` grown by a step that added `ids` (named
/// `names`), as one record.
fn whole_delta_record(served: &Served, ids: &[ClipId], names: &[String], delta: &Delta) -> Vec<u8> {
    let from = served.index.clips();
    let all_ids: Vec<ClipId> = served.clip_ids[from..].iter().chain(ids).copied().collect();
    let all_names: Vec<String> = served.names[from..].iter().chain(names).cloned().collect();
    encode_delta_record(&all_ids, &all_names, &delta.to_bytes())
}

/// Sets the calling thread's nice value (Linux keeps one per thread).
fn lower_priority(nice: i32) {
    #[cfg(target_os = "linux")]
    if nice != 0 {
        // SAFETY: setpriority reads no memory of ours; `who` 0 is this
        // thread. A failure (not permitted) leaves the priority as it was.
        let _ = unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    }
    #[cfg(not(target_os = "linux"))]
    let _ = nice;
}

/// What one worker step did.
#[derive(Debug, PartialEq)]
pub enum Outcome {
    Built {
        collection: CollectionName,
        generation: u64,
    },
    /// An incremental generation was written and is served.
    Applied {
        collection: CollectionName,
        generation: u64,
        added: usize,
        removed: usize,
        /// Seconds spent reading the changes, applying them and storing
        /// and serving the generation (logged: what a step costs).
        seconds: [f64; 3],
    },
    /// A full build was started as its own task (the worker loop only).
    Started { collection: CollectionName },
    Failed {
        collection: CollectionName,
        error: String,
    },
    /// Too few clips to index, or the collection is gone.
    Skipped { collection: CollectionName },
    /// Clips changed while they were read: queued again.
    Requeued { collection: CollectionName },
}

impl Indexer {
    /// Loads every collection's current generation and serves it at once;
    /// collections whose clips changed since (or that never got an index)
    /// are queued.
    pub fn start(store: Store, debounce: Duration, builds: BuildPool) -> Arc<Indexer> {
        let ix = Arc::new(Indexer {
            store,
            queue: Mutex::new(VecDeque::new()),
            status: Mutex::new(HashMap::new()),
            served: RwLock::new(HashMap::new()),
            totals: Mutex::new(BuildTotals::default()),
            last_change: Mutex::new(Instant::now()),
            wake: Notify::new(),
            debounce,
            full_wanted: Mutex::new(Default::default()),
            full_running: Mutex::new(Default::default()),
            writing: tokio::sync::Mutex::new(()),
            builds,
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
                    .and_then(|b| decode_generation(&b).map_err(|e| e.to_string()))
                {
                    Ok((mut header, index)) => {
                        if header.frame_times.is_empty() {
                            header.frame_times =
                                stored_frame_times(&ix.store, &rec, &header.clip_ids);
                        }
                        // Stale too when it was built with other settings
                        // than the collection's now read as: after an
                        // upgrade that changed a preset (the default
                        // preset's move to the canonical body), the old
                        // generation serves until its rebuild is done.
                        let current = rec.settings.resolved().ok();
                        let mut served = Served::full(p, header, index, None);
                        // The incremental generation on top, if any: one
                        // that does not load leaves the full one serving,
                        // and the next step redoes its changes.
                        match ix
                            .store
                            .read_delta(&rec)
                            .map_err(|e| e.to_string())
                            .and_then(|b| {
                                b.map(|b| {
                                    decode_delta(&served.index, &b).map_err(|e| e.to_string())
                                })
                                .transpose()
                            }) {
                            Ok(Some((ids, names, delta))) => {
                                if let Some(d) = &p.delta {
                                    served.generation = d.last.generation;
                                    served.revision = d.revision;
                                    served.built_at = d.built_at.clone();
                                    served.build_seconds = d.build_seconds;
                                    served.delta_records = d.earlier.len() + 1;
                                }
                                served.clip_ids.extend(ids);
                                served.names.extend(names);
                                served.delta = Arc::new(delta);
                            }
                            Ok(None) => {}
                            Err(e) => {
                                tracing::warn!(collection = %rec.name, %e, "stored index delta does not load; serving its full generation")
                            }
                        }
                        stale = served.revision != rec.revision
                            || current.is_some_and(|s| s != served.index.settings());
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

    fn set_status(&self, name: &CollectionName, f: impl FnOnce(&mut Status)) {
        let mut map = self.status.lock().unwrap_or_else(|e| e.into_inner());
        f(map.entry(name.to_owned()).or_default());
    }

    pub fn status(&self, name: &CollectionName) -> Status {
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

    pub fn current(&self, name: &CollectionName) -> Option<Arc<Served>> {
        self.served
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(name)
            .cloned()
    }

    /// Queues a rebuild of `name` (once, however often it is called) and
    /// wakes the worker. Call it after the change is durable.
    pub fn mark_stale(&self, name: &CollectionName) {
        {
            let mut q = self.queue.lock().unwrap_or_else(|e| e.into_inner());
            if !q.iter().any(|n| n == name) {
                q.push_back(name.clone());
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

    /// Queues a full rebuild of `name` (`POST .../index/rebuild`, a
    /// settings change): its next step builds from every clip.
    pub fn request_full(&self, name: &CollectionName) {
        self.full_wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_owned());
        self.mark_stale(name);
    }

    /// Whether a full build of `name` is running or asked for.
    pub fn full_pending(&self, name: &CollectionName) -> bool {
        self.full_wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(name)
            || self.full_running(name)
    }

    fn full_running(&self, name: &CollectionName) -> bool {
        self.full_running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(name)
    }

    fn serve(&self, name: &CollectionName, served: Served) {
        self.served
            .write()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_owned(), Arc::new(served));
    }

    /// Forgets a deleted collection.
    pub fn forget(&self, name: &CollectionName) {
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
            // Debounce: wait until no change arrived for `debounce`, or for
            // `INCREMENTAL_DEBOUNCE` when the next collection has a served
            // index (its step costs little, and a new clip should be
            // searchable in seconds).
            let debounce = if self.front_is_served() {
                self.debounce.min(INCREMENTAL_DEBOUNCE)
            } else {
                self.debounce
            };
            loop {
                let since = self
                    .last_change
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .elapsed();
                if since >= debounce {
                    break;
                }
                tokio::time::sleep(debounce - since).await;
            }
            let Some(name) = self.pop() else { continue };
            // A full build runs as its own task, so that incremental steps
            // (of this collection against its old base, and of others) go
            // on while it runs.
            let outcome = match self.plan(&name) {
                Plan::Wait => continue,
                Plan::Full if self.full_running(&name) => {
                    // New settings while another build runs: build again
                    // when it ends.
                    self.full_wanted
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .insert(name.clone());
                    continue;
                }
                Plan::Full => {
                    self.begin_full(&name);
                    let this = Arc::clone(&self);
                    let building = name.clone();
                    tokio::spawn(async move {
                        let outcome = this.full(&building).await;
                        tracing::info!(?outcome, "index task");
                    });
                    // The changes that led to the build are applied to the
                    // old base meanwhile, so they are searchable in seconds
                    // and not when the build ends.
                    match self.plan(&name) {
                        Plan::Incremental(served) if self.moved(&name, &served) => {
                            self.incremental(&name, served).await
                        }
                        _ => continue,
                    }
                }
                Plan::Incremental(served) => self.incremental(&name, served).await,
            };
            tracing::info!(?outcome, "index task");
        }
    }

    /// Whether the front of the queue has a served index: its step is
    /// most likely incremental, or a full build that the rule or a client
    /// asked for, which need not wait for a burst of uploads to end either
    /// (the changes that arrive while it runs follow as steps). The long
    /// debounce is for a collection's first build, so that a bulk import
    /// is built once.
    fn front_is_served(&self) -> bool {
        let front = self
            .queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .front()
            .cloned();
        front.is_some_and(|n| self.current(&n).is_some())
    }

    /// Whether the collection changed since `served` was built.
    fn moved(&self, name: &CollectionName, served: &Served) -> bool {
        matches!(self.store.collection(name), Ok(Some(rec)) if rec.revision != served.revision)
    }

    /// Whether `name` waits in the queue for a step.
    fn queued(&self, name: &CollectionName) -> bool {
        self.queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .any(|n| n == name)
    }

    fn pop(&self) -> Option<CollectionName> {
        self.queue
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .pop_front()
    }

    /// Brings the first queued collection up to date, if any: one step of
    /// the worker, callable from tests. Unlike the worker loop, it waits
    /// for a full build to end.
    pub async fn try_execute_task(self: &Arc<Self>) -> Option<Outcome> {
        let name = self.pop()?;
        Some(match self.plan(&name) {
            Plan::Full | Plan::Wait => {
                self.begin_full(&name);
                self.full(&name).await
            }
            Plan::Incremental(served) => self.incremental(&name, served).await,
        })
    }

    /// What the next step of `name` is: incremental when its served index
    /// was built with the collection's settings and no full build is asked
    /// for, else full.
    fn plan(&self, name: &CollectionName) -> Plan {
        let wanted = self
            .full_wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(name);
        let Some(served) = self.current(name) else {
            return Plan::Full;
        };
        let Ok(Some(rec)) = self.store.collection(name) else {
            return Plan::Full;
        };
        let same = rec
            .settings
            .resolved()
            .is_ok_and(|s| s == served.index.settings());
        if !same {
            return Plan::Full;
        }
        // Every change moves the revision once: at most this many clips
        // came and went since the served generation.
        let pending =
            usize::try_from(rec.revision.saturating_sub(served.revision)).unwrap_or(usize::MAX);
        let room = changes_until_full(served.index.clips(), served.changes());
        let running = self.full_running(name);
        // A batch the rule would not take goes to a full build (a bulk
        // import is no incremental step); a small one is applied even when
        // it crosses the rule, which then asks for a full build.
        let small = pending <= room || pending <= INCREMENTAL_BATCH;
        if running {
            if small {
                Plan::Incremental(served)
            } else {
                Plan::Wait
            }
        } else if wanted || !small {
            Plan::Full
        } else {
            Plan::Incremental(served)
        }
    }

    fn begin_full(&self, name: &CollectionName) {
        self.full_wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(name);
        self.full_running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(name.to_owned());
        self.set_status(name, |s| s.full_building = true);
    }

    async fn full(self: &Arc<Self>, name: &CollectionName) -> Outcome {
        let outcome = self.build(name).await;
        self.full_running
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(name);
        self.set_status(name, |s| s.full_building = false);
        // Changes that came in while it ran follow as an incremental step
        // on the new base.
        let again = self
            .full_wanted
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .contains(name);
        let moved = self.current(name).is_some_and(|s| self.moved(name, &s));
        if again || (matches!(outcome, Outcome::Built { .. }) && moved) {
            self.mark_stale(name);
        }
        outcome
    }

    /// sled has no snapshots: what was read under `revision` is consistent
    /// when the collection's revision did not move meanwhile. `None` when
    /// it did not; else what the caller answers (requeued, or skipped for a
    /// collection that is gone).
    fn moved_since(&self, name: &CollectionName, revision: u64) -> Option<Outcome> {
        match self.store.collection(name) {
            Ok(Some(after)) if after.revision == revision => None,
            Ok(Some(_)) => {
                self.mark_stale(name);
                Some(Outcome::Requeued {
                    collection: name.to_owned(),
                })
            }
            _ => Some(Outcome::Skipped {
                collection: name.to_owned(),
            }),
        }
    }

    /// One incremental step: the clips stored and deleted since the served
    /// generation, applied to its delta, written, then served.
    async fn incremental(self: &Arc<Self>, name: &CollectionName, served: Arc<Served>) -> Outcome {
        let skipped = Outcome::Skipped {
            collection: name.to_owned(),
        };
        let began = Instant::now();
        let Ok(Some(rec)) = self.store.collection(name) else {
            return skipped;
        };
        // The ids come from the store's memory; reading the added clips is
        // sled work (their chunks): off the runtime's threads, which serve
        // searches meanwhile.
        let store = self.store.clone();
        let on = Arc::clone(&served);
        let listed = tokio::task::spawn_blocking(move || {
            let stored: std::collections::HashSet<ClipId> =
                store.clip_ids(&rec)?.into_iter().collect();
            let position: std::collections::HashSet<ClipId> = on.clip_ids.iter().copied().collect();
            let removes: Vec<usize> = (0..on.clip_ids.len())
                .filter(|&i| !on.delta.is_removed(i) && !stored.contains(&on.clip_ids[i]))
                .collect();
            let mut new: Vec<ClipId> = stored.difference(&position).copied().collect();
            new.sort_unstable();
            let mut adds = Vec::new();
            for id in new {
                if let Some(c) = store.clip(&rec, id)? {
                    adds.push(c);
                }
            }
            Ok::<_, crate::store::StoreError>((rec, removes, adds))
        })
        .await;
        let (rec, removes, adds) = match listed {
            Ok(Ok(found)) => found,
            Ok(Err(e)) => return self.fail(name, e.to_string()),
            Err(e) => return self.fail(name, format!("reading the new clips failed: {e}")),
        };
        if let Some(outcome) = self.moved_since(name, rec.revision) {
            return outcome;
        }
        let alive = served.clips() + adds.len() - removes.len();
        if alive < index::MIN_CLIPS {
            // Too few clips for any index: the full path decides.
            self.request_full(name);
            return Outcome::Requeued {
                collection: name.to_owned(),
            };
        }
        if adds.is_empty() && removes.is_empty() {
            // The stored clips are the served ones at a later revision (an
            // upload deleted again before its step, or a stored delta that
            // did not load and whose changes cancel out): what is served
            // is current. Without this the collection would read stale
            // until its next change.
            let one = self.writing.lock().await;
            if self
                .current(name)
                .is_some_and(|now| Arc::ptr_eq(&now, &served) && now.revision < rec.revision)
            {
                self.serve(name, served.at_revision(rec.revision));
            }
            drop(one);
            self.set_status(name, |s| {
                if s.state != State::Building {
                    s.state = State::Ready;
                }
            });
            return skipped;
        }
        // A clip of another skeleton is searchable after this step, with
        // the served features; the room-free re-ranking of several
        // skeletons (`rerank.mixed`) comes with the full build it asks for.
        let foreign = adds
            .iter()
            .any(|c| served.index.wants_full_build_for(&c.clip));
        let started = Instant::now();
        let read = (started - began).as_secs_f64();
        let (n_add, n_remove) = (adds.len(), removes.len());
        let ids: Vec<ClipId> = adds.iter().map(|c| c.meta.id).collect();
        let added_names: Vec<String> = adds.iter().map(|c| c.meta.name.clone()).collect();
        let on = Arc::clone(&served);
        let (step_ids, step_names) = (ids.clone(), added_names.clone());
        let applied = tokio::task::spawn_blocking(move || {
            let clips: Vec<&Clip> = adds.iter().map(|c| &c.clip).collect();
            let frame_time = |c: usize| on.frame_times.get(c).copied().unwrap_or(1.0 / 30.0);
            std::panic::catch_unwind(AssertUnwindSafe(|| {
                let delta = on.delta.apply(&on.index, &clips, &removes, &frame_time)?;
                // The step's own changes on top of the stored records, or
                // the whole delta again every `DELTA_RECORDS` records (so
                // reading it back never replays more than that) or when
                // there are none to extend. Encoded here, off the runtime:
                // the whole delta of a large library is megabytes.
                let diff = (on.delta_records > 0 && on.delta_records < DELTA_RECORDS)
                    .then(|| delta.diff_bytes(&on.delta).ok())
                    .flatten();
                let record = match diff {
                    Some(body) => (
                        encode_delta_record(&step_ids, &step_names, &body),
                        Some(on.generation),
                        on.delta_records + 1,
                    ),
                    None => (
                        whole_delta_record(&on, &step_ids, &step_names, &delta),
                        None,
                        1,
                    ),
                };
                Ok::<_, index::IndexError>((delta, record))
            }))
        })
        .await;
        let (delta, (bytes, extends, mut records)) = match applied {
            Ok(Ok(Ok(d))) => d,
            Ok(Ok(Err(e))) => return self.fail(name, e.to_string()),
            Ok(Err(_)) => return self.fail(name, "the incremental step panicked".into()),
            Err(e) => return self.fail(name, format!("the incremental step failed: {e}")),
        };
        let seconds = started.elapsed().as_secs_f64();
        let written = Instant::now();
        // Held until the generation is served: a full build's write and
        // swap cannot fall between this step's, so the served map never
        // goes back to the base the store no longer points at.
        let one = self.writing.lock().await;
        let base = served.base_generation;
        let mut stored = self
            .store
            .write_delta(name, base, extends, rec.revision, seconds, bytes)
            .await;
        if extends.is_some() && matches!(stored, Ok(None)) {
            // The stored delta is not the served one (the one this step's
            // record extends): store the whole delta instead.
            records = 1;
            stored = self
                .store
                .write_delta(
                    name,
                    base,
                    None,
                    rec.revision,
                    seconds,
                    whole_delta_record(&served, &ids, &added_names, &delta),
                )
                .await;
        }
        let pointer = match stored {
            Ok(Some(p)) => p,
            // A full build swapped in meanwhile: redo on its base.
            Ok(None) => {
                drop(one);
                self.mark_stale(name);
                return Outcome::Requeued {
                    collection: name.to_owned(),
                };
            }
            Err(e) => return self.fail(name, e.to_string()),
        };
        let mut clip_ids = served.clip_ids.clone();
        clip_ids.extend(ids);
        let mut names = served.names.clone();
        names.extend(added_names);
        let due = full_build_due(
            served.index.clips(),
            delta.added() + delta.removed(),
            delta.steps(),
        );
        self.serve(
            name,
            Served {
                generation: pointer.last.generation,
                base_generation: served.base_generation,
                revision: pointer.revision,
                base_revision: served.base_revision,
                built_at: pointer.built_at,
                base_built_at: served.base_built_at.clone(),
                build_seconds: seconds,
                peak_bytes: None,
                clip_ids,
                names,
                frame_times: Arc::clone(&served.frame_times),
                index: Arc::clone(&served.index),
                delta: Arc::new(delta),
                delta_records: records,
            },
        );
        drop(one);
        let queued_again = self.queued(name);
        self.set_status(name, |s| {
            if s.state != State::Building {
                s.state = if queued_again {
                    State::Queued
                } else {
                    State::Ready
                };
            }
            s.last_error = None;
            s.incremental_steps += 1;
        });
        if (due || foreign) && !self.full_pending(name) {
            self.request_full(name);
        }
        Outcome::Applied {
            collection: name.to_owned(),
            generation: pointer.last.generation,
            added: n_add,
            removed: n_remove,
            seconds: [read, seconds, written.elapsed().as_secs_f64()],
        }
    }

    async fn build(self: &Arc<Self>, name: &CollectionName) -> Outcome {
        let skipped = Outcome::Skipped {
            collection: name.to_owned(),
        };
        let Ok(Some(rec)) = self.store.collection(name) else {
            return skipped;
        };
        // From here to the stored generation: what the build needs.
        let watch = super::allocator::PeakWatch::start();
        // Reading every clip is seconds of sled work at scale: on the
        // build's threads too, not the runtime's.
        let store = self.store.clone();
        let record = rec.clone();
        let clips = match self.builds.run(move || store.all_clips(&record)).await {
            Ok(Ok(c)) => c,
            Ok(Err(e)) => return self.fail(name, e.to_string()),
            Err(e) => return self.fail(name, format!("reading the clips {e}")),
        };
        // sled has no snapshots: a read is consistent when the revision did
        // not move while it ran.
        if let Some(outcome) = self.moved_since(name, rec.revision) {
            return outcome;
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
        let settings = match rec
            .settings
            .resolved()
            .map_err(Clone::clone)
            .and_then(|s| s.check())
        {
            Ok(s) => s,
            Err(e) => return self.fail(name, e.to_string()),
        };
        self.set_status(name, |s| {
            s.state = State::Building;
            s.stage = Some(Stage::Features.name());
            s.progress = 0.0;
        });
        let header = GenerationHeader {
            clip_ids: clips.iter().map(|c| c.meta.id).collect(),
            names: clips.iter().map(|c| c.meta.name.clone()).collect(),
            frame_times: clips.iter().map(|c| c.clip.frame_time).collect(),
        };
        let this = Arc::clone(self);
        let coll = name.to_owned();
        let started = Instant::now();
        let built = self
            .builds
            .run(move || {
                let refs: Vec<&Clip> = clips.iter().map(|c| &c.clip).collect();
                let progress = |stage: Stage, p: f64| {
                    this.set_status(&coll, |s| {
                        s.stage = Some(stage.name());
                        s.progress = p;
                    })
                };
                let index = index::build(&refs, &settings, &progress)?;
                let seconds = started.elapsed().as_secs_f64();
                let bytes = encode_generation(&header, &index);
                Ok::<_, index::IndexError>((header, index, seconds, bytes))
            })
            .await;
        let (header, index, seconds, bytes) = match built {
            Ok(Ok(done)) => done,
            Ok(Err(e)) => return self.fail(name, e.to_string()),
            Err(e) => return self.fail(name, format!("the index build {e}")),
        };
        // Held until the generation is served (see `incremental`).
        let one = self.writing.lock().await;
        let pointer = match self
            .store
            .write_generation(name, rec.revision, seconds, bytes)
            .await
        {
            Ok(Some(p)) => p,
            Ok(None) => return skipped,
            Err(e) => return self.fail(name, e.to_string()),
        };
        let served = Served::full(
            &pointer,
            header,
            index,
            watch.peak_bytes().map(|b| b as u64),
        );
        self.serve(name, served);
        drop(one);
        // The build's matrices (and, unless a query still holds it, the
        // replaced generation) are free now: hand their pages back.
        super::allocator::release_freed_memory();
        let queued_again = self.queued(name);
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

    fn fail(&self, name: &CollectionName, error: String) -> Outcome {
        tracing::warn!(collection = %name, %error, "index build failed; the previous generation keeps serving");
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

/// The next step of a queued collection.
enum Plan {
    Full,
    Incremental(Arc<Served>),
    /// A full build is running and the changes are too many for a step:
    /// its end queues the collection again.
    Wait,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[cfg(target_os = "linux")]
    fn own_nice() -> i32 {
        // SAFETY: reads this thread's nice value; -1 is a valid answer,
        // errno tells errors apart (none for `who` 0).
        unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
    }

    #[cfg(target_os = "linux")]
    #[tokio::test]
    async fn builds_run_on_their_own_threads_at_the_nice_value_given() {
        let before = own_nice();
        let pool = BuildPool::new(2, 7);
        let (nice, name) = pool
            .run(|| {
                // Also what a build's parallel sections run on.
                use rayon::prelude::*;
                let inner: Vec<i32> = (0..64).into_par_iter().map(|_| own_nice()).collect();
                assert!(inner.iter().all(|&n| n == 7), "{inner:?}");
                (own_nice(), std::thread::current().name().map(str::to_owned))
            })
            .await
            .unwrap();
        assert_eq!(nice, 7);
        assert!(name.is_some_and(|n| n.starts_with("build-")));
        // Nothing else changed priority.
        assert_eq!(own_nice(), before);
        // A panic is an error, not a lost answer.
        assert_eq!(
            pool.run(|| -> u8 { panic!("a test panic") }).await,
            Err("panicked".to_owned())
        );
    }
}
