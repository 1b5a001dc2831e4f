//! Baseline: dynamic time warping nearest neighbours on pose features, what
//! someone without the paper's method would try first.
//!
//! Local cost: squared Euclidean distance between two feature rows. Step
//! pattern "symmetric2" (a diagonal step costs twice the local cost, a
//! horizontal or vertical step once), so every path's weights add up to
//! `n + m` and dividing by `n + m` makes clips of different lengths
//! comparable. Sakoe-Chiba band of half-width `ceil(band * max(n, m))`
//! around the straight line joining the two corner cells (the diagonal
//! scaled to the two lengths), widened where the line is steep so the band
//! stays connected; the end cell is always reachable.
//!
//! The band is scaled to the two lengths because the unscaled one lets a
//! short "raise a hand" match the start of a long "wave"; squared
//! Euclidean local cost and a narrow band measured best
//! (docs/EVALUATION.md). Clips are resampled (nearest frame) to
//! `resample_hz` before matching; 15 Hz is every 2nd frame at 30 fps.
//! The whole database is ranked (AP@100 needs more than the nearest
//! neighbour), so lower-bound pruning would not help and is not done.

use super::per_clip::{self, PerClip};
use super::{MethodError, RetrievalIndex, Retriever};
use crate::core::bvh::Clip;
use crate::core::features::{AngleEncoding, CheckedFeatureParams, FeatureError, FeatureParams};
use crate::core::matrix::Rows;

#[derive(Debug, Clone, PartialEq)]
pub struct DtwParams {
    /// Default: sin/cos of every rotation angle as in the file (heading
    /// kept: on the Bandai sample dropping it costs P@10 0.70 -> 0.56, as
    /// it also drops what tells the two walk-turns apart), no positions or
    /// velocities.
    pub features: FeatureParams,
    /// Frames per second to resample to; `None` keeps every frame. Clips
    /// already at or below the rate are kept as they are.
    pub resample_hz: Option<f64>,
    /// Band half-width as a fraction of the longer clip, in `[0, 1]`.
    pub band: f64,
}

impl Default for DtwParams {
    fn default() -> Self {
        Self {
            features: FeatureParams {
                encoding: AngleEncoding::SinCos,
                drop_heading: false,
                positions: false,
                velocities: false,
                ..FeatureParams::default()
            },
            resample_hz: Some(15.0),
            band: 0.1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DtwError {
    #[error("DTW band must be a fraction in [0, 1], got {0}")]
    Band(f64),
    #[error("DTW resampling rate must be positive and finite, got {0}")]
    Rate(f64),
    #[error("DTW needs SinCos features: it does not wrap Degrees differences")]
    Degrees,
    #[error(transparent)]
    Features(#[from] FeatureError),
    #[error("a clip has no frames")]
    Empty,
}

/// The DTW retriever (checked parameters).
#[derive(Debug, Clone)]
pub struct Dtw {
    name: String,
    features: CheckedFeatureParams,
    resample_hz: Option<f64>,
    band: f64,
}

impl Dtw {
    pub fn new(name: impl Into<String>, params: &DtwParams) -> Result<Self, DtwError> {
        if !(0.0..=1.0).contains(&params.band) {
            return Err(DtwError::Band(params.band));
        }
        if let Some(hz) = params.resample_hz
            && !(hz.is_finite() && hz > 0.0)
        {
            return Err(DtwError::Rate(hz));
        }
        if params.features.encoding == AngleEncoding::Degrees {
            return Err(DtwError::Degrees);
        }
        Ok(Self {
            name: name.into(),
            features: params.features.check()?,
            resample_hz: params.resample_hz,
            band: params.band,
        })
    }

    /// The clip's feature rows at the matching rate, `(n_frames', n_dims)`.
    fn sequence(&self, clip: &Clip) -> Result<Rows, DtwError> {
        let rows = self.features.extract(clip)?;
        if rows.is_empty() {
            return Err(DtwError::Empty);
        }
        Ok(match self.resample_hz {
            Some(hz) => rows.select(&resample_indices(clip.frames, clip.frame_time, hz)),
            None => rows,
        })
    }
}

/// Frame indices nearest to the times `k / hz` within the clip; every frame
/// when the clip's own rate is not above `hz`.
fn resample_indices(frames: usize, frame_time: f64, hz: f64) -> Vec<usize> {
    let step = 1.0 / (hz * frame_time); // in source frames
    if step <= 1.0 || frames == 0 {
        return (0..frames).collect();
    }
    let last = frames - 1;
    let mut out = Vec::new();
    let mut t = 0.0_f64;
    while t <= last as f64 + 1e-9 {
        // Rounded and clamped into 0..=last, so the cast cannot overflow.
        out.push((t.round() as usize).min(last));
        t += step;
    }
    out
}

impl PerClip for Dtw {
    type Repr = Rows;
    type Error = DtwError;
    const COSTLY_DISTANCE: bool = true;

    fn represent(&self, clip: &Clip) -> Result<Rows, DtwError> {
        self.sequence(clip)
    }

    fn distance(&self, query: &Rows, other: &Rows) -> f64 {
        dtw_distance(query, other, self.band)
    }
}

impl Retriever for Dtw {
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

/// DTW distance of two sequences `(n, d)` and `(m, d)`: the minimum over
/// warping paths in the band of the symmetric2-weighted squared Euclidean
/// costs, divided by `n + m`. Symmetric in its arguments. `+inf` when either
/// is empty or the widths differ.
pub fn dtw_distance(a: &Rows, b: &Rows, band: f64) -> f64 {
    crate::core::seqdist::plain_dtw(a, b, band)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(v: &[f64]) -> Rows {
        Rows::new(v.to_vec(), 1).unwrap()
    }

    #[test]
    fn a_sequence_is_at_distance_zero_from_itself_and_from_a_time_stretched_copy() {
        let a = seq(&[0.0, 1.0, 2.0, 3.0, 2.0]);
        assert_eq!(dtw_distance(&a, &a, 0.1), 0.0);
        let stretched = seq(&[0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 2.0, 2.0]);
        assert_eq!(dtw_distance(&a, &stretched, 0.0), 0.0);
    }

    #[test]
    fn dtw_matches_a_hand_computed_alignment() {
        // a = [0, 1], b = [0, 2, 1], squared costs: path (0,0) (1,1) (1,2)
        // costs 2*0 + 2*1 + 0 = 2, path (0,0) (0,1) (1,2) costs 0 + 4 + 0 =
        // 4; the best is 2, over n + m = 5.
        let d = dtw_distance(&seq(&[0.0, 1.0]), &seq(&[0.0, 2.0, 1.0]), 1.0);
        assert!((d - 2.0 / 5.0).abs() < 1e-12, "{d}");
        let e = dtw_distance(&seq(&[0.0, 2.0, 1.0]), &seq(&[0.0, 1.0]), 1.0);
        assert_eq!(d, e);
        assert_eq!(dtw_distance(&seq(&[1.0]), &seq(&[]), 0.5), f64::INFINITY);
    }

    #[test]
    fn band_windows_follow_the_scaled_diagonal_and_stay_connected() {
        // Equal lengths: a plain band of half-width 1 (10 % of 10).
        let w = crate::core::seqdist::band_windows(10, 10, 0.1);
        assert_eq!(w[0], (0, 1));
        assert_eq!(w[5], (4, 6));
        assert_eq!(w[9], (8, 9));
        // Steep: 3 rows over 41 columns, band 0: each row reaches halfway
        // to its neighbours, the first starts at 0, the last ends at 40.
        let w = crate::core::seqdist::band_windows(3, 41, 0.0);
        assert_eq!(w, vec![(0, 10), (10, 30), (30, 40)]);
        let w = crate::core::seqdist::band_windows(1, 5, 0.0);
        assert_eq!(w, vec![(0, 4)]);
    }

    #[test]
    fn the_band_widens_to_reach_the_end_of_a_much_longer_clip() {
        let short = seq(&[0.0, 1.0]);
        let long = seq(&(0..40).map(|i| f64::from(i) / 39.0).collect::<Vec<_>>());
        assert!(dtw_distance(&short, &long, 0.0).is_finite());
    }

    #[test]
    fn resampling_30_fps_to_15_hz_keeps_every_second_frame() {
        assert_eq!(resample_indices(7, 1.0 / 30.0, 15.0), vec![0, 2, 4, 6]);
        assert_eq!(resample_indices(3, 1.0 / 30.0, 60.0), vec![0, 1, 2]);
        assert_eq!(resample_indices(9, 1.0 / 120.0, 30.0), vec![0, 4, 8]);
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        let p = DtwParams {
            band: 1.5,
            ..DtwParams::default()
        };
        assert_eq!(Dtw::new("dtw", &p).unwrap_err(), DtwError::Band(1.5));
        let p = DtwParams {
            resample_hz: Some(0.0),
            ..DtwParams::default()
        };
        assert!(Dtw::new("dtw", &p).is_err());
        let p = DtwParams {
            features: FeatureParams::paper(),
            ..DtwParams::default()
        };
        assert_eq!(Dtw::new("dtw", &p).unwrap_err(), DtwError::Degrees);
    }
}
