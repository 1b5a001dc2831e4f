//! k-medoids clustering of the embedded poses: FasterPAM (Schubert and Rousseeuw, "Fast and
//! eager k-medoids clustering", 2021) on one sample, CLARA (Kaufman and Rousseeuw) around it
//! for the whole embedding, and nearest-medoid labelling of query frames.
//!
//! Owns: the swap search, the sampling and scoring of CLARA trials, the choice of medoids.
//! Must not: perform IO, read a clock, or draw randomness other than from the seed in
//! [`ClaraParams`]; results are a function of the inputs and that seed, whatever the number of
//! threads.
//!
//! CLARA here follows the classic scheme: each trial draws a sample of `40 + 2k` points (or
//! more), which always contains the best medoid set found so far; FasterPAM finds the sample's
//! medoids; every point is assigned to its nearest medoid and the trial is scored by the total
//! Euclidean distance over all points; the cheapest trial wins. To run trials in parallel and
//! still be deterministic, trials go in rounds of [`TRIALS_PER_ROUND`]: a round's samples
//! contain the best set of the rounds before it, so the result never depends on which thread
//! finished first. Ties in cost go to the lower trial index.
//!
//! Each trial's FasterPAM starts from a k-medoids++ seeding drawn from the trial's own random
//! stream, so trials explore different local optima (starting every trial of a round from the
//! best set so far was tried: no better, and on uniform data worse for k = 10 and 100). Scoring
//! a trial, `O(n k)` by brute force and nearly all of CLARA's time, goes through a kd-tree over
//! the points built once per run (see `tree`), which gives exactly the brute-force labels and
//! distances.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::core::matrix::{Rows, sq_dist};

mod pam;
mod tree;

pub use pam::{PamResult, build, fasterpam};
use tree::PointTree;

/// Trials run in parallel within a round; the best medoid set is carried between rounds.
/// A constant (not the thread count) so results do not depend on the machine.
pub const TRIALS_PER_ROUND: usize = 8;

/// Above this many sample points the sample's dissimilarities are computed on the fly instead
/// of being stored as an `(m, m)` matrix (4096^2 f64 = 128 MiB).
const MAX_MATRIX_POINTS: usize = 4096;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClusterError {
    #[error("k must be at least 1")]
    ZeroClusters,
    #[error("k = {k} exceeds the number of points ({n})")]
    TooManyClusters { k: usize, n: usize },
    #[error("there are no points to cluster")]
    NoPoints,
    #[error("point {index} has a non-finite coordinate")]
    NonFinitePoint { index: usize },
    #[error("the dissimilarity between {i} and {j} is not a finite non-negative number")]
    BadDissimilarity { i: usize, j: usize },
    #[error("CLARA needs at least one sample")]
    NoSamples,
    #[error("a sample of {given} points is below the 40 + 2k = {minimum} CLARA needs")]
    SampleTooSmall { given: usize, minimum: usize },
    #[error("at least one swap pass is needed")]
    NoPasses,
    #[error("initial medoid {index} is out of range for {n} points")]
    MedoidOutOfRange { index: usize, n: usize },
    #[error("initial medoid {index} is listed more than once")]
    DuplicateMedoid { index: usize },
    #[error("FasterPAM did not reach a local optimum within {passes} passes")]
    NotConverged { passes: usize },
}

/// CLARA's settings as the caller gives them; [`ClaraParams::check`] validates them once.
#[derive(Debug, Clone, PartialEq)]
pub struct ClaraParams {
    /// Number of clusters (medoids).
    pub k: usize,
    /// Number of CLARA trials (samples); the paper uses 50.
    pub samples: usize,
    /// Points per sample; `None` means the classic `40 + 2k`. Smaller values are rejected.
    pub sample_size: Option<usize>,
    /// FasterPAM's limit on full passes over a sample; reaching it is an error.
    pub max_swap_passes: usize,
    pub seed: u64,
}

impl ClaraParams {
    /// The paper's settings (50 samples of `40 + 2k` points) for `k` clusters.
    pub fn new(k: usize) -> Self {
        Self {
            k,
            samples: 50,
            sample_size: None,
            max_swap_passes: 100,
            seed: 0,
        }
    }

    pub fn check(&self) -> Result<CheckedClaraParams, ClusterError> {
        if self.k == 0 {
            return Err(ClusterError::ZeroClusters);
        }
        if self.samples == 0 {
            return Err(ClusterError::NoSamples);
        }
        if self.max_swap_passes == 0 {
            return Err(ClusterError::NoPasses);
        }
        let minimum = self.k.saturating_mul(2).saturating_add(40);
        let sample_size = self.sample_size.unwrap_or(minimum);
        if sample_size < minimum {
            return Err(ClusterError::SampleTooSmall {
                given: sample_size,
                minimum,
            });
        }
        Ok(CheckedClaraParams {
            k: self.k,
            samples: self.samples,
            sample_size,
            max_swap_passes: self.max_swap_passes,
            seed: self.seed,
        })
    }
}

/// Validated CLARA settings: `k >= 1`, `samples >= 1`, `sample_size >= 40 + 2k`,
/// `max_swap_passes >= 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedClaraParams {
    k: usize,
    samples: usize,
    sample_size: usize,
    max_swap_passes: usize,
    seed: u64,
}

impl CheckedClaraParams {
    pub fn k(&self) -> usize {
        self.k
    }
    pub fn samples(&self) -> usize {
        self.samples
    }
    pub fn sample_size(&self) -> usize {
        self.sample_size
    }
    pub fn max_swap_passes(&self) -> usize {
        self.max_swap_passes
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

/// CLARA's answer for the whole point set.
#[derive(Debug, Clone, PartialEq)]
pub struct Clustering {
    /// Indices into the clustered points, ascending.
    pub medoids: Vec<usize>,
    /// `(k, dims)`: the medoids' coordinates, row `c` for cluster `c`.
    pub centres: Rows,
    /// Per point, its cluster `0..k` (the nearest medoid; ties to the lower cluster).
    pub labels: Vec<usize>,
    /// Total Euclidean distance of all points to their nearest medoid.
    pub cost: f64,
}

/// The cluster whose centre is nearest to `x` (Euclidean; ties to the lower index). `x` must
/// have `centres.cols()` values; with no centres the answer is 0.
pub fn nearest_centre(centres: &Rows, x: &[f64]) -> usize {
    debug_assert_eq!(x.len(), centres.cols());
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for (c, centre) in centres.iter().enumerate() {
        let d = sq_dist(centre, x);
        if d < best_d {
            best_d = d;
            best = c;
        }
    }
    best
}

/// CLARA over `points` `(n, dims)` with Euclidean distance; see the module doc.
pub fn clara(points: &Rows, params: &CheckedClaraParams) -> Result<Clustering, ClusterError> {
    let n = points.rows();
    if n == 0 {
        return Err(ClusterError::NoPoints);
    }
    if params.k > n {
        return Err(ClusterError::TooManyClusters { k: params.k, n });
    }
    if let Some(index) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(ClusterError::NonFinitePoint { index });
    }

    let tree = PointTree::new(points);

    let mut best: Option<(f64, Vec<usize>)> = None;
    let mut start = 0;
    while start < params.samples {
        let end = params.samples.min(start + TRIALS_PER_ROUND);
        let keep = best
            .as_ref()
            .map_or(&[][..], |(_, medoids)| medoids.as_slice());
        let outcomes: Vec<Result<(f64, Vec<usize>), ClusterError>> = (start..end)
            .into_par_iter()
            .map(|trial| run_trial(points, &tree, params, trial, keep))
            .collect();
        // In trial order, and only a strictly lower cost replaces: ties go to the lower index.
        for outcome in outcomes {
            let (cost, medoids) = outcome?;
            if best.as_ref().is_none_or(|(b, _)| cost < *b) {
                best = Some((cost, medoids));
            }
        }
        start = end;
    }
    let Some((_, mut medoids)) = best else {
        return Err(ClusterError::NoSamples);
    };
    medoids.sort_unstable();
    let centres = points.select(&medoids);
    let mut labels = vec![0; n];
    let mut dist = vec![0.0; n];
    tree.assign(&centres, &mut labels, &mut dist);
    let cost = dist.iter().sum();
    Ok(Clustering {
        medoids,
        centres,
        labels,
        cost,
    })
}

/// One CLARA trial: sample (containing `keep`), FasterPAM on the sample, then the total
/// distance of all points to the sample's medoids. Returns that total and the medoids.
fn run_trial(
    points: &Rows,
    tree: &PointTree,
    params: &CheckedClaraParams,
    trial: usize,
    keep: &[usize],
) -> Result<(f64, Vec<usize>), ClusterError> {
    // One independent stream per trial: the same numbers whichever thread runs it.
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    // usize -> u64 is lossless on every target Rust supports.
    rng.set_stream(trial as u64);
    let sample = draw_sample(points.rows(), params.sample_size, keep, &mut rng);
    let sub = points.select(&sample); // (m, dims)
    let m = sample.len();
    let pam = if m <= MAX_MATRIX_POINTS {
        // (m, m) symmetric: every pass reads all of it, so computing it once pays off.
        let mut matrix = vec![0.0; m * m];
        for i in 0..m {
            for j in (i + 1)..m {
                let d = sq_dist(sub.row(i), sub.row(j)).sqrt();
                matrix[i * m + j] = d;
                matrix[j * m + i] = d;
            }
        }
        let diss = |i: usize, j: usize| matrix[i * m + j];
        let initial = seed_medoids(&diss, m, params.k, &mut rng);
        fasterpam(&diss, m, &initial, params.max_swap_passes)?
    } else {
        let diss = |i: usize, j: usize| sq_dist(sub.row(i), sub.row(j)).sqrt();
        let initial = seed_medoids(&diss, m, params.k, &mut rng);
        fasterpam(&diss, m, &initial, params.max_swap_passes)?
    };
    let medoids: Vec<usize> = pam.medoids.iter().map(|&s| sample[s]).collect();
    let centres = points.select(&medoids);
    let mut labels = vec![0; points.rows()];
    let mut dist = vec![0.0; points.rows()];
    tree.assign(&centres, &mut labels, &mut dist);
    // Summed in point order, so the score does not depend on the tree's layout.
    Ok((dist.iter().sum(), medoids))
}

/// `size` distinct point indices (ascending) containing all of `keep`; all points when
/// `size >= n`.
fn draw_sample(n: usize, size: usize, keep: &[usize], rng: &mut ChaCha8Rng) -> Vec<usize> {
    if size >= n {
        return (0..n).collect();
    }
    let mut taken = vec![false; n];
    let mut sample = Vec::with_capacity(size);
    for &i in keep {
        if !taken[i] {
            taken[i] = true;
            sample.push(i);
        }
    }
    let mut pool: Vec<usize> = (0..n).filter(|&i| !taken[i]).collect();
    let wanted = size.saturating_sub(sample.len());
    let (chosen, _) = pool.partial_shuffle(rng, wanted);
    sample.extend_from_slice(chosen);
    sample.sort_unstable();
    sample
}

/// k-medoids++ seeding: the first medoid uniformly at random, each next one with probability
/// proportional to its distance from the medoids so far (the analogue of k-means++'s squared
/// distance for an objective that sums plain distances). Requires `k <= n`.
fn seed_medoids<D>(diss: &D, n: usize, k: usize, rng: &mut ChaCha8Rng) -> Vec<usize>
where
    D: Fn(usize, usize) -> f64 + ?Sized,
{
    let mut medoids = Vec::with_capacity(k);
    let mut dnear = vec![f64::INFINITY; n];
    let mut next = rng.gen_range(0..n);
    while medoids.len() < k {
        medoids.push(next);
        for (o, d) in dnear.iter_mut().enumerate() {
            *d = d.min(diss(o, next));
        }
        if medoids.len() == k {
            break;
        }
        let total: f64 = dnear.iter().sum();
        next = if total > 0.0 && total.is_finite() {
            let mut target = rng.r#gen::<f64>() * total;
            let mut pick = None;
            for (o, &d) in dnear.iter().enumerate() {
                if d > 0.0 {
                    pick = Some(o);
                    if target < d {
                        break;
                    }
                    target -= d;
                }
            }
            // Rounding can leave `target` past the end; the last positive weight takes it.
            pick.unwrap_or(0)
        } else {
            // Every point sits on a medoid (duplicates): any unused point will do.
            let unused: Vec<usize> = (0..n).filter(|o| !medoids.contains(o)).collect();
            unused[rng.gen_range(0..unused.len())]
        };
    }
    medoids
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// `blobs` Gaussian blobs of `per` points in `dims` dimensions, centres 20 apart on the
    /// axes, unit spread; returns the points `(blobs * per, dims)` and each point's blob.
    fn gaussian_blobs(blobs: usize, per: usize, dims: usize, seed: u64) -> (Rows, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut data = Vec::new();
        let mut truth = Vec::new();
        for i in 0..(blobs * per) {
            let b = i % blobs;
            for d in 0..dims {
                let centre = if d == b % dims {
                    20.0 * (1 + b / dims) as f64
                } else {
                    0.0
                };
                // Box-Muller: a standard normal from two uniforms.
                let (u, v): (f64, f64) = (rng.r#gen::<f64>().max(1e-300), rng.r#gen());
                data.push(centre + (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos());
            }
            truth.push(b);
        }
        (Rows::new(data, dims).unwrap(), truth)
    }

    fn uniform(n: usize, dims: usize, seed: u64) -> Rows {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Rows::new((0..n * dims).map(|_| rng.r#gen::<f64>()).collect(), dims).unwrap()
    }

    fn params(k: usize, seed: u64) -> CheckedClaraParams {
        ClaraParams {
            seed,
            ..ClaraParams::new(k)
        }
        .check()
        .unwrap()
    }

    #[test]
    fn params_default_to_the_classic_sample_size_and_reject_invalid_values() {
        let p = ClaraParams::new(5).check().unwrap();
        assert_eq!((p.k(), p.samples(), p.sample_size()), (5, 50, 50));
        let bigger = ClaraParams {
            sample_size: Some(200),
            ..ClaraParams::new(5)
        }
        .check()
        .unwrap();
        assert_eq!(bigger.sample_size(), 200);
        assert_eq!(ClaraParams::new(0).check(), Err(ClusterError::ZeroClusters));
        assert_eq!(
            ClaraParams {
                samples: 0,
                ..ClaraParams::new(3)
            }
            .check(),
            Err(ClusterError::NoSamples)
        );
        assert_eq!(
            ClaraParams {
                sample_size: Some(45),
                ..ClaraParams::new(3)
            }
            .check(),
            Err(ClusterError::SampleTooSmall {
                given: 45,
                minimum: 46
            })
        );
        assert_eq!(
            ClaraParams {
                max_swap_passes: 0,
                ..ClaraParams::new(3)
            }
            .check(),
            Err(ClusterError::NoPasses)
        );
    }

    #[test]
    fn planted_gaussian_blobs_are_found_exactly() {
        for (blobs, dims, seed) in [(3, 2, 1), (6, 5, 2), (12, 5, 3)] {
            let (points, truth) = gaussian_blobs(blobs, 200, dims, seed);
            let c = clara(&points, &params(blobs, seed)).unwrap();
            // Same partition: each found cluster holds exactly one blob, and vice versa.
            let mut blob_of_cluster = vec![None; blobs];
            for (&label, &b) in c.labels.iter().zip(&truth) {
                let slot = &mut blob_of_cluster[label];
                assert_eq!(
                    *slot.get_or_insert(b),
                    b,
                    "{blobs} blobs: cluster {label} mixes blobs"
                );
            }
            let mut found: Vec<usize> = blob_of_cluster.into_iter().flatten().collect();
            found.sort_unstable();
            assert_eq!(found, (0..blobs).collect::<Vec<_>>());
        }
    }

    #[test]
    fn clara_cost_and_labels_are_over_all_points_not_the_sample() {
        let points = uniform(5000, 5, 4);
        let c = clara(&points, &params(10, 4)).unwrap();
        assert_eq!(c.centres, points.select(&c.medoids));
        assert!(c.medoids.windows(2).all(|w| w[0] < w[1]));
        let mut total = 0.0;
        for (i, p) in points.iter().enumerate() {
            assert_eq!(c.labels[i], nearest_centre(&c.centres, p), "point {i}");
            total += sq_dist(p, c.centres.row(c.labels[i])).sqrt();
        }
        assert_eq!(c.cost, total);
    }

    #[test]
    fn clara_is_deterministic_for_a_seed_whatever_the_thread_count() {
        let points = uniform(3000, 5, 5);
        let p = params(8, 42);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| clara(&points, &p).unwrap())
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        assert_eq!(one, clara(&points, &p).unwrap());
    }

    #[test]
    fn more_trials_never_make_the_clustering_worse() {
        // Each round's samples contain the best medoids so far, and a trial only replaces
        // the best when strictly cheaper, so the cost is non-increasing in the trial count.
        let points = uniform(4000, 3, 6);
        let mut last = f64::INFINITY;
        for samples in [1, 8, 16, 40] {
            let p = ClaraParams {
                samples,
                seed: 9,
                ..ClaraParams::new(6)
            }
            .check()
            .unwrap();
            let c = clara(&points, &p).unwrap();
            assert!(c.cost <= last, "{samples} samples: {} > {last}", c.cost);
            last = c.cost;
        }
    }

    #[test]
    fn a_sample_holds_the_best_medoids_so_far_and_distinct_points() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let keep = [3, 99, 500, 7];
        let s = draw_sample(1000, 60, &keep, &mut rng);
        assert_eq!(s.len(), 60);
        assert!(s.windows(2).all(|w| w[0] < w[1]));
        assert!(keep.iter().all(|k| s.contains(k)));
        assert_eq!(
            draw_sample(10, 60, &keep, &mut rng),
            (0..10).collect::<Vec<_>>()
        );
    }

    #[test]
    fn fewer_points_than_a_sample_and_identical_points_still_cluster() {
        let points = uniform(30, 2, 7);
        let c = clara(&points, &params(3, 1)).unwrap();
        assert_eq!(c.medoids.len(), 3);
        let same = Rows::new(vec![1.5; 100 * 2], 2).unwrap();
        let c = clara(&same, &params(3, 1)).unwrap();
        assert_eq!(c.cost, 0.0);
        assert_eq!(c.medoids.len(), 3);
        assert!(c.labels.iter().all(|&l| l == 0));
    }

    #[test]
    fn empty_too_few_and_non_finite_inputs_are_errors() {
        let empty = Rows::with_cols(5).unwrap();
        assert_eq!(clara(&empty, &params(2, 0)), Err(ClusterError::NoPoints));
        let few = uniform(3, 5, 1);
        assert_eq!(
            clara(&few, &params(4, 0)),
            Err(ClusterError::TooManyClusters { k: 4, n: 3 })
        );
        let mut bad = uniform(10, 2, 1);
        bad.row_mut(6)[1] = f64::NAN;
        assert_eq!(
            clara(&bad, &params(2, 0)),
            Err(ClusterError::NonFinitePoint { index: 6 })
        );
        bad.row_mut(6)[1] = f64::INFINITY;
        assert_eq!(
            clara(&bad, &params(2, 0)),
            Err(ClusterError::NonFinitePoint { index: 6 })
        );
    }

    #[test]
    fn nearest_centre_picks_the_closest_and_breaks_ties_to_the_lower_index() {
        let centres = Rows::new(vec![0.0, 0.0, 2.0, 0.0, 0.0, 2.0], 2).unwrap();
        assert_eq!(nearest_centre(&centres, &[1.9, 0.1]), 1);
        assert_eq!(nearest_centre(&centres, &[0.1, 1.5]), 2);
        assert_eq!(nearest_centre(&centres, &[1.0, 0.0]), 0);
    }
}
