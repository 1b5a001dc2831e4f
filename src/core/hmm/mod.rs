//! Gaussian hidden Markov models (METHOD.md section 6): one model per motion
//! set, trained on the embedded sequences `(n_frames, n_dims)` of the set's
//! members, and scored against query sequences (section 7).
//!
//! Owns: the parameters and their checks, Baum-Welch training (k-means++ /
//! Lloyd initialisation, log-space forward-backward, floors, re-seeding of
//! empty states), scoring, Viterbi decoding and the model's byte format.
//! Must not: perform IO, spawn threads or read clocks; every result is a
//! function of the inputs and `HmmParams::seed`. Training one model is serial
//! on purpose: the caller trains many sets and parallelises over them.
//!
//! The model is ergodic with full covariances and one Gaussian per state, as
//! in the paper. Two floors keep every trained model well defined, even from
//! a single sequence of a few frames:
//! - every initial and transition probability is at least a floor
//!   (`initial_floor`, `transition_floor`), so a query may start in any state
//!   and move between any two states, and the scaled forward pass in scoring
//!   can never divide by zero;
//! - every covariance eigenvalue is at least `cov_floor * scale`, where
//!   `scale` is the variance the floor is relative to (see
//!   `HmmParams::variance_scale`), so the likelihood is bounded and no state
//!   collapses onto a point or a line.
//!
//! Both floors are imposed as constraints of the M-step and solved exactly
//! (water-filling for probabilities, eigenvalue clipping for covariances), so
//! each Baum-Welch step is a generalised EM step and never lowers the
//! likelihood; only re-seeding a dead state (see `train`) may.

mod model;
#[cfg(test)]
mod tests;
mod train;

pub use model::GaussianHmm;
pub use train::{TrainReport, train};

/// Unchecked training parameters; `check()` turns them into
/// `CheckedHmmParams`, the only form `train` accepts.
#[derive(Debug, Clone, PartialEq)]
pub struct HmmParams {
    /// Hidden states per model; the paper found 3 enough. At least 1.
    pub states: usize,
    /// Baum-Welch iterations at most (0 returns the k-means initialisation).
    pub max_iters: usize,
    /// Training stops once one iteration raises the total log-likelihood by
    /// no more than `tol * |log-likelihood|`. Finite, >= 0.
    pub tol: f64,
    /// Covariance floor: every eigenvalue of every state covariance is at
    /// least `cov_floor * scale`. Finite, > 0.
    pub cov_floor: f64,
    /// The variance `cov_floor` is relative to. `None`: the training data's
    /// mean per-dimension variance (trace of the pooled covariance / dims);
    /// when that is zero or negligible (all frames equal, up to 1e-12 of the
    /// data's mean square), the data's mean square, and 1.0 if that is zero
    /// too. `Some(v)` fixes it, so that models of different sets, trained on
    /// the same embedding, share one floor. Finite, > 0 when given.
    pub variance_scale: Option<f64>,
    /// Lower bound on every transition probability; `states *
    /// transition_floor` must be < 1. Keeps the model ergodic.
    pub transition_floor: f64,
    /// Lower bound on every initial-state probability; `states *
    /// initial_floor` must be < 1.
    pub initial_floor: f64,
    /// Lloyd iterations of the k-means initialisation (after k-means++
    /// seeding); it stops earlier when the assignment no longer changes.
    pub init_iters: usize,
    /// Seed of the k-means++ draws; training is deterministic for a seed.
    pub seed: u64,
}

impl Default for HmmParams {
    fn default() -> Self {
        Self {
            states: 3,
            max_iters: 50,
            tol: 1e-5,
            cov_floor: 1e-3,
            variance_scale: None,
            transition_floor: 1e-3,
            initial_floor: 1e-3,
            init_iters: 10,
            seed: 0,
        }
    }
}

impl HmmParams {
    pub fn check(&self) -> Result<CheckedHmmParams, HmmError> {
        let bad = |name: &'static str, reason: String| Err(HmmError::InvalidParam { name, reason });
        if self.states == 0 {
            return bad("states", "must be at least 1".into());
        }
        // u32 is the byte format's width; anything near it is a mistake anyway.
        if u32::try_from(self.states).is_err() {
            return bad("states", format!("{} is too many", self.states));
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return bad("tol", format!("{} is not a finite number >= 0", self.tol));
        }
        if !(self.cov_floor.is_finite() && self.cov_floor > 0.0) {
            return bad(
                "cov_floor",
                format!("{} is not a finite number > 0", self.cov_floor),
            );
        }
        if let Some(v) = self.variance_scale
            && !(v.is_finite() && v > 0.0)
        {
            return bad("variance_scale", format!("{v} is not a finite number > 0"));
        }
        let n = self.states as f64;
        for (name, floor) in [
            ("transition_floor", self.transition_floor),
            ("initial_floor", self.initial_floor),
        ] {
            if !(floor.is_finite() && floor > 0.0 && floor * n < 1.0) {
                return bad(
                    name,
                    format!(
                        "{floor} is not in (0, 1 / states) for {} states",
                        self.states
                    ),
                );
            }
        }
        Ok(CheckedHmmParams {
            states: self.states,
            max_iters: self.max_iters,
            tol: self.tol,
            cov_floor: self.cov_floor,
            variance_scale: self.variance_scale,
            transition_floor: self.transition_floor,
            initial_floor: self.initial_floor,
            init_iters: self.init_iters,
            seed: self.seed,
        })
    }
}

/// Parameters that passed `HmmParams::check`; see there for the meaning.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedHmmParams {
    states: usize,
    max_iters: usize,
    tol: f64,
    cov_floor: f64,
    variance_scale: Option<f64>,
    transition_floor: f64,
    initial_floor: f64,
    init_iters: usize,
    seed: u64,
}

impl CheckedHmmParams {
    pub fn states(&self) -> usize {
        self.states
    }
    pub fn max_iters(&self) -> usize {
        self.max_iters
    }
    pub fn tol(&self) -> f64 {
        self.tol
    }
    pub fn cov_floor(&self) -> f64 {
        self.cov_floor
    }
    pub fn variance_scale(&self) -> Option<f64> {
        self.variance_scale
    }
    pub fn transition_floor(&self) -> f64 {
        self.transition_floor
    }
    pub fn initial_floor(&self) -> f64 {
        self.initial_floor
    }
    pub fn init_iters(&self) -> usize {
        self.init_iters
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

/// Everything that can go wrong in training, scoring or decoding a model.
/// For errors about one sequence, `sequence` is its index in the training
/// set, or 0 for a sequence being scored.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HmmError {
    #[error("invalid HMM parameter `{name}`: {reason}")]
    InvalidParam { name: &'static str, reason: String },
    #[error("no training sequences were given")]
    NoSequences,
    #[error("the training sequences hold no frames")]
    NoFrames,
    #[error("an empty sequence has no per-frame score")]
    EmptySequence,
    #[error("sequence {sequence} has {found} dimensions, expected {expected}")]
    DimsMismatch {
        sequence: usize,
        expected: usize,
        found: usize,
    },
    #[error("sequence {sequence} holds a non-finite value at frame {frame}")]
    NonFinite { sequence: usize, frame: usize },
    /// `state: None` is the pooled covariance of the training data (the
    /// data's values are too large for f64 arithmetic).
    #[error(
        "a covariance (state {state:?}; None: the pooled data) cannot be made positive definite"
    )]
    CovarianceNotPositiveDefinite { state: Option<usize> },
    #[error("the training log-likelihood became non-finite at iteration {iteration}")]
    LikelihoodNotFinite { iteration: usize },
    #[error("the log-likelihood of the sequence is not finite (values too large for f64)")]
    ScoreNotFinite,
    #[error("invalid model parameters: {0}")]
    InvalidModel(String),
    #[error("invalid model bytes: {0}")]
    BadBytes(String),
}
