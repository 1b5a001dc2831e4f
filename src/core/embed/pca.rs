//! PCA behind the embedding interface (the paper's linear baseline): mean
//! and covariance of the landmarks, the top `dims` eigenvectors by nalgebra's
//! dense `SymmetricEigen` (the covariance is only `n_dims` square), and the
//! linear projection `(x - mean) E` as the extension, exact for landmarks
//! and every other frame alike. Coordinates keep their natural units
//! (variance along axis `k` = eigenvalue `k`), so Euclidean distances in the
//! embedding approximate those of the features. Signs: the largest-magnitude
//! entry of each axis is positive.

use nalgebra::{DMatrix, DMatrixView};
use rayon::prelude::*;

use super::{EmbedError, EmbedStats};
use crate::core::matrix::Rows;

#[derive(Debug, Clone, PartialEq)]
pub(super) struct Pca {
    /// (n_dims)
    pub mean: Vec<f64>,
    /// (dims, n_dims): one unit axis per row.
    pub components: Rows,
}

/// `landmarks`: (m, n_dims), m >= 2, dims <= n_dims (checked by the caller).
pub(super) fn fit(landmarks: &Rows, dims: usize) -> Result<(Pca, EmbedStats), EmbedError> {
    let (m, d) = (landmarks.rows(), landmarks.cols());
    let mut mean = vec![0.0; d];
    for row in landmarks.iter() {
        mean.iter_mut().zip(row).for_each(|(s, v)| *s += v);
    }
    mean.iter_mut().for_each(|s| *s /= m as f64);
    let mut centred = landmarks.as_slice().to_vec();
    for row in centred.chunks_exact_mut(d) {
        row.iter_mut().zip(&mean).for_each(|(v, mu)| *v -= mu);
    }
    // The row-major (m, d) buffer read column-major is X^T (d, m).
    let xt = DMatrixView::from_slice(&centred, d, m);
    let mut cov = DMatrix::<f64>::zeros(d, d);
    cov.gemm(1.0 / (m - 1) as f64, &xt, &xt.transpose(), 0.0);
    let cov = (&cov + cov.transpose()) * 0.5;
    let eig = cov.clone().symmetric_eigen();
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| {
        eig.eigenvalues[b]
            .total_cmp(&eig.eigenvalues[a])
            .then(a.cmp(&b))
    });

    let mut components = Vec::with_capacity(dims * d);
    let mut eigenvalues = Vec::with_capacity(dims);
    let mut residuals = Vec::with_capacity(dims);
    for &i in order.iter().take(dims) {
        let mut e: Vec<f64> = eig.eigenvectors.column(i).iter().copied().collect();
        let peak = e
            .iter()
            .fold(0.0f64, |a, &b| if b.abs() > a.abs() { b } else { a });
        if peak < 0.0 {
            e.iter_mut().for_each(|v| *v = -*v);
        }
        let lambda = eig.eigenvalues[i];
        let ce = &cov * DMatrixView::from_slice(&e, d, 1);
        residuals.push(
            ce.iter()
                .zip(&e)
                .map(|(a, b)| (a - lambda * b).powi(2))
                .sum::<f64>()
                .sqrt(),
        );
        eigenvalues.push(lambda);
        components.extend(e);
    }
    let components = Rows::new(components, d)?;
    let mut orthogonality = 0.0f64;
    for a in 0..dims {
        for b in 0..dims {
            let dot: f64 = components
                .row(a)
                .iter()
                .zip(components.row(b))
                .map(|(x, y)| x * y)
                .sum();
            orthogonality = orthogonality.max((dot - if a == b { 1.0 } else { 0.0 }).abs());
        }
    }
    let stats = EmbedStats {
        landmarks: m,
        components: 1,
        eigenvalues,
        residuals,
        orthogonality,
        ..EmbedStats::default()
    };
    Ok((Pca { mean, components }, stats))
}

/// `queries` (n, n_dims) -> (n, dims) row-major.
///
/// Each coordinate is the sum of `(x_j - mean_j) * axis_j` over the
/// features in order, from the neutral element of `Iterator::sum`: the bits
/// of `(x - mean).zip(axis).map(..).sum()` for each axis. The sums of one
/// row advance together, a feature at a time, over the axes transposed:
/// one chain of `n_dims` adds per axis, one axis after the other, was the
/// whole of the re-ranking space's projection time (16 chains of about 130
/// dependent adds a row); side by side they vectorise.
pub(super) fn project(pca: &Pca, queries: &Rows) -> Vec<f64> {
    let dims = pca.components.rows();
    let n_dims = queries.cols();
    let mut out = vec![0.0; queries.rows() * dims];
    // (n_dims, dims): feature j's weight on every axis, contiguous.
    let mut by_feature = vec![0.0; n_dims * dims];
    for (k, axis) in pca.components.iter().enumerate() {
        for (j, &e) in axis.iter().enumerate() {
            by_feature[j * dims + k] = e;
        }
    }
    let zero: f64 = std::iter::empty::<f64>().sum();
    // One row is `dims * n_dims` flops (2,000 for the re-ranking space):
    // rows go to rayon in runs, so a query's few dozen rows stay on one task.
    out.par_chunks_mut(dims)
        .zip(queries.as_slice().par_chunks(n_dims))
        .with_min_len(64)
        .for_each(|(y, x)| {
            y.fill(zero);
            for ((v, mu), weights) in x.iter().zip(&pca.mean).zip(by_feature.chunks_exact(dims)) {
                let c = v - mu;
                for (yk, e) in y.iter_mut().zip(weights) {
                    *yk += c * e;
                }
            }
        });
    out
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;

    /// `project` as first written: one sum per axis.
    fn one_sum_per_axis(pca: &Pca, queries: &Rows) -> Vec<f64> {
        queries
            .iter()
            .flat_map(|x| {
                pca.components.iter().map(move |axis| {
                    x.iter()
                        .zip(&pca.mean)
                        .zip(axis)
                        .map(|((v, mu), e)| (v - mu) * e)
                        .sum::<f64>()
                })
            })
            .collect()
    }

    #[test]
    fn projecting_a_feature_at_a_time_gives_the_bits_of_one_sum_per_axis() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let (n_dims, dims) = (131, 16);
        let landmarks = Rows::new(
            (0..300 * n_dims)
                .map(|_| rng.gen_range(-50.0..50.0))
                .collect(),
            n_dims,
        )
        .unwrap();
        let (pca, _) = fit(&landmarks, dims).unwrap();
        let mut rows: Vec<f64> = (0..70 * n_dims).map(|_| rng.gen_range(-1e3..1e3)).collect();
        // A row at the mean: every term is a signed zero.
        rows.extend(&pca.mean);
        let queries = Rows::new(rows, n_dims).unwrap();
        let (got, want) = (project(&pca, &queries), one_sum_per_axis(&pca, &queries));
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g.to_bits(), w.to_bits(), "coordinate {i}: {g} against {w}");
        }
    }
}
