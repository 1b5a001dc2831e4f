//! The baselines that turn every clip into something of their own once
//! (a descriptor, a resampled sequence) and rank a query by its distance
//! to each database clip's.

use rayon::prelude::*;

use super::{MethodError, Ranking, RetrievalIndex};
use crate::core::bvh::Clip;

pub(super) trait PerClip: Clone + Send + Sync + 'static {
    type Repr: Send + Sync + 'static;
    type Error: std::error::Error + Send + Sync + 'static;
    /// Whether one distance costs enough to spread a query's over threads
    /// (queries already run in parallel).
    const COSTLY_DISTANCE: bool;

    fn represent(&self, clip: &Clip) -> Result<Self::Repr, Self::Error>;
    fn distance(&self, query: &Self::Repr, other: &Self::Repr) -> f64;
}

struct PerClipIndex<M: PerClip> {
    method: M,
    database: Vec<M::Repr>,
}

/// `Retriever::build` of a [`PerClip`] method.
pub(super) fn build<M: PerClip>(
    method: &M,
    database: &[&Clip],
) -> Result<Box<dyn RetrievalIndex>, MethodError> {
    let database = database
        .par_iter()
        .map(|c| method.represent(c))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Box::new(PerClipIndex {
        method: method.clone(),
        database,
    }))
}

impl<M: PerClip> RetrievalIndex for PerClipIndex<M> {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let q = self.method.represent(query)?;
        let score = |d: &M::Repr| self.method.distance(&q, d);
        Ok(Ranking::Scores(if M::COSTLY_DISTANCE {
            self.database.par_iter().map(score).collect()
        } else {
            self.database.iter().map(score).collect()
        }))
    }
}
