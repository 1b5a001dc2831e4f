//! Evaluation of retrieval and recognition on labelled clips held in
//! memory: stratified folds, the ranking contract for methods, metrics, the
//! JSON report, and the two baselines a practitioner would try first (DTW
//! nearest neighbours and a fixed-length clip descriptor).
//!
//! Pure like the rest of `core`: clips and labels in, numbers out; reading
//! folders and printing tables is `crate::evaluate`'s job. Wall-clock
//! timings are measured here (they are part of the report) but never
//! influence a result. Queries run in parallel (rayon); results are
//! collected in query order and averaged serially, so every metric is
//! identical to a serial run for the same seed.
//!
//! Protocol (see `harness`): k-fold cross-validation stratified by
//! `(label, fine)`; each held-out clip queries a database made of the other
//! folds; relevance is "same label"; `p10_fine` is P@10 with relevance
//! "same label and same fine label" and `map_fine` the AP@100 with that
//! relevance (a cell of 5 clips caps P@10 fine at 0.4, AP is not capped);
//! `cross` repeats the queries with every
//! database clip that shares the query's fine label removed (Bandai: no
//! clip of the query's style remains, so only other styles of the same
//! content can be hits).
//!
//! `map` is mean AP@100: the sum of precision@r over the ranks `r <= 100`
//! holding a relevant clip, over `min(100, relevant clips in the
//! database)`; queries without any relevant clip are left out of `map`.
//!
//! The protocol agrees with an independent implementation's on the
//! descriptor baseline, not on its cross-style figures;
//! docs/EVALUATION.md has the comparison and the variants tried.
//!
//! Adding a method: implement [`Retriever`] (build an index on the training
//! clips) returning a [`RetrievalIndex`] whose `query` answers a
//! [`Ranking`], preferably `Ranking::Scores` so the harness breaks ties;
//! for recognition implement [`Classifier`].

mod descriptor;
mod dtw;
mod dtw_angles;
mod folds;
mod harness;
mod labels;
mod metrics;
mod per_clip;
mod ranking;
mod report;
pub mod segments;

pub use descriptor::{Descriptor, DescriptorError, DescriptorParams, clip_descriptor};
pub use dtw::{Dtw, DtwError, DtwParams, dtw_distance};
pub use dtw_angles::DtwAngles;
pub use folds::{stratified_folds, stratified_subset, tie_priorities};
pub use harness::{
    CheckedEvalParams, CrossStyle, Dataset, EvalParams, Plan, RecognitionOutcome, RetrievalOutcome,
    evaluate_recognition, evaluate_retrieval,
};
pub use labels::{LabelError, LabelRule, Labelled};
pub use metrics::{
    AP_DEPTH, CrossResult, QueryResult, average_precision, median, precision_at, summarise,
};
pub use ranking::{Ranking, RankingError, rank_by_score, scores_from_sets};
pub use report::{CrossMetrics, Report, RetrievalMetrics};

use crate::core::bvh::Clip;

/// Any method's failure, boxed so a method's own error type converts with
/// `?` (`Box<dyn Error + Send + Sync>: From<E>` for every error `E`).
pub type MethodError = Box<dyn std::error::Error + Send + Sync>;

/// A retrieval method: builds an index over a database of clips.
pub trait Retriever: Send + Sync {
    /// The name the report uses (`default`, `paper`, `pca`, `mds`, `dtw`).
    fn name(&self) -> &str;

    /// Indexes `database` (one skeleton; the order defines the indices a
    /// [`Ranking`] refers to). `seed` makes any randomness repeatable; the
    /// harness passes a different seed per fold.
    fn build(&self, database: &[&Clip], seed: u64) -> Result<Box<dyn RetrievalIndex>, MethodError>;
}

/// A built index. `query` may be called from several threads at once.
pub trait RetrievalIndex: Send + Sync {
    /// Ranks the whole database for one query clip (not in the database).
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError>;
}

/// A recognition method (the paper's figures 3 and 7): trained per label.
pub trait Classifier: Send + Sync {
    /// The report's family key (`le`, `pca`, `mds`).
    fn family(&self) -> &str;
    /// The report's variant key within the family (`"3"` for 3 states).
    fn variant(&self) -> &str;
    /// Trains on the training folds, one entry per label (sorted by label,
    /// each with its clips).
    fn train(
        &self,
        by_label: &[(String, Vec<&Clip>)],
        seed: u64,
    ) -> Result<Box<dyn TrainedClassifier>, MethodError>;
}

pub trait TrainedClassifier: Send + Sync {
    /// The predicted label, one of the labels trained on.
    fn classify(&self, query: &Clip) -> Result<String, MethodError>;
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{clips} clips but {labels} labels")]
    LengthMismatch { clips: usize, labels: usize },
    #[error("evaluation needs at least 2 clips, got {0}")]
    TooFewClips(usize),
    #[error("{folds} folds need between 2 and the number of clips ({clips})")]
    Folds { folds: usize, clips: usize },
    #[error("max_queries must be at least 1")]
    NoQueries,
    #[error("clip {clip:?} has another skeleton than {first:?}: at joint {joint:?}, {reason}")]
    MixedSkeletons {
        clip: String,
        first: String,
        joint: String,
        reason: String,
    },
    #[error("method {method}, fold {fold}: {source}")]
    Method {
        method: String,
        fold: usize,
        #[source]
        source: MethodError,
    },
    #[error("method {method}, query {query:?}: {source}")]
    Ranking {
        method: String,
        query: String,
        #[source]
        source: RankingError,
    },
    #[error("classifier {method} predicted {label:?}, which it was not trained on")]
    UnknownLabel { method: String, label: String },
}
