//! Sequence distance for re-ranking: a banded, tempo-aware dynamic time
//! warping between two feature sequences `(n_frames, n_dims)` sampled at
//! the same rate.
//!
//! This module owns the distance only: it never extracts features,
//! resamples, or knows which columns are angles, positions or velocities
//! (`core::features` does). It is pure and allocation-light (two rows of
//! the accumulated cost), so a query can re-rank ~120 candidates in a few
//! milliseconds.
//!
//! Plain DTW answers "are these the same poses in the same order, at any
//! pace"; for motions that differ mainly in pace and repetition (raise a
//! hand vs wave it, walk vs run) that is the wrong question. Two principled
//! tempo cues are added, both zero for a sequence against itself:
//! - `step_penalty`: a cost added to every horizontal or vertical step of
//!   the warping path (the additive form of weighted DTW), so stretching
//!   one sequence against the other is no longer free.
//! - `tempo_weight`: the squared log ratio of the two sequences' mean
//!   speeds in feature space (path length per frame), multiplying the DTW
//!   cost: `dtw * (1 + tempo_weight * ln(s_a / s_b)^2)`. Scale-free in the
//!   features, so it means the same for any feature weighting.
//!
//! Neither cue is on by default: on the Bandai sample the step penalty and
//! the speed ratio lower every metric, and charging the forced `|n - m|`
//! steps gains only through clip lengths, which follow how the takes were
//! cut (docs/EVALUATION.md has the sweep, `examples/seqdist_sweep.rs`
//! reruns it).
//!
//! Local cost: squared Euclidean distance between two rows. Step pattern
//! "symmetric2" (diagonal twice the local cost, horizontal or vertical
//! once), divided by `n + m` so sequences of different lengths compare.
//! Sakoe-Chiba band of half-width `ceil(band * max(n, m))` about the
//! straight line joining the corner cells, widened where that line is steep
//! so the band stays connected (as in the `eval::dtw` baseline; with both
//! tempo cues at zero the distance equals `eval::dtw_distance`).

use serde::{Deserialize, Serialize};

#[cfg(test)]
use crate::core::matrix::Rows;
use crate::core::matrix::{RowsView, sq_dist};

/// Unchecked sequence-distance options.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SeqDistParams {
    /// Band half-width as a fraction of the longer sequence, in `[0, 1]`.
    pub band: f64,
    /// Added to the accumulated cost for each non-diagonal step beyond the
    /// `|n - m|` that any alignment of the two lengths needs, in the units
    /// of the local cost (squared feature units); `>= 0`. It charges tempo
    /// changes within the alignment, not a difference of clip lengths.
    pub step_penalty: f64,
    /// Also charge the `|n - m|` steps every alignment needs (plain
    /// additive weighted DTW): the distance then grows with the length
    /// difference itself, a cue that depends on how clips were cut.
    pub charge_length: bool,
    /// Weight of the squared log speed ratio (dimensionless); `>= 0`.
    pub tempo_weight: f64,
}

impl Default for SeqDistParams {
    fn default() -> Self {
        Self {
            band: 0.1,
            step_penalty: 0.0,
            charge_length: false,
            tempo_weight: 0.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SeqDistError {
    #[error("band must be a fraction in [0, 1], got {0}")]
    Band(f64),
    #[error("{name} must be finite and >= 0, got {value}")]
    Negative { name: &'static str, value: f64 },
}

impl SeqDistParams {
    pub fn check(&self) -> Result<CheckedSeqDistParams, SeqDistError> {
        if !(0.0..=1.0).contains(&self.band) {
            return Err(SeqDistError::Band(self.band));
        }
        for (name, value) in [
            ("step_penalty", self.step_penalty),
            ("tempo_weight", self.tempo_weight),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(SeqDistError::Negative { name, value });
            }
        }
        Ok(CheckedSeqDistParams {
            params: self.clone(),
        })
    }
}

/// Options that passed [`SeqDistParams::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedSeqDistParams {
    params: SeqDistParams,
}

impl CheckedSeqDistParams {
    pub fn params(&self) -> &SeqDistParams {
        &self.params
    }
}

/// The distance between `a` `(n, d)` and `b` `(m, d)`. Symmetric, zero for
/// identical inputs, finite for non-empty inputs of one width; `+inf` when
/// either is empty or the widths differ (no alignment exists).
/// Either argument is a [`Rows`](crate::core::matrix::Rows) or a view of
/// some of its rows (a stored clip's, compared in place).
pub fn distance<'a, 'b>(
    a: impl Into<RowsView<'a>>,
    b: impl Into<RowsView<'b>>,
    params: &CheckedSeqDistParams,
) -> f64 {
    let (a, b) = (a.into(), b.into());
    let p = &params.params;
    let warp = dtw(a, b, p.band, p.step_penalty, p.charge_length);
    if p.tempo_weight == 0.0 || !warp.is_finite() {
        return warp;
    }
    let r = (mean_speed(a) + SPEED_FLOOR).ln() - (mean_speed(b) + SPEED_FLOOR).ln();
    warp * (1.0 + p.tempo_weight * r * r)
}

/// Keeps the log ratio finite for a static sequence; far below any real
/// motion's per-frame change in degree-like units.
const SPEED_FLOOR: f64 = 1e-9;

/// Mean Euclidean length of the steps between consecutive rows (0 for one
/// row): the sequence's speed in feature units per frame.
pub fn mean_speed<'a>(x: impl Into<RowsView<'a>>) -> f64 {
    let x = x.into();
    let n = x.rows();
    if n < 2 {
        return 0.0;
    }
    let total: f64 = (1..n).map(|t| sq_dist(x.row(t), x.row(t - 1)).sqrt()).sum();
    total / (n - 1) as f64
}

/// Plain banded DTW (no penalty, no tempo term): the practitioner's
/// baseline of `core::eval`, and this module's default.
pub fn plain_dtw<'a, 'b>(a: impl Into<RowsView<'a>>, b: impl Into<RowsView<'b>>, band: f64) -> f64 {
    dtw(a.into(), b.into(), band, 0.0, false)
}

/// Banded symmetric2 DTW with an additive cost per non-diagonal step,
/// divided by `n + m`.
fn dtw(a: RowsView<'_>, b: RowsView<'_>, band: f64, penalty: f64, charge_length: bool) -> f64 {
    // The band is measured along the longer sequence, so `b` is the longer
    // one (or either when equal): d(a, b) = d(b, a) exactly.
    let (a, b) = if a.rows() > b.rows() { (b, a) } else { (a, b) };
    let (n, m) = (a.rows(), b.rows());
    if n == 0 || a.cols() != b.cols() {
        return f64::INFINITY;
    }
    let total = banded_symmetric2(&band_windows(n, m, band), m, penalty, |i, lo, out| {
        let q = a.row(i);
        for (o, j) in out.iter_mut().zip(lo..) {
            *o = sq_dist(q, b.row(j));
        }
    });
    // Every path has at least m - n non-diagonal steps; their penalty is
    // paid back unless the length difference is to count. Clamped at 0
    // against rounding.
    let forced = if charge_length {
        0.0
    } else {
        penalty * (m - n) as f64
    };
    (total - forced).max(0.0) / (n + m) as f64
}

/// The accumulated symmetric2 cost of the best path from `(0, 0)` to
/// `(n - 1, m - 1)` through `window` (row `i`'s columns `lo..=hi`, the
/// windows of consecutive rows touching); `row_costs(i, lo, out)` writes
/// the local costs of row `i`'s columns `lo..lo + out.len()` into `out`.
/// A diagonal step pays the local cost twice, a horizontal or vertical one
/// once plus `penalty`. Not normalised.
///
/// A row's costs are computed before its recurrence: the recurrence is a
/// chain through the row (each cell needs its left neighbour), and with
/// the distances outside it they no longer wait on it (about a quarter
/// less time for the re-ranking's sequences).
pub(crate) fn banded_symmetric2(
    window: &[(usize, usize)],
    m: usize,
    penalty: f64,
    mut row_costs: impl FnMut(usize, usize, &mut [f64]),
) -> f64 {
    if window.is_empty() || m == 0 {
        return f64::INFINITY;
    }
    // Two rows of the accumulated cost, shifted by one: slot `j + 1` is
    // column `j`, slot 0 a column -1 that stays `+inf`, as does every
    // slot outside the row's window.
    let mut prev = vec![f64::INFINITY; m + 1];
    let mut cur = vec![f64::INFINITY; m + 1];
    let mut costs = vec![0.0; m];
    for (i, &(lo, hi)) in window.iter().enumerate() {
        // `cur` holds row i - 2, finite only inside that row's window.
        if i >= 2 {
            let (lo2, hi2) = window[i - 2];
            cur[lo2 + 1..=hi2 + 1].fill(f64::INFINITY);
        }
        let c = &mut costs[lo..=hi];
        row_costs(i, lo, c);
        let out = &mut cur[lo + 1..=hi + 1];
        if i == 0 {
            // Row 0 starts at column 0: no diagonal or vertical step. The
            // left neighbour of column `lo` is outside the window.
            let mut left = f64::INFINITY;
            for (k, (o, &c)) in out.iter_mut().zip(c.iter()).enumerate() {
                let v = if k == 0 && lo == 0 {
                    2.0 * c
                } else {
                    left + c + penalty
                };
                *o = v;
                left = v;
            }
        } else {
            let (diag, up) = (&prev[lo..=hi], &prev[lo + 1..=hi + 1]);
            if penalty == 0.0 {
                // The default. `x + 0.0 == x` for every cost and sum here
                // (none is -0 or NaN), so dropping the penalty's add keeps
                // the bits and shortens the chain through the row (about a
                // tenth of the DTW's time).
                relax_row(out, c, diag, up, |x| x);
            } else {
                relax_row(out, c, diag, up, |x| x + penalty);
            }
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[m]
}

/// One row after the first of `banded_symmetric2`: each cell the least of
/// the diagonal step (its cost twice) and the vertical and horizontal ones
/// (its cost once, then `step`, the penalty). `diag` and `up` are the
/// previous row's cells before and at each column; the left neighbour of
/// the row's first cell is outside the window.
#[inline(always)]
fn relax_row(out: &mut [f64], c: &[f64], diag: &[f64], up: &[f64], step: impl Fn(f64) -> f64) {
    let mut left = f64::INFINITY;
    for (((o, &c), &d), &u) in out.iter_mut().zip(c).zip(diag).zip(up) {
        let v = lesser(lesser(d + 2.0 * c, step(u + c)), step(left + c));
        *o = v;
        left = v;
    }
}

/// The smaller of two costs. `f64::min` also handles NaN, which costs here
/// never are (sums of non-negative finite values and `+inf`): a compare and
/// a select instead of its three instructions, on the chain through the
/// row (each cell waits on its left neighbour's). The same value as `min`
/// for every such input (no `-0` arises either).
#[inline(always)]
fn lesser(a: f64, b: f64) -> f64 {
    if b < a { b } else { a }
}

/// The band of each row `i < n` over columns `0..m` (`1 <= n <= m`): the
/// columns within `ceil(band * m)` of the line joining the corner cells,
/// widened so consecutive rows' windows touch, row 0 starting at column 0
/// and the last row ending at `m - 1`.
pub(crate) fn band_windows(n: usize, m: usize, band: f64) -> Vec<(usize, usize)> {
    let w = (band * m as f64).ceil();
    let slope = if n > 1 {
        (m - 1) as f64 / (n - 1) as f64
    } else {
        0.0
    };
    let last = (m - 1) as f64;
    (0..n)
        .map(|i| {
            let c = i as f64 * slope;
            let lo = (c - w).min(c - slope / 2.0).floor().max(0.0);
            let hi = (c + w).max(c + slope / 2.0).ceil().min(last);
            let lo = if i == 0 { 0.0 } else { lo };
            let hi = if i + 1 == n { last } else { hi };
            // Whole numbers clamped into 0..=m-1.
            (lo as usize, (hi as usize).max(lo as usize))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::eval::dtw_distance;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn seq(v: &[f64]) -> Rows {
        Rows::new(v.to_vec(), 1).unwrap()
    }

    fn params(band: f64, step_penalty: f64, tempo_weight: f64) -> CheckedSeqDistParams {
        SeqDistParams {
            band,
            step_penalty,
            tempo_weight,
            ..SeqDistParams::default()
        }
        .check()
        .unwrap()
    }

    fn random_seq(rng: &mut ChaCha8Rng, n: usize, d: usize) -> Rows {
        Rows::new((0..n * d).map(|_| rng.gen_range(-5.0..5.0)).collect(), d).unwrap()
    }

    /// The textbook recurrence over the whole `(n, m)` matrix, cells
    /// outside the window left infinite.
    fn full_matrix(
        window: &[(usize, usize)],
        m: usize,
        p: f64,
        cost: impl Fn(usize, usize) -> f64,
    ) -> f64 {
        let n = window.len();
        let mut acc = vec![vec![f64::INFINITY; m]; n];
        for (i, &(lo, hi)) in window.iter().enumerate() {
            for j in lo..=hi {
                let c = cost(i, j);
                acc[i][j] = if i == 0 && j == 0 {
                    2.0 * c
                } else {
                    let diag = if i > 0 && j > 0 {
                        acc[i - 1][j - 1] + 2.0 * c
                    } else {
                        f64::INFINITY
                    };
                    let up = if i > 0 {
                        acc[i - 1][j] + c + p
                    } else {
                        f64::INFINITY
                    };
                    let left = if j > 0 {
                        acc[i][j - 1] + c + p
                    } else {
                        f64::INFINITY
                    };
                    diag.min(up).min(left)
                };
            }
        }
        acc[n - 1][m - 1]
    }

    #[test]
    fn the_two_row_recurrence_gives_the_full_matrix_bits() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..200 {
            let n = rng.gen_range(1..30);
            let m = rng.gen_range(n..60);
            let d = [3, 16][rng.gen_range(0..2)];
            let (a, b) = (random_seq(&mut rng, n, d), random_seq(&mut rng, m, d));
            let band = [0.0, 0.05, 0.1, 0.3, 1.0][rng.gen_range(0..5)];
            let p = [0.0, 0.0, 0.37][rng.gen_range(0..3)];
            let w = band_windows(n, m, band);
            let cost = |i: usize, j: usize| sq_dist(a.row(i), b.row(j));
            let row_costs = |i: usize, lo: usize, out: &mut [f64]| {
                for (o, j) in out.iter_mut().zip(lo..) {
                    *o = cost(i, j);
                }
            };
            assert_eq!(
                banded_symmetric2(&w, m, p, row_costs).to_bits(),
                full_matrix(&w, m, p, cost).to_bits(),
                "n {n} m {m} band {band} p {p}"
            );
        }
    }

    #[test]
    fn the_plain_setting_matches_a_hand_computed_alignment() {
        // a = [0, 1], b = [0, 2, 1]: path (0,0) (1,1) (1,2) costs
        // 2*0 + 2*1 + 0 = 2, over n + m = 5.
        let d = distance(
            &seq(&[0.0, 1.0]),
            &seq(&[0.0, 2.0, 1.0]),
            &params(1.0, 0.0, 0.0),
        );
        assert!((d - 2.0 / 5.0).abs() < 1e-12, "{d}");
    }

    #[test]
    fn a_charged_step_penalty_is_paid_once_per_non_diagonal_step() {
        let charged = |step_penalty| {
            SeqDistParams {
                band: 1.0,
                step_penalty,
                charge_length: true,
                tempo_weight: 0.0,
            }
            .check()
            .unwrap()
        };
        // a = [0, 1], b = [0, 2, 1] with penalty 3: (0,0) (1,1) (1,2) has
        // one horizontal step, 2 + 3 = 5; (0,0) (0,1) (1,2) costs 4 + 3 =
        // 7; (0,0) (1,0) (1,1) (1,2) costs 1 + 1 + 0 + 9 = 11. Best 5 / 5.
        let d = distance(&seq(&[0.0, 1.0]), &seq(&[0.0, 2.0, 1.0]), &charged(3.0));
        assert!((d - 1.0).abs() < 1e-12, "{d}");
        // A copy stretched to twice the length needs 3 extra steps: 3 * 0.5
        // over 9 when charged, nothing when only excess steps pay.
        let a = seq(&[0.0, 1.0, 2.0]);
        let s = seq(&[0.0, 0.0, 1.0, 1.0, 2.0, 2.0]);
        let d = distance(&a, &s, &charged(0.5));
        assert!((d - 1.5 / 9.0).abs() < 1e-12, "{d}");
        assert_eq!(distance(&a, &s, &params(0.0, 0.5, 0.0)), 0.0);
    }

    #[test]
    fn the_default_step_penalty_charges_only_steps_beyond_the_length_difference() {
        // [0,0,1] against [0,1,1]: the warped path (0,0) (1,0) (2,1) (2,2)
        // costs 0 with 2 excess steps, the diagonal 2 * 1 = 2. Penalty 0.5:
        // min(2 * 0.5, 2) / 6; penalty 2: the diagonal, 2 / 6.
        let a = seq(&[0.0, 0.0, 1.0]);
        let b = seq(&[0.0, 1.0, 1.0]);
        assert_eq!(distance(&a, &b, &params(1.0, 0.0, 0.0)), 0.0);
        let d = distance(&a, &b, &params(1.0, 0.5, 0.0));
        assert!((d - 1.0 / 6.0).abs() < 1e-12, "{d}");
        let d = distance(&a, &b, &params(1.0, 2.0, 0.0));
        assert!((d - 2.0 / 6.0).abs() < 1e-12, "{d}");
        // Against a = [0, 1] and b = [0, 2, 1] the one forced step is free:
        // the plain 2 / 5 whatever the penalty.
        let d = distance(
            &seq(&[0.0, 1.0]),
            &seq(&[0.0, 2.0, 1.0]),
            &params(1.0, 3.0, 0.0),
        );
        assert!((d - 2.0 / 5.0).abs() < 1e-12, "{d}");
    }

    #[test]
    fn the_tempo_term_multiplies_by_one_plus_the_squared_log_speed_ratio() {
        // a moves 1 per frame, b 2 per frame: ratio 2. Plain DTW of [0,1,2]
        // and [0,2,4]: the end cell costs 4 and row 1 at least 1, reached by
        // (0,0) (1,0) (2,1) (2,2) = 0 + 1 + 2*0 + 4, over 6.
        let a = seq(&[0.0, 1.0, 2.0]);
        let b = seq(&[0.0, 2.0, 4.0]);
        let plain = distance(&a, &b, &params(1.0, 0.0, 0.0));
        assert!((plain - 5.0 / 6.0).abs() < 1e-12, "{plain}");
        let l = 2.0_f64.ln();
        let d = distance(&a, &b, &params(1.0, 0.0, 0.5));
        assert!((d - plain * (1.0 + 0.5 * l * l)).abs() < 1e-9, "{d}");
        assert!((mean_speed(&b) - 2.0).abs() < 1e-12);
        assert_eq!(mean_speed(&seq(&[3.0])), 0.0);
    }

    #[test]
    fn the_distance_is_symmetric_zero_on_identical_inputs_and_finite() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for t in 0..40 {
            let n = 1 + t % 9;
            let m = 1 + (t * 7) % 31;
            let a = random_seq(&mut rng, n, 3);
            let b = random_seq(&mut rng, m, 3);
            for p in [
                params(0.0, 0.0, 0.0),
                params(0.1, 2.0, 1.0),
                params(1.0, 0.3, 5.0),
            ] {
                let ab = distance(&a, &b, &p);
                assert!(ab.is_finite() && ab >= 0.0, "{n}x{m}: {ab}");
                assert_eq!(ab, distance(&b, &a, &p));
                assert_eq!(distance(&a, &a, &p), 0.0);
            }
        }
    }

    #[test]
    fn without_tempo_cues_the_distance_equals_the_dtw_baseline() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for t in 0..20 {
            let a = random_seq(&mut rng, 3 + t, 4);
            let b = random_seq(&mut rng, 5 + 3 * t, 4);
            for band in [0.0, 0.05, 0.1, 0.5] {
                let p = params(band, 0.0, 0.0);
                assert_eq!(distance(&a, &b, &p), dtw_distance(&a, &b, band));
            }
        }
    }

    #[test]
    fn empty_or_mismatched_inputs_have_no_alignment() {
        let p = params(0.1, 1.0, 1.0);
        assert_eq!(distance(&seq(&[1.0]), &seq(&[]), &p), f64::INFINITY);
        let wide = Rows::new(vec![0.0, 0.0], 2).unwrap();
        assert_eq!(distance(&seq(&[1.0]), &wide, &p), f64::INFINITY);
    }

    #[test]
    fn invalid_parameters_are_rejected_and_the_defaults_round_trip() {
        let bad = |band, step_penalty, tempo_weight| {
            SeqDistParams {
                band,
                step_penalty,
                tempo_weight,
                ..SeqDistParams::default()
            }
            .check()
            .is_err()
        };
        assert!(bad(1.5, 0.0, 0.0));
        assert!(bad(0.1, -1.0, 0.0));
        assert!(bad(0.1, 0.0, f64::NAN));
        assert!(!bad(0.1, 0.0, 0.0));
        let json = serde_json::to_string(&SeqDistParams::default()).unwrap();
        let back: SeqDistParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, SeqDistParams::default());
        let partial: SeqDistParams = serde_json::from_str("{\"band\": 0.2}").unwrap();
        assert_eq!(partial.step_penalty, SeqDistParams::default().step_penalty);
    }
}
