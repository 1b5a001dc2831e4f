//! The cross-validation loop: builds each method once per fold on the
//! training folds, runs the fold's held-out queries in parallel, turns each
//! answer into one ranked list (ties broken by the plan's seeded priority)
//! and scores it.

use std::collections::BTreeMap;
use std::time::Instant;

use rayon::prelude::*;

use super::folds::{stratified_folds, stratified_subset, tie_priorities};
use super::labels::Labelled;
use super::metrics::{
    AP_DEPTH, CrossResult, QueryResult, average_precision, median, precision_at, summarise,
};
use super::report::RetrievalMetrics;
use super::{Classifier, EvalError, Retriever};
use crate::core::bvh::Clip;

/// Which database clips the cross-style metrics remove for a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CrossStyle {
    /// Every clip with the query's fine label (Bandai: the query's style,
    /// any content). The default.
    SameFine,
    /// Only clips with the query's label and fine label (its own cell).
    SameCell,
}

/// Unchecked evaluation options.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalParams {
    pub folds: usize,
    /// Evaluate only this many queries (a stratified, seeded subset); the
    /// databases stay whole.
    pub max_queries: Option<usize>,
    pub seed: u64,
    pub cross: CrossStyle,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            folds: 5,
            max_queries: None,
            seed: 0,
            cross: CrossStyle::SameFine,
        }
    }
}

impl EvalParams {
    pub fn check(&self) -> Result<CheckedEvalParams, EvalError> {
        if self.folds < 2 {
            return Err(EvalError::Folds {
                folds: self.folds,
                clips: 0,
            });
        }
        if self.max_queries == Some(0) {
            return Err(EvalError::NoQueries);
        }
        Ok(CheckedEvalParams {
            params: self.clone(),
        })
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct CheckedEvalParams {
    params: EvalParams,
}

impl CheckedEvalParams {
    pub fn params(&self) -> &EvalParams {
        &self.params
    }
}

/// Clips with their labels: as many labels as clips, at least two clips,
/// one skeleton.
#[derive(Debug, Clone, Copy)]
pub struct Dataset<'a> {
    clips: &'a [Clip],
    labels: &'a [Labelled],
}

impl<'a> Dataset<'a> {
    pub fn new(clips: &'a [Clip], labels: &'a [Labelled]) -> Result<Self, EvalError> {
        if clips.len() != labels.len() {
            return Err(EvalError::LengthMismatch {
                clips: clips.len(),
                labels: labels.len(),
            });
        }
        if clips.len() < 2 {
            return Err(EvalError::TooFewClips(clips.len()));
        }
        let first = &clips[0].skeleton;
        for (clip, label) in clips.iter().zip(labels).skip(1) {
            if let Some(d) = first.first_difference(&clip.skeleton) {
                return Err(EvalError::MixedSkeletons {
                    clip: label.name.clone(),
                    first: labels[0].name.clone(),
                    joint: d.joint,
                    reason: d.reason,
                });
            }
        }
        Ok(Self { clips, labels })
    }

    pub fn clips(&self) -> &'a [Clip] {
        self.clips
    }

    pub fn labels(&self) -> &'a [Labelled] {
        self.labels
    }

    pub fn len(&self) -> usize {
        self.clips.len()
    }

    pub fn is_empty(&self) -> bool {
        self.clips.is_empty()
    }
}

/// Folds, queries and tie-breaking priorities, fixed once per dataset and
/// seed so every method is measured on exactly the same splits.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    fold_of: Vec<usize>,
    /// Per fold, the dataset indices of its queries (sorted).
    queries: Vec<Vec<usize>>,
    priority: Vec<u64>,
    seed: u64,
    cross: CrossStyle,
}

impl Plan {
    pub fn new(data: &Dataset<'_>, params: &CheckedEvalParams) -> Result<Self, EvalError> {
        let p = &params.params;
        let n = data.len();
        if p.folds > n {
            return Err(EvalError::Folds {
                folds: p.folds,
                clips: n,
            });
        }
        let fold_of = stratified_folds(data.labels, p.folds, p.seed);
        let chosen = match p.max_queries {
            Some(m) => stratified_subset(data.labels, m, p.seed),
            None => (0..n).collect(),
        };
        let mut queries = vec![Vec::new(); p.folds];
        for q in chosen {
            queries[fold_of[q]].push(q);
        }
        Ok(Self {
            fold_of,
            queries,
            priority: tie_priorities(n, p.seed),
            seed: p.seed,
            cross: p.cross,
        })
    }

    pub fn folds(&self) -> usize {
        self.queries.len()
    }

    /// The fold of every dataset clip.
    pub fn fold_of(&self) -> &[usize] {
        &self.fold_of
    }

    /// The queries of `fold` (dataset indices, sorted).
    pub fn queries(&self, fold: usize) -> &[usize] {
        self.queries.get(fold).map_or(&[], Vec::as_slice)
    }

    pub fn n_queries(&self) -> usize {
        self.queries.iter().map(Vec::len).sum()
    }

    /// The database of `fold`: every clip of the other folds, in dataset
    /// order.
    pub fn database(&self, fold: usize) -> Vec<usize> {
        (0..self.fold_of.len())
            .filter(|&i| self.fold_of[i] != fold)
            .collect()
    }

    /// The seed a method gets for `fold`.
    pub fn fold_seed(&self, fold: usize) -> u64 {
        self.seed
            .wrapping_add((fold as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }
}

/// One retrieval method over all folds.
#[derive(Debug, Clone, PartialEq)]
pub struct RetrievalOutcome {
    pub method: String,
    pub metrics: RetrievalMetrics,
    /// In fold order, then query order.
    pub per_query: Vec<QueryResult>,
    /// Index build time of each fold that had queries, seconds.
    pub build_seconds: Vec<f64>,
}

impl RetrievalOutcome {
    pub fn mean_build_seconds(&self) -> f64 {
        let n = self.build_seconds.len();
        if n == 0 {
            0.0
        } else {
            self.build_seconds.iter().sum::<f64>() / n as f64
        }
    }

    pub fn median_query_ms(&self) -> Option<f64> {
        median(&self.per_query.iter().map(|q| q.ms).collect::<Vec<_>>())
    }
}

/// Runs `method` over every fold of `plan`.
pub fn evaluate_retrieval(
    data: &Dataset<'_>,
    plan: &Plan,
    method: &dyn Retriever,
) -> Result<RetrievalOutcome, EvalError> {
    let name = method.name().to_owned();
    let mut per_query = Vec::with_capacity(plan.n_queries());
    let mut build_seconds = Vec::new();
    for fold in 0..plan.folds() {
        let queries = plan.queries(fold);
        if queries.is_empty() {
            continue;
        }
        let db = plan.database(fold);
        let db_clips: Vec<&Clip> = db.iter().map(|&i| &data.clips[i]).collect();
        let started = Instant::now();
        let index = method
            .build(&db_clips, plan.fold_seed(fold))
            .map_err(|source| EvalError::Method {
                method: name.clone(),
                fold,
                source,
            })?;
        build_seconds.push(started.elapsed().as_secs_f64());
        let priority: Vec<u64> = db.iter().map(|&i| plan.priority[i]).collect();
        let results: Vec<Result<QueryResult, EvalError>> = queries
            .par_iter()
            .map(|&q| {
                let started = Instant::now();
                let ranking = index
                    .query(&data.clips[q])
                    .map_err(|source| EvalError::Method {
                        method: name.clone(),
                        fold,
                        source,
                    })?;
                let ms = started.elapsed().as_secs_f64() * 1e3;
                let order = ranking
                    .into_order(&priority)
                    .map_err(|source| EvalError::Ranking {
                        method: name.clone(),
                        query: data.labels[q].name.clone(),
                        source,
                    })?;
                Ok(score_query(
                    data.labels,
                    plan.cross,
                    q,
                    fold,
                    &db,
                    &order,
                    ms,
                ))
            })
            .collect();
        for r in results {
            per_query.push(r?);
        }
    }
    Ok(RetrievalOutcome {
        method: name,
        metrics: summarise(&per_query),
        per_query,
        build_seconds,
    })
}

/// Metrics of query `q` whose answer is `order` (indices into `db`).
fn score_query(
    labels: &[Labelled],
    cross: CrossStyle,
    q: usize,
    fold: usize,
    db: &[usize],
    order: &[usize],
    ms: f64,
) -> QueryResult {
    let ql = &labels[q];
    let same = |g: usize| labels[g].label == ql.label;
    let ranked: Vec<usize> = order.iter().map(|&d| db[d]).collect();
    let rel: Vec<bool> = ranked.iter().map(|&g| same(g)).collect();
    let n_rel = db.iter().filter(|&&g| same(g)).count();
    let (p10_fine, ap_fine, cross) = match &ql.fine {
        None => (None, None, None),
        Some(fine) => {
            let same_fine = |g: usize| labels[g].fine.as_ref() == Some(fine);
            let fine_rel: Vec<bool> = ranked.iter().map(|&g| same(g) && same_fine(g)).collect();
            let removed = |g: usize| match cross {
                CrossStyle::SameFine => same_fine(g),
                CrossStyle::SameCell => same(g) && same_fine(g),
            };
            let cross_rel: Vec<bool> = ranked
                .iter()
                .filter(|&&g| !removed(g))
                .map(|&g| same(g))
                .collect();
            let cross_n = db.iter().filter(|&&g| !removed(g) && same(g)).count();
            let c = CrossResult {
                p1: precision_at(&cross_rel, 1),
                p10: precision_at(&cross_rel, 10),
                ap: average_precision(&cross_rel, AP_DEPTH, cross_n),
            };
            let fine_n = db.iter().filter(|&&g| same(g) && same_fine(g)).count();
            (
                Some(precision_at(&fine_rel, 10)),
                average_precision(&fine_rel, AP_DEPTH, fine_n),
                Some(c),
            )
        }
    };
    QueryResult {
        query: q,
        fold,
        p1: precision_at(&rel, 1),
        p5: precision_at(&rel, 5),
        p10: precision_at(&rel, 10),
        ap: average_precision(&rel, AP_DEPTH, n_rel),
        p10_fine,
        ap_fine,
        cross,
        ms,
    }
}

/// One classifier over all folds.
#[derive(Debug, Clone, PartialEq)]
pub struct RecognitionOutcome {
    pub family: String,
    pub variant: String,
    /// Correct predictions over all evaluated queries.
    pub rate: f64,
    /// `(dataset index, predicted label)`, in fold then query order.
    pub predictions: Vec<(usize, String)>,
    pub train_seconds: Vec<f64>,
}

/// Cross-validated recognition rate of `classifier` over `plan`'s queries.
pub fn evaluate_recognition(
    data: &Dataset<'_>,
    plan: &Plan,
    classifier: &dyn Classifier,
) -> Result<RecognitionOutcome, EvalError> {
    let name = format!("{}/{}", classifier.family(), classifier.variant());
    let mut predictions = Vec::with_capacity(plan.n_queries());
    let mut train_seconds = Vec::new();
    for fold in 0..plan.folds() {
        let queries = plan.queries(fold);
        if queries.is_empty() {
            continue;
        }
        let mut groups: BTreeMap<&str, Vec<&Clip>> = BTreeMap::new();
        for i in plan.database(fold) {
            groups
                .entry(data.labels[i].label.as_str())
                .or_default()
                .push(&data.clips[i]);
        }
        let by_label: Vec<(String, Vec<&Clip>)> =
            groups.into_iter().map(|(l, c)| (l.to_owned(), c)).collect();
        let started = Instant::now();
        let trained = classifier
            .train(&by_label, plan.fold_seed(fold))
            .map_err(|source| EvalError::Method {
                method: name.clone(),
                fold,
                source,
            })?;
        train_seconds.push(started.elapsed().as_secs_f64());
        let results: Vec<Result<String, EvalError>> = queries
            .par_iter()
            .map(|&q| {
                let label =
                    trained
                        .classify(&data.clips[q])
                        .map_err(|source| EvalError::Method {
                            method: name.clone(),
                            fold,
                            source,
                        })?;
                if !by_label.iter().any(|(l, _)| *l == label) {
                    return Err(EvalError::UnknownLabel {
                        method: name.clone(),
                        label,
                    });
                }
                Ok(label)
            })
            .collect();
        for (&q, r) in queries.iter().zip(results) {
            predictions.push((q, r?));
        }
    }
    let correct = predictions
        .iter()
        .filter(|(q, l)| data.labels[*q].label == *l)
        .count();
    let rate = if predictions.is_empty() {
        0.0
    } else {
        correct as f64 / predictions.len() as f64
    };
    Ok(RecognitionOutcome {
        family: classifier.family().to_owned(),
        variant: classifier.variant().to_owned(),
        rate,
        predictions,
        train_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::super::{MethodError, Ranking, RetrievalIndex, TrainedClassifier};
    use super::*;
    use crate::core::bvh::{Channel, Joint, Skeleton};

    /// A one-frame clip whose three channel values say its label, fine
    /// label and take, so mock methods can read the truth.
    fn tag_clip(label: usize, fine: usize, take: usize) -> Clip {
        let joint = Joint {
            name: "root".into(),
            parent: None,
            offset: [0.0; 3],
            channels: vec![Channel::Zrotation, Channel::Xrotation, Channel::Yrotation],
            channel_start: 0,
            end_sites: Vec::new(),
        };
        Clip {
            skeleton: Skeleton {
                joints: vec![joint],
                channel_count: 3,
            },
            frame_time: 1.0 / 30.0,
            motion: vec![label as f32, fine as f32, take as f32],
            frames: 1,
        }
    }

    /// `n_labels x n_fine x takes` clips, stored in label order as on disk.
    fn dataset(n_labels: usize, n_fine: usize, takes: usize) -> (Vec<Clip>, Vec<Labelled>) {
        let mut clips = Vec::new();
        let mut labels = Vec::new();
        for l in 0..n_labels {
            for f in 0..n_fine {
                for t in 0..takes {
                    clips.push(tag_clip(l, f, t));
                    labels.push(Labelled {
                        name: format!("x_{l}_{f}_{t}"),
                        label: format!("l{l}"),
                        fine: Some(format!("f{f}")),
                    });
                }
            }
        }
        (clips, labels)
    }

    /// Scores by a function of (query tags, database tags).
    struct Mock {
        score: fn(&[f32], &[f32]) -> f64,
    }

    struct MockIndex {
        db: Vec<Vec<f32>>,
        score: fn(&[f32], &[f32]) -> f64,
    }

    impl Retriever for Mock {
        fn name(&self) -> &str {
            "mock"
        }
        fn build(
            &self,
            database: &[&Clip],
            _seed: u64,
        ) -> Result<Box<dyn RetrievalIndex>, MethodError> {
            Ok(Box::new(MockIndex {
                db: database.iter().map(|c| c.motion.clone()).collect(),
                score: self.score,
            }))
        }
    }

    impl RetrievalIndex for MockIndex {
        fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
            Ok(Ranking::Scores(
                self.db
                    .iter()
                    .map(|d| (self.score)(&query.motion, d))
                    .collect(),
            ))
        }
    }

    fn run(
        score: fn(&[f32], &[f32]) -> f64,
        n_labels: usize,
        n_fine: usize,
        takes: usize,
    ) -> RetrievalOutcome {
        let (clips, labels) = dataset(n_labels, n_fine, takes);
        let data = Dataset::new(&clips, &labels).unwrap();
        let plan = Plan::new(&data, &EvalParams::default().check().unwrap()).unwrap();
        evaluate_retrieval(&data, &plan, &Mock { score }).unwrap()
    }

    #[test]
    fn a_method_that_knows_the_labels_gets_perfect_precision() {
        let out = run(|q, d| f64::from((q[0] - d[0]).abs()), 4, 3, 5);
        let m = &out.metrics;
        assert_eq!((m.p1, m.p5, m.p10, m.map), (1.0, 1.0, 1.0, 1.0));
        assert_eq!(out.per_query.len(), 60);
        assert_eq!(out.build_seconds.len(), 5);
    }

    #[test]
    fn all_equal_scores_give_chance_precision_not_database_order() {
        // Two labels of 50 clips, database in label order: breaking ties by
        // index would give label-0 queries P@10 = 1 and label-1 queries 0.
        let out = run(|_, _| 0.0, 2, 10, 5);
        let (_, labels) = dataset(2, 10, 5);
        let first_label: Vec<f64> = out
            .per_query
            .iter()
            .filter(|r| labels[r.query].label == "l0")
            .map(|r| r.p10)
            .collect();
        let mean = first_label.iter().sum::<f64>() / first_label.len() as f64;
        assert!((0.2..0.8).contains(&mean), "label-0 P@10 {mean}");
        assert!(
            (0.3..0.7).contains(&out.metrics.p10),
            "P@10 {}",
            out.metrics.p10
        );
    }

    #[test]
    fn cross_style_removes_every_clip_of_the_query_style() {
        // Scores: same cell 0, same label other style 1, same style other
        // label 0.5, the rest 2. Plain P@1 is 1 (the own cell's takes);
        // with the query's style removed, the other styles of its label
        // come first.
        let out = run(
            |q, d| match (q[0] == d[0], q[1] == d[1]) {
                (true, true) => 0.0,
                (false, true) => 0.5,
                (true, false) => 1.0,
                (false, false) => 2.0,
            },
            3,
            4,
            5,
        );
        let m = &out.metrics;
        assert_eq!(m.p1, 1.0);
        // The cell's 4 other takes lead, then the 8 same-style clips of the
        // other labels: 4 hits in the top 10.
        assert!((m.p10_fine.unwrap() - 0.4).abs() < 1e-12);
        // Those 4 are the whole cell, at ranks 1-4: fine AP 1.
        assert_eq!(m.map_fine, Some(1.0));
        assert!(m.p10 < 0.5);
        let c = m.cross.as_ref().unwrap();
        // 3 other styles x 4 takes = 12 relevant, all ranked first.
        assert_eq!((c.p1, c.p10, c.map), (1.0, 1.0, 1.0));
    }

    #[test]
    fn parallel_and_serial_runs_give_identical_results() {
        let score =
            |q: &[f32], d: &[f32]| f64::from((q[0] - d[0]).abs() + 0.3 * (q[2] - d[2]).abs());
        let parallel = run(score, 3, 3, 5);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let serial = pool.install(|| run(score, 3, 3, 5));
        assert_eq!(parallel.metrics, serial.metrics);
        let strip = |o: &RetrievalOutcome| {
            o.per_query
                .iter()
                .map(|q| (q.query, q.p10, q.ap))
                .collect::<Vec<_>>()
        };
        assert_eq!(strip(&parallel), strip(&serial));
    }

    #[test]
    fn a_query_subset_keeps_whole_databases() {
        let (clips, labels) = dataset(4, 2, 5);
        let data = Dataset::new(&clips, &labels).unwrap();
        let params = EvalParams {
            max_queries: Some(8),
            ..EvalParams::default()
        }
        .check()
        .unwrap();
        let plan = Plan::new(&data, &params).unwrap();
        assert_eq!(plan.n_queries(), 8);
        assert_eq!(plan.database(0).len(), 32);
        let mut seen = [0; 40];
        for f in 0..plan.folds() {
            for &q in plan.queries(f) {
                assert_eq!(plan.fold_of()[q], f);
                seen[q] += 1;
            }
        }
        assert!(seen.iter().all(|&s| s <= 1));
    }

    #[test]
    fn invalid_setups_are_errors() {
        let (clips, labels) = dataset(2, 1, 2);
        assert!(matches!(
            Dataset::new(&clips, &labels[..3]),
            Err(EvalError::LengthMismatch { .. })
        ));
        let data = Dataset::new(&clips, &labels).unwrap();
        let params = EvalParams {
            folds: 5,
            ..EvalParams::default()
        }
        .check()
        .unwrap();
        assert!(matches!(
            Plan::new(&data, &params),
            Err(EvalError::Folds { .. })
        ));
        assert!(
            EvalParams {
                folds: 1,
                ..EvalParams::default()
            }
            .check()
            .is_err()
        );
        assert!(
            EvalParams {
                max_queries: Some(0),
                ..EvalParams::default()
            }
            .check()
            .is_err()
        );
        let mut other = clips.clone();
        other[1].skeleton.joints[0].name = "hips".into();
        assert!(matches!(
            Dataset::new(&other, &labels),
            Err(EvalError::MixedSkeletons { .. })
        ));
    }

    struct ByTag;
    struct ByTagTrained(Vec<String>);

    impl Classifier for ByTag {
        fn family(&self) -> &str {
            "tag"
        }
        fn variant(&self) -> &str {
            "1"
        }
        fn train(
            &self,
            by_label: &[(String, Vec<&Clip>)],
            _: u64,
        ) -> Result<Box<dyn TrainedClassifier>, MethodError> {
            Ok(Box::new(ByTagTrained(
                by_label.iter().map(|(l, _)| l.clone()).collect(),
            )))
        }
    }

    impl TrainedClassifier for ByTagTrained {
        fn classify(&self, query: &Clip) -> Result<String, MethodError> {
            let want = format!("l{}", query.motion[0]);
            Ok(self
                .0
                .iter()
                .find(|l| **l == want)
                .cloned()
                .ok_or("no such label")?)
        }
    }

    #[test]
    fn recognition_rate_counts_correct_predictions_over_all_folds() {
        let (clips, labels) = dataset(3, 2, 5);
        let data = Dataset::new(&clips, &labels).unwrap();
        let plan = Plan::new(&data, &EvalParams::default().check().unwrap()).unwrap();
        let out = evaluate_recognition(&data, &plan, &ByTag).unwrap();
        assert_eq!(out.rate, 1.0);
        assert_eq!(out.predictions.len(), 30);
    }
}
