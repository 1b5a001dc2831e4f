//! Baseline: a fixed-length clip descriptor, the mean and standard
//! deviation of the sine and cosine of every rotation angle (root position
//! excluded, as in every feature block), ranked by Euclidean distance.
//! Order-free: it says which poses a clip holds and how much they vary,
//! not in what order.

use super::per_clip::{self, PerClip};
use super::{MethodError, RetrievalIndex, Retriever};
use crate::core::bvh::Clip;
use crate::core::features::{AngleEncoding, CheckedFeatureParams, FeatureError, FeatureParams};
use crate::core::matrix::{Rows, sq_dist};

#[derive(Debug, Clone, PartialEq)]
pub struct DescriptorParams {
    /// Default: sin/cos of every rotation angle as in the file (heading
    /// kept), no positions or velocities. Each feature column contributes
    /// its mean and standard deviation.
    pub features: FeatureParams,
}

impl Default for DescriptorParams {
    fn default() -> Self {
        Self {
            features: FeatureParams {
                encoding: AngleEncoding::SinCos,
                drop_heading: false,
                positions: false,
                velocities: false,
                ..FeatureParams::default()
            },
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DescriptorError {
    #[error(transparent)]
    Features(#[from] FeatureError),
    #[error("a clip has no frames")]
    Empty,
}

#[derive(Debug, Clone)]
pub struct Descriptor {
    name: String,
    features: CheckedFeatureParams,
}

impl Descriptor {
    pub fn new(
        name: impl Into<String>,
        params: &DescriptorParams,
    ) -> Result<Self, DescriptorError> {
        Ok(Self {
            name: name.into(),
            features: params.features.check()?,
        })
    }

    pub fn describe(&self, clip: &Clip) -> Result<Vec<f64>, DescriptorError> {
        let rows = self.features.extract(clip)?;
        clip_descriptor(&rows).ok_or(DescriptorError::Empty)
    }
}

/// Column means, then column (population) standard deviations, of a pose
/// matrix `(n_frames, n_dims)`: a vector of `2 * n_dims`. `None` without
/// frames.
pub fn clip_descriptor(rows: &Rows) -> Option<Vec<f64>> {
    let n = rows.rows();
    if n == 0 {
        return None;
    }
    let d = rows.cols();
    let mut mean = vec![0.0; d];
    for r in rows.iter() {
        mean.iter_mut().zip(r).for_each(|(m, x)| *m += x);
    }
    mean.iter_mut().for_each(|m| *m /= n as f64);
    let mut var = vec![0.0; d];
    for r in rows.iter() {
        var.iter_mut()
            .zip(r.iter().zip(&mean))
            .for_each(|(v, (x, m))| *v += (x - m) * (x - m));
    }
    mean.extend(var.iter().map(|v| (v / n as f64).sqrt()));
    Some(mean)
}

impl PerClip for Descriptor {
    type Repr = Vec<f64>;
    type Error = DescriptorError;
    const COSTLY_DISTANCE: bool = false;

    fn represent(&self, clip: &Clip) -> Result<Vec<f64>, DescriptorError> {
        self.describe(clip)
    }

    fn distance(&self, query: &Vec<f64>, other: &Vec<f64>) -> f64 {
        sq_dist(query, other).sqrt()
    }
}

impl Retriever for Descriptor {
    fn name(&self) -> &str {
        &self.name
    }

    fn build(
        &self,
        database: &[&Clip],
        _seed: u64,
    ) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        per_clip::build(self, database)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_descriptor_is_column_means_then_standard_deviations() {
        let rows = Rows::new(vec![1.0, 10.0, 3.0, 10.0], 2).unwrap();
        assert_eq!(clip_descriptor(&rows).unwrap(), vec![2.0, 10.0, 1.0, 0.0]);
        assert_eq!(clip_descriptor(&Rows::with_cols(2).unwrap()), None);
    }
}
