//! The index of a collection: every pipeline stage run over all of its
//! clips, and the query that ranks motion sets and clips for a new clip.
//!
//! build: clips -> pose features `(n_frames, n_dims)` -> embedding fitted on
//! landmarks, every frame extended `(n_frames, dims)` -> CLARA pose clusters
//! -> one motion string per clip -> weighted-Levenshtein matrix `(n_clips,
//! n_clips)` -> motion sets -> one Gaussian HMM per set.
//!
//! query: clip -> features -> embedded frames -> motion string -> every
//! set's HMM score (log-likelihood per frame) -> sets ranked by score, each
//! set's members ranked by weighted Levenshtein distance -> the flat list of
//! clips in that order without repeats, whose head is re-ranked by DTW over
//! the embedded sequences when the settings ask for it.
//!
//! Pure: no IO. Deterministic for a given seed and clip order. Ties are
//! broken by a seeded priority per clip, never by clip order (clips are
//! often stored in label order, and order-based ties inflate precision).

mod codec;
mod delta;
pub mod methods;
mod rerank;
mod segments;
pub mod settings;

use std::borrow::Cow;
use std::time::Instant;

use rayon::prelude::*;

use crate::core::bvh::{Clip, Skeleton};
use crate::core::cluster::{self, ClusterError};
use crate::core::embed::{self, EmbedError, Embedding};
use crate::core::features::{CheckedFeatureParams, FeatureError, FeatureLayout};
use crate::core::hmm::{self, GaussianHmm, HmmError, HmmParams};
use crate::core::matrix::Rows;
use crate::core::nearest::NearestPoints;
use crate::core::sets::{self, MotionSet, SetError};
use crate::core::strings::{self, CostModel, MotionString, StringError};
use crate::core::words::{WordError, WordIndex};

pub use delta::Delta;
pub use segments::{Exclude, SegmentAnswer, SegmentHit, splice_frames};
pub use settings::{
    CheckedSettings, CollectionSettings, IndexSettings, Preset, SettingsError, Skeletons,
};

#[derive(Debug, thiserror::Error)]
pub enum IndexError {
    #[error("an index needs at least {min} clips, got {got}")]
    TooFewClips { min: usize, got: usize },
    #[error("clip {clip}: {source}")]
    Features { clip: usize, source: FeatureError },
    #[error("embedding: {0}")]
    Embed(#[from] EmbedError),
    #[error("pose clusters: {0}")]
    Cluster(#[from] ClusterError),
    #[error("motion strings: {0}")]
    Strings(#[from] StringError),
    #[error("motion sets: {0}")]
    Sets(#[from] SetError),
    #[error("motion words: {0}")]
    Words(#[from] WordError),
    #[error("HMM of set {set}: {source}")]
    Hmm { set: usize, source: HmmError },
    #[error("the query's skeleton differs from the index's: {0}")]
    Skeleton(String),
    #[error("query: {0}")]
    Query(String),
    #[error("stored index is damaged: {0}")]
    Corrupt(String),
}

/// The stages of a build, for progress reports and timings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Features,
    Embedding,
    Clustering,
    Strings,
    Sets,
    Hmms,
    /// The re-ranking sequences (none in the paper preset).
    Rerank,
}

impl Stage {
    pub const ALL: [Stage; 7] = [
        Stage::Features,
        Stage::Embedding,
        Stage::Clustering,
        Stage::Strings,
        Stage::Sets,
        Stage::Hmms,
        Stage::Rerank,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Features => "features",
            Stage::Embedding => "embedding",
            Stage::Clustering => "clustering",
            Stage::Strings => "strings",
            Stage::Sets => "sets",
            Stage::Hmms => "hmms",
            Stage::Rerank => "rerank",
        }
    }

    pub fn from_name(name: &str) -> Option<Stage> {
        Stage::ALL.into_iter().find(|s| s.name() == name)
    }

    /// Where the stage starts on a 0..1 progress bar (by typical cost).
    fn start(self) -> f64 {
        match self {
            Stage::Features => 0.0,
            Stage::Embedding => 0.15,
            Stage::Clustering => 0.55,
            Stage::Strings => 0.7,
            Stage::Sets => 0.75,
            Stage::Hmms => 0.8,
            Stage::Rerank => 0.95,
        }
    }
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Seconds spent in each stage of a build, and what it produced.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BuildStats {
    pub clips: usize,
    pub frames: usize,
    pub landmarks: usize,
    pub clusters: usize,
    pub sets: usize,
    pub seconds: Vec<(Stage, f64)>,
}

/// A built index. Clip `i` is the `i`-th clip given to `build`.
pub struct Index {
    settings: IndexSettings,
    features: CheckedFeatureParams,
    /// The skeleton of the clips (the first clip's offsets).
    skeleton: Skeleton,
    layout: FeatureLayout,
    embedding: Embedding,
    /// `(k, dims)` pose cluster centres (the CLARA medoids).
    centres: Rows,
    costs: CostModel,
    /// `(n_frames, dims)` every clip's embedded frames, clip after clip.
    coords: Rows,
    /// `clip_start[i]..clip_start[i + 1]` are clip i's rows of `coords`.
    clip_start: Vec<usize>,
    strings: Vec<MotionString>,
    sets: Vec<MotionSet>,
    hmms: Vec<GaussianHmm>,
    /// Tie-breaking priority per clip (seeded, distinct).
    priority: Vec<u64>,
    /// The DTW re-ranking of the flat list's head (absent in `paper`).
    rerank: Option<rerank::Rerank>,
    /// Derived from `strings` and `sets` (not stored): the candidate stage.
    lookup: Lookup,
    stats: BuildStats,
    /// Per clip, the frames where it was spliced (`segments::splice_frames`),
    /// ascending: where segment hits end. Empty for an index stored before
    /// they were (index version 1).
    splices: Vec<Vec<u32>>,
    /// Built from clips of several skeletons with `rerank.mixed`: the
    /// re-ranking features are room-free (`CheckedSettings::room_free`).
    /// False in indexes stored before it existed (index version 2), which
    /// were built with the origin whatever their skeletons.
    room_free: bool,
    /// Derived (not stored): when the pose features are the re-ranking
    /// features without bone directions, the re-ranking rows' columns that
    /// hold them (`CheckedFeatureParams::columns_of`), so a query's
    /// features are extracted once for both.
    pose_columns: Option<Vec<usize>>,
}

/// `Index::pose_columns` for these pose features and re-ranking stage.
fn pose_columns(
    features: &CheckedFeatureParams,
    layout: &FeatureLayout,
    rerank: Option<&rerank::Rerank>,
) -> Option<Vec<usize>> {
    rerank.and_then(|r| r.checked.features.columns_of(&r.layout, features, layout))
}

/// The `columns` of every row of `x`, in that order.
fn select_columns(x: &Rows, columns: &[usize]) -> Result<Rows, IndexError> {
    let mut out = Vec::with_capacity(x.rows() * columns.len());
    for row in x.iter() {
        out.extend(columns.iter().map(|&c| row[c]));
    }
    Rows::new(out, columns.len()).map_err(|e| IndexError::Query(e.to_string()))
}

/// What the candidate stage reads: the motion-word index of the strings,
/// the clips' and sets' sequence summaries and, per clip, the sets that
/// hold it.
struct Lookup {
    words: WordIndex,
    /// `None` where queries scan everything (no more clips than the
    /// candidate lists hold).
    summaries: Option<Summaries>,
    /// Clip `c`'s sets are `set_ids[set_start[c]..set_start[c + 1]]`, ascending.
    set_start: Vec<usize>,
    set_ids: Vec<u32>,
}

/// Every clip's summary and every set's (its medoid's), searched in their
/// first `SUMMARY_DIMS` principal axes: there the nearest-point search's
/// bound is tight, and a candidate list needs no more.
struct Summaries {
    clips: NearestPoints,
    sets: NearestPoints,
    cols: usize,
    pca: Embedding,
}

impl Summaries {
    fn new(sets: &[MotionSet], ranking: &Rows, starts: &[usize]) -> Result<Summaries, IndexError> {
        let n = starts.len() - 1;
        let cols = 3 * ranking.cols();
        let mut all = Vec::with_capacity(n * cols);
        for i in 0..n {
            all.extend(summary(&ranking.slice_rows(starts[i], starts[i + 1])));
        }
        if all.iter().any(|v| !v.is_finite()) {
            return Err(IndexError::Corrupt("a clip's summary is not finite".into()));
        }
        let raw = Rows::new(all, cols).map_err(|e| IndexError::Corrupt(e.to_string()))?;
        let params = embed::EmbedParams {
            method: embed::Method::Pca,
            dims: SUMMARY_DIMS.min(cols),
            landmarks: 4000,
            seed: 0,
            ..embed::EmbedParams::default()
        }
        .check()
        .map_err(|e| IndexError::Corrupt(e.to_string()))?;
        let fitted = embed::fit(&raw, &params)?;
        let mut medoids = Vec::with_capacity(sets.len());
        for set in sets {
            if set.medoid >= n {
                return Err(IndexError::Corrupt(format!(
                    "set medoid {} of {n} clips",
                    set.medoid
                )));
            }
            medoids.push(set.medoid);
        }
        Ok(Summaries {
            sets: NearestPoints::new(fitted.coords.select(&medoids)),
            clips: NearestPoints::new(fitted.coords),
            cols,
            pca: fitted.embedding,
        })
    }

    /// The `clips` clips (`exclude` left out) and the `sets` sets whose
    /// summaries are nearest to the query sequence's.
    fn nearest(
        &self,
        query: &Rows,
        clips: usize,
        sets: usize,
        exclude: Option<usize>,
    ) -> Result<(Vec<usize>, Vec<usize>), IndexError> {
        let q =
            Rows::new(summary(query), self.cols).map_err(|e| IndexError::Query(e.to_string()))?;
        let q = self.pca.embed(&q)?;
        let near_clips = self
            .clips
            .nearest(q.row(0), clips, exclude)
            .into_iter()
            .map(|(c, _)| c)
            .collect();
        let near_sets = self
            .sets
            .nearest(q.row(0), sets, None)
            .into_iter()
            .map(|(s, _)| s)
            .collect();
        Ok((near_clips, near_sets))
    }
}

/// The motion-word index of `strings` (clip `i` is string `i`).
fn word_index(strings: &[MotionString]) -> Result<WordIndex, IndexError> {
    let symbols: Vec<&[u32]> = strings.iter().map(|s| s.symbols()).collect();
    Ok(WordIndex::build(&symbols)?)
}

impl Lookup {
    /// The clips' ranking sequences are the re-ranking stage's (`rerank`),
    /// or the pose embedding `coords` (clip `i` at rows `clip_start[i]..`)
    /// without one.
    fn new(
        words: WordIndex,
        strings: &[MotionString],
        sets: &[MotionSet],
        rerank: Option<&rerank::Rerank>,
        (coords, clip_start): (&Rows, &[usize]),
        settings: &IndexSettings,
    ) -> Result<Lookup, IndexError> {
        let (ranking, starts) = match rerank {
            Some(r) => (&r.coords, r.starts.as_slice()),
            None => (coords, clip_start),
        };
        let n = strings.len();
        if starts.len() != n + 1 {
            return Err(IndexError::Corrupt("ranking sequences per clip".into()));
        }
        let summaries = if scans_everything(settings, n) {
            None
        } else {
            Some(Summaries::new(sets, ranking, starts)?)
        };
        let mut count = vec![0usize; n + 1];
        for set in sets {
            for &m in &set.members {
                if m >= n {
                    return Err(IndexError::Corrupt(format!("set member {m} of {n} clips")));
                }
                count[m + 1] += 1;
            }
        }
        for i in 0..n {
            count[i + 1] += count[i];
        }
        let mut fill = count.clone();
        let mut set_ids = vec![0u32; count[n]];
        for (s, set) in sets.iter().enumerate() {
            let s = u32::try_from(s).map_err(|_| IndexError::Corrupt("too many sets".into()))?;
            for &m in &set.members {
                set_ids[fill[m]] = s;
                fill[m] += 1;
            }
        }
        Ok(Lookup {
            words,
            summaries,
            set_start: count,
            set_ids,
        })
    }

    fn sets_of(&self, clip: usize) -> &[u32] {
        &self.set_ids[self.set_start[clip]..self.set_start[clip + 1]]
    }
}

/// Whether a collection of `clips` clips is small enough that the
/// candidate lists would cover it: its queries then score every set.
fn scans_everything(settings: &IndexSettings, clips: usize) -> bool {
    clips <= settings.candidates.clips + settings.candidates.nearest
}

/// Principal axes of the clip summaries that the candidate stage searches.
const SUMMARY_DIMS: usize = 16;

/// A fixed-length summary of a sequence `(rows, d)`: the mean of all rows,
/// of the first half and of the second half (`3 d` values; the middle row
/// of an odd count in both halves, so one row is its own summary thrice).
fn summary(seq: &Rows) -> Vec<f64> {
    let (n, d) = (seq.rows(), seq.cols());
    let mean = |a: usize, b: usize| -> Vec<f64> {
        let mut m = vec![0.0; d];
        if b > a {
            for r in a..b {
                for (s, v) in m.iter_mut().zip(seq.row(r)) {
                    *s += v;
                }
            }
            let inv = 1.0 / (b - a) as f64;
            m.iter_mut().for_each(|s| *s *= inv);
        }
        m
    };
    let mut out = mean(0, n);
    out.extend(mean(0, n.div_ceil(2)));
    out.extend(mean(n / 2, n));
    out
}

/// The first stages of every query.
struct QueryFront {
    /// Frames per row of `coords`.
    stride: usize,
    /// The embedded frames at the pose rate.
    coords: Rows,
    string: MotionString,
    /// The ranking sequence (the re-ranking features), if the index re-ranks.
    ranking: Option<Rows>,
}

/// How much of the index a query reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scan {
    /// The sets of the clips that share most motion words with the query
    /// (every set when the collection has no more clips than
    /// `candidates.clips`): the served query.
    Candidates,
    /// Every set and every clip: the reference the candidate stage is
    /// measured against.
    Full,
}

/// How much of the ranking an answer spells out. Every scored set's
/// members need a Levenshtein distance to be ordered, and a served answer
/// shows a few sets and a few dozen clips of the hundreds of sets scored,
/// so it asks for a prefix; evaluation ranks every clip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Depth {
    /// Every scored set and every clip of them.
    All,
    /// At least the first `sets` sets and the first `clips` clips after the
    /// re-ranked head, each exactly as [`Depth::All`] gives it; the answer
    /// ends there (its sets and clips are prefixes of `All`'s).
    Top { sets: usize, clips: usize },
}

/// One ranked motion set of an answer.
#[derive(Debug, Clone, PartialEq)]
pub struct SetHit {
    pub set: usize,
    /// The set HMM's log-likelihood per frame of the query.
    pub score: f64,
    /// Members (clip index, weighted Levenshtein distance), nearest first.
    pub members: Vec<(usize, f64)>,
}

/// One clip of the flat ranking.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipHit {
    pub clip: usize,
    /// The best-ranked set that brought the clip in.
    pub set: usize,
    /// Weighted Levenshtein distance of the motion strings.
    pub distance: f64,
    /// DTW distance of the embedded sequences, for re-ranked clips.
    pub dtw: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Answer {
    pub frames: usize,
    pub string: Vec<u32>,
    /// `(rows, dims)` the query's embedded frames: every `stride`-th frame
    /// from the first (the pose pipeline's rate, `embedding.hz`).
    pub coords: Rows,
    pub stride: usize,
    /// Sets the candidate stage kept and scored (`None`: every set).
    pub candidates: Option<usize>,
    /// The sets scored, best score first.
    pub sets: Vec<SetHit>,
    /// Every clip once, best first.
    pub clips: Vec<ClipHit>,
    /// Wall seconds per query stage, in order (for benchmarks and logs).
    pub seconds: Vec<(&'static str, f64)>,
}

/// Two answers are equal when they answer the same; how long each took is
/// not part of the answer.
impl PartialEq for Answer {
    fn eq(&self, other: &Self) -> bool {
        (
            self.frames,
            &self.string,
            &self.coords,
            self.stride,
            &self.sets,
            &self.clips,
        ) == (
            other.frames,
            &other.string,
            &other.coords,
            other.stride,
            &other.sets,
            &other.clips,
        )
    }
}

/// The fewest clips an index can be built from.
pub const MIN_CLIPS: usize = 2;

/// A splitmix64 step: spreads a seed and an index into a tie priority.
fn mix(seed: u64, i: u64) -> u64 {
    let mut z = seed ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Wall time per pipeline stage, for `IndexStats` and `Answer`.
/// Wall seconds per stage, in order: a build's (`Stage`) or a query's
/// (named by `&'static str`).
struct StageClock<K = &'static str> {
    laps: Vec<(K, f64)>,
    since: Instant,
}

impl<K> StageClock<K> {
    fn new() -> Self {
        StageClock {
            laps: Vec::new(),
            since: Instant::now(),
        }
    }

    fn lap(&mut self, stage: K) {
        self.laps.push((stage, self.since.elapsed().as_secs_f64()));
        self.since = Instant::now();
    }
}

/// Builds the index of `clips` (one skeleton when the settings are
/// skeleton-bound, `IndexSettings::single_rig`; else any skeletons that map
/// onto the canonical body). `progress(stage, fraction)`
/// is called as stages start and finish.
pub fn build(
    clips: &[&Clip],
    settings: &CheckedSettings,
    progress: &(dyn Fn(Stage, f64) + Sync),
) -> Result<Index, IndexError> {
    if clips.len() < MIN_CLIPS {
        return Err(IndexError::TooFewClips {
            min: MIN_CLIPS,
            got: clips.len(),
        });
    }
    let mut clock = StageClock::<Stage>::new();

    progress(Stage::Features, Stage::Features.start());
    let layout = settings
        .features
        .layout(&clips[0].skeleton)
        .map_err(|source| IndexError::Features { clip: 0, source })?;
    if settings.settings.single_rig() {
        // Skeleton-bound features: every clip must have the first's layout.
        for (i, c) in clips.iter().enumerate().skip(1) {
            if let Some(d) = clips[0].skeleton.first_difference(&c.skeleton) {
                return Err(IndexError::Skeleton(format!(
                    "clip {i}, joint {}: {} (these settings hold clips of one skeleton)",
                    d.joint, d.reason
                )));
            }
        }
    }
    // Several skeletons: the features of `rerank.mixed` (a skeleton-bound
    // collection never gets here with several).
    let several = clips
        .iter()
        .any(|c| clips[0].skeleton.first_difference(&c.skeleton).is_some());
    let resolved;
    let settings = if several && !settings.room_free {
        resolved = settings
            .settings
            .check_for(Skeletons::Several)
            .map_err(|e| IndexError::Query(e.to_string()))?;
        &resolved
    } else {
        settings
    };
    let (features, clip_start) = stack_rows(
        clips,
        layout.n_dims(),
        settings.settings.embedding.hz,
        &|i, c| {
            pose_rows(&settings.settings, &settings.features, &layout, c)
                .map_err(|source| IndexError::Features { clip: i, source })
        },
    )?;
    let total = features.rows();
    clock.lap(Stage::Features);

    progress(Stage::Embedding, Stage::Embedding.start());
    let fitted = embed::fit(&features, &settings.embed)?;
    drop(features);
    let embedding = fitted.embedding;
    let coords = fitted.coords;
    clock.lap(Stage::Embedding);

    progress(Stage::Clustering, Stage::Clustering.start());
    // Clusters on the leading coordinates only (`clusters.dims`); the
    // centres then have that width, and every frame is labelled by them.
    let cluster_dims = settings
        .settings
        .clusters
        .dims
        .map_or(coords.cols(), |d| d.min(coords.cols()));
    let clustering = if cluster_dims < coords.cols() {
        cluster::clara(&leading_cols(&coords, cluster_dims), &settings.clara)?
    } else {
        cluster::clara(&coords, &settings.clara)?
    };
    clock.lap(Stage::Clustering);

    progress(Stage::Strings, Stage::Strings.start());
    let strings: Vec<MotionString> = (0..clips.len())
        .map(|i| {
            MotionString::from_labels(
                &clustering.labels[clip_start[i]..clip_start[i + 1]],
                &settings.strings,
            )
        })
        .collect::<Result<_, _>>()?;
    let costs = CostModel::new(&clustering.centres)?;
    let seed = settings.settings.seed;
    let priority: Vec<u64> = (0..clips.len() as u64).map(|i| mix(seed, i)).collect();
    clock.lap(Stage::Strings);

    progress(Stage::Sets, Stage::Sets.start());
    let words = word_index(&strings)?;
    let sets = motion_sets(&strings, &words, &costs, &priority, settings)?;
    clock.lap(Stage::Sets);

    progress(Stage::Hmms, Stage::Hmms.start());
    // One floor for every set: the variance of the whole embedding, so a set
    // of near-identical clips cannot win every query with a needle-thin
    // Gaussian.
    let scale = global_variance(&coords);
    let hmm_params = HmmParams {
        variance_scale: Some(scale),
        ..settings.hmm_params.clone()
    }
    .check()
    .map_err(|source| IndexError::Hmm { set: 0, source })?;
    let hmms: Vec<GaussianHmm> = sets
        .par_iter()
        .enumerate()
        .map(|(s, set)| {
            let seqs: Vec<Rows> = set
                .members
                .iter()
                .map(|&c| {
                    let ft = clips[c].frame_time;
                    every_nth_owned(
                        coords.slice_rows(clip_start[c], clip_start[c + 1]),
                        hmm_stride(&settings.settings, ft, pose_stride(&settings.settings, ft)),
                    )
                })
                .collect();
            let refs: Vec<&Rows> = seqs.iter().collect();
            hmm::train(&refs, &hmm_params)
                .map(|(m, _)| m)
                .map_err(|source| IndexError::Hmm { set: s, source })
        })
        .collect::<Result<_, _>>()?;
    clock.lap(Stage::Hmms);
    let rerank = match (&settings.settings.rerank, &settings.rerank) {
        (Some(r), Some(c)) => Some(rerank::Rerank::build(clips, r, c)?),
        _ => None,
    };
    let splices: Vec<Vec<u32>> = clips
        .par_iter()
        .map(|c| segments::splice_frames(c))
        .collect();
    clock.lap(Stage::Rerank);
    progress(Stage::Hmms, 1.0);

    let lookup = Lookup::new(
        words,
        &strings,
        &sets,
        rerank.as_ref(),
        (&coords, &clip_start),
        &settings.settings,
    )?;
    let stats = BuildStats {
        clips: clips.len(),
        frames: total,
        landmarks: embedding.landmark_indices().len(),
        clusters: clustering.centres.rows(),
        sets: sets.len(),
        seconds: clock.laps,
    };
    let pose_columns = pose_columns(&settings.features, &layout, rerank.as_ref());
    Ok(Index {
        pose_columns,
        settings: settings.settings.clone(),
        features: settings.features.clone(),
        skeleton: clips[0].skeleton.clone(),
        layout,
        embedding,
        centres: clustering.centres,
        costs,
        coords,
        clip_start,
        strings,
        sets,
        hmms,
        priority,
        rerank,
        lookup,
        stats,
        splices,
        room_free: settings.room_free,
    })
}

/// The motion sets of `strings`: from the full Levenshtein matrix when the
/// collection is small enough that each clip's neighbour list would cover
/// it anyway, else from each clip's nearest clips among the
/// `candidates.neighbours` that share most motion words with it (exact
/// distances to those). Sets need only each clip's `max_size - 1` nearest
/// clips, so the two agree wherever the words find those.
fn motion_sets(
    strings: &[MotionString],
    words: &WordIndex,
    costs: &CostModel,
    priority: &[u64],
    settings: &CheckedSettings,
) -> Result<Vec<MotionSet>, IndexError> {
    let n = strings.len();
    let k = settings.settings.candidates.neighbours;
    if n <= k + 1 {
        let dist = strings::distance_matrix(strings, costs)?;
        return Ok(sets::build_sets(&dist, n, &settings.sets)?);
    }
    let keep = settings.sets.max_size().max(settings.sets.min_size()) - 1;
    let neighbours: sets::Neighbours = (0..n)
        .into_par_iter()
        .map(|i| -> Result<Vec<(f64, usize)>, IndexError> {
            let near: Vec<usize> = words
                .rank(strings[i].symbols(), k, Some(i), priority)?
                .into_iter()
                .map(|(c, _)| c)
                .collect();
            let d = strings::distances_to_some(&strings[i], strings, &near, costs)?;
            let mut list: Vec<(f64, usize)> = d.into_iter().zip(near).collect();
            list.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            list.truncate(keep);
            Ok(list)
        })
        .collect::<Result<_, _>>()?;
    // Every string was checked against the model above, so a pair's
    // distance cannot fail; 1 (the largest normalised distance) if it did.
    let pair = |a: usize, b: usize| {
        strings::weighted_levenshtein(&strings[a], &strings[b], costs).unwrap_or(1.0)
    };
    Ok(sets::build_sets_from_neighbours(
        &neighbours,
        &settings.sets,
        &pair,
    )?)
}

/// Every clip's rows of `rows_of` stacked clip after clip, with the clips'
/// first rows (and the total at the end). Clips are done in parallel a batch
/// at a time and each batch is appended before the next starts, so the
/// per-clip matrices of the whole collection are never held beside the
/// stacked one (at 3.5 M frames they would be gigabytes).
///
/// `hz` is the rate `rows_of` samples each clip at (every `frame_stride`-th
/// frame, the first included), so the stacked matrix is allocated once at
/// its size: grown by doubling and then shrunk, a 2.4 GB matrix (64x the
/// sample's re-ranking features) passed through copies of up to twice
/// that. A `rows_of` that answers other counts is still stacked right.
fn stack_rows(
    clips: &[&Clip],
    cols: usize,
    hz: Option<f64>,
    rows_of: &(dyn Fn(usize, &Clip) -> Result<Rows, IndexError> + Sync),
) -> Result<(Rows, Vec<usize>), IndexError> {
    const BATCH: usize = 256;
    let expected: usize = clips
        .iter()
        .map(|c| c.frames.div_ceil(frame_stride(c.frame_time, hz)))
        .sum();
    let mut all: Vec<f64> = Vec::with_capacity(expected.saturating_mul(cols));
    let mut starts = Vec::with_capacity(clips.len() + 1);
    let mut total = 0;
    for (b, batch) in clips.chunks(BATCH).enumerate() {
        let rows: Vec<Rows> = batch
            .par_iter()
            .enumerate()
            .map(|(i, c)| rows_of(b * BATCH + i, c))
            .collect::<Result<_, _>>()?;
        for r in rows {
            starts.push(total);
            total += r.rows();
            all.extend_from_slice(r.as_slice());
        }
    }
    starts.push(total);
    all.shrink_to_fit();
    let rows = Rows::new(all, cols).map_err(|e| IndexError::Query(e.to_string()))?;
    Ok((rows, starts))
}

/// Every how many frames a clip of this frame time is seen at `hz` frames
/// per second (`None`: every frame).
fn frame_stride(frame_time: f64, hz: Option<f64>) -> usize {
    match hz {
        None => 1,
        Some(hz) => ((1.0 / frame_time) / hz).round().max(1.0) as usize,
    }
}

/// A clip's pose features at the pose pipeline's rate (`embedding.hz`).
fn pose_rows(
    settings: &IndexSettings,
    features: &CheckedFeatureParams,
    layout: &FeatureLayout,
    clip: &Clip,
) -> Result<Rows, FeatureError> {
    let f = features.extract_with(layout, clip)?;
    Ok(every_nth_owned(f, pose_stride(settings, clip.frame_time)))
}

/// The pose pipeline's stride over a clip's frames (`embedding.hz`).
fn pose_stride(settings: &IndexSettings, frame_time: f64) -> usize {
    frame_stride(frame_time, settings.embedding.hz)
}

/// The HMMs' stride over a clip's pose rows, which are every `pose_stride`-th
/// frame.
fn hmm_stride(settings: &IndexSettings, frame_time: f64, pose_stride: usize) -> usize {
    frame_stride(frame_time * pose_stride as f64, settings.hmm.hz)
}

/// Every `n`-th row, the first included; `x` itself when that is every row.
fn every_nth(x: &Rows, n: usize) -> Cow<'_, Rows> {
    if n <= 1 {
        return Cow::Borrowed(x);
    }
    let idx: Vec<usize> = (0..x.rows()).step_by(n).collect();
    Cow::Owned(x.select(&idx))
}

/// `every_nth` of rows the caller no longer needs.
/// The first `cols` columns of `x`.
fn leading_cols(x: &Rows, cols: usize) -> Rows {
    let mut out = Vec::with_capacity(x.rows() * cols);
    for r in x.iter() {
        out.extend_from_slice(&r[..cols]);
    }
    Rows::new(out, cols).expect("a whole number of rows of a positive width")
}

fn every_nth_owned(x: Rows, n: usize) -> Rows {
    if n <= 1 {
        x
    } else {
        every_nth(&x, n).into_owned()
    }
}

fn global_variance(x: &Rows) -> f64 {
    let n = x.rows().max(1) as f64;
    let d = x.cols();
    let mut mean = vec![0.0; d];
    for r in x.iter() {
        for (m, v) in mean.iter_mut().zip(r) {
            *m += v / n;
        }
    }
    let mut var = 0.0;
    for r in x.iter() {
        for (m, v) in mean.iter().zip(r) {
            var += (v - m) * (v - m) / n;
        }
    }
    (var / d as f64).max(1e-12)
}

impl Index {
    /// Changes the query-time counts of the candidate stage (`clips`,
    /// `nearest`, `sets`) of a built index, to measure them without a
    /// build (`examples/query_probe`); `neighbours` shaped the sets at the
    /// build and stays.
    #[doc(hidden)]
    pub fn probe_candidates(&mut self, clips: usize, nearest: usize, sets: usize) {
        let c = &mut self.settings.candidates;
        (c.clips, c.nearest, c.sets) = (clips, nearest, sets);
    }

    pub fn settings(&self) -> &IndexSettings {
        &self.settings
    }
    pub fn stats(&self) -> &BuildStats {
        &self.stats
    }
    pub fn clips(&self) -> usize {
        self.strings.len()
    }
    pub fn sets(&self) -> &[MotionSet] {
        &self.sets
    }
    pub fn dims(&self) -> usize {
        self.coords.cols()
    }
    pub fn embedding(&self) -> &Embedding {
        &self.embedding
    }
    pub fn string(&self, clip: usize) -> &MotionString {
        &self.strings[clip]
    }
    /// `(frames, dims)` clip `i`'s embedded frames.
    pub fn clip_coords(&self, clip: usize) -> Rows {
        self.coords
            .slice_rows(self.clip_start[clip], self.clip_start[clip + 1])
    }
    /// Row `row` of the embedding of all frames (clip after clip).
    pub fn frame_coords(&self, row: usize) -> &[f64] {
        self.coords.row(row)
    }
    /// The pose cluster of an embedded frame: the nearest centre over the
    /// leading coordinates the centres have (`clusters.dims`).
    pub(crate) fn pose_cluster(&self, coords: &[f64]) -> usize {
        cluster::nearest_centre(&self.centres, &coords[..self.centres.cols()])
    }

    /// The pose cluster of every embedded frame, clip after clip.
    pub fn frame_cluster(&self, row: usize) -> usize {
        self.pose_cluster(self.coords.row(row))
    }
    /// Which clip frame row `row` of the embedding belongs to.
    pub fn clip_of_row(&self, row: usize) -> usize {
        self.clip_start
            .partition_point(|&s| s <= row)
            .saturating_sub(1)
    }

    /// The clips sharing most motion words with `symbols` (a motion string
    /// of this index's clusters), best first, at most `limit`.
    pub fn word_candidates(
        &self,
        symbols: &[u32],
        limit: usize,
        exclude: Option<usize>,
    ) -> Result<Vec<usize>, IndexError> {
        Ok(self
            .lookup
            .words
            .rank(symbols, limit, exclude, &self.priority)?
            .into_iter()
            .map(|(c, _)| c)
            .collect())
    }

    /// Ranks the sets and clips for `query` that the candidate stage
    /// keeps; `exclude` leaves one clip out of the answer (a stored clip
    /// asking for its neighbours).
    pub fn query(&self, query: &Clip, exclude: Option<usize>) -> Result<Answer, IndexError> {
        self.query_with(query, exclude, Scan::Candidates)
    }

    /// [`Index::query`], reading as much of the index as `scan` says.
    pub fn query_with(
        &self,
        query: &Clip,
        exclude: Option<usize>,
        scan: Scan,
    ) -> Result<Answer, IndexError> {
        self.query_ranked(query, exclude, scan, Depth::All)
    }

    /// [`Index::query_with`], spelling out as much of the ranking as
    /// `depth` asks for.
    pub fn query_ranked(
        &self,
        query: &Clip,
        exclude: Option<usize>,
        scan: Scan,
        depth: Depth,
    ) -> Result<Answer, IndexError> {
        let mut clock = StageClock::new();
        let QueryFront {
            stride,
            coords,
            string,
            ranking,
        } = self.query_front(query, &mut clock)?;

        // The sets to score: every set, or those holding the clips that
        // share most motion words with the query and those whose medoids'
        // summaries are nearest to its. Words are coarse (a little noise
        // can change a string); summaries are not, but near-duplicates
        // crowd a list of clips, which is why they rank sets.
        let c = &self.settings.candidates;
        let mut promoted = Vec::new();
        let scored: Vec<usize> = match (scan, &self.lookup.summaries) {
            (Scan::Candidates, Some(summaries)) => {
                let mut clips = self.word_candidates(string.symbols(), c.clips, exclude)?;
                clock.lap("words");
                let (near_clips, near_sets) = summaries.nearest(
                    ranking.as_ref().unwrap_or(&coords),
                    c.nearest,
                    c.sets,
                    exclude,
                )?;
                promoted = near_clips.iter().take(PROMOTED).copied().collect();
                clips.extend(near_clips);
                let mut s: Vec<usize> = clips
                    .into_iter()
                    .flat_map(|c| self.lookup.sets_of(c).iter().map(|&s| s as usize))
                    .collect();
                s.extend(near_sets);
                s.sort_unstable();
                s.dedup();
                s
            }
            // Every set; the same clips promoted, so that the full scan
            // differs from the served query by the candidate stage alone.
            (Scan::Full, Some(summaries)) => {
                let (near_clips, _) = summaries.nearest(
                    ranking.as_ref().unwrap_or(&coords),
                    c.nearest,
                    0,
                    exclude,
                )?;
                promoted = near_clips.into_iter().take(PROMOTED).collect();
                (0..self.sets.len()).collect()
            }
            _ => (0..self.sets.len()).collect(),
        };
        rank(
            self,
            self,
            query,
            QueryFront {
                stride,
                coords,
                string,
                ranking,
            },
            scored,
            &promoted,
            exclude,
            depth,
            clock,
        )
    }

    /// What every query computes first: its embedded frames, motion string
    /// and ranking sequence (laps "features" to "ranking" on `clock`).
    fn query_front(&self, query: &Clip, clock: &mut StageClock) -> Result<QueryFront, IndexError> {
        // With bone directions in the re-ranking features only, both come
        // from the re-ranking's extraction (one forward-kinematics pass).
        let (full_rate, ranking_rate) = match (&self.rerank, &self.pose_columns) {
            (Some(r), Some(columns)) => {
                let all = r.full_rate(query)?;
                (select_columns(&all, columns)?, Some(all))
            }
            _ => (self.layout_features(query)?, None),
        };
        let stride = pose_stride(&self.settings, query.frame_time);
        let features = every_nth(&full_rate, stride);
        clock.lap("features");
        let coords = self.embedding.embed(&features)?;
        clock.lap("embedding");
        let labels: Vec<usize> = coords.iter().map(|r| self.pose_cluster(r)).collect();
        let string = MotionString::from_labels(&labels, &self.checked_strings()?)?;
        clock.lap("string");
        // The query's ranking sequence: the re-ranking features, or none
        // (the pose embedding) without re-ranking.
        let ranking = match &self.rerank {
            Some(r) => Some(match &ranking_rate {
                Some(all) => r.embed_full_rate(query, all)?,
                None => r.embed_query(query, Some((&self.features, &self.layout, &full_rate)))?,
            }),
            None => None,
        };
        clock.lap("ranking");
        Ok(QueryFront {
            stride,
            coords,
            string,
            ranking,
        })
    }

    /// Whether the index takes clips of its one skeleton only: its pose or
    /// re-ranking features are skeleton-bound (`features.body = skeleton`,
    /// the paper preset). Otherwise any skeleton that maps onto the
    /// canonical body compares.
    pub fn single_rig(&self) -> bool {
        self.layout.skeleton_bound()
            || self
                .rerank
                .as_ref()
                .is_some_and(|r| r.layout.skeleton_bound())
    }

    fn layout_features(&self, clip: &Clip) -> Result<Rows, IndexError> {
        if self.single_rig()
            && let Some(d) = self.skeleton.first_difference(&clip.skeleton)
        {
            return Err(IndexError::Skeleton(format!(
                "joint {}: {}",
                d.joint, d.reason
            )));
        }
        self.features
            .extract_with(&self.layout, clip)
            .map_err(|source| IndexError::Features { clip: 0, source })
    }

    pub fn to_bytes(&self) -> Vec<u8> {
        codec::encode(self)
    }

    /// Whether the re-ranking leaves the room out: built from clips of
    /// several skeletons with `rerank.mixed` set.
    pub fn room_free(&self) -> bool {
        self.room_free
    }

    /// The settings this index was built with, checked as the build
    /// checked them (room-free re-ranking features when it is).
    pub fn checked_settings(&self) -> Result<CheckedSettings, IndexError> {
        self.settings
            .check_for(Skeletons::of_room_free(self.room_free))
            .map_err(|e| IndexError::Query(e.to_string()))
    }

    /// Whether a full build with `clip` among this index's clips would
    /// re-rank with other features than this index does: the clip's
    /// skeleton is not this index's, whose re-ranking keeps the room origin
    /// but whose settings leave it out for several skeletons. An
    /// incremental step can add the clip (it is embedded with this
    /// index's features); only a full build changes them.
    pub fn wants_full_build_for(&self, clip: &Clip) -> bool {
        !self.room_free
            && self
                .settings
                .rerank
                .as_ref()
                .is_some_and(|r| r.mixed_applied().is_some())
            && self.skeleton.first_difference(&clip.skeleton).is_some()
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Index, IndexError> {
        codec::decode(bytes)
    }

    fn checked_strings(&self) -> Result<strings::CheckedStringParams, IndexError> {
        Ok(strings::StringParams {
            min_run: self.settings.strings.min_run,
        }
        .check()?)
    }
}

/// What the ranking half of a query reads: a built index, or one with the
/// changes of its incremental generations (`delta::Live`). Clip and set
/// numbers are the view's own.
trait View: Sync {
    fn n_clips(&self) -> usize;
    fn n_sets(&self) -> usize;
    /// Set `set`'s members, ascending (empty for a set the view removed).
    fn members(&self, set: usize) -> &[usize];
    fn hmm(&self, set: usize) -> &GaussianHmm;
    fn priority(&self, clip: usize) -> u64;
    /// Weighted Levenshtein distance of `query` to each of `clips`, in order.
    fn distances(&self, query: &MotionString, clips: &[usize]) -> Result<Vec<f64>, IndexError>;
    /// DTW distance of the ranking sequence `query` to each of `clips`.
    fn rerank(&self, query: &Rows, clips: &[usize]) -> Vec<f64>;
}

impl View for Index {
    fn n_clips(&self) -> usize {
        self.strings.len()
    }
    fn n_sets(&self) -> usize {
        self.sets.len()
    }
    fn members(&self, set: usize) -> &[usize] {
        &self.sets[set].members
    }
    fn hmm(&self, set: usize) -> &GaussianHmm {
        &self.hmms[set]
    }
    fn priority(&self, clip: usize) -> u64 {
        self.priority[clip]
    }
    fn distances(&self, query: &MotionString, clips: &[usize]) -> Result<Vec<f64>, IndexError> {
        Ok(strings::distances_to_some(
            query,
            &self.strings,
            clips,
            &self.costs,
        )?)
    }
    fn rerank(&self, query: &Rows, clips: &[usize]) -> Vec<f64> {
        self.rerank
            .as_ref()
            .map_or_else(Vec::new, |r| r.distances(query, clips))
    }
}

/// How many of the clips nearest to the query by sequence summary join
/// the re-ranked head wherever their sets ranked (`rank`'s `promoted`).
pub(crate) const PROMOTED: usize = 5;

/// The ranking half of a query: the `scored` sets' HMMs score the query,
/// sets by score, members by Levenshtein, the flat list without repeats,
/// its head re-ranked by DTW. `base` gives the settings and re-ranking
/// options; `view` the clips and sets. The `promoted` clips (the few
/// nearest by sequence summary) join the head even when their sets ranked
/// below it: in a large library the near-copies of another motion can
/// fill the head with sets whose HMMs score a little higher than the set
/// of the query's own duplicate, and DTW then puts the duplicate first.
#[allow(clippy::too_many_arguments)]
fn rank(
    base: &Index,
    view: &dyn View,
    query: &Clip,
    front: QueryFront,
    scored: Vec<usize>,
    promoted: &[usize],
    exclude: Option<usize>,
    depth: Depth,
    mut clock: StageClock,
) -> Result<Answer, IndexError> {
    let QueryFront {
        stride,
        coords,
        string,
        ranking,
    } = front;
    let kept = (scored.len() < view.n_sets()).then_some(scored.len());
    let n = view.n_clips();
    clock.lap("summaries");

    // Score the sets' HMMs; a set is ranked by its log-likelihood per frame.
    let hmm_view = every_nth(
        &coords,
        hmm_stride(&base.settings, query.frame_time, stride),
    );
    // A set's score takes a microsecond or two: sets go to rayon in runs.
    let scores: Vec<f64> = scored
        .par_iter()
        .with_min_len(16)
        .map(|&s| view.hmm(s).score(&hmm_view))
        .collect::<Result<_, _>>()
        .map_err(|e| IndexError::Query(e.to_string()))?;
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(IndexError::Query(format!(
            "set {} scored a non-finite likelihood",
            scored[i]
        )));
    }
    let mut order: Vec<usize> = (0..scored.len()).collect();
    order.sort_by(|&a, &b| {
        scores[b]
            .total_cmp(&scores[a])
            .then(scored[a].cmp(&scored[b]))
    });
    clock.lap("hmms");

    // The sets to spell out: all, or those in score order until `depth`'s
    // sets and the head, the promoted clips and `depth`'s clips are
    // reached. Which clips a prefix of sets holds does not depend on the
    // distances (they only order each set), so the prefix is known first.
    let head = base.rerank.as_ref().map_or(0, |r| r.candidates);
    let mut seen = vec![false; n];
    if let Some(e) = exclude
        && let Some(s) = seen.get_mut(e)
    {
        *s = true;
    }
    // `inside`: the clips the prefix holds (and the excluded one).
    let (end, inside) = match depth {
        Depth::All => (order.len(), Vec::new()),
        Depth::Top {
            sets: k_sets,
            clips: k_clips,
        } => {
            let want = head.saturating_add(promoted.len()).saturating_add(k_clips);
            let mut inside = seen.clone();
            let (mut n_sets, mut n_clips, mut end) = (0, 0, 0);
            while end < order.len() && (n_sets < k_sets || n_clips < want) {
                let mut any = false;
                for &c in view.members(scored[order[end]]) {
                    any |= Some(c) != exclude;
                    if !inside[c] {
                        inside[c] = true;
                        n_clips += 1;
                    }
                }
                n_sets += usize::from(any);
                end += 1;
            }
            (end, inside)
        }
    };
    let (order, rest) = order.split_at(end);
    // A promoted clip held by no set of the prefix: `All` would list it
    // with the first set in score order that holds it, then move it into
    // the head, so it is listed the same way after the prefix.
    let late: Vec<(usize, usize)> = if rest.is_empty() {
        Vec::new()
    } else {
        promoted
            .iter()
            .filter(|&&p| !inside.get(p).copied().unwrap_or(true))
            .filter_map(|&p| {
                rest.iter()
                    .map(|&o| scored[o])
                    .find(|&s| view.members(s).binary_search(&p).is_ok())
                    .map(|s| (p, s))
            })
            .collect()
    };

    // Levenshtein distance of the query to every clip spelled out,
    // computed once (the same bits as to every clip).
    let mut members: Vec<usize> = order
        .iter()
        .flat_map(|&o| view.members(scored[o]).iter().copied())
        .chain(late.iter().map(|&(p, _)| p))
        .collect();
    members.sort_unstable();
    members.dedup();
    let d = view.distances(&string, &members)?;
    let mut dist = vec![f64::NAN; n];
    for (m, d) in members.into_iter().zip(d) {
        dist[m] = d;
    }
    let mut sets = Vec::with_capacity(order.len());
    let mut clips = Vec::new();
    for &o in order {
        let s = scored[o];
        let mut members: Vec<(usize, f64)> = view
            .members(s)
            .iter()
            .filter(|&&c| Some(c) != exclude)
            .map(|&c| (c, dist[c]))
            .collect();
        members.sort_by(|a, b| {
            a.1.total_cmp(&b.1)
                .then(view.priority(a.0).cmp(&view.priority(b.0)))
        });
        for &(c, d) in &members {
            if !seen[c] {
                seen[c] = true;
                clips.push(ClipHit {
                    clip: c,
                    set: s,
                    distance: d,
                    dtw: None,
                });
            }
        }
        if !members.is_empty() {
            sets.push(SetHit {
                set: s,
                score: scores[o],
                members,
            });
        }
    }
    for &(p, s) in &late {
        seen[p] = true;
        clips.push(ClipHit {
            clip: p,
            set: s,
            distance: dist[p],
            dtw: None,
        });
    }
    clock.lap("levenshtein");
    if let (Some(r), Some(q)) = (&base.rerank, &ranking) {
        let mut n = r.candidates.min(clips.len());
        for &p in promoted {
            if let Some(at) = clips.iter().skip(n).position(|h| h.clip == p) {
                let hit = clips.remove(n + at);
                clips.insert(n, hit);
                n += 1;
            }
        }
        let head = &mut clips[..n];
        let ids: Vec<usize> = head.iter().map(|h| h.clip).collect();
        for (h, d) in head.iter_mut().zip(view.rerank(q, &ids)) {
            h.dtw = Some(d);
        }
        head.sort_by(|a, b| {
            let (da, db) = (
                a.dtw.unwrap_or(f64::INFINITY),
                b.dtw.unwrap_or(f64::INFINITY),
            );
            da.total_cmp(&db)
                .then(view.priority(a.clip).cmp(&view.priority(b.clip)))
        });
        clock.lap("rerank");
    }
    Ok(Answer {
        frames: query.frames,
        string: string.symbols().to_vec(),
        coords,
        stride,
        candidates: kept,
        sets,
        clips,
        seconds: clock.laps,
    })
}
