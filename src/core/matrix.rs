//! Row-major dense matrices: one observation (a pose, an embedded frame) per
//! row, shape `(rows, cols)`. The pipeline's stages pass these between each
//! other; nalgebra is used inside a stage where linear algebra is needed.

use std::fmt;

/// A row-major `(rows, cols)` matrix of `f64`. Invariant: `cols > 0` and
/// `data.len() == rows * cols`.
#[derive(Clone, PartialEq)]
pub struct Rows {
    data: Vec<f64>,
    cols: usize,
}

/// A buffer whose length is not a whole number of rows, or zero columns.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a matrix of {cols} columns cannot hold {len} values")]
pub struct ShapeError {
    pub len: usize,
    pub cols: usize,
}

impl Rows {
    /// Wraps a row-major buffer of `len / cols` rows.
    pub fn new(data: Vec<f64>, cols: usize) -> Result<Self, ShapeError> {
        if cols == 0 || !data.len().is_multiple_of(cols) {
            return Err(ShapeError {
                len: data.len(),
                cols,
            });
        }
        Ok(Self { data, cols })
    }

    /// An empty matrix (no rows yet) of `cols` columns; `cols` must be > 0.
    pub fn with_cols(cols: usize) -> Result<Self, ShapeError> {
        Self::new(Vec::new(), cols)
    }

    pub fn zeros(rows: usize, cols: usize) -> Result<Self, ShapeError> {
        Self::new(vec![0.0; rows * cols], cols)
    }

    pub fn rows(&self) -> usize {
        self.data.len() / self.cols
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Row `i`; panics when `i >= rows()` like slice indexing does.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn row_mut(&mut self, i: usize) -> &mut [f64] {
        let c = self.cols;
        &mut self.data[i * c..(i + 1) * c]
    }

    pub fn iter(&self) -> std::slice::ChunksExact<'_, f64> {
        self.data.chunks_exact(self.cols)
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    pub fn into_vec(self) -> Vec<f64> {
        self.data
    }

    /// Appends one row; panics when its length is not `cols()`.
    pub fn push_row(&mut self, row: &[f64]) {
        assert_eq!(
            row.len(),
            self.cols,
            "row length must equal the column count"
        );
        self.data.extend_from_slice(row);
    }

    /// The rows at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Rows {
        let mut data = Vec::with_capacity(indices.len() * self.cols);
        for &i in indices {
            data.extend_from_slice(self.row(i));
        }
        Rows {
            data,
            cols: self.cols,
        }
    }

    /// The whole matrix, borrowed.
    pub fn view(&self) -> RowsView<'_> {
        RowsView {
            data: &self.data,
            cols: self.cols,
        }
    }

    /// Rows `start..end`, borrowed; panics like slice indexing when out of
    /// range.
    pub fn view_rows(&self, start: usize, end: usize) -> RowsView<'_> {
        RowsView {
            data: &self.data[start * self.cols..end * self.cols],
            cols: self.cols,
        }
    }

    /// Rows `start..end` as a new matrix.
    pub fn slice_rows(&self, start: usize, end: usize) -> Rows {
        Rows {
            data: self.data[start * self.cols..end * self.cols].to_vec(),
            cols: self.cols,
        }
    }
}

/// Consecutive rows of a [`Rows`], borrowed (same invariant: `cols > 0`,
/// `data.len()` a whole number of rows): what a distance between two
/// sequences reads, so a stored clip's rows are compared in place.
#[derive(Clone, Copy)]
pub struct RowsView<'a> {
    data: &'a [f64],
    cols: usize,
}

impl<'a> RowsView<'a> {
    pub fn rows(&self) -> usize {
        self.data.len() / self.cols
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// Row `i`; panics when `i >= rows()` like slice indexing does.
    pub fn row(&self, i: usize) -> &'a [f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

impl<'a> From<&'a Rows> for RowsView<'a> {
    fn from(rows: &'a Rows) -> RowsView<'a> {
        rows.view()
    }
}

impl fmt::Debug for Rows {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Rows({} x {})", self.rows(), self.cols)
    }
}

/// Squared Euclidean distance of two equal-length vectors.
///
/// Four independent sums, so the loop vectorises and is not bound by the
/// latency of one chain of adds: a 130-dim pose distance was a 130-add
/// chain, and the exact re-rank of nearest landmarks and the DTW's inner
/// loop are this function.
#[inline]
pub fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    // The widths the pipeline uses most (the re-ranking's 16 PCA axes)
    // unrolled at compile time: the same sums in the same order, so the
    // same bits, at about 60 % of the time of the loop over chunks (the
    // re-ranking DTW's cells are most of a query's distance work).
    match (a.len(), b.len()) {
        (8, 8) => sq_dist_fixed::<8>(a, b),
        (12, 12) => sq_dist_fixed::<12>(a, b),
        (16, 16) => sq_dist_fixed::<16>(a, b),
        (24, 24) => sq_dist_fixed::<24>(a, b),
        (32, 32) => sq_dist_fixed::<32>(a, b),
        _ => sq_dist_chunks(a, b),
    }
}

/// [`sq_dist`] for any width.
fn sq_dist_chunks(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            let d = x[l] - y[l];
            acc[l] += d * d;
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| (x - y) * (x - y)).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// [`sq_dist`] for slices of length `N`, a multiple of 4: four lanes
/// over the chunks of four, then `(l0 + l1) + (l2 + l3)`, as there (the
/// empty tail adds 0, which changes no sum of squares).
#[inline(always)]
fn sq_dist_fixed<const N: usize>(a: &[f64], b: &[f64]) -> f64 {
    let (a, b): (&[f64; N], &[f64; N]) = match (a.try_into(), b.try_into()) {
        (Ok(a), Ok(b)) => (a, b),
        _ => unreachable!("the caller matched the length"),
    };
    let mut acc = [0.0; 4];
    for c in 0..N / 4 {
        for l in 0..4 {
            let d = a[4 * c + l] - b[4 * c + l];
            acc[l] += d * d;
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

/// The mean of the rows of `points` (`(n, d)` row-major, `n > 0`).
pub fn row_mean(points: &[f64], d: usize) -> Vec<f64> {
    let mut mean = vec![0.0; d];
    let n = points.len() / d;
    for row in points.chunks_exact(d) {
        for (s, &v) in mean.iter_mut().zip(row) {
            *s += v;
        }
    }
    let inv = 1.0 / n.max(1) as f64;
    mean.iter_mut().for_each(|s| *s *= inv);
    mean
}

/// `points` (`(m, d)` row-major) centred on `mean`, column-major, and the
/// squared norms of the centred rows: what [`sq_dists_by_gemm`] reads.
pub fn centred_columns(points: &[f64], d: usize, mean: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let m = points.len() / d;
    let mut centred = vec![0.0; m * d];
    let mut norms = Vec::with_capacity(m);
    for (i, row) in points.chunks_exact(d).enumerate() {
        let mut nrm = 0.0;
        for (k, (v, mu)) in row.iter().zip(mean).enumerate() {
            let c = v - mu;
            centred[i + k * m] = c;
            nrm += c * c;
        }
        norms.push(nrm);
    }
    (centred, norms)
}

/// Squared Euclidean distances from `queries` (`(rows, d)` row-major, as
/// given) to the points of [`centred_columns`] (`centred`, `norms`, centred
/// on `mean`), into `out` (`(rows, m)` row-major), as
/// `|q|^2 + |p|^2 - 2 q.p` with one gemm; the queries are centred on the
/// same mean first (distances do not change, and the cancellation error
/// shrinks with the norms). `finish(r, j, value, |q_r|^2 + |p_j|^2)` is
/// what is stored: where rounding took a value below zero, the caller
/// says what it is.
pub fn sq_dists_by_gemm(
    centred: &[f64],
    norms: &[f64],
    mean: &[f64],
    queries: &[f64],
    out: &mut [f64],
    finish: impl Fn(usize, usize, f64, f64) -> f64,
) {
    let (m, d) = (norms.len(), mean.len());
    let rows = queries.len() / d;
    let mut q = queries.to_vec();
    let mut qn = Vec::with_capacity(rows);
    for row in q.chunks_exact_mut(d) {
        for (v, mu) in row.iter_mut().zip(mean) {
            *v -= mu;
        }
        qn.push(row.iter().map(|v| v * v).sum::<f64>());
    }
    // Row-major (rows, m) output is column-major G^T = P Q^T (m, rows):
    // `centred` holds P column-major (m, d) and the row-major query block
    // is Q^T column-major (d, rows). All three are contiguous, which
    // matrixmultiply wants (and which avoids nalgebra's strided
    // small-matrix path).
    let p = nalgebra::DMatrixView::from_slice(centred, m, d);
    let qt = nalgebra::DMatrixView::from_slice(&q, d, rows);
    let mut g = nalgebra::DMatrixViewMut::from_slice(&mut out[..rows * m], m, rows);
    g.gemm(-2.0, &p, &qt, 0.0);
    for (r, (row, &a)) in out.chunks_exact_mut(m).zip(&qn).enumerate() {
        for (j, (v, &b)) in row.iter_mut().zip(norms).enumerate() {
            *v = finish(r, j, *v + a + b, a + b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unrolled_widths_give_the_bits_of_the_loop_over_chunks() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for n in [8, 12, 16, 24, 32] {
            for _ in 0..200 {
                let a: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
                let b: Vec<f64> = (0..n).map(|_| rng.gen_range(-50.0..50.0)).collect();
                assert_eq!(
                    sq_dist(&a, &b).to_bits(),
                    sq_dist_chunks(&a, &b).to_bits(),
                    "width {n}"
                );
            }
        }
        // Other widths, and views, read the same rows.
        let m = Rows::new((0..12).map(f64::from).collect(), 3).unwrap();
        assert_eq!(sq_dist(m.row(0), m.row(3)), 3.0 * 81.0);
        let v = m.view_rows(1, 3);
        assert_eq!((v.rows(), v.cols()), (2, 3));
        assert_eq!(v.row(1), m.row(2));
        assert_eq!(m.view().rows(), 4);
    }

    #[test]
    fn a_buffer_that_is_not_whole_rows_is_rejected() {
        assert!(Rows::new(vec![1.0, 2.0, 3.0], 2).is_err());
        assert!(Rows::new(vec![], 0).is_err());
        let m = Rows::new(vec![1.0, 2.0, 3.0, 4.0], 2).unwrap();
        assert_eq!(m.rows(), 2);
        assert_eq!(m.row(1), &[3.0, 4.0]);
        assert_eq!(m.select(&[1, 0]).as_slice(), &[3.0, 4.0, 1.0, 2.0]);
    }
}
