//! Baum-Welch training of a `GaussianHmm` on all sequences of a motion set
//! at once (expected statistics summed over sequences), from a k-means
//! initialisation. Never scores queries.

use nalgebra::{DMatrix, SymmetricEigen};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::core::matrix::{Rows, sq_dist};

use super::model::{GaussianHmm, factor, gauss_log_density};
use super::{CheckedHmmParams, HmmError};

/// A state whose total responsibility over all frames is below this many
/// frames is dead: nothing in the data supports its parameters, so it is
/// re-seeded instead of being re-estimated.
const DEAD_STATE_WEIGHT: f64 = 1e-6;
/// When a floored covariance still fails Cholesky (rounding in an extremely
/// ill-conditioned matrix), the floor is raised tenfold up to this many times.
const FLOOR_RETRIES: usize = 3;
/// Below this fraction of the data's mean square, the data's variance counts
/// as zero (all frames equal up to rounding) when deriving the floor's scale.
const NEGLIGIBLE_VARIANCE: f64 = 1e-12;

/// What training did.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainReport {
    /// Baum-Welch updates applied (M-steps).
    pub iterations: usize,
    /// Total log-likelihood of the training set before the first update and
    /// after each one; the last entry is the returned model's.
    pub log_likelihood_history: Vec<f64>,
    /// Whether the relative improvement fell below `tol` before `max_iters`.
    /// A model that did not converge is still valid.
    pub converged: bool,
    /// How many times a dead state was re-seeded (summed over iterations).
    pub reseeded_states: usize,
}

/// Trains one model on all `sequences` (each `(n_frames, dims)`, equal
/// dims, finite values; empty sequences are ignored, sequences shorter than
/// the state count are fine).
///
/// 1. k-means++ seeding and Lloyd iterations over all frames give the state
///    means; each cluster's scatter (floored) gives its covariance, and its
///    label sequence (add-one smoothed) the initial and transition
///    probabilities.
/// 2. Baum-Welch in log space (log-sum-exp forward-backward) with the
///    floors of the module doc imposed exactly in the M-step.
/// 3. A dead state (total responsibility below `DEAD_STATE_WEIGHT` frames)
///    is re-seeded at the frame worst explained by the current model (the
///    lowest best-state log-density; each further dead state takes the worst
///    frame once the previous ones are placed), with the pooled data
///    covariance and a uniform outgoing transition row. The iteration after a
///    re-seed is never taken as converged.
/// 4. Stops when an update raises the log-likelihood by at most `tol * |ll|`
///    (`converged`), or after `max_iters` updates.
pub fn train(
    sequences: &[&Rows],
    params: &CheckedHmmParams,
) -> Result<(GaussianHmm, TrainReport), HmmError> {
    let data = Data::new(sequences, params)?;
    let mut model = initialise(&data, params)?;
    let mut history = Vec::new();
    let mut iterations = 0;
    let mut reseeded_states = 0;
    let mut just_reseeded = false;
    let mut converged = false;
    loop {
        let stats = e_step(&model, &data);
        let ll = stats.log_likelihood;
        if !ll.is_finite() {
            return Err(HmmError::LikelihoodNotFinite {
                iteration: iterations,
            });
        }
        let prev = history.last().copied();
        history.push(ll);
        if let Some(prev) = prev
            && !just_reseeded
            && ll - prev <= params.tol() * prev.abs()
        {
            converged = true;
            break;
        }
        if iterations == params.max_iters() {
            break;
        }
        let (next, reseeded) = m_step(&model, &stats, &data, params)?;
        model = next;
        iterations += 1;
        reseeded_states += reseeded;
        just_reseeded = reseeded > 0;
    }
    Ok((
        model,
        TrainReport {
            iterations,
            log_likelihood_history: history,
            converged,
            reseeded_states,
        },
    ))
}

/// The checked, pooled training set and what every step needs about it.
pub(super) struct Data<'a> {
    /// The non-empty sequences, each `(n_frames, dims)`.
    seqs: Vec<&'a Rows>,
    /// All frames of `seqs` in order: the pooled `(n_frames, dims)` view.
    frames: Vec<&'a [f64]>,
    dims: usize,
    /// Absolute eigenvalue floor of every covariance: `cov_floor * scale`.
    floor: f64,
    /// `(dims, dims)` pooled covariance of all frames, floored: the
    /// covariance of empty clusters and re-seeded states.
    global_cov: Vec<f64>,
}

impl<'a> Data<'a> {
    pub(super) fn new(sequences: &[&'a Rows], params: &CheckedHmmParams) -> Result<Self, HmmError> {
        let first = sequences.first().ok_or(HmmError::NoSequences)?;
        let dims = first.cols();
        for (i, s) in sequences.iter().enumerate() {
            if s.cols() != dims {
                return Err(HmmError::DimsMismatch {
                    sequence: i,
                    expected: dims,
                    found: s.cols(),
                });
            }
            if let Some(frame) = s.iter().position(|x| x.iter().any(|v| !v.is_finite())) {
                return Err(HmmError::NonFinite { sequence: i, frame });
            }
        }
        let seqs: Vec<&Rows> = sequences
            .iter()
            .copied()
            .filter(|s| !s.is_empty())
            .collect();
        let frames: Vec<&[f64]> = seqs.iter().flat_map(|s| s.iter()).collect();
        if frames.is_empty() {
            return Err(HmmError::NoFrames);
        }
        let n = frames.len() as f64;
        let mut mean = vec![0.0; dims];
        for x in &frames {
            for (m, v) in mean.iter_mut().zip(*x) {
                *m += v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let weights = vec![1.0; frames.len()];
        let scatter = weighted_scatter(&frames, &weights, &mean, dims);
        let mean_sq = frames
            .iter()
            .flat_map(|x| x.iter())
            .map(|v| v * v)
            .sum::<f64>()
            / (n * dims as f64);
        let mean_var = (0..dims).map(|k| scatter[k * dims + k]).sum::<f64>() / dims as f64;
        if !(mean_sq.is_finite() && mean_var.is_finite()) {
            return Err(HmmError::CovarianceNotPositiveDefinite { state: None });
        }
        let scale = match params.variance_scale() {
            Some(v) => v,
            None if mean_var > NEGLIGIBLE_VARIANCE * mean_sq => mean_var,
            None if mean_sq > 0.0 => mean_sq,
            None => 1.0,
        };
        let floor = params.cov_floor() * scale;
        if !(floor.is_finite() && floor > 0.0) {
            return Err(HmmError::CovarianceNotPositiveDefinite { state: None });
        }
        let global_cov = floored_covariance(&scatter, dims, floor)
            .ok_or(HmmError::CovarianceNotPositiveDefinite { state: None })?;
        Ok(Self {
            seqs,
            frames,
            dims,
            floor,
            global_cov,
        })
    }
}

/// `(dims, dims)` scatter `sum_t w_t (x_t - mean)(x_t - mean)^T / sum_t w_t`.
fn weighted_scatter(frames: &[&[f64]], weights: &[f64], mean: &[f64], d: usize) -> Vec<f64> {
    let mut s = vec![0.0; d * d];
    let mut diff = vec![0.0; d];
    let mut total = 0.0;
    for (x, &w) in frames.iter().zip(weights) {
        if w == 0.0 {
            continue;
        }
        total += w;
        for ((dv, xv), mv) in diff.iter_mut().zip(*x).zip(mean) {
            *dv = xv - mv;
        }
        for r in 0..d {
            let wr = w * diff[r];
            for c in 0..r + 1 {
                s[r * d + c] += wr * diff[c];
            }
        }
    }
    for r in 0..d {
        for c in 0..r + 1 {
            let v = if total > 0.0 {
                s[r * d + c] / total
            } else {
                0.0
            };
            s[r * d + c] = v;
            s[c * d + r] = v;
        }
    }
    s
}

/// The covariance that maximises the Gaussian likelihood of data with this
/// `(d, d)` scatter among covariances whose eigenvalues are all >= `floor`:
/// the scatter with its eigenvalues clipped at the floor (eigenvectors kept).
/// The scatter itself when it already satisfies the floor. `None` when no
/// positive definite result is reached (see `FLOOR_RETRIES`).
pub(super) fn floored_covariance(scatter: &[f64], d: usize, floor: f64) -> Option<Vec<f64>> {
    if scatter.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let mut f = floor;
    for _ in 0..=FLOOR_RETRIES {
        let cov = clip_eigenvalues(scatter, d, f);
        if factor(&cov, d).is_some() {
            return Some(cov);
        }
        f *= 10.0;
    }
    None
}

fn clip_eigenvalues(scatter: &[f64], d: usize, floor: f64) -> Vec<f64> {
    let m = DMatrix::from_row_slice(d, d, scatter);
    let m = (&m + m.transpose()) * 0.5;
    let eig = SymmetricEigen::new(m.clone());
    let c = if eig.eigenvalues.iter().all(|&l| l >= floor) {
        m
    } else {
        let clipped = eig.eigenvalues.map(|l| l.max(floor));
        &eig.eigenvectors * DMatrix::from_diagonal(&clipped) * eig.eigenvectors.transpose()
    };
    let mut out = vec![0.0; d * d];
    for r in 0..d {
        for col in 0..=r {
            let v = 0.5 * (c[(r, col)] + c[(col, r)]);
            out[r * d + col] = v;
            out[col * d + r] = v;
        }
    }
    out
}

/// 2^64, exactly.
const TWO_TO_64: f64 = 18_446_744_073_709_551_616.0;

/// `argmax_p sum_j w_j ln p_j` over distributions with every `p_j >=
/// floor` (requires `floor * len < 1`): `p_j = max(floor, w_j / lambda)`,
/// `lambda` set so the sum is 1 (water-filling). The largest weight is never
/// clamped, so `lambda > 0`. All-zero weights give the uniform distribution
/// (every feasible `p` is then a maximiser).
pub(super) fn floored_distribution(w: &[f64], floor: f64) -> Vec<f64> {
    let n = w.len();
    let total: f64 = w.iter().sum();
    if total <= 0.0 || total.is_nan() {
        return vec![1.0 / n as f64; n];
    }
    // The weights of a state all but never left (a row summing to 5e-324
    // in a 64x build) are subnormal: `floor * lambda` underflows to 0,
    // nothing is clamped and the row keeps zeros the model refuses. Such
    // a row is scaled up by powers of two, which is exact: any other row
    // gives the same bits as unscaled.
    let mut scaled = Vec::new();
    let mut largest = w.iter().copied().fold(0.0, f64::max);
    let w = if largest < 1.0 {
        scaled.extend_from_slice(w);
        while largest < 1.0 {
            scaled.iter_mut().for_each(|v| *v *= TWO_TO_64);
            largest *= TWO_TO_64;
        }
        &scaled[..]
    } else {
        w
    };
    let mut clamped = vec![false; n];
    loop {
        let n_clamped = clamped.iter().filter(|c| **c).count();
        let free: f64 = w
            .iter()
            .zip(&clamped)
            .filter(|(_, c)| !**c)
            .map(|(v, _)| v)
            .sum();
        let lambda = free / (1.0 - floor * n_clamped as f64);
        let mut changed = false;
        for (c, v) in clamped.iter_mut().zip(w) {
            if !*c && *v < floor * lambda {
                *c = true;
                changed = true;
            }
        }
        if !changed {
            return w
                .iter()
                .zip(&clamped)
                .map(|(v, c)| if *c { floor } else { v / lambda })
                .collect();
        }
    }
}

/// k-means++ seeding, Lloyd iterations, then the cluster statistics as the
/// starting model (see `train`).
pub(super) fn initialise(data: &Data, params: &CheckedHmmParams) -> Result<GaussianHmm, HmmError> {
    let n = params.states();
    let d = data.dims;
    let frames = &data.frames;
    let n_frames = frames.len();
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed());

    // (states, dims)
    let mut centers: Vec<f64> = Vec::with_capacity(n * d);
    centers.extend_from_slice(frames[rng.gen_range(0..n_frames)]);
    let mut d2: Vec<f64> = frames.iter().map(|x| sq_dist(x, &centers[..d])).collect();
    for _ in 1..n {
        let total: f64 = d2.iter().sum();
        let pick = if total > 0.0 && total.is_finite() {
            let r = rng.r#gen::<f64>() * total;
            let mut acc = 0.0;
            let mut pick = None;
            for (t, v) in d2.iter().enumerate() {
                acc += v;
                if acc > r && *v > 0.0 {
                    pick = Some(t);
                    break;
                }
            }
            // Rounding can leave r above the last partial sum.
            pick.or_else(|| d2.iter().rposition(|v| *v > 0.0))
                .unwrap_or(0)
        } else {
            // Every frame coincides with a centre: any frame is as good.
            rng.gen_range(0..n_frames)
        };
        let c = frames[pick];
        centers.extend_from_slice(c);
        for (v, x) in d2.iter_mut().zip(frames) {
            *v = v.min(sq_dist(x, c));
        }
    }

    let mut labels = vec![usize::MAX; n_frames];
    let mut counts = vec![0usize; n];
    for _ in 0..params.init_iters().max(1) {
        let mut changed = false;
        for (t, x) in frames.iter().enumerate() {
            let j = nearest(x, &centers, d);
            if labels[t] != j {
                labels[t] = j;
                changed = true;
            }
        }
        // An empty cluster takes the frame farthest from its own centre.
        counts.fill(0);
        labels.iter().for_each(|&j| counts[j] += 1);
        for j in 0..n {
            if counts[j] > 0 {
                continue;
            }
            let mut far = (0, -1.0);
            for (t, x) in frames.iter().enumerate() {
                let l = labels[t];
                if counts[l] > 1 {
                    let dist = sq_dist(x, &centers[l * d..(l + 1) * d]);
                    if dist > far.1 {
                        far = (t, dist);
                    }
                }
            }
            if far.1 >= 0.0 {
                counts[labels[far.0]] -= 1;
                labels[far.0] = j;
                counts[j] = 1;
                changed = true;
            }
        }
        update_centers(frames, &labels, &counts, &mut centers, d);
        if !changed {
            break;
        }
    }

    let mut covs = Vec::with_capacity(n * d * d);
    for j in 0..n {
        let cov = if counts[j] > 0 {
            let w: Vec<f64> = labels
                .iter()
                .map(|&l| if l == j { 1.0 } else { 0.0 })
                .collect();
            let s = weighted_scatter(frames, &w, &centers[j * d..(j + 1) * d], d);
            floored_covariance(&s, d, data.floor)
                .ok_or(HmmError::CovarianceNotPositiveDefinite { state: Some(j) })?
        } else {
            data.global_cov.clone()
        };
        covs.extend_from_slice(&cov);
    }
    let mut first_counts = vec![1.0; n];
    let mut pair_counts = vec![1.0; n * n];
    let mut off = 0;
    for s in &data.seqs {
        let l = &labels[off..off + s.rows()];
        first_counts[l[0]] += 1.0;
        for p in l.windows(2) {
            pair_counts[p[0] * n + p[1]] += 1.0;
        }
        off += s.rows();
    }
    let initial = floored_distribution(&first_counts, params.initial_floor());
    let transitions: Vec<f64> = pair_counts
        .chunks_exact(n)
        .flat_map(|row| floored_distribution(row, params.transition_floor()))
        .collect();
    GaussianHmm::from_flat(n, d, initial, transitions, centers, covs)
}

/// Index of the centre nearest to `x` (the first on ties).
fn nearest(x: &[f64], centers: &[f64], d: usize) -> usize {
    let mut best = (0, f64::INFINITY);
    for (j, c) in centers.chunks_exact(d).enumerate() {
        let dist = sq_dist(x, c);
        if dist < best.1 {
            best = (j, dist);
        }
    }
    best.0
}

/// Every non-empty cluster's centre becomes its mean; empty ones stay.
fn update_centers(
    frames: &[&[f64]],
    labels: &[usize],
    counts: &[usize],
    centers: &mut [f64],
    d: usize,
) {
    for (j, &c) in counts.iter().enumerate() {
        if c > 0 {
            centers[j * d..(j + 1) * d].fill(0.0);
        }
    }
    for (x, &l) in frames.iter().zip(labels) {
        for (cv, xv) in centers[l * d..(l + 1) * d].iter_mut().zip(*x) {
            *cv += xv;
        }
    }
    for (j, &c) in counts.iter().enumerate() {
        if c > 0 {
            let inv = c as f64;
            centers[j * d..(j + 1) * d]
                .iter_mut()
                .for_each(|v| *v /= inv);
        }
    }
}

/// Expected sufficient statistics of the training set under a model.
pub(super) struct Stats {
    /// Total log-likelihood over all sequences.
    pub log_likelihood: f64,
    /// `(n_frames, states)` state responsibilities, pooled frame order.
    gamma: Vec<f64>,
    /// `(n_frames, states)` log emission densities (for re-seeding).
    log_e: Vec<f64>,
    /// `(states, states)` expected transition counts.
    xi: Vec<f64>,
    /// `(states)` expected counts of the first state.
    first: Vec<f64>,
}

/// Log-space forward-backward over every sequence; the statistics are sums
/// over sequences, taken in sequence order (deterministic).
pub(super) fn e_step(model: &GaussianHmm, data: &Data) -> Stats {
    let n = model.states();
    let n_frames = data.frames.len();
    let mut gamma = Vec::with_capacity(n_frames * n);
    let mut log_e_all = Vec::with_capacity(n_frames * n);
    let mut xi = vec![0.0; n * n];
    let mut first = vec![0.0; n];
    let mut log_likelihood = 0.0;
    let log_a = model.log_transitions();
    for s in &data.seqs {
        let t_len = s.rows();
        let log_e = model.log_emissions(s);
        let mut la = vec![0.0; t_len * n];
        let mut lb = vec![0.0; t_len * n];
        let ll = model.forward_log(&log_e, &mut la);
        model.backward_log(&log_e, &mut lb);
        log_likelihood += ll;
        for t in 0..t_len {
            let row: Vec<f64> = (0..n)
                .map(|j| (la[t * n + j] + lb[t * n + j] - ll).exp())
                .collect();
            // Renormalised: the log-space terms lose a little precision when
            // the log-likelihood is large in magnitude.
            let sum: f64 = row.iter().sum();
            let inv = if sum > 0.0 { 1.0 / sum } else { 0.0 };
            gamma.extend(row.iter().map(|g| g * inv));
        }
        let g0 = &gamma[gamma.len() - t_len * n..gamma.len() - t_len * n + n];
        for (f, g) in first.iter_mut().zip(g0) {
            *f += g;
        }
        for t in 0..t_len.saturating_sub(1) {
            for i in 0..n {
                let a = la[t * n + i] - ll;
                for j in 0..n {
                    let v = a + log_a[i * n + j] + log_e[(t + 1) * n + j] + lb[(t + 1) * n + j];
                    xi[i * n + j] += v.exp();
                }
            }
        }
        log_e_all.extend_from_slice(&log_e);
    }
    Stats {
        log_likelihood,
        gamma,
        log_e: log_e_all,
        xi,
        first,
    }
}

/// The M-step under the floors (exact maximiser of the expected complete
/// log-likelihood within the floored parameter set), then re-seeding of dead
/// states. Returns the new model and the number of re-seeded states.
pub(super) fn m_step(
    model: &GaussianHmm,
    stats: &Stats,
    data: &Data,
    params: &CheckedHmmParams,
) -> Result<(GaussianHmm, usize), HmmError> {
    let n = model.states();
    let d = data.dims;
    let frames = &data.frames;
    let mut means = vec![0.0; n * d];
    let mut covs = vec![0.0; n * d * d];
    let mut dead = Vec::new();
    for j in 0..n {
        let w: Vec<f64> = stats.gamma.chunks_exact(n).map(|g| g[j]).collect();
        let total: f64 = w.iter().sum();
        if total < DEAD_STATE_WEIGHT || total.is_nan() {
            dead.push(j);
            continue;
        }
        let mean = &mut means[j * d..(j + 1) * d];
        for (x, wt) in frames.iter().zip(&w) {
            for (m, v) in mean.iter_mut().zip(*x) {
                *m += wt * v;
            }
        }
        mean.iter_mut().for_each(|m| *m /= total);
        let s = weighted_scatter(frames, &w, mean, d);
        let cov = floored_covariance(&s, d, data.floor)
            .ok_or(HmmError::CovarianceNotPositiveDefinite { state: Some(j) })?;
        covs[j * d * d..(j + 1) * d * d].copy_from_slice(&cov);
    }
    let initial = floored_distribution(&stats.first, params.initial_floor());
    let mut transitions: Vec<f64> = stats
        .xi
        .chunks_exact(n)
        .flat_map(|row| floored_distribution(row, params.transition_floor()))
        .collect();

    if !dead.is_empty() {
        let global = factor(&data.global_cov, d)
            .ok_or(HmmError::CovarianceNotPositiveDefinite { state: None })?;
        // The current model's best log-density of each frame over live states.
        let mut best: Vec<f64> = stats
            .log_e
            .chunks_exact(n)
            .map(|e| {
                e.iter()
                    .enumerate()
                    .filter(|(j, _)| !dead.contains(j))
                    .map(|(_, v)| *v)
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        let mut diff = vec![0.0; d];
        for &k in &dead {
            let mut worst = (0, f64::INFINITY);
            for (t, b) in best.iter().enumerate() {
                if *b < worst.1 {
                    worst = (t, *b);
                }
            }
            let x = frames[worst.0];
            means[k * d..(k + 1) * d].copy_from_slice(x);
            covs[k * d * d..(k + 1) * d * d].copy_from_slice(&data.global_cov);
            for (b, y) in best.iter_mut().zip(frames) {
                *b = b.max(gauss_log_density(
                    x,
                    &global.inv_chol,
                    global.log_norm,
                    y,
                    &mut diff,
                ));
            }
            transitions[k * n..(k + 1) * n].fill(1.0 / n as f64);
        }
    }
    let next = GaussianHmm::from_flat(n, d, initial, transitions, means, covs)?;
    Ok((next, dead.len()))
}

#[cfg(test)]
pub(super) mod testing {
    //! Hooks for the module's tests: one Baum-Welch step from a given model.
    use super::*;

    /// `ln p(data | model)` and the model after one update, with the count
    /// of re-seeded states.
    pub(in crate::core::hmm) fn step(
        model: &GaussianHmm,
        seqs: &[&Rows],
        params: &CheckedHmmParams,
    ) -> (f64, GaussianHmm, usize) {
        let data = Data::new(seqs, params).unwrap();
        let stats = e_step(model, &data);
        let (next, reseeded) = m_step(model, &stats, &data, params).unwrap();
        (stats.log_likelihood, next, reseeded)
    }

    pub(in crate::core::hmm) fn initial_model(
        seqs: &[&Rows],
        params: &CheckedHmmParams,
    ) -> GaussianHmm {
        let data = Data::new(seqs, params).unwrap();
        initialise(&data, params).unwrap()
    }
}
