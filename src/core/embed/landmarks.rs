//! Choosing the landmark frames the graph (or PCA / MDS) is built on.
//!
//! Jittered temporal stride: the frames (all clips, in time order) are cut
//! into `max` consecutive blocks of about `n / max` frames and one frame is
//! taken from each block, at a seeded random offset. Compared with a uniform
//! random sample this covers every clip in proportion to its length and
//! never spends two landmarks on the same quarter second of one clip (which
//! are near-duplicates at 30-120 fps), while the random offset keeps the
//! stride from aliasing with periodic motion (a walk cycle whose period
//! divides the stride). If the frames are not in time order it is simply a
//! stratified random sample. Farthest-point sampling was not used: it
//! spends landmarks on outliers (glitch frames) instead of on the density
//! the graph should describe.
//!
//! Exact duplicates are never taken twice (a block whose frames all repeat
//! earlier landmarks is skipped; the shortfall is filled from the remaining
//! frames in seeded random order), so the graph never sees zero distances
//! between distinct nodes and a run of identical frames cannot form a
//! clique cut off from the rest.

use std::collections::HashSet;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::knn::reduce_degrees;
use super::params::Metric;
use crate::core::matrix::Rows;

/// The bit pattern of a row under the metric's notion of "the same pose":
/// `-0.0 == 0.0`, and for degrees `-10 == 350 == 710`.
fn key(metric: Metric, row: &[f64]) -> Vec<u64> {
    row.iter()
        .map(|&v| {
            let v = match metric {
                Metric::SqEuclidean => v,
                Metric::WrappedDegrees => reduce_degrees(v),
            };
            (v + 0.0).to_bits()
        })
        .collect()
}

struct Picker<'a> {
    points: &'a Rows,
    metric: Metric,
    seen: HashSet<Vec<u64>>,
    chosen: Vec<usize>,
    taken: Vec<bool>,
}

impl Picker<'_> {
    /// Takes row `i` unless an identical row was taken before.
    fn take(&mut self, i: usize) -> bool {
        if self.seen.insert(key(self.metric, self.points.row(i))) {
            self.chosen.push(i);
            self.taken[i] = true;
            true
        } else {
            false
        }
    }
}

/// Up to `max` indices of distinct rows of `points`, ascending.
pub(super) fn select(points: &Rows, max: usize, metric: Metric, seed: u64) -> Vec<usize> {
    let n = points.rows();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pick = Picker {
        points,
        metric,
        seen: HashSet::new(),
        chosen: Vec::with_capacity(max.min(n)),
        taken: vec![false; n],
    };
    if max >= n {
        for i in 0..n {
            pick.take(i);
        }
        return pick.chosen;
    }
    for b in 0..max {
        // Block boundaries floor(b n / max): every block is non-empty since max < n.
        let start = b * n / max;
        let end = (b + 1) * n / max;
        let len = end - start;
        let offset = rng.gen_range(0..len);
        for t in 0..len {
            if pick.take(start + (offset + t) % len) {
                break;
            }
        }
    }
    if pick.chosen.len() < max {
        let mut rest: Vec<usize> = (0..n).filter(|&i| !pick.taken[i]).collect();
        rest.shuffle(&mut rng);
        for i in rest {
            if pick.chosen.len() == max {
                break;
            }
            pick.take(i);
        }
    }
    let mut chosen = pick.chosen;
    chosen.sort_unstable();
    chosen
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn landmarks_are_distinct_spread_and_deterministic() {
        let n = 1000;
        let data: Vec<f64> = (0..n).map(|i| (i / 3) as f64).collect(); // each value thrice
        let points = Rows::new(data, 1).unwrap();
        let a = select(&points, 100, Metric::SqEuclidean, 7);
        let b = select(&points, 100, Metric::SqEuclidean, 7);
        assert_eq!(a, b);
        assert_eq!(a.len(), 100);
        let mut vals: Vec<u64> = a.iter().map(|&i| points.row(i)[0].to_bits()).collect();
        vals.dedup();
        assert_eq!(vals.len(), 100, "no duplicate rows");
        // One per block of 10 frames.
        for (b, &i) in a.iter().enumerate() {
            assert_eq!(i / 10, b);
        }
    }

    #[test]
    fn a_sample_of_mostly_duplicates_keeps_every_distinct_row() {
        let mut data = vec![1.0; 500];
        data[17] = 2.0;
        data[400] = -0.0;
        data[401] = 0.0;
        let points = Rows::new(data, 1).unwrap();
        let a = select(&points, 50, Metric::SqEuclidean, 1);
        assert_eq!(a.len(), 3);
        let degrees = Rows::new(vec![10.0, 370.0, -350.0, 20.0], 1).unwrap();
        assert_eq!(select(&degrees, 4, Metric::WrappedDegrees, 1), vec![0, 3]);
    }
}
