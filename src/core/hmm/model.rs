//! The trained model: its parameters, the precomputed Gaussian factors that
//! make scoring cheap, scoring, decoding and the byte format. Never trains.

use crate::core::codec::{CodecError, Reader, Writer};
use crate::core::matrix::Rows;

use super::HmmError;

/// ln(2 pi).
const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// How far a probability vector's sum may stray from 1 when a model is built
/// from outside parameters (training produces sums within a few ulps).
const PROB_SUM_TOL: f64 = 1e-9;
/// How far a covariance may be from symmetric, relative to its diagonal.
const SYMMETRY_TOL: f64 = 1e-9;
/// The scoring pass rescales its forward variables when their sum falls
/// below this; one frame lowers the sum by at most the smallest model
/// probability, so it stays a normal number for any model whose
/// probabilities are above 1e-150 (and falls back to the exact log-space
/// pass otherwise).
const RENORM_BELOW: f64 = 1e-150;
/// Frames per block of the scoring pass (its scratch is `O(CHUNK * dims)`).
const CHUNK: usize = 8;
/// The scoring pass takes a state's share of a frame as 0 when its log
/// emission is this far (in nats) below the frame's best, beyond the log of
/// the smallest model probability: the frame's best state keeps a share of
/// at least that probability, so the dropped term is below 1e-20 of the
/// frame's total. (The threshold never goes below -700, where `exp` stops
/// being a normal number; only a model with probabilities below 1e-284
/// drops more than 1e-20 that way.)
const SKIP_MARGIN: f64 = 46.1;
/// Byte format: magic and version, then `states: u32`, `dims: u32` (little
/// endian), then the f64 (little endian) parameters in this order: initial
/// `(states)`, transitions `(states, states)`, means `(states, dims)`,
/// covariances `(states, dims, dims)`.
const MAGIC: &[u8; 8] = b"MDBHMM\x00\x01";

/// An ergodic hidden Markov model with one full-covariance Gaussian per state.
///
/// Invariants (checked by every constructor): `states >= 1`, `dims >= 1`;
/// every initial and transition probability is finite and > 0 and each
/// distribution sums to 1 (within 1e-9); every covariance is symmetric and
/// positive definite, with its Cholesky factor's inverse and log-determinant
/// precomputed. All parameters are finite.
#[derive(Debug, Clone, PartialEq)]
pub struct GaussianHmm {
    states: usize,
    dims: usize,
    /// `(states)`
    initial: Vec<f64>,
    log_initial: Vec<f64>,
    /// `(states, states)`, row = from, column = to.
    transitions: Vec<f64>,
    log_transitions: Vec<f64>,
    /// `(states, dims)`
    means: Vec<f64>,
    /// `(states, dims, dims)`
    covariances: Vec<f64>,
    /// `(states, dims * (dims + 1) / 2)`: `L^-1` for `cov = L L^T`, its
    /// lower triangle packed row by row, so `|L^-1 (x - mean)|^2` is the
    /// Mahalanobis distance.
    inv_chol: Vec<f64>,
    /// `(states)`: `-(dims ln 2pi + ln det cov) / 2`.
    log_norm: Vec<f64>,
    /// `ln(smallest initial or transition probability) - SKIP_MARGIN`.
    skip_below: f64,
}

/// The scoring form of one covariance.
pub(super) struct Factor {
    /// `(dims * (dims + 1) / 2)`, see `GaussianHmm::inv_chol`.
    pub inv_chol: Vec<f64>,
    pub log_norm: f64,
}

/// Cholesky factor of the `(d, d)` matrix `cov` (only its lower triangle is
/// read), inverted; `None` when `cov` is not numerically positive definite.
pub(super) fn factor(cov: &[f64], d: usize) -> Option<Factor> {
    if cov.len() != d * d {
        return None;
    }
    // (d, d) lower triangular, row-major.
    let mut l = vec![0.0; d * d];
    for j in 0..d {
        let mut s = cov[j * d + j];
        for k in 0..j {
            s -= l[j * d + k] * l[j * d + k];
        }
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        let ljj = s.sqrt();
        l[j * d + j] = ljj;
        for i in j + 1..d {
            let mut s = cov[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            l[i * d + j] = s / ljj;
        }
    }
    // M = L^-1 by forward substitution on the columns of the identity.
    let mut m = vec![0.0; d * d];
    for j in 0..d {
        for i in j..d {
            let mut s = if i == j { 1.0 } else { 0.0 };
            for k in j..i {
                s -= l[i * d + k] * m[k * d + j];
            }
            m[i * d + j] = s / l[i * d + i];
        }
    }
    let mut inv_chol = Vec::with_capacity(d * (d + 1) / 2);
    for r in 0..d {
        inv_chol.extend_from_slice(&m[r * d..r * d + r + 1]);
    }
    let log_det: f64 = 2.0 * (0..d).map(|j| l[j * d + j].ln()).sum::<f64>();
    let log_norm = -0.5 * (d as f64 * LN_2PI + log_det);
    if !log_norm.is_finite() || inv_chol.iter().any(|v| !v.is_finite()) {
        return None;
    }
    Some(Factor { inv_chol, log_norm })
}

/// Log-density at `x` of the Gaussian with this mean and factor; `diff` is
/// scratch of length `dims`.
#[inline]
pub(super) fn gauss_log_density(
    mean: &[f64],
    inv_chol: &[f64],
    log_norm: f64,
    x: &[f64],
    diff: &mut [f64],
) -> f64 {
    for ((dv, xv), mv) in diff.iter_mut().zip(x).zip(mean) {
        *dv = xv - mv;
    }
    let mut q = 0.0;
    let mut rest = inv_chol;
    for r in 0..diff.len() {
        let (row, tail) = rest.split_at(r + 1);
        rest = tail;
        let mut z = 0.0;
        for (a, b) in row.iter().zip(diff.iter()) {
            z += a * b;
        }
        q += z * z;
    }
    log_norm - 0.5 * q
}

/// Fills a block's log emissions, see `GaussianHmm::emissions_fixed`.
type Emit = fn(&GaussianHmm, &[f64], &mut [f64]);

/// `exp(x)` for `-700 <= x <= 0` within a few ulp (the test below bounds the
/// relative error by 5e-16), written so that a loop over
/// many values vectorises (libm's `exp` is a call per value). Round-to-nearest
/// reduction `x = k ln2 + r`, `|r| <= ln2 / 2`, with ln2 split in two
/// (Cody-Waite, fdlibm's constants) and a degree-12 Taylor polynomial for
/// `exp(r)` (truncation below 2e-16); `2^k` is built in the exponent bits.
/// Plain IEEE operations only, so the result is the same on every machine.
#[inline(always)]
fn exp_nonpositive(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // fdlibm's ln2_hi (trailing zero bits, so k * LN2_HI is exact) and ln2_lo.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5 * 2^52: adding it rounds to an integer held in the low mantissa bits.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    let t = x * LOG2E + SHIFT;
    let k = t - SHIFT;
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = 1.0 / 479_001_600.0;
    for c in [
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = p * r + c;
    }
    // t's bits are SHIFT's plus k; shifting by 52 drops SHIFT's, leaving the
    // biased exponent k + 1023 (in 1..=1023 for this range of x).
    let scale = f64::from_bits(t.to_bits().wrapping_add(1023) << 52);
    p * scale
}

/// `ln sum exp(v)`, exact for all-`-inf` input.
pub(super) fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

fn check_distribution(p: &[f64], what: &str) -> Result<(), HmmError> {
    if p.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(HmmError::InvalidModel(format!(
            "{what} holds a probability that is not > 0"
        )));
    }
    let sum: f64 = p.iter().sum();
    if (sum - 1.0).abs() > PROB_SUM_TOL {
        return Err(HmmError::InvalidModel(format!(
            "{what} sums to {sum}, not 1"
        )));
    }
    Ok(())
}

impl GaussianHmm {
    /// A model from explicit parameters: `initial` `(states)`, `transitions`
    /// `(states, states)` (row = from), `means` `(states, dims)` and one
    /// `(dims, dims)` covariance per state. Every probability must be > 0
    /// (the model is ergodic) and each distribution must sum to 1.
    pub fn from_parameters(
        initial: &[f64],
        transitions: &Rows,
        means: &Rows,
        covariances: &[Rows],
    ) -> Result<Self, HmmError> {
        let n = initial.len();
        let d = means.cols();
        if transitions.rows() != n
            || transitions.cols() != n
            || means.rows() != n
            || covariances.len() != n
        {
            return Err(HmmError::InvalidModel(format!(
                "shapes disagree: {n} initial probabilities, transitions {}x{}, {} means, {} covariances",
                transitions.rows(),
                transitions.cols(),
                means.rows(),
                covariances.len()
            )));
        }
        let mut covs = Vec::with_capacity(n * d * d);
        for (j, c) in covariances.iter().enumerate() {
            if c.rows() != d || c.cols() != d {
                return Err(HmmError::InvalidModel(format!(
                    "covariance {j} is not {d}x{d}"
                )));
            }
            covs.extend_from_slice(c.as_slice());
        }
        Self::from_flat(
            n,
            d,
            initial.to_vec(),
            transitions.as_slice().to_vec(),
            means.as_slice().to_vec(),
            covs,
        )
    }

    /// The one constructor that checks the invariants and precomputes.
    pub(super) fn from_flat(
        states: usize,
        dims: usize,
        initial: Vec<f64>,
        transitions: Vec<f64>,
        means: Vec<f64>,
        covariances: Vec<f64>,
    ) -> Result<Self, HmmError> {
        if states == 0 || dims == 0 {
            return Err(HmmError::InvalidModel(
                "a model needs at least one state and one dimension".into(),
            ));
        }
        if u32::try_from(states).is_err() || u32::try_from(dims).is_err() {
            return Err(HmmError::InvalidModel(
                "too many states or dimensions".into(),
            ));
        }
        if initial.len() != states
            || transitions.len() != states * states
            || means.len() != states * dims
            || covariances.len() != states * dims * dims
        {
            return Err(HmmError::InvalidModel(
                "parameter lengths do not match the shape".into(),
            ));
        }
        if means.iter().chain(&covariances).any(|v| !v.is_finite()) {
            return Err(HmmError::InvalidModel(
                "a mean or covariance is not finite".into(),
            ));
        }
        check_distribution(&initial, "the initial distribution")?;
        for (i, row) in transitions.chunks_exact(states).enumerate() {
            check_distribution(row, &format!("transition row {i}"))?;
        }
        let mut inv_chol = Vec::with_capacity(states * dims * (dims + 1) / 2);
        let mut log_norm = Vec::with_capacity(states);
        for (j, cov) in covariances.chunks_exact(dims * dims).enumerate() {
            for r in 0..dims {
                for c in 0..r {
                    let (a, b) = (cov[r * dims + c], cov[c * dims + r]);
                    let scale = cov[r * dims + r].abs() + cov[c * dims + c].abs();
                    if (a - b).abs() > SYMMETRY_TOL * scale {
                        return Err(HmmError::InvalidModel(format!(
                            "covariance {j} is not symmetric"
                        )));
                    }
                }
            }
            let f = factor(cov, dims)
                .ok_or(HmmError::CovarianceNotPositiveDefinite { state: Some(j) })?;
            inv_chol.extend_from_slice(&f.inv_chol);
            log_norm.push(f.log_norm);
        }
        let min_prob = initial
            .iter()
            .chain(&transitions)
            .copied()
            .fold(1.0, f64::min);
        Ok(Self {
            skip_below: (min_prob.ln() - SKIP_MARGIN).max(-700.0),
            states,
            dims,
            log_initial: initial.iter().map(|p| p.ln()).collect(),
            initial,
            log_transitions: transitions.iter().map(|p| p.ln()).collect(),
            transitions,
            means,
            covariances,
            inv_chol,
            log_norm,
        })
    }

    pub fn states(&self) -> usize {
        self.states
    }

    pub fn dims(&self) -> usize {
        self.dims
    }

    /// `(states)`
    pub fn initial(&self) -> &[f64] {
        &self.initial
    }

    /// `(states, states)`, row = from state.
    pub fn transitions(&self) -> Rows {
        Rows::new(self.transitions.clone(), self.states)
            .unwrap_or_else(|_| unreachable!("states >= 1"))
    }

    /// `(states, dims)`
    pub fn means(&self) -> Rows {
        Rows::new(self.means.clone(), self.dims).unwrap_or_else(|_| unreachable!("dims >= 1"))
    }

    /// `(dims, dims)` covariance of `state`; `None` when out of range.
    pub fn covariance(&self, state: usize) -> Option<Rows> {
        let dd = self.dims * self.dims;
        let c = self.covariances.get(state * dd..(state + 1) * dd)?;
        Rows::new(c.to_vec(), self.dims).ok()
    }

    /// Log-density of frame `x` under `state`'s Gaussian.
    #[inline]
    pub(super) fn log_emission(&self, state: usize, x: &[f64], diff: &mut [f64]) -> f64 {
        let d = self.dims;
        let p = d * (d + 1) / 2;
        gauss_log_density(
            &self.means[state * d..(state + 1) * d],
            &self.inv_chol[state * p..(state + 1) * p],
            self.log_norm[state],
            x,
            diff,
        )
    }

    pub(super) fn log_transitions(&self) -> &[f64] {
        &self.log_transitions
    }

    fn check_sequence(&self, seq: &Rows) -> Result<(), HmmError> {
        if seq.cols() != self.dims {
            return Err(HmmError::DimsMismatch {
                sequence: 0,
                expected: self.dims,
                found: seq.cols(),
            });
        }
        if seq.is_empty() {
            return Err(HmmError::EmptySequence);
        }
        if let Some(frame) = seq.iter().position(|x| x.iter().any(|v| !v.is_finite())) {
            return Err(HmmError::NonFinite { sequence: 0, frame });
        }
        Ok(())
    }

    /// `ln p(seq | model)`, summed over all state paths. An empty sequence
    /// is an error (`EmptySequence`), as are wrong dims and non-finite
    /// values; the result is finite or `ScoreNotFinite`.
    ///
    /// Emissions are taken in log space and shifted by their per-frame
    /// maximum before the (linear, rescaled) forward recursion, so frames
    /// arbitrarily far from every state do not underflow; the recursion
    /// cannot underflow because every probability is > 0, so the best state
    /// of each frame keeps at least the smallest probability as its share.
    /// The result equals the log-sum-exp forward pass to rounding (see
    /// `SKIP_MARGIN` and `exp_nonpositive`); it is the same on every machine
    /// (plain IEEE arithmetic in a fixed order, no libm in the hot loop).
    /// Models of more than 8 states take the log-sum-exp pass itself.
    /// No allocation: the scratch is on the stack.
    pub fn log_likelihood(&self, seq: &Rows) -> Result<f64, HmmError> {
        if seq.cols() != self.dims {
            return Err(HmmError::DimsMismatch {
                sequence: 0,
                expected: self.dims,
                found: seq.cols(),
            });
        }
        if seq.is_empty() {
            return Err(HmmError::EmptySequence);
        }
        // Fixed dims and state counts let the compiler unroll and vectorise
        // the emission kernel and keep the forward variables in registers;
        // the pipeline uses 5 to 16 dims and a few states.
        macro_rules! emit_for_dims {
            ($($d:literal)*) => {
                match self.dims {
                    $($d => Self::emissions_fixed::<$d> as Emit,)*
                    _ => Self::emissions_any as Emit,
                }
            };
        }
        let emit = emit_for_dims!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
        match self.states {
            1 => self.forward_scaled::<1>(seq, emit),
            2 => self.forward_scaled::<2>(seq, emit),
            3 => self.forward_scaled::<3>(seq, emit),
            4 => self.forward_scaled::<4>(seq, emit),
            5 => self.forward_scaled::<5>(seq, emit),
            6 => self.forward_scaled::<6>(seq, emit),
            7 => self.forward_scaled::<7>(seq, emit),
            8 => self.forward_scaled::<8>(seq, emit),
            _ => self.log_likelihood_log_space(seq),
        }
    }

    /// Log emissions `(states, CHUNK)` into `e` of one block of frames
    /// (`block`: up to `CHUNK` rows of `dims` values), for `D == dims`. The
    /// arithmetic is that of `gauss_log_density`, in the same order, so both
    /// give identical bits. Frames past the block's end are computed from
    /// zeros and never read.
    fn emissions_fixed<const D: usize>(&self, block: &[f64], e: &mut [f64]) {
        let p = D * (D + 1) / 2;
        // (D, CHUNK): the block transposed.
        let mut xt = [[0.0; CHUNK]; D];
        for (t, x) in block.chunks_exact(D).enumerate() {
            for (c, v) in x.iter().enumerate() {
                xt[c][t] = *v;
            }
        }
        for (j, out) in e.chunks_exact_mut(CHUNK).enumerate() {
            let mean = &self.means[j * D..(j + 1) * D];
            let m = &self.inv_chol[j * p..(j + 1) * p];
            // (D, CHUNK): the block centred on state j. Every loop below runs
            // over the block's frames, which is what vectorises.
            let mut y = [[0.0; CHUNK]; D];
            for c in 0..D {
                for t in 0..CHUNK {
                    y[c][t] = xt[c][t] - mean[c];
                }
            }
            let mut q = [0.0; CHUNK];
            let mut off = 0;
            for r in 0..D {
                let mut z = [0.0; CHUNK];
                for c in 0..r + 1 {
                    let mc = m[off + c];
                    for t in 0..CHUNK {
                        z[t] += mc * y[c][t];
                    }
                }
                for t in 0..CHUNK {
                    q[t] += z[t] * z[t];
                }
                off += r + 1;
            }
            let ln = self.log_norm[j];
            for (o, qt) in out.iter_mut().zip(q) {
                *o = ln - 0.5 * qt;
            }
        }
    }

    /// `emissions_fixed` for any dims, a frame at a time.
    fn emissions_any(&self, block: &[f64], e: &mut [f64]) {
        let mut diff = vec![0.0; self.dims];
        for (t, x) in block.chunks_exact(self.dims).enumerate() {
            for j in 0..self.states {
                e[j * CHUNK + t] = self.log_emission(j, x, &mut diff);
            }
        }
    }

    /// The scaled forward pass over blocks of `CHUNK` frames for `N ==
    /// states` (dims checked, `seq` not empty), with `emit` filling each
    /// block's log emissions. The forward variables are rescaled only when
    /// their sum falls below `RENORM_BELOW` (the sum never grows: shares are
    /// <= 1 and transition rows sum to 1), which keeps the division and the
    /// logarithm off the per-frame path.
    fn forward_scaled<const N: usize>(&self, seq: &Rows, emit: Emit) -> Result<f64, HmmError> {
        if self.initial.len() != N || self.transitions.len() != N * N {
            return self.log_likelihood_log_space(seq);
        }
        let mut initial = [0.0; N];
        initial.copy_from_slice(&self.initial);
        let mut a = [[0.0; N]; N];
        for (row, src) in a.iter_mut().zip(self.transitions.chunks_exact(N)) {
            row.copy_from_slice(src);
        }
        // (N, CHUNK): log emissions of a block, then in place their shares
        // exp(e - best), best being each frame's best log emission.
        let mut e = [[0.0; CHUNK]; N];
        let mut best = [0.0; CHUNK];
        let threshold = self.skip_below;
        let mut alpha = [0.0; N];
        let mut ll = 0.0;
        let mut first = true;
        for block in seq.as_slice().chunks(self.dims * CHUNK) {
            let len = block.len() / self.dims;
            emit(self, block, e.as_flattened_mut());
            best.fill(f64::NEG_INFINITY);
            for ej in &e {
                for (b, v) in best.iter_mut().zip(ej) {
                    // NaN never wins (and this form compiles to `maxpd`), so
                    // a non-finite input shows up as a non-finite best.
                    *b = if *v > *b { *v } else { *b };
                }
            }
            for ej in e.iter_mut() {
                // A state far below the best, or the best, over the whole
                // block (common when states are well separated) needs no
                // exp. Shares are only read for frames whose best is finite.
                let (mut lo, mut hi) = (0.0_f64, f64::NEG_INFINITY);
                for (v, b) in ej.iter().zip(&best).take(len) {
                    let x = v - b;
                    lo = if x < lo { x } else { lo };
                    hi = if x > hi { x } else { hi };
                }
                if hi < threshold {
                    ej.fill(0.0);
                } else if lo == 0.0 {
                    ej.fill(1.0);
                } else {
                    for (v, b) in ej.iter_mut().zip(&best) {
                        let x = *v - b;
                        *v = if x < threshold {
                            0.0
                        } else {
                            exp_nonpositive(x)
                        };
                    }
                }
            }
            let mut start = 0;
            if first {
                let m = best[0];
                if !m.is_finite() {
                    self.check_sequence(seq)?;
                    return Err(HmmError::ScoreNotFinite);
                }
                for j in 0..N {
                    alpha[j] = initial[j] * e[j][0];
                }
                ll += m;
                first = false;
                start = 1;
            }
            for t in start..len {
                let m = best[t];
                if !m.is_finite() {
                    self.check_sequence(seq)?;
                    return Err(HmmError::ScoreNotFinite);
                }
                let mut next = [0.0; N];
                for j in 0..N {
                    let mut s = 0.0;
                    for i in 0..N {
                        s += alpha[i] * a[i][j];
                    }
                    next[j] = s * e[j][t];
                }
                alpha = next;
                ll += m;
                let s: f64 = alpha.iter().sum();
                if s < RENORM_BELOW || s.is_nan() {
                    if !(s > 0.0 && s.is_finite()) {
                        // NaN input lands here; otherwise unreachable under
                        // the invariants, and the exact pass is the fallback.
                        self.check_sequence(seq)?;
                        return self.log_likelihood_log_space(seq);
                    }
                    let inv = 1.0 / s;
                    alpha.iter_mut().for_each(|v| *v *= inv);
                    ll += s.ln();
                }
            }
        }
        ll += alpha.iter().sum::<f64>().ln();
        if ll.is_finite() {
            Ok(ll)
        } else {
            Err(HmmError::ScoreNotFinite)
        }
    }

    /// Log-likelihood per frame: `log_likelihood(seq) / frames`, so that
    /// queries of different lengths compare. Finite or an error.
    pub fn score(&self, seq: &Rows) -> Result<f64, HmmError> {
        let ll = self.log_likelihood(seq)?;
        let s = ll / seq.rows() as f64;
        if s.is_finite() {
            Ok(s)
        } else {
            Err(HmmError::ScoreNotFinite)
        }
    }

    /// The log-sum-exp forward pass (the reference for `log_likelihood`).
    pub(super) fn log_likelihood_log_space(&self, seq: &Rows) -> Result<f64, HmmError> {
        self.check_sequence(seq)?;
        let log_e = self.log_emissions(seq);
        let mut la = vec![0.0; log_e.len()];
        let ll = self.forward_log(&log_e, &mut la);
        if ll.is_finite() {
            Ok(ll)
        } else {
            Err(HmmError::ScoreNotFinite)
        }
    }

    /// `(frames, states)` log emission densities of `seq` (dims checked by the caller).
    pub(super) fn log_emissions(&self, seq: &Rows) -> Vec<f64> {
        let mut diff = vec![0.0; self.dims];
        let mut out = Vec::with_capacity(seq.rows() * self.states);
        for x in seq.iter() {
            for j in 0..self.states {
                out.push(self.log_emission(j, x, &mut diff));
            }
        }
        out
    }

    /// Log-space forward pass over `(frames, states)` log emissions; fills
    /// `la` (same shape) with `ln alpha` and returns the log-likelihood.
    pub(super) fn forward_log(&self, log_e: &[f64], la: &mut [f64]) -> f64 {
        let n = self.states;
        let t_len = log_e.len() / n;
        if t_len == 0 {
            return 0.0;
        }
        for j in 0..n {
            la[j] = self.log_initial[j] + log_e[j];
        }
        let mut terms = vec![0.0; n];
        for t in 1..t_len {
            for j in 0..n {
                for (i, term) in terms.iter_mut().enumerate() {
                    *term = la[(t - 1) * n + i] + self.log_transitions[i * n + j];
                }
                la[t * n + j] = log_sum_exp(&terms) + log_e[t * n + j];
            }
        }
        log_sum_exp(&la[(t_len - 1) * n..t_len * n])
    }

    /// Log-space backward pass: fills `lb` `(frames, states)` with `ln beta`.
    pub(super) fn backward_log(&self, log_e: &[f64], lb: &mut [f64]) {
        let n = self.states;
        let t_len = log_e.len() / n;
        if t_len == 0 {
            return;
        }
        lb[(t_len - 1) * n..t_len * n].fill(0.0);
        let mut terms = vec![0.0; n];
        for t in (0..t_len - 1).rev() {
            for i in 0..n {
                for (j, term) in terms.iter_mut().enumerate() {
                    *term = self.log_transitions[i * n + j]
                        + log_e[(t + 1) * n + j]
                        + lb[(t + 1) * n + j];
                }
                lb[t * n + i] = log_sum_exp(&terms);
            }
        }
    }

    /// The most likely state path and its joint log-probability
    /// `ln p(seq, path)`; ties go to the lower state index.
    pub fn viterbi(&self, seq: &Rows) -> Result<(Vec<usize>, f64), HmmError> {
        self.check_sequence(seq)?;
        let n = self.states;
        let t_len = seq.rows();
        let log_e = self.log_emissions(seq);
        let mut delta: Vec<f64> = (0..n).map(|j| self.log_initial[j] + log_e[j]).collect();
        let mut next = vec![0.0; n];
        // (frames, states): the best predecessor of each state at each frame.
        let mut back = vec![0usize; t_len * n];
        for t in 1..t_len {
            for j in 0..n {
                let mut best = (0, f64::NEG_INFINITY);
                for (i, di) in delta.iter().enumerate() {
                    let v = di + self.log_transitions[i * n + j];
                    if v > best.1 {
                        best = (i, v);
                    }
                }
                back[t * n + j] = best.0;
                next[j] = best.1 + log_e[t * n + j];
            }
            std::mem::swap(&mut delta, &mut next);
        }
        let mut best = (0, f64::NEG_INFINITY);
        for (j, dj) in delta.iter().enumerate() {
            if *dj > best.1 {
                best = (j, *dj);
            }
        }
        if !best.1.is_finite() {
            return Err(HmmError::ScoreNotFinite);
        }
        let mut path = vec![0usize; t_len];
        let mut s = best.0;
        for t in (0..t_len).rev() {
            path[t] = s;
            s = back[t * n + s];
        }
        Ok((path, best.1))
    }

    /// The model as bytes (format at `MAGIC`); `from_bytes` restores a model
    /// that scores bit-identically.
    pub fn to_bytes(&self) -> Vec<u8> {
        let n_values =
            self.initial.len() + self.transitions.len() + self.means.len() + self.covariances.len();
        let mut w = Writer::with_capacity(16 + 8 * n_values);
        w.raw(MAGIC);
        // Both fit u32: checked at construction.
        w.usize32(self.states);
        w.usize32(self.dims);
        for part in [
            &self.initial,
            &self.transitions,
            &self.means,
            &self.covariances,
        ] {
            w.f64s(part);
        }
        w.into_bytes()
    }

    /// Parses `to_bytes` output, checking every invariant again.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, HmmError> {
        let bad = |e: CodecError| HmmError::BadBytes(e.to_string());
        let mut r = Reader::new(bytes);
        r.magic(MAGIC, "an HMM of this version").map_err(bad)?;
        let states = r.value32().map_err(bad)?;
        let dims = r.value32().map_err(bad)?;
        // states * (1 + states + dims + dims^2) values.
        let n_values = dims
            .checked_mul(dims)
            .and_then(|v| v.checked_add(dims))
            .and_then(|v| v.checked_add(states))
            .and_then(|v| v.checked_add(1))
            .and_then(|v| v.checked_mul(states))
            .filter(|n| n.checked_mul(8) == Some(r.remaining()))
            .ok_or_else(|| bad(r.error("length does not match the shape")))?;
        let mut values = r.f64s(n_values).map_err(bad)?.into_iter();
        let mut take = |k: usize| values.by_ref().take(k).collect::<Vec<f64>>();
        let initial = take(states);
        let transitions = take(states * states);
        let means = take(states * dims);
        let covariances = take(states * dims * dims);
        Self::from_flat(states, dims, initial, transitions, means, covariances)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vectorisable_exp_is_within_a_few_ulp_of_libm() {
        let mut worst = 0.0_f64;
        for i in 0..=700_000 {
            let x = -(i as f64) * 1e-3 - (i % 7) as f64 * 1.37e-5;
            if x < -700.0 {
                continue;
            }
            let (fast, exact) = (exp_nonpositive(x), x.exp());
            worst = worst.max(((fast - exact) / exact).abs());
        }
        assert!(worst < 5e-16, "worst relative error {worst}");
        assert_eq!(exp_nonpositive(0.0), 1.0);
        assert_eq!(exp_nonpositive(-0.0), 1.0);
    }

    #[test]
    fn block_emission_kernel_gives_the_bits_of_the_frame_at_a_time_density() {
        let (n, d) = (3, 5);
        let covs: Vec<f64> = (0..n)
            .flat_map(|j| {
                (0..d * d).map(move |i| {
                    let (r, c) = (i / d, i % d);
                    if r == c {
                        1.0 + j as f64
                    } else {
                        0.3 / (1.0 + (r + c) as f64)
                    }
                })
            })
            .collect();
        let model = GaussianHmm::from_flat(
            n,
            d,
            vec![0.2, 0.3, 0.5],
            vec![0.5, 0.25, 0.25, 0.1, 0.8, 0.1, 0.3, 0.3, 0.4],
            (0..n * d).map(|i| (i as f64 * 0.7).sin() * 3.0).collect(),
            covs,
        )
        .unwrap();
        let frames = 7; // a partial block
        let block: Vec<f64> = (0..frames * d)
            .map(|i| (i as f64 * 1.3).cos() * 4.0)
            .collect();
        let mut fixed = vec![0.0; n * CHUNK];
        let mut any = vec![0.0; n * CHUNK];
        model.emissions_fixed::<5>(&block, &mut fixed);
        model.emissions_any(&block, &mut any);
        for j in 0..n {
            for t in 0..frames {
                assert_eq!(fixed[j * CHUNK + t].to_bits(), any[j * CHUNK + t].to_bits());
            }
        }
    }
}
