//! Incremental generations: the clips added to and removed from a built
//! index since it was built, applied without a rebuild. The base index is
//! never changed (the service shares it between generations); a `Delta`
//! holds only what differs, and a query reads the two together.
//!
//! An added clip goes through the base's own stages: its frames embedded
//! through the base's landmarks (Nyström, as a query's), its motion string
//! from the base's pose clusters, its re-ranking sequence in the base's PCA
//! space. It is placed in motion sets by the build's neighbour rule (see
//! `core::sets`): its nearest clips by weighted Levenshtein among those
//! that share most motion words with it (the candidate structure) seed its
//! own set (those within the base's threshold, at least `min_size`, at
//! most `max_size`), and it joins the sets of its neighbours within the
//! threshold whose medoid is within it too (at most `JOIN_LIMIT`, nearest
//! medoid first): a set with room takes it, a full one in place of its
//! member farthest from the medoid if it is nearer than that one (as the
//! build's seed sets keep their nearest clips). Every set
//! it joins, and its own, gets its HMM retrained on its members. A removed
//! clip leaves every set at once (an emptied set is dropped, the others
//! retrained).
//!
//! What this does not do, and why full rebuilds stay: landmarks, clusters,
//! the threshold and the word statistics stay the base's, medoids stand
//! in for the seeds of the build's sets, and sets are not merged by
//! overlap. The service rebuilds in the background
//! when enough has changed (`service::indexer`).
//!
//! Clip numbers: the base's `0..base_clips`, then added clips in the order
//! they came. Set numbers: the base's, then new sets. Removed clips keep
//! their numbers (they are left out of every set), so numbers never move
//! while a delta grows. Pure and deterministic, like the build.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use rayon::prelude::*;

use super::codec::corrupt;
use super::{
    Answer, Depth, Index, IndexError, QueryFront, Scan, StageClock, View, every_nth_owned,
    hmm_stride, mix, pose_stride, rank, summary,
};
use crate::core::bvh::Clip;
use crate::core::codec::{Reader, Writer};
use crate::core::hmm::{self, GaussianHmm, HmmParams};
use crate::core::matrix::{Rows, sq_dist};
use crate::core::seqdist;
use crate::core::sets::{MotionSet, Threshold};
use crate::core::strings::{self, MotionString};
use crate::core::words::WordIndex;

const MAGIC: &[u8; 4] = b"MDBD";
const VERSION: u8 = 2;

/// At most this many existing sets take a new clip (its nearest by medoid
/// distance): each costs an HMM retraining on the upload's path.
const JOIN_LIMIT: usize = 8;

/// Base clips sampled for the set threshold (every clip of a smaller base,
/// so its threshold is the build's own).
const THRESHOLD_SAMPLE: usize = 256;

/// What the base fixes for every incremental step, found at the first one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Model {
    /// The sets' distance threshold (the build's quantile of the
    /// nearest-neighbour distances, on a sample of the base's clips).
    threshold: f64,
    /// The HMMs' variance floor scale: the base embedding's variance.
    variance: f64,
}

/// A set that differs from the base's: replaced, new, or (`None`) removed.
#[derive(Debug, Clone, PartialEq)]
struct DeltaSet {
    set: MotionSet,
    hmm: GaussianHmm,
}

/// The changes to one base index. Cheap to clone next to the base: it
/// holds the added clips' rows and the changed sets only.
#[derive(Clone)]
pub struct Delta {
    base_clips: usize,
    base_sets: usize,
    /// Added clip `i` (number `base_clips + i`): its embedded frames
    /// `(rows, dims)`, motion string, ranking sequence (empty without
    /// re-ranking) and frame time.
    coords: Vec<Arc<Rows>>,
    strings: Vec<MotionString>,
    ranking: Vec<Arc<Rows>>,
    frame_times: Vec<f64>,
    removed: BTreeSet<usize>,
    sets: BTreeMap<usize, Option<Arc<DeltaSet>>>,
    new_sets: usize,
    model: Option<Model>,
    steps: u64,
    derived: Derived,
}

/// Derived from the rest on every change and on decoding, never stored.
#[derive(Clone, Default)]
struct Derived {
    /// The motion-word index of the added clips' strings.
    words: Option<Arc<WordIndex>>,
    priority: Vec<u64>,
    /// Added clips' sequence summaries in the base's summary space (empty
    /// when the base has no summaries).
    summaries: Vec<Vec<f64>>,
    /// Changed sets holding each clip, ascending.
    sets_of: BTreeMap<usize, Vec<usize>>,
    /// New sets' medoids and their summaries (with the base's summaries).
    new_set_summaries: BTreeMap<usize, (usize, Vec<f64>)>,
}

/// A base and its delta, read as one index.
struct Live<'a> {
    base: &'a Index,
    delta: &'a Delta,
}

impl Delta {
    /// No changes: answers exactly like `base`.
    pub fn empty(base: &Index) -> Delta {
        Delta {
            base_clips: base.clips(),
            base_sets: base.sets.len(),
            coords: Vec::new(),
            strings: Vec::new(),
            ranking: Vec::new(),
            frame_times: Vec::new(),
            removed: BTreeSet::new(),
            sets: BTreeMap::new(),
            new_sets: 0,
            model: None,
            steps: 0,
            derived: Derived::default(),
        }
    }

    /// Clips added since the base was built (removed ones included).
    pub fn added(&self) -> usize {
        self.strings.len()
    }
    /// Clips removed since the base was built.
    pub fn removed(&self) -> usize {
        self.removed.len()
    }
    /// Incremental steps since the base was built.
    pub fn steps(&self) -> u64 {
        self.steps
    }
    /// Clip numbers: base and added, removed ones included.
    pub fn clips(&self) -> usize {
        self.base_clips + self.strings.len()
    }
    /// Clips an answer can hold.
    pub fn alive(&self) -> usize {
        self.clips() - self.removed.len()
    }
    pub fn is_removed(&self, clip: usize) -> bool {
        self.removed.contains(&clip)
    }
    /// Sets an answer can hold.
    pub fn live_sets(&self) -> usize {
        let gone = self.sets.values().filter(|s| s.is_none()).count();
        self.base_sets + self.new_sets - gone
    }
    pub fn is_empty(&self) -> bool {
        self.strings.is_empty() && self.removed.is_empty() && self.sets.is_empty()
    }

    /// [`Index::query`] of the base with these changes.
    pub fn query(
        &self,
        base: &Index,
        query: &Clip,
        exclude: Option<usize>,
    ) -> Result<Answer, IndexError> {
        self.query_with(base, query, exclude, Scan::Candidates)
    }

    /// [`Index::query_with`] of the base with these changes: the base's
    /// candidates, the added clips' (their own word index, a scan of their
    /// summaries, which a delta keeps small), then the one ranking.
    pub fn query_with(
        &self,
        base: &Index,
        query: &Clip,
        exclude: Option<usize>,
        scan: Scan,
    ) -> Result<Answer, IndexError> {
        self.query_ranked(base, query, exclude, scan, Depth::All)
    }

    /// [`Delta::query_with`], spelling out as much as `depth` asks for.
    pub fn query_ranked(
        &self,
        base: &Index,
        query: &Clip,
        exclude: Option<usize>,
        scan: Scan,
        depth: Depth,
    ) -> Result<Answer, IndexError> {
        self.check_base(base)?;
        let live = Live { base, delta: self };
        let mut clock = StageClock::new();
        let front = base.query_front(query, &mut clock)?;
        let c = &base.settings.candidates;
        let mut promoted = Vec::new();
        // The query's summary and the clips nearest to it, base and added:
        // the few nearest are promoted (as `Index::query` does, the full
        // scan too), the rest are candidates.
        let near = match &base.lookup.summaries {
            Some(summaries) => {
                let q = summaries.pca.embed(
                    &Rows::new(
                        summary(front.ranking.as_ref().unwrap_or(&front.coords)),
                        summaries.cols,
                    )
                    .map_err(|e| IndexError::Query(e.to_string()))?,
                )?;
                let base_exclude = exclude.filter(|&e| e < self.base_clips);
                let near_base: Vec<(usize, f64)> = summaries
                    .clips
                    .nearest(q.row(0), c.nearest, base_exclude)
                    .into_iter()
                    .filter(|(c, _)| !self.removed.contains(c))
                    .collect();
                let near_added = self.nearest_added(q.row(0), c.nearest, exclude);
                let mut near: Vec<(usize, f64)> =
                    near_base.iter().chain(&near_added).copied().collect();
                near.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                promoted = near.iter().take(super::PROMOTED).map(|&(c, _)| c).collect();
                Some((summaries, q, near_base, near_added))
            }
            None => None,
        };
        let scored: Vec<usize> = match (scan, near) {
            (Scan::Candidates, Some((summaries, q, near_base, near_added))) => {
                let mut clips = live.word_candidates(front.string.symbols(), c.clips, exclude)?;
                clock.lap("words");
                let q = q.row(0);
                clips.extend(near_base.into_iter().map(|(c, _)| c));
                clips.extend(near_added.into_iter().map(|(c, _)| c));
                let near_sets = summaries.sets.nearest(q, c.sets, None);
                let reach = if near_sets.len() < c.sets {
                    f64::INFINITY
                } else {
                    near_sets.last().map_or(f64::INFINITY, |x| x.1)
                };
                let mut s: Vec<usize> = clips
                    .into_iter()
                    .filter(|c| !self.removed.contains(c))
                    .flat_map(|c| live.sets_of(c))
                    .collect();
                s.extend(near_sets.into_iter().map(|(s, _)| s));
                // New sets whose medoids are as near as the farthest base
                // set kept: the nearest sets of base and delta together.
                s.extend(
                    self.derived
                        .new_set_summaries
                        .iter()
                        .filter(|(_, (_, p))| sq_dist(p, q) <= reach)
                        .map(|(&s, _)| s),
                );
                s.sort_unstable();
                s.dedup();
                s.retain(|&s| !live.members(s).is_empty());
                s
            }
            _ => (0..live.n_sets())
                .filter(|&s| !live.members(s).is_empty())
                .collect(),
        };
        rank(
            base, &live, query, front, scored, &promoted, exclude, depth, clock,
        )
    }

    fn check_base(&self, base: &Index) -> Result<(), IndexError> {
        if base.clips() != self.base_clips || base.sets.len() != self.base_sets {
            return Err(IndexError::Corrupt(format!(
                "a delta of an index of {} clips and {} sets read against one of {} and {}",
                self.base_clips,
                self.base_sets,
                base.clips(),
                base.sets.len()
            )));
        }
        Ok(())
    }

    /// The `k` added clips whose summaries are nearest to `q` (a scan: a
    /// delta holds a small share of the clips), nearest first, ties by
    /// priority.
    fn nearest_added(&self, q: &[f64], k: usize, exclude: Option<usize>) -> Vec<(usize, f64)> {
        let mut d: Vec<(f64, u64, usize)> = self
            .derived
            .summaries
            .iter()
            .enumerate()
            .map(|(i, p)| (sq_dist(p, q), self.derived.priority[i], self.base_clips + i))
            .filter(|&(_, _, c)| Some(c) != exclude && !self.removed.contains(&c))
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        d.truncate(k);
        d.into_iter().map(|(d, _, c)| (c, d)).collect()
    }

    /// The delta with `adds` added (in order, numbered after every clip so
    /// far) and clips `removes` removed: one incremental step.
    /// `base_frame_time(c)` is base clip `c`'s frame time (the index keeps
    /// embedded rows, not frame times, and the HMMs' rate needs them).
    pub fn apply(
        &self,
        base: &Index,
        adds: &[&Clip],
        removes: &[usize],
        base_frame_time: &(dyn Fn(usize) -> f64 + Sync),
    ) -> Result<Delta, IndexError> {
        self.check_base(base)?;
        let checked = base.checked_settings()?;
        let mut d = self.clone();
        d.steps += 1;
        let model = match d.model {
            Some(m) => m,
            None => {
                let m = base_model(base, &checked)?;
                d.model = Some(m);
                m
            }
        };
        let hmm_params = HmmParams {
            variance_scale: Some(model.variance),
            ..checked.hmm_params.clone()
        }
        .check()
        .map_err(|source| IndexError::Hmm { set: 0, source })?;
        let step = Step {
            base,
            checked: &checked,
            hmm_params: &hmm_params,
            model,
            base_frame_time,
        };
        let mut removes: Vec<usize> = removes.to_vec();
        removes.sort_unstable();
        removes.dedup();
        for r in removes {
            if r < d.clips() && !d.removed.contains(&r) {
                step.remove(&mut d, r)?;
            }
        }
        for clip in adds {
            step.add(&mut d, clip)?;
        }
        Ok(d)
    }

    /// Brings what is derived up to date with the stored parts, at the cost
    /// of what changed since the last call, not of the whole delta (a step
    /// calls it after each change; rebuilding everything made a step's cost
    /// grow with the steps since the full build: at 16x the sample, 300
    /// steps in, 11 ms of derivations a step against 2.6 ms at the start;
    /// `examples/delta_probe.rs`). What only grows is extended: the words
    /// of the added clips (rebuilt only when a clip was added since, their
    /// weights depend on every clip), their priorities and summaries. The
    /// new sets' medoid summaries are kept for the sets whose medoid has not
    /// moved. `sets_of` is kept by [`Self::put_set`] (and built whole by
    /// [`Self::derive_from_scratch`]). The result is what a derivation from
    /// scratch gives.
    fn derive(&mut self, base: &Index) -> Result<(), IndexError> {
        let n = self.strings.len();
        let indexed = self.derived.words.as_ref().map_or(0, |w| w.clips());
        if indexed != n {
            let symbols: Vec<&[u32]> = self.strings.iter().map(|s| s.symbols()).collect();
            self.derived.words = Some(Arc::new(WordIndex::build(&symbols)?));
        }
        let seed = base.settings.seed;
        let have = self.derived.priority.len();
        self.derived
            .priority
            .extend((have..n).map(|i| mix(seed, (self.base_clips + i) as u64)));
        let Some(sm) = &base.lookup.summaries else {
            return Ok(());
        };
        for i in self.derived.summaries.len()..n {
            let seq = if self.ranking[i].rows() > 0 {
                &self.ranking[i]
            } else {
                &self.coords[i]
            };
            self.derived.summaries.push(project(sm, seq)?);
        }
        let mut before = std::mem::take(&mut self.derived.new_set_summaries);
        for (&s, entry) in self.sets.range(self.base_sets..) {
            let Some(e) = entry else {
                continue;
            };
            let m = e.set.medoid;
            let p = match before.remove(&s) {
                Some((was, p)) if was == m => p,
                _ if m >= self.base_clips => self.derived.summaries[m - self.base_clips].clone(),
                _ => {
                    let (ranking, starts) = match &base.rerank {
                        Some(r) => (&r.coords, r.starts.as_slice()),
                        None => (&base.coords, base.clip_start.as_slice()),
                    };
                    project(sm, &ranking.slice_rows(starts[m], starts[m + 1]))?
                }
            };
            self.derived.new_set_summaries.insert(s, (m, p));
        }
        Ok(())
    }

    /// Whether what `apply` kept derived step by step is what a derivation
    /// from scratch gives (`Err` names the first part that differs). For
    /// tests; costs a whole derivation.
    #[doc(hidden)]
    pub fn check_derived(&self, base: &Index) -> Result<(), String> {
        let mut scratch = self.clone();
        scratch
            .derive_from_scratch(base)
            .map_err(|e| e.to_string())?;
        let (a, b) = (&self.derived, &scratch.derived);
        let parts = [
            ("words", a.words == b.words),
            ("priority", a.priority == b.priority),
            ("summaries", a.summaries == b.summaries),
            ("sets_of", a.sets_of == b.sets_of),
            (
                "new_set_summaries",
                a.new_set_summaries == b.new_set_summaries,
            ),
        ];
        match parts.iter().find(|(_, same)| !same) {
            Some((part, _)) => Err(format!(
                "derived {part} differs from a derivation from scratch"
            )),
            None => Ok(()),
        }
    }

    /// Sets set `s`'s entry (`None`: the set is gone) and keeps the changed
    /// sets of each clip (`derived.sets_of`) in step.
    fn put_set(&mut self, s: usize, entry: Option<DeltaSet>) {
        let sets_of = &mut self.derived.sets_of;
        if let Some(Some(old)) = self.sets.get(&s) {
            for m in &old.set.members {
                if let Some(list) = sets_of.get_mut(m) {
                    list.retain(|&x| x != s);
                    if list.is_empty() {
                        sets_of.remove(m);
                    }
                }
            }
        }
        if let Some(e) = &entry {
            for &m in &e.set.members {
                let list = sets_of.entry(m).or_default();
                if let Err(at) = list.binary_search(&s) {
                    list.insert(at, s);
                }
            }
        }
        self.sets.insert(s, entry.map(Arc::new));
    }

    /// Everything derived, from the stored parts alone (`derive` from
    /// nothing, with the sets of each clip listed from the sets).
    fn derive_from_scratch(&mut self, base: &Index) -> Result<(), IndexError> {
        let mut sets_of: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        for (&s, entry) in &self.sets {
            if let Some(e) = entry {
                for &m in &e.set.members {
                    sets_of.entry(m).or_default().push(s);
                }
            }
        }
        self.derived = Derived {
            sets_of,
            ..Derived::default()
        };
        self.derive(base)
    }

    /// The whole delta as one record (`replay` of it alone gives it back).
    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode_from(None)
    }

    /// What changed from `earlier`, a state this delta grew from (by
    /// `apply`): replayed after `earlier`'s records it gives this delta, so
    /// a step can store its own changes instead of the whole delta again.
    /// The clips added since, the clips removed since and the sets that
    /// differ: a delta only grows (clips are appended, removals and set
    /// entries only added or replaced), so nothing else can have changed.
    pub fn diff_bytes(&self, earlier: &Delta) -> Result<Vec<u8>, IndexError> {
        let grew = earlier.base_clips == self.base_clips
            && earlier.base_sets == self.base_sets
            && earlier.strings.len() <= self.strings.len()
            && earlier.steps <= self.steps
            && earlier.removed.is_subset(&self.removed)
            && earlier.sets.keys().all(|k| self.sets.contains_key(k));
        if !grew {
            return Err(IndexError::Query(
                "a delta diffed against a state it did not grow from".into(),
            ));
        }
        Ok(self.encode_from(Some(earlier)))
    }

    /// Layout (version 2): magic, version, base clips and sets, new sets,
    /// steps, the model (flag, threshold, variance), the number of added
    /// clips before this record's, this record's added clips (embedded
    /// rows, symbols, ranking rows, frame time), removed clips, and set
    /// entries (number; flag, medoid, members and HMM bytes, or removed).
    /// Version 1 (one record, the whole delta) had no count before.
    fn encode_from(&self, earlier: Option<&Delta>) -> Vec<u8> {
        let mut w = Writer::default();
        w.raw(MAGIC);
        w.u8(VERSION);
        w.usize(self.base_clips);
        w.usize(self.base_sets);
        w.usize(self.new_sets);
        w.u64(self.steps);
        match self.model {
            None => w.u8(0),
            Some(m) => {
                w.u8(1);
                w.f64(m.threshold);
                w.f64(m.variance);
            }
        }
        let from = earlier.map_or(0, |e| e.strings.len());
        w.usize(from);
        w.usize(self.strings.len() - from);
        for i in from..self.strings.len() {
            w.rows(&self.coords[i]);
            let s = self.strings[i].symbols();
            w.usize(s.len());
            for &c in s {
                w.u32(c);
            }
            w.rows(&self.ranking[i]);
            w.f64(self.frame_times[i]);
        }
        let removed: Vec<usize> = match earlier {
            None => self.removed.iter().copied().collect(),
            Some(e) => self.removed.difference(&e.removed).copied().collect(),
        };
        w.usize(removed.len());
        removed.iter().for_each(|&r| w.usize(r));
        // A set this delta shares with `earlier` is the same `Arc`: the
        // pointer answers without comparing the HMMs.
        let same = |a: &Option<Arc<DeltaSet>>, b: &Option<Arc<DeltaSet>>| match (a, b) {
            (Some(a), Some(b)) => Arc::ptr_eq(a, b) || a == b,
            _ => a == b,
        };
        let sets: Vec<(&usize, &Option<Arc<DeltaSet>>)> = self
            .sets
            .iter()
            .filter(|(k, v)| earlier.is_none_or(|e| e.sets.get(k).is_none_or(|w| !same(w, v))))
            .collect();
        w.usize(sets.len());
        for (&s, entry) in sets {
            w.usize(s);
            match entry {
                None => w.u8(0),
                Some(e) => {
                    w.u8(1);
                    w.usize(e.set.medoid);
                    w.usize(e.set.members.len());
                    for &m in &e.set.members {
                        w.usize(m);
                    }
                    w.bytes(&e.hmm.to_bytes());
                }
            }
        }
        w.into_bytes()
    }

    /// Reads a delta of `base` stored as one record, checked against it so
    /// that a query never reads out of bounds.
    pub fn from_bytes(base: &Index, bytes: &[u8]) -> Result<Delta, IndexError> {
        Delta::replay(base, [bytes])
    }

    /// Reads a delta of `base` stored as records: a whole one (`to_bytes`)
    /// and the diffs (`diff_bytes`) of the steps after it, in order.
    pub fn replay<'a>(
        base: &Index,
        records: impl IntoIterator<Item = &'a [u8]>,
    ) -> Result<Delta, IndexError> {
        let mut d = Delta::empty(base);
        for (i, bytes) in records.into_iter().enumerate() {
            d.overlay(bytes)
                .map_err(|e| IndexError::Corrupt(format!("delta record {i}: {e}")))?;
        }
        d.validate(base)?;
        d.derive_from_scratch(base)?;
        Ok(d)
    }

    /// Applies one record's changes, unchecked against the base (`validate`
    /// does that once, after the last record).
    fn overlay(&mut self, bytes: &[u8]) -> Result<(), IndexError> {
        let mut r = Reader::new(bytes);
        r.magic(MAGIC, "an index delta")?;
        let version = r.u8()?;
        if version != 1 && version != VERSION {
            return Err(corrupt("unknown index delta version"));
        }
        let base_clips = r.value()?;
        let base_sets = r.value()?;
        let new_sets = r.value()?;
        let steps = r.u64()?;
        let model = match r.u8()? {
            0 => None,
            1 => Some(Model {
                threshold: r.f64()?,
                variance: r.f64()?,
            }),
            _ => return Err(corrupt("delta model flag")),
        };
        let from = if version == 1 { 0 } else { r.value()? };
        if base_clips != self.base_clips
            || base_sets != self.base_sets
            || from != self.strings.len()
            || steps < self.steps
            || new_sets < self.new_sets
        {
            return Err(corrupt("the record does not follow the one before"));
        }
        let n = r.count(8)?;
        for _ in 0..n {
            self.coords.push(Arc::new(r.rows()?));
            let len = r.count(4)?;
            let symbols = (0..len).map(|_| r.u32()).collect::<Result<Vec<_>, _>>()?;
            self.strings.push(MotionString::from_symbols(&symbols));
            self.ranking.push(Arc::new(r.rows()?));
            self.frame_times.push(r.f64()?);
        }
        let n_removed = r.count(8)?;
        for _ in 0..n_removed {
            self.removed.insert(r.value()?);
        }
        let n_sets = r.count(9)?;
        for _ in 0..n_sets {
            let s = r.value()?;
            let entry = match r.u8()? {
                0 => None,
                1 => {
                    let medoid = r.value()?;
                    let m = r.count(8)?;
                    let members = (0..m).map(|_| r.value()).collect::<Result<Vec<_>, _>>()?;
                    let hmm = GaussianHmm::from_bytes(r.bytes()?)
                        .map_err(|e| IndexError::Corrupt(e.to_string()))?;
                    Some(DeltaSet {
                        set: MotionSet { members, medoid },
                        hmm,
                    })
                }
                _ => return Err(corrupt("delta set flag")),
            };
            self.sets.insert(s, entry.map(Arc::new));
        }
        r.finish()?;
        self.new_sets = new_sets;
        self.steps = steps;
        self.model = model.or(self.model);
        Ok(())
    }

    /// Whether every part is within `base` and itself, so that a query
    /// never reads out of bounds.
    fn validate(&self, base: &Index) -> Result<(), IndexError> {
        let dims = base.coords.cols();
        let k = base.centres.rows();
        let rerank_dims = base.rerank.as_ref().map(|r| r.coords.cols());
        let total = self.clips();
        let consistent = self.base_clips == base.clips()
            && self.base_sets == base.sets.len()
            && self.coords.iter().all(|c| c.cols() == dims && c.rows() > 0)
            && self
                .strings
                .iter()
                .all(|s| s.symbols().iter().all(|&c| (c as usize) < k))
            && self.ranking.iter().all(|q| match rerank_dims {
                Some(d) => q.cols() == d && q.rows() > 0,
                None => q.rows() == 0,
            })
            && self.frame_times.iter().all(|t| t.is_finite() && *t > 0.0)
            && self.removed.iter().all(|&c| c < total)
            && self.sets.iter().all(|(&s, e)| {
                s < self.base_sets + self.new_sets
                    && e.as_ref().is_none_or(|e| {
                        !e.set.members.is_empty()
                            && e.set.members.windows(2).all(|w| w[0] < w[1])
                            && e.set.members.iter().all(|&m| m < total)
                            && e.set.members.contains(&e.set.medoid)
                            && e.hmm.dims() == dims
                    })
            });
        if consistent {
            Ok(())
        } else {
            Err(corrupt("the delta disagrees with its base"))
        }
    }
}

/// The ranking sequence of an added clip of an index without re-ranking.
fn no_rows() -> Result<Rows, IndexError> {
    Rows::with_cols(1).map_err(|e| IndexError::Query(e.to_string()))
}

/// A sequence's summary in the base's summary space.
fn project(sm: &super::Summaries, seq: &Rows) -> Result<Vec<f64>, IndexError> {
    let raw = Rows::new(summary(seq), sm.cols).map_err(|e| IndexError::Query(e.to_string()))?;
    Ok(sm.pca.embed(&raw)?.row(0).to_vec())
}

/// The threshold and variance floor of `base`'s sets, as its build found
/// them (the threshold on a sample of its clips when it has many).
fn base_model(base: &Index, checked: &super::CheckedSettings) -> Result<Model, IndexError> {
    let variance = super::global_variance(&base.coords);
    let threshold = match checked.sets.threshold() {
        Threshold::Fixed(t) => t,
        Threshold::Quantile(q) => {
            let n = base.clips();
            let step = n.div_ceil(THRESHOLD_SAMPLE).max(1);
            let sample: Vec<usize> = (0..n).step_by(step).collect();
            let k = base.settings.candidates.neighbours;
            let nearest: Vec<f64> = sample
                .par_iter()
                .map(|&i| -> Result<f64, IndexError> {
                    let near: Vec<usize> = if n <= k + 1 {
                        (0..n).filter(|&j| j != i).collect()
                    } else {
                        base.word_candidates(base.strings[i].symbols(), k, Some(i))?
                    };
                    let d = strings::distances_to_some(
                        &base.strings[i],
                        &base.strings,
                        &near,
                        &base.costs,
                    )?;
                    Ok(d.into_iter().fold(f64::INFINITY, f64::min))
                })
                .collect::<Result<_, _>>()?;
            let finite: Vec<f64> = nearest.into_iter().filter(|d| d.is_finite()).collect();
            crate::core::sets::quantile(&finite, q)
        }
    };
    Ok(Model {
        threshold,
        variance,
    })
}

/// What one incremental step reads besides the delta it changes.
struct Step<'a> {
    base: &'a Index,
    checked: &'a super::CheckedSettings,
    hmm_params: &'a hmm::CheckedHmmParams,
    model: Model,
    base_frame_time: &'a (dyn Fn(usize) -> f64 + Sync),
}

impl Step<'_> {
    fn remove(&self, d: &mut Delta, clip: usize) -> Result<(), IndexError> {
        let holding = Live {
            base: self.base,
            delta: d,
        }
        .sets_of(clip);
        d.removed.insert(clip);
        let mut changed = Vec::new();
        for s in holding {
            let members: Vec<usize> = Live {
                base: self.base,
                delta: d,
            }
            .members(s)
            .iter()
            .copied()
            .filter(|&m| m != clip)
            .collect();
            if members.is_empty() {
                d.put_set(s, None);
            } else {
                changed.push((s, members));
            }
        }
        self.retrain(d, changed)?;
        d.derive(self.base)
    }

    fn add(&self, d: &mut Delta, clip: &Clip) -> Result<(), IndexError> {
        let base = self.base;
        let QueryFront {
            coords,
            string,
            ranking,
            ..
        } = base.query_front(clip, &mut StageClock::new())?;
        let me = d.clips();
        d.coords.push(Arc::new(coords));
        d.strings.push(string);
        d.ranking.push(Arc::new(ranking.map_or_else(no_rows, Ok)?));
        d.frame_times.push(clip.frame_time);
        d.derive(base)?;

        let live = Live { base, delta: d };
        let params = &self.checked.sets;
        let (max, min) = (params.max_size(), params.min_size());
        let keep = max.max(min) - 1;
        // Its neighbours, as the build's sets find them: the clips sharing
        // most motion words with it (every clip of a small collection),
        // nearest by exact distance, ties by number.
        let k = base.settings.candidates.neighbours;
        let symbols = d.strings[me - base.clips()].symbols();
        let mut near: Vec<usize> = if live.delta.alive() <= k + 1 {
            (0..me).filter(|c| !d.removed.contains(c)).collect()
        } else {
            live.word_candidates(symbols, k, Some(me))?
        };
        near.retain(|&c| c != me && !d.removed.contains(&c));
        near.sort_unstable();
        near.dedup();
        let mine = &d.strings[me - base.clips()];
        let dist = live.distances(mine, &near)?;
        let mut neighbours: Vec<(f64, usize)> = dist.into_iter().zip(near).collect();
        neighbours.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        neighbours.truncate(keep);
        let t = self.model.threshold;
        let within = neighbours.iter().take_while(|(x, _)| *x <= t).count();
        let take = within.min(max - 1).max(min - 1).min(neighbours.len());
        let mut own: Vec<usize> = neighbours[..take].iter().map(|&(_, c)| c).collect();
        own.push(me);
        own.sort_unstable();

        // The sets of its neighbours within the threshold that have room
        // and whose medoid is within it too, nearest medoid first.
        let mut open: Vec<usize> = neighbours[..within]
            .iter()
            .flat_map(|&(_, c)| live.sets_of(c))
            .collect();
        open.sort_unstable();
        open.dedup();
        // A full set takes it in place of its member farthest from the
        // medoid when it is nearer than that one: the build's seed set
        // keeps its nearest clips.
        let mut joins: Vec<(f64, usize, Option<usize>)> = Vec::new();
        for s in open {
            let members = live.members(s);
            if members == own.as_slice() {
                continue;
            }
            let medoid = live.medoid_of(s);
            let x = live.pair(me, medoid);
            if x > t {
                continue;
            }
            if members.len() < max {
                joins.push((x, s, None));
                continue;
            }
            let far = members
                .iter()
                .filter(|&&m| m != medoid)
                .map(|&m| (live.pair(m, medoid), m))
                .max_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            if let Some((y, f)) = far
                && x < y
            {
                joins.push((x, s, Some(f)));
            }
        }
        joins.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        joins.truncate(JOIN_LIMIT);
        let mut changed: Vec<(usize, Vec<usize>)> = joins
            .into_iter()
            .map(|(_, s, out)| {
                let mut m: Vec<usize> = live
                    .members(s)
                    .iter()
                    .copied()
                    .filter(|&c| Some(c) != out)
                    .collect();
                m.push(me);
                m.sort_unstable();
                (s, m)
            })
            .collect();
        // Its own set, unless one of the changed sets is the same.
        if !changed.iter().any(|(_, m)| *m == own) {
            let s = d.base_sets + d.new_sets;
            d.new_sets += 1;
            changed.push((s, own));
        }
        self.retrain(d, changed)?;
        d.derive(base)
    }

    /// New members for sets `changed`: their medoids and HMMs, recomputed.
    fn retrain(&self, d: &mut Delta, changed: Vec<(usize, Vec<usize>)>) -> Result<(), IndexError> {
        let live = Live {
            base: self.base,
            delta: d,
        };
        let settings = &self.base.settings;
        let trained: Vec<(usize, DeltaSet)> = changed
            .into_par_iter()
            .map(|(s, members)| -> Result<(usize, DeltaSet), IndexError> {
                let seqs: Vec<Rows> = members
                    .iter()
                    .map(|&c| {
                        let ft = live.frame_time(c, self.base_frame_time);
                        every_nth_owned(
                            live.coords_of(c),
                            hmm_stride(settings, ft, pose_stride(settings, ft)),
                        )
                    })
                    .collect();
                let refs: Vec<&Rows> = seqs.iter().collect();
                let (hmm, _) = hmm::train(&refs, self.hmm_params)
                    .map_err(|source| IndexError::Hmm { set: s, source })?;
                let medoid = live.medoid(&members);
                Ok((
                    s,
                    DeltaSet {
                        set: MotionSet { members, medoid },
                        hmm,
                    },
                ))
            })
            .collect::<Result<_, _>>()?;
        for (s, e) in trained {
            d.put_set(s, Some(e));
        }
        Ok(())
    }
}

impl Live<'_> {
    fn added(&self, clip: usize) -> Option<usize> {
        clip.checked_sub(self.delta.base_clips)
    }

    fn string(&self, clip: usize) -> &MotionString {
        match self.added(clip) {
            Some(i) => &self.delta.strings[i],
            None => &self.base.strings[clip],
        }
    }

    fn coords_of(&self, clip: usize) -> Rows {
        match self.added(clip) {
            Some(i) => Rows::clone(&self.delta.coords[i]),
            None => self.base.clip_coords(clip),
        }
    }

    fn frame_time(&self, clip: usize, base: &(dyn Fn(usize) -> f64 + Sync)) -> f64 {
        match self.added(clip) {
            Some(i) => self.delta.frame_times[i],
            None => base(clip),
        }
    }

    /// The sets holding `clip` now, ascending.
    fn sets_of(&self, clip: usize) -> Vec<usize> {
        let mut out: Vec<usize> = match self.added(clip) {
            Some(_) => Vec::new(),
            None => self
                .base
                .lookup
                .sets_of(clip)
                .iter()
                .map(|&s| s as usize)
                .filter(|s| !self.delta.sets.contains_key(s))
                .collect(),
        };
        if let Some(s) = self.delta.derived.sets_of.get(&clip) {
            out.extend(s);
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    fn word_candidates(
        &self,
        symbols: &[u32],
        limit: usize,
        exclude: Option<usize>,
    ) -> Result<Vec<usize>, IndexError> {
        let d = self.delta;
        let mut out =
            self.base
                .word_candidates(symbols, limit, exclude.filter(|&e| e < d.base_clips))?;
        if let Some(words) = &d.derived.words {
            let skip = exclude.and_then(|e| e.checked_sub(d.base_clips));
            out.extend(
                words
                    .rank(symbols, limit, skip, &d.derived.priority)?
                    .into_iter()
                    .map(|(c, _)| d.base_clips + c),
            );
        }
        out.retain(|c| !d.removed.contains(c));
        Ok(out)
    }

    fn pair(&self, a: usize, b: usize) -> f64 {
        if a == b {
            return 0.0;
        }
        let (a, b) = if a < b { (a, b) } else { (b, a) };
        strings::weighted_levenshtein(self.string(a), self.string(b), &self.base.costs)
            .unwrap_or(1.0)
    }

    /// The member with the smallest sum of distances to the others; ties
    /// to the lower number (the build's rule).
    fn medoid(&self, members: &[usize]) -> usize {
        let mut best = members.first().copied().unwrap_or(0);
        let mut best_sum = f64::INFINITY;
        for &m in members {
            let sum: f64 = members.iter().map(|&o| self.pair(m, o)).sum();
            if sum < best_sum {
                best_sum = sum;
                best = m;
            }
        }
        best
    }

    fn medoid_of(&self, set: usize) -> usize {
        match self.delta.sets.get(&set) {
            Some(Some(e)) => e.set.medoid,
            Some(None) => 0,
            None => self.base.sets[set].medoid,
        }
    }
}

impl View for Live<'_> {
    fn n_clips(&self) -> usize {
        self.delta.clips()
    }
    fn n_sets(&self) -> usize {
        self.delta.base_sets + self.delta.new_sets
    }
    fn members(&self, set: usize) -> &[usize] {
        match self.delta.sets.get(&set) {
            Some(Some(e)) => &e.set.members,
            Some(None) => &[],
            None => self.base.sets.get(set).map_or(&[], |s| &s.members),
        }
    }
    fn hmm(&self, set: usize) -> &GaussianHmm {
        match self.delta.sets.get(&set) {
            Some(Some(e)) => &e.hmm,
            // A removed set is never scored (it has no members); its base
            // model stands in.
            _ => &self.base.hmms[set.min(self.base.hmms.len() - 1)],
        }
    }
    fn priority(&self, clip: usize) -> u64 {
        match self.added(clip) {
            Some(i) => self.delta.derived.priority[i],
            None => self.base.priority[clip],
        }
    }
    fn distances(&self, query: &MotionString, clips: &[usize]) -> Result<Vec<f64>, IndexError> {
        let b = self.delta.base_clips;
        let (base, added): (Vec<usize>, Vec<usize>) = clips.iter().partition(|&&c| c < b);
        let added: Vec<usize> = added.into_iter().map(|c| c - b).collect();
        let db = self.base.distances(query, &base)?;
        let da = strings::distances_to_some(query, &self.delta.strings, &added, &self.base.costs)?;
        let (mut ib, mut ia) = (db.into_iter(), da.into_iter());
        Ok(clips
            .iter()
            .map(|&c| if c < b { ib.next() } else { ia.next() }.unwrap_or(f64::INFINITY))
            .collect())
    }
    fn rerank(&self, query: &Rows, clips: &[usize]) -> Vec<f64> {
        let Some(r) = &self.base.rerank else {
            return Vec::new();
        };
        clips
            .par_iter()
            .with_min_len(4)
            .map(|&c| match self.added(c) {
                Some(i) => seqdist::distance(query, &*self.delta.ranking[i], &r.checked.distance),
                None => r.distance(query, c),
            })
            .collect()
    }
}
