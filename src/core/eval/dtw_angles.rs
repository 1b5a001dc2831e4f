//! Baseline `dtw-angles`: the independent DTW on joint angles that issue 13
//! measured the default against, rebuilt to its description so the two can
//! be compared on the same folds.
//!
//! - Per frame: every rotation channel of the file in degrees, the root's
//!   rotation included, its position left out. No features, no heading
//!   removal, no forward kinematics: what the file says.
//! - Every 2nd frame (15 fps for the 30 fps Bandai clips).
//! - Local cost: the paper's wrapped squared difference
//!   `sum_k min(|d_k|, 360 - |d_k|)^2` over the channels.
//! - Step pattern symmetric2 (a diagonal step pays the local cost twice),
//!   so every path weighs `n + m` and the cost is divided by `n + m`.
//! - Sakoe-Chiba band of half-width `ceil(0.1 * max(n, m))` around the
//!   diagonal scaled to the two lengths, widened to `ceil(slope) + 1` when
//!   the lengths differ (so consecutive rows' windows overlap).
//!
//! It differs from `eval::dtw` (sin/cos features, band widened by half a
//! slope) in the encoding and in the band's widening; the whole database is
//! ranked, as for every retrieval baseline.

use rayon::prelude::*;

use super::{MethodError, Ranking, RetrievalIndex, Retriever};
use crate::core::bvh::Clip;
use crate::core::seqdist::banded_symmetric2;

/// Frames kept: every `STRIDE`-th.
const STRIDE: usize = 2;
/// Band half-width as a share of the longer sequence.
const BAND: f64 = 0.1;

/// One clip's rotation channels, `(rows, cols)` row-major, in degrees.
#[derive(Debug, Clone)]
struct Angles {
    values: Vec<f32>,
    cols: usize,
}

impl Angles {
    fn of(clip: &Clip) -> Angles {
        let rotation: Vec<usize> = clip
            .skeleton
            .joints
            .iter()
            .flat_map(|j| j.channels.iter())
            .enumerate()
            .filter(|(_, ch)| ch.is_rotation())
            .map(|(k, _)| k)
            .collect();
        let mut values = Vec::with_capacity(clip.frames.div_ceil(STRIDE) * rotation.len());
        for f in (0..clip.frames).step_by(STRIDE) {
            let frame = clip.frame(f);
            values.extend(rotation.iter().map(|&k| frame[k]));
        }
        Angles {
            values,
            cols: rotation.len(),
        }
    }

    fn rows(&self) -> usize {
        self.values.len().checked_div(self.cols).unwrap_or(0)
    }

    fn row(&self, i: usize) -> &[f32] {
        &self.values[i * self.cols..(i + 1) * self.cols]
    }
}

/// `sum_k min(|d_k|, 360 - |d_k|)^2`, the differences taken modulo 360.
fn wrapped_sq(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = (f64::from(x) - f64::from(y)).abs() % 360.0;
            let d = d.min(360.0 - d);
            d * d
        })
        .sum()
}

/// Row `i`'s columns for `n <= m` rows: within `w` of the scaled diagonal,
/// row 0 from column 0, the last row to column `m - 1`.
fn windows(n: usize, m: usize) -> Vec<(usize, usize)> {
    let slope = if n > 1 {
        (m - 1) as f64 / (n - 1) as f64
    } else {
        0.0
    };
    let mut w = (BAND * m as f64).ceil();
    if n != m {
        w = w.max(slope.ceil() + 1.0);
    }
    let last = (m - 1) as f64;
    (0..n)
        .map(|i| {
            let c = i as f64 * slope;
            let lo = if i == 0 {
                0.0
            } else {
                (c - w).floor().max(0.0)
            };
            let hi = if i + 1 == n {
                last
            } else {
                (c + w).ceil().min(last)
            };
            // Whole numbers clamped into 0..=m-1.
            (lo as usize, hi as usize)
        })
        .collect()
}

/// The baseline's distance; symmetric, `+inf` when either clip is empty or
/// their channel counts differ.
fn distance(a: &Angles, b: &Angles) -> f64 {
    let (a, b) = if a.rows() > b.rows() { (b, a) } else { (a, b) };
    let (n, m) = (a.rows(), b.rows());
    if n == 0 || a.cols != b.cols {
        return f64::INFINITY;
    }
    let total = banded_symmetric2(&windows(n, m), m, 0.0, |i, lo, out| {
        let q = a.row(i);
        for (o, j) in out.iter_mut().zip(lo..) {
            *o = wrapped_sq(q, b.row(j));
        }
    });
    total / (n + m) as f64
}

/// The `dtw-angles` retriever.
#[derive(Debug, Clone, Default)]
pub struct DtwAngles;

struct DtwAnglesIndex {
    database: Vec<Angles>,
}

impl Retriever for DtwAngles {
    fn name(&self) -> &str {
        "dtw-angles"
    }

    fn build(
        &self,
        database: &[&Clip],
        _seed: u64,
    ) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        Ok(Box::new(DtwAnglesIndex {
            database: database.par_iter().map(|c| Angles::of(c)).collect(),
        }))
    }
}

impl RetrievalIndex for DtwAnglesIndex {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let q = Angles::of(query);
        if q.rows() == 0 {
            return Err(MethodError::from("dtw-angles: the query has no frames"));
        }
        Ok(Ranking::Scores(
            self.database.par_iter().map(|d| distance(&q, d)).collect(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(rows: &[&[f32]]) -> Angles {
        Angles {
            cols: rows[0].len(),
            values: rows.iter().flat_map(|r| r.iter().copied()).collect(),
        }
    }

    #[test]
    fn differences_wrap_at_360_degrees() {
        assert_eq!(wrapped_sq(&[179.0], &[-179.0]), 4.0);
        assert_eq!(wrapped_sq(&[10.0, 350.0], &[-10.0, 0.0]), 400.0 + 100.0);
        assert_eq!(wrapped_sq(&[720.0], &[0.0]), 0.0);
    }

    #[test]
    fn a_hand_computed_alignment() {
        // a = [0, 10], b = [0, 20, 10]: the path (0,0) (1,1) (1,2) costs
        // 2*0 + 2*100 + 0 = 200, (0,0) (0,1) (1,2) costs 0 + 400 + 0 = 400,
        // (0,0) (1,0) (1,1) (1,2) ... is longer; the best is 200 over 5.
        let a = seq(&[&[0.0], &[10.0]]);
        let b = seq(&[&[0.0], &[20.0], &[10.0]]);
        assert!((distance(&a, &b) - 40.0).abs() < 1e-12);
        assert_eq!(distance(&a, &b), distance(&b, &a));
        assert_eq!(distance(&a, &a), 0.0);
        // Across the wrap: 355 is 5 degrees from 0; the diagonal costs 2 * 25.
        let c = seq(&[&[355.0], &[10.0]]);
        assert!((distance(&a, &c) - 2.0 * 25.0 / 4.0).abs() < 1e-12);
    }

    #[test]
    fn the_band_is_a_tenth_of_the_longer_clip_widened_past_the_slope() {
        // Equal lengths: half-width ceil(0.1 * 20) = 2.
        let w = windows(20, 20);
        assert_eq!(w[0], (0, 2));
        assert_eq!(w[10], (8, 12));
        assert_eq!(w[19], (17, 19));
        // 5 rows over 41 columns: slope 10, half-width max(5, 11) = 11.
        let w = windows(5, 41);
        assert_eq!(w, vec![(0, 11), (0, 21), (9, 31), (19, 40), (29, 40)]);
        // One row reaches every column.
        assert_eq!(windows(1, 7), vec![(0, 6)]);
    }

    #[test]
    fn root_position_is_left_out_and_every_second_frame_kept() {
        let text = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition \
                    Zposition Zrotation Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n \
                    }\n}\nMOTION\nFrames: 3\nFrame Time: 0.0333333\n1 2 3 4 5 6\n7 8 9 10 11 \
                    12\n13 14 15 16 17 18\n";
        let clip = crate::core::bvh::parse(text.as_bytes(), &Default::default()).unwrap();
        let a = Angles::of(&clip);
        assert_eq!(a.cols, 3);
        assert_eq!(a.values, vec![4.0, 5.0, 6.0, 16.0, 17.0, 18.0]);
    }
}
