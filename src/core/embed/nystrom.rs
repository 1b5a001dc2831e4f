//! The Nystrom extension of Laplacian Eigenmaps: any frame, in or out of
//! sample, embedded from the coordinates of its nearest landmarks. Owns the
//! formula; the neighbour search is `knn`'s.
//!
//! `y(x) = sum_j w_j y_j / sum_j w_j` over the `k` nearest landmarks `l_j`,
//! `w_j = exp(-d(x, l_j) / (2c))` with the graph's `c`. Why this form and not
//! the textbook `(1 / mu) sum_j W(x, l_j) y_j / D(x)`:
//! - it is a convex combination, so a frame unlike anything in the database
//!   (a query from another action) lands inside the landmark cloud instead of
//!   being thrown out by the `1/mu` factors, and clustering and the HMMs never
//!   see coordinates the database does not span;
//! - the textbook formula is exact only with the full kernel row of the
//!   graph, which the truncated kNN sum is not anyway; for the retained
//!   eigenvectors `mu` is within a few percent of 1, so the difference is a
//!   slight contraction, the same for every frame;
//! - every frame, landmark or not, fitted or queried, goes through the same
//!   map, so `Fitted::coords` and `Embedding::embed` agree exactly.
//!
//! Weights are computed as `exp(-(d_j - d_1) / (2c))`, `d_1` the nearest: the
//! normalised weights are identical, the nearest weighs 1, and nothing can
//! underflow; a frame far from all landmarks (relative to `c`) thus tends to
//! its nearest landmark's coordinates, which is the limit of the formula.
//!
//! A landmark embedded this way is its own nearest (weight 1) averaged with
//! its `k - 1` next landmarks, so it moves towards their mean: by a fraction
//! of the local spread of the coordinates, not of their global range.
//! Measured with the defaults (`nystrom_k = 8`, median-kNN kernel), as the
//! RMS displacement relative to the RMS landmark coordinate: 0.7 % on the
//! Bandai frames as sin/cos features, 1.7 % on them as wrapped degrees, 1.8 %
//! on the noisy-circle test (asserted < 5 %); 40 % on uniform random 66-D
//! points, which have no low-dimensional structure for the coordinates to
//! follow. That is why `Fitted::coords` embeds the landmark frames through
//! the same map as every other frame instead of copying their solved
//! coordinates.

use rayon::prelude::*;

use super::knn::LandmarkIndex;
use crate::core::matrix::Rows;

/// Rows per rayon task of the weighted average.
const ROWS_PER_TASK: usize = 256;

/// `queries` (n, n_dims) -> (n, dims), `coords` the landmarks' (m, dims).
pub(super) fn extend(
    index: &LandmarkIndex,
    coords: &Rows,
    c: f64,
    k: usize,
    queries: &Rows,
) -> Vec<f64> {
    let dims = coords.cols();
    let nb = index.nearest(queries, k, false);
    let mut out = vec![0.0; queries.rows() * dims];
    if nb.k == 0 {
        return out;
    }
    // A row is a few dozen flops: rows go to rayon in runs, or a query's
    // hundred rows would cost more in task hand-offs than in arithmetic.
    out.par_chunks_mut(dims)
        .enumerate()
        .with_min_len(ROWS_PER_TASK)
        .for_each(|(i, y)| {
            let (idx, dist) = nb.row(i);
            let mut total = 0.0;
            for (&j, &d) in idx.iter().zip(dist) {
                // Squares of huge (finite) features can overflow to infinity;
                // such a landmark simply gets no weight (the nearest keeps 1).
                let w = if d.is_finite() {
                    (-(d - dist[0]) / (2.0 * c)).exp()
                } else {
                    0.0
                };
                let w = if j == idx[0] { 1.0 } else { w };
                total += w;
                for (a, b) in y.iter_mut().zip(coords.row(j)) {
                    *a += w * b;
                }
            }
            y.iter_mut().for_each(|a| *a /= total);
        });
    out
}
