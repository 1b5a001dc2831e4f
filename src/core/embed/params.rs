//! Hyper-parameters of the embedding stage: the unchecked, plain-field
//! `EmbedParams` a caller fills in, and `CheckedEmbedParams`, the only form
//! `fit` accepts. Everything that can be said about the parameters without
//! seeing the data is checked here, once; what depends on the data (how many
//! distinct landmarks there are) is checked by `fit`.

use super::EmbedError;

/// Which dimensionality reduction to fit (`"laplacian"`, `"pca"`, `"mds"`
/// in settings).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Laplacian Eigenmaps on a landmark kNN graph, extended by Nystrom (the
    /// paper's method).
    Laplacian,
    /// Principal component analysis of the landmarks; extension is the
    /// linear projection.
    Pca,
    /// Classical (Torgerson) MDS of the landmarks' distance matrix; extension
    /// by Landmark MDS (de Silva and Tenenbaum), exact for Euclidean data.
    Mds,
}

/// How the heat-kernel width `c` of `W = exp(-d / (2c))` is chosen
/// (`{"fixed": c}` or `{"median_knn": scale}` in settings).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KernelWidth {
    /// A fixed `c` in the units of `d` (the paper's `c = 50000` on squared
    /// wrapped degrees).
    Fixed(f64),
    /// `c = scale * median(d over the directed kNN edges of the landmarks)`
    /// for the given `scale`, so that a median edge weighs
    /// `exp(-1 / (2 scale))` (0.61 at scale 1) whatever the units and
    /// dimension of the features.
    MedianKnn(f64),
}

/// The pose distance `d(a, b)`. Both are squared distances, which is what
/// the heat kernel, classical MDS and the paper's equation [10] expect.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// `d(a, b) = sum_k (a_k - b_k)^2` (the pipeline's sin/cos features).
    SqEuclidean,
    /// The paper's `d(a, b) = sum_k min(|a_k - b_k|, 360 - |a_k - b_k|)^2`
    /// on angles in degrees; angles are first reduced to `[0, 360)`, so any
    /// representation of an angle gives the same distance.
    WrappedDegrees,
}

/// Unchecked embedding parameters; turn them into `CheckedEmbedParams` with
/// `check()`.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbedParams {
    pub method: Method,
    /// Output dimension (the paper uses 5).
    pub dims: usize,
    /// Maximum number of landmark frames; fewer are used when the data has
    /// fewer distinct rows.
    pub landmarks: usize,
    /// Neighbours per landmark in the kNN graph (Laplacian only).
    pub knn: usize,
    /// Heat-kernel width (Laplacian only).
    pub kernel: KernelWidth,
    /// Landmarks averaged by the Nystrom extension of a frame (Laplacian only).
    pub nystrom_k: usize,
    pub metric: Metric,
    /// Seed of the landmark sample and the eigensolver's start block.
    pub seed: u64,
}

impl Default for EmbedParams {
    fn default() -> Self {
        Self {
            method: Method::Laplacian,
            dims: 5,
            landmarks: 2000,
            knn: 10,
            kernel: KernelWidth::MedianKnn(1.0),
            nystrom_k: 8,
            metric: Metric::SqEuclidean,
            seed: 0,
        }
    }
}

/// Upper bounds that keep a typo from allocating the machine away; far above
/// anything the method needs.
const MAX_DIMS: usize = 256;
const MAX_LANDMARKS: usize = 50_000;
const MAX_NEIGHBOURS: usize = 1_000;

/// Parameters that passed `EmbedParams::check`. Immutable; read through the
/// getters.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedEmbedParams {
    method: Method,
    dims: usize,
    landmarks: usize,
    knn: usize,
    kernel: KernelWidth,
    nystrom_k: usize,
    metric: Metric,
    seed: u64,
}

impl EmbedParams {
    pub fn check(&self) -> Result<CheckedEmbedParams, EmbedError> {
        let invalid = |msg: String| Err(EmbedError::InvalidParams(msg));
        if self.dims == 0 || self.dims > MAX_DIMS {
            return invalid(format!("dims must be in 1..={MAX_DIMS}, got {}", self.dims));
        }
        // Laplacian Eigenmaps needs dims + 1 eigenvectors (the trivial one is
        // dropped) of a graph with more nodes than that.
        if self.landmarks < self.dims + 2 || self.landmarks > MAX_LANDMARKS {
            return invalid(format!(
                "landmarks must be in {}..={MAX_LANDMARKS} for dims = {}, got {}",
                self.dims + 2,
                self.dims,
                self.landmarks
            ));
        }
        if self.knn == 0 || self.knn > MAX_NEIGHBOURS {
            return invalid(format!(
                "knn must be in 1..={MAX_NEIGHBOURS}, got {}",
                self.knn
            ));
        }
        if self.nystrom_k == 0 || self.nystrom_k > MAX_NEIGHBOURS {
            return invalid(format!(
                "nystrom_k must be in 1..={MAX_NEIGHBOURS}, got {}",
                self.nystrom_k
            ));
        }
        match self.kernel {
            KernelWidth::Fixed(c) if !(c.is_finite() && c > 0.0) => {
                return invalid(format!(
                    "a fixed kernel width must be finite and > 0, got {c}"
                ));
            }
            KernelWidth::MedianKnn(scale) if !(scale.is_finite() && scale > 0.0) => {
                return invalid(format!(
                    "the kernel scale must be finite and > 0, got {scale}"
                ));
            }
            _ => {}
        }
        if self.method == Method::Pca && self.metric == Metric::WrappedDegrees {
            // PCA is linear in the raw feature values; it cannot honour a
            // wrapped metric, and silently ignoring the setting would make a
            // comparison with LE on the same settings meaningless.
            return invalid(
                "PCA is linear and needs Metric::SqEuclidean (encode angles as sin/cos)".into(),
            );
        }
        Ok(CheckedEmbedParams {
            method: self.method,
            dims: self.dims,
            landmarks: self.landmarks,
            knn: self.knn,
            kernel: self.kernel,
            nystrom_k: self.nystrom_k,
            metric: self.metric,
            seed: self.seed,
        })
    }
}

impl CheckedEmbedParams {
    pub fn method(&self) -> Method {
        self.method
    }
    pub fn dims(&self) -> usize {
        self.dims
    }
    pub fn landmarks(&self) -> usize {
        self.landmarks
    }
    pub fn knn(&self) -> usize {
        self.knn
    }
    pub fn kernel(&self) -> KernelWidth {
        self.kernel
    }
    pub fn nystrom_k(&self) -> usize {
        self.nystrom_k
    }
    pub fn metric(&self) -> Metric {
        self.metric
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_parameters_pass_their_check() {
        let p = EmbedParams::default().check().unwrap();
        assert_eq!(p.dims(), 5);
        assert_eq!(p.method(), Method::Laplacian);
    }

    #[test]
    fn nonsensical_parameters_are_rejected() {
        let bad = [
            EmbedParams {
                dims: 0,
                ..Default::default()
            },
            EmbedParams {
                landmarks: 6,
                ..Default::default()
            },
            EmbedParams {
                knn: 0,
                ..Default::default()
            },
            EmbedParams {
                nystrom_k: 0,
                ..Default::default()
            },
            EmbedParams {
                kernel: KernelWidth::Fixed(0.0),
                ..Default::default()
            },
            EmbedParams {
                kernel: KernelWidth::Fixed(f64::NAN),
                ..Default::default()
            },
            EmbedParams {
                kernel: KernelWidth::MedianKnn(-1.0),
                ..Default::default()
            },
            EmbedParams {
                method: Method::Pca,
                metric: Metric::WrappedDegrees,
                ..Default::default()
            },
        ];
        for p in bad {
            assert!(
                matches!(p.check(), Err(EmbedError::InvalidParams(_))),
                "{p:?}"
            );
        }
    }
}
