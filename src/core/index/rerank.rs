//! The re-ranking stage: every clip as a short sequence in a PCA space of
//! sequence features (positions and velocities, resampled), and DTW between
//! the query's sequence and a candidate's. Measured on the Bandai sample,
//! these features under DTW separate motions that differ in pace (walk and
//! run, raising and waving a hand) far better than joint angles do.
//! Velocities are one-sided at a cut, where a clip's pose jumps once (two
//! recordings spliced end to end), as at a clip's ends: a difference
//! across a cut is no motion, and its spike kept segment hits off the
//! first and last frames of a spliced piece.

use std::borrow::Cow;

use rayon::prelude::*;

use super::IndexError;
use super::settings::{CheckedRerank, RerankSettings};
use crate::core::bvh::{Clip, Skeleton};
use crate::core::embed::{self, Embedding};
use crate::core::features::{CheckedFeatureParams, FeatureLayout};
use crate::core::matrix::{Rows, sq_dist};
use crate::core::seqdist;

pub struct Rerank {
    pub checked: CheckedRerank,
    pub layout: FeatureLayout,
    pub pca: Embedding,
    /// `(n_rows, dims)` every clip's resampled sequence, clip after clip.
    pub coords: Rows,
    pub starts: Vec<usize>,
    pub hz: f64,
    pub candidates: usize,
}

impl Rerank {
    fn sequence_features(
        checked: &CheckedRerank,
        layout: &FeatureLayout,
        clip: &Clip,
        hz: f64,
    ) -> Result<Rows, IndexError> {
        let f = checked
            .features
            .extract_with(layout, clip)
            .map_err(|source| IndexError::Features { clip: 0, source })?;
        let f = Self::across_cuts(checked, layout, clip, Cow::Owned(f))?;
        Ok(super::every_nth_owned(
            f,
            super::frame_stride(clip.frame_time, Some(hz)),
        ))
    }

    /// `features` (every frame of `clip`) re-read with each side of every
    /// cut (`cuts`) as a clip of its own, so that no velocity is a
    /// difference across a cut: one-sided there, as at a clip's ends.
    /// `features` itself when the clip has no cut.
    fn across_cuts(
        checked: &CheckedRerank,
        layout: &FeatureLayout,
        clip: &Clip,
        features: Cow<'_, Rows>,
    ) -> Result<Rows, IndexError> {
        let positions = layout.angle_dims()..layout.angle_dims() + layout.position_dims();
        let found = cuts(&features, positions);
        if found.is_empty() {
            return Ok(features.into_owned());
        }
        let mut all =
            Rows::with_cols(features.cols()).map_err(|e| IndexError::Query(e.to_string()))?;
        let mut from = 0;
        for to in found.into_iter().chain([clip.frames]) {
            let part = checked
                .features
                .extract_with(layout, &clip.range(from, to))
                .map_err(|source| IndexError::Features { clip: 0, source })?;
            for row in part.iter() {
                all.push_row(row);
            }
            from = to;
        }
        Ok(all)
    }

    pub fn build(
        clips: &[&Clip],
        settings: &RerankSettings,
        checked: &CheckedRerank,
    ) -> Result<Rerank, IndexError> {
        let layout = checked
            .features
            .layout(&clips[0].skeleton)
            .map_err(|source| IndexError::Features { clip: 0, source })?;
        let (features, starts) = super::stack_rows(clips, layout.n_dims(), &|_, c| {
            Self::sequence_features(checked, &layout, c, settings.hz)
        })?;
        let fitted = embed::fit(&features, &checked.pca)?;
        Ok(Rerank {
            checked: checked.clone(),
            layout,
            pca: fitted.embedding,
            coords: fitted.coords,
            starts,
            hz: settings.hz,
            candidates: settings.candidates,
        })
    }

    pub fn from_parts(
        skeleton: &Skeleton,
        settings: &RerankSettings,
        checked: &CheckedRerank,
        pca: Embedding,
        coords: Rows,
        starts: Vec<usize>,
    ) -> Result<Rerank, IndexError> {
        let layout = checked
            .features
            .layout(skeleton)
            .map_err(|e| IndexError::Corrupt(e.to_string()))?;
        if starts.windows(2).any(|w| w[0] > w[1])
            || starts.last() != Some(&coords.rows())
            || pca.dims() != coords.cols()
        {
            return Err(IndexError::Corrupt("re-ranking sections disagree".into()));
        }
        Ok(Rerank {
            checked: checked.clone(),
            layout,
            pca,
            coords,
            starts,
            hz: settings.hz,
            candidates: settings.candidates,
        })
    }

    /// The query's sequence in the re-ranking space. `full_rate` are the
    /// clip's features at every frame when the caller extracted them with
    /// the same options and layout (the default preset does): they are then
    /// not extracted twice.
    pub fn embed_query(
        &self,
        clip: &Clip,
        full_rate: Option<(&CheckedFeatureParams, &FeatureLayout, &Rows)>,
    ) -> Result<Rows, IndexError> {
        let f = match full_rate {
            Some((params, layout, f))
                if *params == self.checked.features && *layout == self.layout =>
            {
                let f = Self::across_cuts(&self.checked, &self.layout, clip, Cow::Borrowed(f))?;
                Cow::Owned(super::every_nth_owned(
                    f,
                    super::frame_stride(clip.frame_time, Some(self.hz)),
                ))
            }
            _ => Cow::Owned(Self::sequence_features(
                &self.checked,
                &self.layout,
                clip,
                self.hz,
            )?),
        };
        Ok(self.pca.embed(&f)?)
    }

    pub fn distance(&self, query: &Rows, clip: usize) -> f64 {
        let c = self
            .coords
            .slice_rows(self.starts[clip], self.starts[clip + 1]);
        seqdist::distance(query, &c, &self.checked.distance)
    }

    pub fn distances(&self, query: &Rows, clips: &[usize]) -> Vec<f64> {
        clips
            .par_iter()
            .with_min_len(4)
            .map(|&c| self.distance(query, c))
            .collect()
    }
}

/// A frame whose pose is this many times farther from the previous
/// frame's than the steps just before and after it (and the clip's mean
/// step) begins a new piece: see [`cuts`].
const CUT_RATIO: f64 = 6.0;

/// The frames `t` of `features` (`(n_frames, dims)`, every frame) where a
/// new piece of motion begins: the step from frame `t - 1` to `t` in the
/// columns `cols` (the joint positions) is more than `CUT_RATIO` times
/// the steps before and after it and the clip's mean step, as where two
/// recordings were spliced end to end (the pose jumps once). A body does
/// not move that much faster for one frame; a one-frame glitch jumps out
/// and back, two large steps in a row, and is no cut.
fn cuts(features: &Rows, cols: std::ops::Range<usize>) -> Vec<usize> {
    let n = features.rows();
    if n < 3 || cols.is_empty() || cols.end > features.cols() {
        return Vec::new();
    }
    let step: Vec<f64> = (1..n)
        .map(|t| {
            sq_dist(
                &features.row(t)[cols.clone()],
                &features.row(t - 1)[cols.clone()],
            )
            .sqrt()
        })
        .collect();
    let mean = step.iter().sum::<f64>() / step.len() as f64;
    (0..step.len())
        .filter(|&k| {
            let before = if k > 0 { step[k - 1] } else { 0.0 };
            let after = step.get(k + 1).copied().unwrap_or(0.0);
            step[k] > CUT_RATIO * before.max(after).max(mean)
        })
        .map(|k| k + 1)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One column moving by `steps[t - 1]` from frame `t - 1` to `t`.
    fn track(steps: &[f64]) -> Rows {
        let mut at = 0.0;
        let mut v = vec![at];
        for s in steps {
            at += s;
            v.push(at);
        }
        Rows::new(v, 1).unwrap()
    }

    #[test]
    fn a_pose_that_jumps_once_is_a_cut() {
        let mut steps = vec![1.0; 20];
        steps[9] = 30.0;
        // Frames 0..=9 before the jump, 10.. after it.
        assert_eq!(cuts(&track(&steps), 0..1), vec![10]);
    }

    #[test]
    fn smooth_motion_and_a_one_frame_glitch_are_not_cuts() {
        let smooth: Vec<f64> = (0..40).map(|t| 1.0 + (t as f64 / 5.0).sin()).collect();
        assert!(cuts(&track(&smooth), 0..1).is_empty());
        let mut glitch = vec![1.0; 20];
        glitch[9] = 30.0;
        glitch[10] = -30.0;
        assert!(cuts(&track(&glitch), 0..1).is_empty());
        // Still, then a start: the step is large against the still frames
        // but not against the clip's mean step.
        let mut start = vec![0.0; 10];
        start.extend(vec![2.0; 10]);
        assert!(cuts(&track(&start), 0..1).is_empty());
    }

    #[test]
    fn no_columns_no_cuts() {
        let mut steps = vec![1.0; 10];
        steps[4] = 50.0;
        assert!(cuts(&track(&steps), 0..0).is_empty());
    }
}
