//! Distances from many frames to a fixed set of landmarks: the hot loop of
//! the stage (kNN among landmarks is `m^2 d`, the Nystrom extension of every
//! frame is `n m d`). Owns the metric arithmetic and nearest-landmark search;
//! knows nothing of graphs or eigenvectors.
//!
//! SqEuclidean uses `||x||^2 + ||l||^2 - 2 x.l` with nalgebra's gemm (which
//! calls matrixmultiply's blocked kernels) on blocks of `BLOCK` query rows,
//! blocks in parallel with rayon. Both sides are centred on the landmark mean
//! first: distances do not change, and the cancellation error of the trick
//! shrinks with the norms. WrappedDegrees is a plain loop, run across
//! landmarks so that it vectorises.
//!
//! Nearest-landmark search (SqEuclidean) is exact and prunes with a lower
//! bound: the landmarks' first `SCREEN_DIMS` principal axes split every
//! centred row into a projection `p` and a residual `r`, and
//! `||x - l||^2 = ||p_x - p_l||^2 + ||r_x - r_l||^2
//!             >= ||p_x - p_l||^2 + (|r_x| - |r_l|)^2`.
//! The bound costs a gemm in `SCREEN_DIMS` dimensions instead of `n_dims`
//! (a fifth, for the default poses), in f32. The `k + 8` landmarks of lowest
//! bound get their exact f64 distance; then every other landmark whose bound
//! is not above the `k`-th exact distance (plus a margin for f32 rounding)
//! gets one too, so no true neighbour is missed, however well or badly the
//! axes fit. On pose features the second pass rarely finds anything. The
//! exact distances are what is handed on (kernel weights, kernel width).
//! WrappedDegrees screens all `n_dims` in f32, its `k + 8` best re-ranked
//! exactly. Full distance rows (`map_blocks`, for MDS) are f64. Each output row depends
//! only on its own input row, and block sizes depend only on the input, so
//! results do not depend on the number of threads.

use std::ops::{AddAssign, Mul, Sub};

use nalgebra::{DMatrixView, DMatrixViewMut, SymmetricEigen};
use rayon::prelude::*;

use super::params::Metric;
use crate::core::matrix::{Rows, centred_columns, row_mean, sq_dist, sq_dists_by_gemm};

/// Query rows per gemm call: large enough to amortise matrixmultiply's
/// packing of the landmark matrix, small enough that the `(BLOCK, m)`
/// distance block stays near L2.
const BLOCK: usize = 128;

/// Rows per block for `n` queries: `BLOCK`, except that a small batch (a
/// query clip) is split in two so both cores work on it. A function of `n`
/// only, never of the thread count; and each output row depends on its own
/// query row alone, whatever the blocking.
fn block_rows(n: usize) -> usize {
    if n >= 2 * BLOCK {
        BLOCK
    } else {
        n.div_ceil(2).max(1)
    }
}

/// Principal axes of the lower bound of the exact SqEuclidean search. More
/// axes make the bound tighter and its gemm dearer; 16 captures nearly all
/// of the pose features' variance.
const SCREEN_DIMS: usize = 16;

/// Relative slack on the f32 lower bound: its rounding error is about
/// `SCREEN_DIMS * 6e-8` of the squared norms involved, far below this.
const SCREEN_SLACK: f64 = 1e-5;

/// Landmarks per tile of the wrapped-degrees loop: the tile's `(TILE, d)`
/// slice stays in L2 while a whole query block streams over it.
const TILE: usize = 256;

/// The landmarks, prepared for distance queries.
#[derive(Clone)]
pub(super) struct LandmarkIndex {
    metric: Metric,
    /// (m, n_dims) as given.
    points: Rows,
    /// Column-major `(m, n_dims)`: the rows centred on `mean` (SqEuclidean)
    /// or reduced to [0, 360) (WrappedDegrees). Column-major so that one
    /// feature of consecutive landmarks is contiguous: the wrapped loop then
    /// vectorises across landmarks instead of reducing across features.
    prepared: Vec<f64>,
    /// (m): squared norms of the centred rows (SqEuclidean only).
    norms: Vec<f64>,
    /// (n_dims): the landmark mean (SqEuclidean only).
    mean: Vec<f64>,
    /// `prepared` in f32, for the WrappedDegrees screen of `nearest`.
    prepared32: Vec<f32>,
    /// The lower bound of the SqEuclidean `nearest` (empty otherwise).
    screen: Screen,
}

/// The landmarks' first principal axes and what the lower bound needs of
/// each landmark: its projection and the length of its residual.
#[derive(Clone, Default)]
struct Screen {
    /// Column-major `(n_dims, r)`: orthonormal axes, largest variance first.
    axes: Vec<f64>,
    r: usize,
    /// Column-major `(m, r)`: the centred landmarks' projections.
    proj32: Vec<f32>,
    /// `(m)`: squared norms of the projections.
    proj_norms32: Vec<f32>,
    /// `(m)`: lengths of the residuals (centred row less its projection).
    resid32: Vec<f32>,
    /// The largest projection norm, which scales the rounding margin.
    max_proj_norm: f64,
}

impl Screen {
    /// `prepared`: the centred landmarks, column-major `(m, d)`; `norms`
    /// their squared norms.
    fn new(prepared: &[f64], norms: &[f64], m: usize, d: usize) -> Screen {
        if m == 0 || d == 0 {
            return Screen::default();
        }
        let x = DMatrixView::from_slice(prepared, m, d);
        let cov = x.transpose() * x;
        let eig = SymmetricEigen::new(cov);
        let mut order: Vec<usize> = (0..d).collect();
        order.sort_by(|&a, &b| {
            eig.eigenvalues[b]
                .total_cmp(&eig.eigenvalues[a])
                .then(a.cmp(&b))
        });
        let r = SCREEN_DIMS.min(d);
        let mut axes = Vec::with_capacity(d * r);
        for &c in &order[..r] {
            axes.extend(eig.eigenvectors.column(c).iter());
        }
        let u = DMatrixView::from_slice(&axes, d, r);
        let proj = x * u;
        let mut proj_norms32 = Vec::with_capacity(m);
        let mut resid32 = Vec::with_capacity(m);
        let mut max_proj_norm: f64 = 0.0;
        for (i, &n) in norms.iter().enumerate() {
            let pn: f64 = proj.row(i).iter().map(|v| v * v).sum();
            max_proj_norm = max_proj_norm.max(pn);
            proj_norms32.push(pn as f32);
            resid32.push((n - pn).max(0.0).sqrt() as f32);
        }
        let proj32 = proj.as_slice().iter().map(|&v| v as f32).collect();
        Screen {
            axes,
            r,
            proj32,
            proj_norms32,
            resid32,
            max_proj_norm,
        }
    }

    /// `(rows, m)` row-major f32 lower bounds of the squared distances from
    /// a block of centred query rows `(rows, d)` to every landmark, and each
    /// row's rounding margin.
    fn bounds(&self, centred: &[f64], rows: usize, d: usize) -> (Vec<f32>, Vec<f64>) {
        let m = self.proj_norms32.len();
        // Row-major `(rows, d)` is column-major `Q^T`; `U^T Q^T` then holds
        // one query's projection per column, the layout the gemm wants.
        let qt = DMatrixView::from_slice(centred, d, rows);
        let u = DMatrixView::from_slice(&self.axes, d, self.r);
        let pq = u.transpose() * qt;
        let mut extra = Vec::with_capacity(rows);
        for i in 0..rows {
            let pn: f64 = pq.column(i).iter().map(|v| v * v).sum();
            let n: f64 = centred[i * d..(i + 1) * d].iter().map(|v| v * v).sum();
            extra.push((pn, (n - pn).max(0.0).sqrt()));
        }
        let pq32: Vec<f32> = pq.as_slice().iter().map(|&v| v as f32).collect();
        let mut out = vec![0.0f32; rows * m];
        let l = DMatrixView::from_slice(&self.proj32, m, self.r);
        let qt = DMatrixView::from_slice(&pq32, self.r, rows);
        DMatrixViewMut::from_slice(&mut out, m, rows).gemm(-2.0, &l, &qt, 0.0);
        let mut slack = Vec::with_capacity(rows);
        for (row, &(pn, rq)) in out.chunks_exact_mut(m).zip(&extra) {
            let (pn32, rq32) = (pn as f32, rq as f32);
            for ((v, &b), &rl) in row.iter_mut().zip(&self.proj_norms32).zip(&self.resid32) {
                let gap = rq32 - rl;
                *v += pn32 + b + gap * gap;
            }
            slack.push(SCREEN_SLACK * (pn + self.max_proj_norm));
        }
        (out, slack)
    }
}

/// The `k` nearest landmarks of each query row, nearest first, ties broken
/// by the lower landmark index. Row-major `(n_queries, k)`.
pub(super) struct Neighbours {
    pub k: usize,
    pub idx: Vec<usize>,
    pub dist: Vec<f64>,
}

impl Neighbours {
    pub fn row(&self, i: usize) -> (&[usize], &[f64]) {
        (
            &self.idx[i * self.k..(i + 1) * self.k],
            &self.dist[i * self.k..(i + 1) * self.k],
        )
    }
}

/// An angle reduced to `[0, 360)`, so the wrapped difference needs no modulo.
pub(super) fn reduce_degrees(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    // rem_euclid of a tiny negative angle rounds to exactly 360.
    if r >= 360.0 { 0.0 } else { r }
}

/// The metric between two raw rows.
pub(super) fn distance(metric: Metric, a: &[f64], b: &[f64]) -> f64 {
    match metric {
        Metric::SqEuclidean => sq_dist(a, b),
        Metric::WrappedDegrees => a
            .iter()
            .zip(b)
            .map(|(&x, &y)| {
                let t = (reduce_degrees(x) - reduce_degrees(y)).abs();
                let t = t.min(360.0 - t);
                t * t
            })
            .sum(),
    }
}

impl LandmarkIndex {
    /// `points`: (m, n_dims), m > 0, all finite (checked by the caller).
    pub fn new(points: Rows, metric: Metric) -> Self {
        let (m, d) = (points.rows(), points.cols());
        let (prepared, norms, mean, prepared32, screen) = match metric {
            Metric::SqEuclidean => {
                let mean = row_mean(points.as_slice(), d);
                let (prepared, norms) = centred_columns(points.as_slice(), d, &mean);
                let screen = Screen::new(&prepared, &norms, m, d);
                (prepared, norms, mean, Vec::new(), screen)
            }
            Metric::WrappedDegrees => {
                let mut prepared = vec![0.0; m * d];
                for (i, row) in points.iter().enumerate() {
                    for (k, &v) in row.iter().enumerate() {
                        prepared[i + k * m] = reduce_degrees(v);
                    }
                }
                let prepared32 = prepared.iter().map(|&v| v as f32).collect();
                (
                    prepared,
                    Vec::new(),
                    vec![0.0; d],
                    prepared32,
                    Screen::default(),
                )
            }
        };
        Self {
            metric,
            points,
            prepared,
            norms,
            mean,
            prepared32,
            screen,
        }
    }

    pub fn len(&self) -> usize {
        self.points.rows()
    }

    pub fn n_dims(&self) -> usize {
        self.points.cols()
    }

    pub fn metric(&self) -> Metric {
        self.metric
    }

    pub fn points(&self) -> &Rows {
        &self.points
    }

    /// Calls `f(first_row, block, out)` for consecutive blocks of `queries`
    /// in parallel: `block` holds the block's raw rows `(n_rows, n_dims)`
    /// and `out` its `(n_rows, out_cols)` slice of the returned buffer.
    fn par_blocks<T, F>(&self, queries: &Rows, out_cols: usize, fill: T, f: F) -> Vec<T>
    where
        T: Clone + Send + Sync,
        F: Fn(usize, &[f64], &mut [T]) + Sync,
    {
        let n = queries.rows();
        let d = queries.cols();
        let mut out = vec![fill; n * out_cols];
        if n == 0 || out_cols == 0 {
            return out;
        }
        let block_rows = block_rows(n);
        out.par_chunks_mut(block_rows * out_cols)
            .enumerate()
            .for_each(|(b, out_block)| {
                let start = b * block_rows;
                let rows = out_block.len() / out_cols;
                f(
                    start,
                    &queries.as_slice()[start * d..(start + rows) * d],
                    out_block,
                );
            });
        out
    }

    /// Calls `f(first_row, dists, out)` for consecutive blocks of `queries`,
    /// in parallel: `dists` is the `(n_rows, m)` row-major block of
    /// (approximate, clamped >= 0) distances to every landmark and `out` the
    /// block's `(n_rows, out_cols)` slice of the returned buffer.
    pub fn map_blocks<T, F>(&self, queries: &Rows, out_cols: usize, fill: T, f: F) -> Vec<T>
    where
        T: Clone + Send + Sync,
        F: Fn(usize, &[f64], &mut [T]) + Sync,
    {
        self.par_blocks(queries, out_cols, fill, |start, block, out| {
            let dists = self.distance_block(block, out.len() / out_cols);
            f(start, &dists, out);
        })
    }

    /// `(rows, m)` row-major distances from `block` (`(rows, n_dims)` raw
    /// query rows) to every landmark.
    fn distance_block(&self, block: &[f64], rows: usize) -> Vec<f64> {
        let m = self.len();
        let mut out = vec![0.0; rows * m];
        match self.metric {
            Metric::SqEuclidean => sq_dists_by_gemm(
                &self.prepared,
                &self.norms,
                &self.mean,
                block,
                &mut out,
                |_, _, v, _| v.max(0.0),
            ),
            Metric::WrappedDegrees => {
                let q: Vec<f64> = block.iter().map(|&v| reduce_degrees(v)).collect();
                wrapped_block(&self.prepared, m, &q, &mut out);
            }
        }
        out
    }

    /// The `k` nearest landmarks of every query row (`k <= m`, or `m - 1`
    /// when `exclude_self`), with exact distances. With `exclude_self`, query
    /// row `i` is landmark `i` itself and is left out of its own list.
    pub fn nearest(&self, queries: &Rows, k: usize, exclude_self: bool) -> Neighbours {
        let m = self.len();
        let others = if exclude_self { m.saturating_sub(1) } else { m };
        let k = k.min(others);
        if k == 0 {
            return Neighbours {
                k,
                idx: vec![],
                dist: vec![],
            };
        }
        // Candidates re-ranked exactly: a margin for the f32 screen.
        let cand = (k + 8).min(others);
        let d = self.n_dims();
        let pairs = self.par_blocks(queries, k, (0usize, 0.0f64), |start, block, out| {
            let rows = out.len() / k;
            let mut idx = vec![0usize; cand];
            let mut exact: Vec<(usize, f64)> = Vec::with_capacity(cand);
            let mut finish = |r: usize, found: usize, idx: &[usize], orow: &mut [(usize, f64)]| {
                let qrow = &block[r * d..(r + 1) * d];
                exact.clear();
                exact.extend(
                    idx[..found]
                        .iter()
                        .map(|&j| (j, distance(self.metric, qrow, self.points.row(j)))),
                );
                exact.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                for (o, e) in orow.iter_mut().zip(&exact) {
                    *o = *e;
                }
            };
            match self.metric {
                Metric::SqEuclidean => {
                    let mut centred = Vec::with_capacity(block.len());
                    for row in block.chunks_exact(d) {
                        centred.extend(row.iter().zip(&self.mean).map(|(v, mu)| v - mu));
                    }
                    let (bounds, slack) = self.screen.bounds(&centred, rows, d);
                    let mut val = vec![0.0f32; cand];
                    let mut seen = vec![false; m];
                    // The previous row's candidates bound this row's: a
                    // query's consecutive rows are nearby poses. Not with
                    // `exclude_self`, where one of them may be the row's
                    // own landmark.
                    let mut previous = 0;
                    for (r, (brow, orow)) in bounds
                        .chunks_exact(m)
                        .zip(out.chunks_exact_mut(k))
                        .enumerate()
                    {
                        let skip = if exclude_self { start + r } else { usize::MAX };
                        let above = if previous == cand && !exclude_self {
                            largest_at(brow, &idx[..cand])
                        } else {
                            None
                        };
                        let found = smallest_k(brow, cand, skip, above, &mut idx, &mut val);
                        previous = found;
                        finish(r, found, &idx, orow);
                        // Every landmark left out has a bound of at least
                        // the largest bound let in: past the k-th distance,
                        // none can be nearer (the common case).
                        let k_th = orow[k - 1].1;
                        if found < others && f64::from(val[found - 1]) <= k_th + slack[r] {
                            self.complete(
                                &block[r * d..(r + 1) * d],
                                brow,
                                slack[r],
                                skip,
                                &idx[..found],
                                &mut seen,
                                orow,
                            );
                        }
                    }
                }
                Metric::WrappedDegrees => {
                    let q: Vec<f32> = block.iter().map(|&v| reduce_degrees(v) as f32).collect();
                    let mut scores = vec![0.0f32; rows * m];
                    wrapped_block(&self.prepared32, m, &q, &mut scores);
                    let mut val = vec![0.0f32; cand];
                    for (r, (srow, orow)) in scores
                        .chunks_exact(m)
                        .zip(out.chunks_exact_mut(k))
                        .enumerate()
                    {
                        let skip = if exclude_self { start + r } else { usize::MAX };
                        let found = smallest_k(srow, cand, skip, None, &mut idx, &mut val);
                        finish(r, found, &idx, orow);
                    }
                }
            }
        });
        let (idx, dist) = pairs.into_iter().unzip();
        Neighbours { k, idx, dist }
    }

    /// The second pass of the exact SqEuclidean search: `orow` holds the `k`
    /// nearest of the `checked` candidates, ascending; every other landmark
    /// whose lower bound (`bounds`) does not exceed the `k`-th distance gets
    /// its exact distance and enters the list if nearer. `seen` is all false
    /// on entry and on return.
    #[allow(clippy::too_many_arguments)]
    fn complete(
        &self,
        qrow: &[f64],
        bounds: &[f32],
        slack: f64,
        skip: usize,
        checked: &[usize],
        seen: &mut [bool],
        orow: &mut [(usize, f64)],
    ) {
        // `orow` is full: the first pass checked at least `k` landmarks.
        let k = orow.len();
        let mut limit = orow[k - 1].1 + slack;
        // The same test in f32, rounded up, first on runs of 8 bounds at a
        // time without a branch (it vectorises): on pose features the
        // pass runs for about a third of the rows, and testing a bound at
        // a time, converted to f64, cost about a tenth of the embedding's
        // time (single-thread, alternating runs). A NaN bound (an
        // overflow) is looked at, as before.
        let mut limit32 = f32_at_least(limit);
        checked.iter().for_each(|&j| seen[j] = true);
        for (c, run) in bounds.chunks(8).enumerate() {
            if !run
                .iter()
                .fold(false, |any, &b| any | (b <= limit32) | b.is_nan())
            {
                continue;
            }
            for (t, &b) in run.iter().enumerate() {
                let j = c * 8 + t;
                if f64::from(b) > limit || seen[j] || j == skip {
                    continue;
                }
                let dj = distance(self.metric, qrow, self.points.row(j));
                let (last_j, last_d) = orow[k - 1];
                if dj < last_d || (dj == last_d && j < last_j) {
                    let mut pos = k - 1;
                    while pos > 0
                        && (dj < orow[pos - 1].1 || (dj == orow[pos - 1].1 && j < orow[pos - 1].0))
                    {
                        orow[pos] = orow[pos - 1];
                        pos -= 1;
                    }
                    orow[pos] = (j, dj);
                    limit = orow[k - 1].1 + slack;
                    limit32 = f32_at_least(limit);
                }
            }
        }
        checked.iter().for_each(|&j| seen[j] = false);
    }
}

/// The least f32 not below `x`, so that `b > f32_at_least(x)` implies
/// `f64::from(b) > x`.
fn f32_at_least(x: f64) -> f32 {
    let y = x as f32;
    if f64::from(y) < x { y.next_up() } else { y }
}

/// Wrapped-degree distances `(rows, m)` row-major from reduced query rows
/// `q` `(rows, d)` to reduced landmarks `prepared` (column-major `(m, d)`).
/// Terms are added feature by feature, `k = 0..d`, the order `distance`
/// uses, so in f64 both give identical values. The loop runs across
/// landmarks, which vectorises; tiles keep a landmark slice in L2.
fn wrapped_block<T>(prepared: &[T], m: usize, q: &[T], out: &mut [T])
where
    T: Copy + PartialOrd + Sub<Output = T> + Mul<Output = T> + AddAssign + From<f32>,
{
    let Some(d) = prepared.len().checked_div(m) else {
        return;
    };
    let full = T::from(360.0);
    for t0 in (0..m).step_by(TILE) {
        let t1 = (t0 + TILE).min(m);
        for (qrow, orow) in q.chunks_exact(d).zip(out.chunks_exact_mut(m)) {
            let o = &mut orow[t0..t1];
            for (k, &x) in qrow.iter().enumerate() {
                let col = &prepared[k * m + t0..k * m + t1];
                for (acc, &y) in o.iter_mut().zip(col) {
                    let t = if x > y { x - y } else { y - x };
                    let u = full - t;
                    let w = if t < u { t } else { u };
                    *acc += w * w;
                }
            }
        }
    }
}

/// Writes the indices and values of the `k` smallest entries of `row`
/// (skipping index `skip`) into `idx`/`dist`, ascending, earlier index first
/// on ties; returns how many were found (`k` unless the row is too short).
/// Runs of 8 with no entry below the list's last are skipped after one
/// branch-free test: once the list has filled, that is most of them.
///
/// `above`: a value that at least `k` entries other than `skip` do not
/// exceed (the caller knows such entries: the previous query row's
/// candidates, a pose a tenth of a second away). Entries above it cannot
/// be among the `k` smallest, so runs of them are skipped before the list
/// has filled too; the answer is the same with or without it.
// `!(d > t)` on purpose: a NaN entry is "not above" the bound.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn smallest_k<T: PartialOrd + Copy>(
    row: &[T],
    k: usize,
    skip: usize,
    above: Option<T>,
    idx: &mut [usize],
    dist: &mut [T],
) -> usize {
    let mut len = 0usize;
    let chunks = row.chunks_exact(8);
    let tail = chunks.remainder();
    for (c, chunk) in chunks.enumerate() {
        if len == k {
            // A branch-free "any below the k-th" (it vectorises; a minimum
            // over the run did not).
            let worst = dist[k - 1];
            if !chunk.iter().fold(false, |any, &d| any | (d < worst)) {
                continue;
            }
        } else if let Some(t) = above
            // `!(d > t)`: a NaN entry is looked at, as without the bound.
            && !chunk.iter().fold(false, |any, &d| any | !(d > t))
        {
            continue;
        }
        for (t, &d) in chunk.iter().enumerate() {
            if above.is_some_and(|a| d > a) {
                continue;
            }
            insert(c * 8 + t, d, skip, k, &mut len, idx, dist);
        }
    }
    let base = row.len() - tail.len();
    for (t, &d) in tail.iter().enumerate() {
        if above.is_some_and(|a| d > a) {
            continue;
        }
        insert(base + t, d, skip, k, &mut len, idx, dist);
    }
    len
}

/// The largest of `row`'s entries at `at`: a bound for `smallest_k`'s
/// `above` when `at` holds at least `k` distinct indices; `None` when one
/// of them is NaN (then no bound is known).
fn largest_at(row: &[f32], at: &[usize]) -> Option<f32> {
    let mut top = f32::NEG_INFINITY;
    for &j in at {
        let v = row[j];
        if v.is_nan() {
            return None;
        }
        top = if v > top { v } else { top };
    }
    Some(top)
}

/// One step of `smallest_k`: inserts `(j, d)` into the sorted list of `len`
/// (at most `k`) entries if it belongs there.
fn insert<T: PartialOrd + Copy>(
    j: usize,
    d: T,
    skip: usize,
    k: usize,
    len: &mut usize,
    idx: &mut [usize],
    dist: &mut [T],
) {
    if j == skip || (*len == k && d >= dist[k - 1]) {
        return;
    }
    // Strict `<` keeps the earlier index first among equals.
    let mut pos = if *len < k { *len } else { k - 1 };
    while pos > 0 && d < dist[pos - 1] {
        dist[pos] = dist[pos - 1];
        idx[pos] = idx[pos - 1];
        pos -= 1;
    }
    dist[pos] = d;
    idx[pos] = j;
    if *len < k {
        *len += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_rows(n: usize, d: usize, seed: u64, scale: f64, offset: f64) -> Rows {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Rows::new(
            (0..n * d)
                .map(|_| offset + scale * rng.r#gen::<f64>())
                .collect(),
            d,
        )
        .unwrap()
    }

    #[test]
    fn gemm_distances_agree_with_the_direct_formula_even_far_from_the_origin() {
        let lm = random_rows(300, 17, 1, 2.0, 1000.0);
        let q = random_rows(257, 17, 2, 2.0, 1000.0);
        let index = LandmarkIndex::new(lm.clone(), Metric::SqEuclidean);
        let m = lm.rows();
        let all = index.map_blocks(&q, m, 0.0, |_, d, out| out.copy_from_slice(d));
        for i in 0..q.rows() {
            for j in 0..m {
                let exact = sq_dist(q.row(i), lm.row(j));
                assert!((all[i * m + j] - exact).abs() <= 1e-9 * (1.0 + exact));
            }
        }
    }

    #[test]
    fn nearest_landmarks_match_a_brute_force_search() {
        for metric in [Metric::SqEuclidean, Metric::WrappedDegrees] {
            let lm = random_rows(200, 5, 3, 400.0, -20.0);
            let q = random_rows(150, 5, 4, 400.0, -20.0);
            let index = LandmarkIndex::new(lm.clone(), metric);
            let nb = index.nearest(&q, 7, false);
            for i in 0..q.rows() {
                let mut all: Vec<(f64, usize)> = (0..lm.rows())
                    .map(|j| (distance(metric, q.row(i), lm.row(j)), j))
                    .collect();
                all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                let (idx, dist) = nb.row(i);
                for t in 0..7 {
                    assert_eq!(idx[t], all[t].1);
                    assert_eq!(dist[t], all[t].0);
                }
            }
        }
    }

    #[test]
    fn a_bound_from_any_k_entries_leaves_the_k_smallest_unchanged() {
        use rand::seq::SliceRandom;
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        for _ in 0..500 {
            let n = rng.gen_range(1..300);
            let k = rng.gen_range(1..=n.min(24));
            // Few distinct values, so ties are common.
            let row: Vec<f32> = (0..n).map(|_| rng.gen_range(0..40) as f32).collect();
            let (mut i0, mut d0) = (vec![0; k], vec![0.0; k]);
            let f0 = smallest_k(&row, k, usize::MAX, None, &mut i0, &mut d0);
            let mut at: Vec<usize> = (0..n).collect();
            at.shuffle(&mut rng);
            at.truncate(k);
            let above = largest_at(&row, &at);
            assert!(above.is_some());
            let (mut i1, mut d1) = (vec![0; k], vec![0.0; k]);
            let f1 = smallest_k(&row, k, usize::MAX, above, &mut i1, &mut d1);
            assert_eq!((f0, &i0, &d0), (f1, &i1, &d1), "n {n} k {k}");
        }
        assert_eq!(largest_at(&[1.0, f32::NAN], &[0, 1]), None);
    }

    /// A query whose rows walk slowly (as a clip's poses do), so each
    /// row's search starts from the previous row's candidates: the same
    /// neighbours as a brute-force search.
    #[test]
    fn a_slowly_moving_query_finds_the_brute_force_neighbours() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let lm = random_rows(500, 24, 23, 10.0, -5.0);
        let mut walk = vec![0.0; 24];
        let mut data = Vec::new();
        for _ in 0..300 {
            for v in &mut walk {
                *v += rng.r#gen::<f64>() - 0.5;
            }
            data.extend_from_slice(&walk);
        }
        let q = Rows::new(data, 24).unwrap();
        let index = LandmarkIndex::new(lm.clone(), Metric::SqEuclidean);
        let nb = index.nearest(&q, 8, false);
        for i in 0..q.rows() {
            let want = brute(Metric::SqEuclidean, &q, i, &lm, 8, usize::MAX);
            let (idx, dist) = nb.row(i);
            for (t, w) in want.iter().enumerate() {
                assert_eq!((idx[t], dist[t]), (w.1, w.0), "row {i}");
            }
        }
    }

    /// Brute-force `k` nearest of query row `i` (skipping landmark `skip`).
    fn brute(
        metric: Metric,
        q: &Rows,
        i: usize,
        lm: &Rows,
        k: usize,
        skip: usize,
    ) -> Vec<(f64, usize)> {
        let mut all: Vec<(f64, usize)> = (0..lm.rows())
            .filter(|&j| j != skip)
            .map(|j| (distance(metric, q.row(i), lm.row(j)), j))
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.truncate(k);
        all
    }

    /// Points near a 3-D subspace of 40 dimensions (with `noise` off it), as
    /// pose features are, and points with no structure at all: the lower
    /// bound is tight for the first and loose for the second, and the search
    /// must be exact for both, with and without leaving a landmark out.
    #[test]
    fn the_pruned_search_is_exact_whether_or_not_the_axes_fit() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let basis: Vec<f64> = (0..3 * 40).map(|_| rng.r#gen::<f64>() - 0.5).collect();
        let low_rank = |n: usize, noise: f64, rng: &mut ChaCha8Rng| {
            let mut data = Vec::with_capacity(n * 40);
            for _ in 0..n {
                let z: Vec<f64> = (0..3).map(|_| 10.0 * (rng.r#gen::<f64>() - 0.5)).collect();
                for c in 0..40 {
                    data.push(
                        5.0 + (0..3).map(|a| z[a] * basis[a * 40 + c]).sum::<f64>()
                            + noise * (rng.r#gen::<f64>() - 0.5),
                    );
                }
            }
            Rows::new(data, 40).unwrap()
        };
        let cases = [
            (low_rank(400, 0.01, &mut rng), low_rank(90, 0.01, &mut rng)),
            (low_rank(400, 2.0, &mut rng), low_rank(90, 2.0, &mut rng)),
            (
                random_rows(400, 40, 12, 3.0, -1.0),
                random_rows(90, 40, 13, 3.0, -1.0),
            ),
        ];
        for (lm, q) in &cases {
            let index = LandmarkIndex::new(lm.clone(), Metric::SqEuclidean);
            let nb = index.nearest(q, 9, false);
            for i in 0..q.rows() {
                let want = brute(Metric::SqEuclidean, q, i, lm, 9, usize::MAX);
                let (idx, dist) = nb.row(i);
                assert_eq!(idx, want.iter().map(|w| w.1).collect::<Vec<_>>().as_slice());
                assert_eq!(
                    dist,
                    want.iter().map(|w| w.0).collect::<Vec<_>>().as_slice()
                );
            }
            let nb = index.nearest(lm, 30, true);
            for i in 0..lm.rows() {
                let want = brute(Metric::SqEuclidean, lm, i, lm, 30, i);
                assert_eq!(
                    nb.row(i).0,
                    want.iter().map(|w| w.1).collect::<Vec<_>>().as_slice()
                );
            }
        }
    }

    #[test]
    fn the_f32_limit_never_rounds_below_the_f64_one() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..10_000 {
            let x = 10f64.powf(rng.r#gen::<f64>() * 12.0 - 6.0);
            let y = f32_at_least(x);
            assert!(f64::from(y) >= x, "{x} -> {y}");
            // The least such f32: one step down is below x.
            assert!(f64::from(y.next_down()) < x, "{x} -> {y}");
        }
        assert_eq!(f32_at_least(f64::INFINITY), f32::INFINITY);
        assert_eq!(f32_at_least(0.0), 0.0);
    }

    #[test]
    fn a_landmark_is_left_out_of_its_own_neighbour_list() {
        let lm = random_rows(50, 3, 5, 1.0, 0.0);
        let index = LandmarkIndex::new(lm.clone(), Metric::SqEuclidean);
        let nb = index.nearest(&lm, 60, true);
        assert_eq!(nb.k, 49);
        for i in 0..50 {
            assert!(!nb.row(i).0.contains(&i));
        }
    }

    #[test]
    fn wrapped_degrees_treat_359_and_minus_1_and_1_as_neighbours() {
        let d = distance(
            Metric::WrappedDegrees,
            &[359.0, -1.0, 720.0],
            &[1.0, 1.0, 0.0],
        );
        assert!((d - 8.0).abs() < 1e-9);
        assert_eq!(
            distance(Metric::WrappedDegrees, &[10.0], &[190.0]),
            180.0 * 180.0
        );
    }
}
