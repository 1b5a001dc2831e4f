//! The embedding stage: pose vectors `(n_frames, n_dims)` to a few
//! coordinates per frame `(n_frames, dims)`, by Laplacian Eigenmaps (the
//! paper's method) or, behind the same interface, PCA or classical MDS.
//!
//! Data flow of `fit` (Laplacian):
//! 1. `landmarks`: up to `landmarks` distinct frames, jittered temporal stride.
//! 2. `graph`: symmetric kNN graph of the landmarks, heat-kernel weights,
//!    components found and joined.
//! 3. `lanczos`: the `dims` largest non-trivial eigenpairs of
//!    `D^-1/2 W D^-1/2`, residual- and orthogonality-checked.
//! 4. `laplacian`: generalised eigenvectors `D^-1/2 v`, scaled to unit mean
//!    square under the graph's stationary distribution.
//! 5. `nystrom`: every frame (landmarks included) and every later query as
//!    the kernel-weighted average of its `nystrom_k` nearest landmarks.
//!
//! PCA (`pca`) and MDS (`mds`) reuse steps 1 and `knn`. The fitted model is
//! an `Embedding`; `codec` stores it as bytes.
//!
//! Pure: no IO, no tokio, no sled. Deterministic for a seed; parallel parts
//! (rayon) compute each output from its own inputs only, so the result does
//! not depend on the thread count. Failing to converge is an error value.

mod codec;
mod graph;
mod knn;
mod lanczos;
mod landmarks;
mod laplacian;
mod mds;
mod nystrom;
mod params;
mod pca;

use std::fmt;

pub use params::{CheckedEmbedParams, EmbedParams, KernelWidth, Method, Metric};

use crate::core::matrix::{Rows, ShapeError};
use knn::LandmarkIndex;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmbedError {
    #[error("invalid embedding parameters: {0}")]
    InvalidParams(String),
    #[error("no frames to fit an embedding on")]
    Empty,
    #[error("frames have {got} values, the embedding expects {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("frame {row} has a non-finite value")]
    NonFinite { row: usize },
    #[error("{distinct} distinct frames, at least {needed} are needed")]
    TooFewPoints { distinct: usize, needed: usize },
    #[error("dims = {dims} exceeds the {features} feature dimensions")]
    DimsExceedFeatures { dims: usize, features: usize },
    #[error(
        "kernel width c = {c} is too narrow: {floored_edges} of {edges} graph edges have no weight left"
    )]
    KernelTooNarrow {
        c: f64,
        floored_edges: usize,
        edges: usize,
    },
    #[error("degenerate data: {0}")]
    DegenerateData(String),
    #[error(
        "eigensolver did not converge: {converged} of {wanted} pairs, max residual {max_residual:e} \
         (tolerance {tolerance:e}), orthogonality {orthogonality:e}, {matvecs} mat-vecs, {restarts} restarts"
    )]
    NotConverged {
        wanted: usize,
        converged: usize,
        max_residual: f64,
        tolerance: f64,
        orthogonality: f64,
        matvecs: usize,
        restarts: usize,
    },
    #[error("stored embedding is corrupt: {0}")]
    Corrupt(String),
    #[error("stored embedding has format version {0}, this build reads version {v}", v = codec::VERSION)]
    UnsupportedVersion(u16),
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

impl From<lanczos::LanczosError> for EmbedError {
    fn from(e: lanczos::LanczosError) -> Self {
        match e {
            lanczos::LanczosError::TooSmall { nev, available } => EmbedError::TooFewPoints {
                distinct: available + 1,
                needed: nev + 1,
            },
            lanczos::LanczosError::NotConverged {
                wanted,
                converged,
                max_residual,
                tolerance,
                orthogonality,
                matvecs,
                restarts,
            } => EmbedError::NotConverged {
                wanted,
                converged,
                max_residual,
                tolerance,
                orthogonality,
                matvecs,
                restarts,
            },
        }
    }
}

/// What fitting found, for logs and the evaluation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EmbedStats {
    /// Landmarks used (distinct frames, at most `landmarks`).
    pub landmarks: usize,
    /// Connected components of the kNN graph before they were joined
    /// (1 = connected; always 1 for PCA and MDS).
    pub components: usize,
    /// Edges added to join the components.
    pub bridges: usize,
    /// Undirected graph edges (Laplacian).
    pub graph_edges: usize,
    /// Edges whose weight was floored (very long relative to `c`).
    pub floored_edges: usize,
    /// Kernel width used (Laplacian).
    pub kernel_c: Option<f64>,
    /// Laplacian: `dims + 1` eigenvalues of `D^-1/2 W D^-1/2`, the trivial 1
    /// first. PCA: covariance eigenvalues. MDS: eigenvalues of `-1/2 J D J`.
    pub eigenvalues: Vec<f64>,
    /// `||A v - lambda v||` per eigenvalue, same order.
    pub residuals: Vec<f64>,
    /// `max |V^T V - I|` of the eigenvectors.
    pub orthogonality: f64,
    /// Operator applications and thick restarts of the eigensolver.
    pub matvecs: usize,
    pub restarts: usize,
}

/// How frames outside the landmark set are placed.
#[derive(Debug, Clone, PartialEq)]
enum Extension {
    Nystrom { c: f64, k: usize },
    Linear(pca::Pca),
    Landmark(mds::Mds),
}

/// A fitted embedding: maps any frame of the fitted feature layout to
/// `dims` coordinates. Immutable; `to_bytes` / `from_bytes` store it.
#[derive(Clone)]
pub struct Embedding {
    method: Method,
    dims: usize,
    landmark_indices: Vec<usize>,
    index: LandmarkIndex,
    /// (m, dims)
    landmark_coords: Rows,
    extension: Extension,
    stats: EmbedStats,
}

/// `fit`'s result: the model and the coordinates of every fitted frame.
#[derive(Debug, Clone)]
pub struct Fitted {
    pub embedding: Embedding,
    /// (n_frames, dims): `embedding.embed(points)`, computed once.
    pub coords: Rows,
}

impl Fitted {
    pub fn stats(&self) -> &EmbedStats {
        self.embedding.stats()
    }
}

impl fmt::Debug for Embedding {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Embedding")
            .field("method", &self.method)
            .field("metric", &self.index.metric())
            .field("dims", &self.dims)
            .field("landmarks", &self.index.len())
            .field("n_dims", &self.index.n_dims())
            .field("stats", &self.stats)
            .finish()
    }
}

/// The first row holding a NaN or infinity.
fn first_non_finite(points: &Rows) -> Option<usize> {
    points.iter().position(|r| r.iter().any(|v| !v.is_finite()))
}

/// Fits `params.method()` on `points` (all frames of all clips,
/// `(n_frames, n_dims)`), and embeds every frame.
pub fn fit(points: &Rows, params: &CheckedEmbedParams) -> Result<Fitted, EmbedError> {
    if points.is_empty() {
        return Err(EmbedError::Empty);
    }
    if let Some(row) = first_non_finite(points) {
        return Err(EmbedError::NonFinite { row });
    }
    let dims = params.dims();
    if params.method() == Method::Pca && dims > points.cols() {
        return Err(EmbedError::DimsExceedFeatures {
            dims,
            features: points.cols(),
        });
    }
    let landmark_indices =
        landmarks::select(points, params.landmarks(), params.metric(), params.seed());
    let needed = match params.method() {
        Method::Pca => 2,
        Method::Laplacian | Method::Mds => dims + 1,
    };
    if landmark_indices.len() < needed {
        return Err(EmbedError::TooFewPoints {
            distinct: landmark_indices.len(),
            needed,
        });
    }
    let index = LandmarkIndex::new(points.select(&landmark_indices), params.metric());
    let (landmark_coords, extension, stats) = match params.method() {
        Method::Laplacian => {
            let le = laplacian::fit(&index, params)?;
            (
                le.coords,
                Extension::Nystrom {
                    c: le.c,
                    k: params.nystrom_k(),
                },
                le.stats,
            )
        }
        Method::Pca => {
            let (model, stats) = pca::fit(index.points(), dims)?;
            let coords = Rows::new(pca::project(&model, index.points()), dims)?;
            (coords, Extension::Linear(model), stats)
        }
        Method::Mds => {
            let (model, coords, stats) = mds::fit(&index, dims, params.seed())?;
            (coords, Extension::Landmark(model), stats)
        }
    };
    let embedding = Embedding {
        method: params.method(),
        dims,
        landmark_indices,
        index,
        landmark_coords,
        extension,
        stats,
    };
    let coords = embedding.embed_checked(points)?;
    Ok(Fitted { embedding, coords })
}

impl Embedding {
    /// Embeds frames `(n, n_dims)` of the fitted layout to `(n, dims)`.
    pub fn embed(&self, points: &Rows) -> Result<Rows, EmbedError> {
        if points.cols() != self.index.n_dims() {
            return Err(EmbedError::DimensionMismatch {
                expected: self.index.n_dims(),
                got: points.cols(),
            });
        }
        if let Some(row) = first_non_finite(points) {
            return Err(EmbedError::NonFinite { row });
        }
        self.embed_checked(points)
    }

    /// `embed` for input whose shape and values were checked.
    fn embed_checked(&self, points: &Rows) -> Result<Rows, EmbedError> {
        let out = match &self.extension {
            Extension::Nystrom { c, k } => {
                nystrom::extend(&self.index, &self.landmark_coords, *c, *k, points)
            }
            Extension::Linear(model) => pca::project(model, points),
            Extension::Landmark(model) => mds::extend(&self.index, model, points),
        };
        Ok(Rows::new(out, self.dims)?)
    }

    /// Indices (into the fitted `points`) of the landmark frames, ascending.
    pub fn landmark_indices(&self) -> &[usize] {
        &self.landmark_indices
    }

    /// The landmarks' own coordinates `(m, dims)`, as solved (before any
    /// extension; see `nystrom` for how far `embed` moves them).
    pub fn landmark_coords(&self) -> &Rows {
        &self.landmark_coords
    }

    /// The landmark frames `(m, n_dims)`.
    pub fn landmark_points(&self) -> &Rows {
        self.index.points()
    }

    pub fn dims(&self) -> usize {
        self.dims
    }

    /// Feature dimension the embedding expects.
    pub fn n_dims(&self) -> usize {
        self.index.n_dims()
    }

    pub fn method(&self) -> Method {
        self.method
    }

    pub fn metric(&self) -> Metric {
        self.index.metric()
    }

    pub fn stats(&self) -> &EmbedStats {
        &self.stats
    }
}

#[cfg(test)]
mod tests;
