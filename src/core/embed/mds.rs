//! Classical (Torgerson) MDS behind the embedding interface, the paper's
//! other baseline, made scalable as Landmark MDS (de Silva and Tenenbaum,
//! 2004): classical MDS of the landmarks' squared-distance matrix `Delta`,
//! then every frame placed by distance-based triangulation
//! `y(x) = -1/2 L# (delta_x - delta_mean)`, with `L#` the rows
//! `v_k / sqrt(lambda_k)` and `delta_mean` the column means of `Delta`. The
//! triangulation reproduces every landmark's own coordinates exactly and is
//! exact for any point when the data are Euclidean of dimension <= dims.
//!
//! `B = -1/2 J Delta J` is dense `(m, m)`: memory `8 m^2` bytes (32 MB at
//! 2,000 landmarks). Its top eigenpairs come from the stage's Lanczos with
//! the constant vector locked (`B 1 = 0` exactly). Axes with
//! `lambda <= 1e-10 lambda_1` (data of lower dimension than `dims`, or a
//! non-Euclidean metric's negative part) are set to 0 rather than divided by
//! a vanishing `sqrt(lambda)`. Signs: the largest-magnitude landmark
//! coordinate of each axis is positive.

use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut};

use super::knn::LandmarkIndex;
use super::lanczos::{self, LanczosConfig, SymOp};
use super::{EmbedError, EmbedStats};
use crate::core::matrix::Rows;

#[derive(Debug, Clone, PartialEq)]
pub(super) struct Mds {
    /// (dims, m): `v_k / sqrt(lambda_k)` per row (0 for a dropped axis).
    pub pinv: Rows,
    /// (m): column means of the landmarks' squared-distance matrix.
    pub mean_sq: Vec<f64>,
}

struct DenseSym(DMatrix<f64>);

impl SymOp for DenseSym {
    fn dim(&self) -> usize {
        self.0.nrows()
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let n = self.dim();
        let b = x.len() / n;
        let mut yv = DMatrixViewMut::from_slice(y, n, b);
        yv.gemm(1.0, &self.0, &DMatrixView::from_slice(x, n, b), 0.0);
    }
}

/// Returns the model, the landmarks' coordinates (m, dims) and statistics.
pub(super) fn fit(
    index: &LandmarkIndex,
    dims: usize,
    seed: u64,
) -> Result<(Mds, Rows, EmbedStats), EmbedError> {
    let m = index.len();
    let delta = index.map_blocks(index.points(), m, 0.0, |_, d, out| out.copy_from_slice(d));
    let mut b = DMatrix::<f64>::zeros(m, m);
    let mut mean_sq = vec![0.0; m];
    for i in 0..m {
        for j in 0..m {
            let dij = if i == j {
                0.0
            } else {
                0.5 * (delta[i * m + j] + delta[j * m + i])
            };
            b[(i, j)] = dij;
            mean_sq[j] += dij / m as f64;
        }
    }
    let grand = mean_sq.iter().sum::<f64>() / m as f64;
    for j in 0..m {
        for i in 0..m {
            b[(i, j)] = -0.5 * (b[(i, j)] - mean_sq[i] - mean_sq[j] + grand);
        }
    }
    let op = DenseSym(b);
    let ones = vec![1.0 / (m as f64).sqrt(); m];
    let cfg = LanczosConfig::new(dims, seed ^ 0x6d64_735f_6c61_6e63);
    let eigs = lanczos::largest(&op, &ones, &cfg).map_err(EmbedError::from)?;

    let top = eigs.values[0].max(0.0);
    let mut coords = vec![0.0; m * dims];
    let mut pinv = vec![0.0; dims * m];
    for k in 0..dims {
        let lambda = eigs.values[k];
        // Also catches a NaN.
        if lambda.partial_cmp(&(1e-10 * top)) != Some(std::cmp::Ordering::Greater) {
            continue;
        }
        let v = &eigs.vectors[k * m..(k + 1) * m];
        let peak = v
            .iter()
            .fold(0.0f64, |a, &b| if b.abs() > a.abs() { b } else { a });
        let sign = if peak < 0.0 { -1.0 } else { 1.0 };
        let root = lambda.sqrt();
        for (i, vi) in v.iter().enumerate() {
            coords[i * dims + k] = sign * root * vi;
            pinv[k * m + i] = sign * vi / root;
        }
    }
    let stats = EmbedStats {
        landmarks: m,
        components: 1,
        eigenvalues: eigs.values,
        residuals: eigs.residuals,
        orthogonality: eigs.orthogonality,
        matvecs: eigs.matvecs,
        restarts: eigs.restarts,
        ..EmbedStats::default()
    };
    Ok((
        Mds {
            pinv: Rows::new(pinv, m)?,
            mean_sq,
        },
        Rows::new(coords, dims)?,
        stats,
    ))
}

/// `queries` (n, n_dims) -> (n, dims) row-major.
pub(super) fn extend(index: &LandmarkIndex, mds: &Mds, queries: &Rows) -> Vec<f64> {
    let m = index.len();
    let dims = mds.pinv.rows();
    index.map_blocks(queries, dims, 0.0, |_, dists, out| {
        for (drow, y) in dists.chunks_exact(m).zip(out.chunks_exact_mut(dims)) {
            for (yk, axis) in y.iter_mut().zip(mds.pinv.iter()) {
                let dot: f64 = drow
                    .iter()
                    .zip(&mds.mean_sq)
                    .zip(axis)
                    .map(|((d, mu), p)| (d - mu) * p)
                    .sum();
                *yk = -0.5 * dot;
            }
        }
    })
}
