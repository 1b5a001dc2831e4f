//! Laplacian Eigenmaps on the landmarks: graph, eigenvectors, and the
//! scaling of the landmark coordinates. Owns the meaning of the
//! coordinates; the graph, the solver and the extension live next door.
//!
//! The paper's problem is `L y = lambda D y` with `Y^T D Y = I` [2, 3, 8].
//! With `S = D^-1/2 W D^-1/2` and `S v = mu v`, `y = D^-1/2 v` solves it with
//! `lambda = 1 - mu`; the largest `mu = 1` belongs to the constant `y` and is
//! deflated (locked) rather than computed, the next `dims` are the
//! coordinates.
//!
//! Scale: each coordinate is rescaled so that its mean square under the
//! graph's stationary distribution `pi_i = D_i / vol` is 1, i.e.
//! `Y^T D Y = vol I` instead of `I` (`vol = sum_i D_i`). That is the paper's
//! constraint up to one global factor, which makes the values O(1) whatever
//! the number of landmarks, `knn` or kernel width, so distances between
//! embedded frames (k-medoids, substitution costs, HMM Gaussians) mean the
//! same across index generations. Every dimension gets the same weight, as
//! in the paper (no eigenvalue weighting as in diffusion maps).
//!
//! Light landmarks: a landmark whose edges are all long (an outlier frame)
//! has a tiny degree, and `y_i = v_i / sqrt(D_i)` multiplies the solver's
//! absolute error in `v_i` by `1 / sqrt(D_i)`. The eigen relation
//! `y = (1/mu) D^-1 W y` gives the same `y` from the neighbours' values,
//! weighted averages that stay accurate, so it is applied once to every
//! coordinate whose `mu > 0.1` (the factor `1/mu` disappears in the
//! rescaling). Signs are fixed so that the largest-magnitude landmark
//! coordinate of each dimension is positive.

use super::graph;
use super::knn::LandmarkIndex;
use super::lanczos::{self, LanczosConfig, SymOp};
use super::params::CheckedEmbedParams;
use super::{EmbedError, EmbedStats};
use crate::core::matrix::Rows;

/// Below this `mu` the one-step smoothing would amplify noise instead.
const SMOOTH_MIN_MU: f64 = 0.1;

pub(super) struct LaplacianFit {
    /// (m, dims)
    pub coords: Rows,
    pub c: f64,
    pub stats: EmbedStats,
}

pub(super) fn fit(
    index: &LandmarkIndex,
    params: &CheckedEmbedParams,
) -> Result<LaplacianFit, EmbedError> {
    let m = index.len();
    let dims = params.dims();
    let g = graph::build(index, params.knn(), params.kernel())?;
    let (s, trivial) = g.weights.normalized();

    let mut st = vec![0.0; m];
    s.apply(&trivial, &mut st);
    let trivial_value: f64 = st.iter().zip(&trivial).map(|(a, b)| a * b).sum();
    let trivial_residual = st
        .iter()
        .zip(&trivial)
        .map(|(a, b)| (a - trivial_value * b).powi(2))
        .sum::<f64>()
        .sqrt();

    // ||S|| = 1: its spectrum lies in [-1, 1] and 1 is attained.
    let cfg = LanczosConfig {
        norm: Some(1.0),
        ..LanczosConfig::new(dims, params.seed() ^ 0x6c61_6e63_7a6f_7321)
    };
    let eigs = lanczos::largest(&s, &trivial, &cfg).map_err(EmbedError::from)?;

    let degrees = g.weights.degrees();
    let vol: f64 = degrees.iter().sum();
    let mut coords = vec![0.0; m * dims];
    let mut y = vec![0.0; m];
    let mut wy = vec![0.0; m];
    for d in 0..dims {
        let v = &eigs.vectors[d * m..(d + 1) * m];
        for ((yi, vi), di) in y.iter_mut().zip(v).zip(&degrees) {
            *yi = vi / di.sqrt();
        }
        if eigs.values[d] > SMOOTH_MIN_MU {
            g.weights.mul_vec(&y, &mut wy);
            for ((yi, wyi), di) in y.iter_mut().zip(&wy).zip(&degrees) {
                *yi = wyi / di;
            }
        }
        let mean_sq: f64 = y.iter().zip(&degrees).map(|(a, b)| a * a * b).sum::<f64>() / vol;
        let mut f = 1.0 / mean_sq.sqrt();
        let peak = y
            .iter()
            .fold(0.0f64, |a, &b| if b.abs() > a.abs() { b } else { a });
        if peak < 0.0 {
            f = -f;
        }
        for (i, yi) in y.iter().enumerate() {
            coords[i * dims + d] = yi * f;
        }
    }
    if coords.iter().any(|x| !x.is_finite()) {
        return Err(EmbedError::DegenerateData(
            "the eigenvectors gave non-finite coordinates".into(),
        ));
    }

    let mut eigenvalues = vec![trivial_value];
    eigenvalues.extend(&eigs.values);
    let mut residuals = vec![trivial_residual];
    residuals.extend(&eigs.residuals);
    Ok(LaplacianFit {
        coords: Rows::new(coords, dims)?,
        c: g.c,
        stats: EmbedStats {
            landmarks: m,
            components: g.components,
            bridges: g.bridges,
            graph_edges: g.edges,
            floored_edges: g.floored,
            kernel_c: Some(g.c),
            eigenvalues,
            residuals,
            orthogonality: eigs.orthogonality,
            matvecs: eigs.matvecs,
            restarts: eigs.restarts,
        },
    })
}
