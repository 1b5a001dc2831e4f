//! The re-ranking stage: every clip as a short sequence in a PCA space of
//! sequence features (positions and velocities, resampled), and DTW between
//! the query's sequence and a candidate's. Measured on the Bandai sample,
//! these features under DTW separate motions that differ in pace (walk and
//! run, raising and waving a hand) far better than joint angles do.

use rayon::prelude::*;

use super::IndexError;
use super::settings::{CheckedRerank, RerankSettings};
use crate::core::bvh::{Clip, Skeleton};
use crate::core::embed::{self, Embedding};
use crate::core::features::{CheckedFeatureParams, FeatureLayout};
use crate::core::matrix::Rows;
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
    /// A clip's re-ranking features at every frame.
    fn features_of(
        checked: &CheckedRerank,
        layout: &FeatureLayout,
        clip: &Clip,
    ) -> Result<Rows, IndexError> {
        checked
            .features
            .extract_with(layout, clip)
            .map_err(|source| IndexError::Features { clip: 0, source })
    }

    fn sequence_features(
        checked: &CheckedRerank,
        layout: &FeatureLayout,
        clip: &Clip,
        hz: f64,
    ) -> Result<Rows, IndexError> {
        Ok(super::every_nth_owned(
            Self::features_of(checked, layout, clip)?,
            super::frame_stride(clip.frame_time, Some(hz)),
        ))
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
        let (features, starts) =
            super::stack_rows(clips, layout.n_dims(), Some(settings.hz), &|_, c| {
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
        match full_rate {
            Some((params, layout, f))
                if *params == self.checked.features && *layout == self.layout =>
            {
                self.embed_full_rate(clip, f)
            }
            _ => self.embed_full_rate(clip, &self.full_rate(clip)?),
        }
    }

    /// A clip's re-ranking features at every frame.
    pub fn full_rate(&self, clip: &Clip) -> Result<Rows, IndexError> {
        Self::features_of(&self.checked, &self.layout, clip)
    }

    /// The query's sequence from its features at every frame
    /// ([`full_rate`](Self::full_rate)).
    pub fn embed_full_rate(&self, clip: &Clip, full_rate: &Rows) -> Result<Rows, IndexError> {
        let f = super::every_nth(
            full_rate,
            super::frame_stride(clip.frame_time, Some(self.hz)),
        );
        Ok(self.pca.embed(&f)?)
    }

    pub fn distance(&self, query: &Rows, clip: usize) -> f64 {
        let c = self
            .coords
            .view_rows(self.starts[clip], self.starts[clip + 1]);
        seqdist::distance(query, c, &self.checked.distance)
    }

    pub fn distances(&self, query: &Rows, clips: &[usize]) -> Vec<f64> {
        clips
            .par_iter()
            .with_min_len(4)
            .map(|&c| self.distance(query, c))
            .collect()
    }
}
