//! What a retrieval method answers, and how that becomes one ranked list of
//! database clips. Ties are broken by a seeded random priority per clip,
//! never by database order: evaluation databases are stored in label order,
//! and breaking ties by position would put same-label clips first whenever
//! a method cannot tell them apart, inflating precision.

/// A method's answer to one query over a database of `n` clips.
#[derive(Debug, Clone, PartialEq)]
pub enum Ranking {
    /// One score per database clip, lower is better (a distance, or a
    /// negative log-likelihood). Equal scores are ties, broken by the
    /// harness's seeded priority. `+inf` ranks last; NaN is an error.
    Scores(Vec<f64>),
    /// Database indices, best first, each at most once. Clips left out are
    /// not retrieved: they count as misses at every depth. Use this only
    /// when the method's order is total; otherwise return `Scores`.
    Order(Vec<usize>),
}

/// Why a ranking cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RankingError {
    #[error("{got} scores for a database of {expected} clips")]
    ScoreCount { got: usize, expected: usize },
    #[error("score of database clip {index} is NaN")]
    NaN { index: usize },
    #[error("ranked index {index} is outside a database of {n} clips")]
    OutOfRange { index: usize, n: usize },
    #[error("database clip {index} is ranked twice")]
    Duplicate { index: usize },
}

impl Ranking {
    /// Database indices best first, ties broken by `priority` (one value
    /// per database clip, distinct; lower first).
    pub fn into_order(self, priority: &[u64]) -> Result<Vec<usize>, RankingError> {
        let n = priority.len();
        match self {
            Ranking::Scores(scores) => {
                if scores.len() != n {
                    return Err(RankingError::ScoreCount {
                        got: scores.len(),
                        expected: n,
                    });
                }
                if let Some(index) = scores.iter().position(|s| s.is_nan()) {
                    return Err(RankingError::NaN { index });
                }
                Ok(rank_by_score(&scores, priority))
            }
            Ranking::Order(order) => {
                let mut seen = vec![false; n];
                for &index in &order {
                    match seen.get_mut(index) {
                        None => return Err(RankingError::OutOfRange { index, n }),
                        Some(true) => return Err(RankingError::Duplicate { index }),
                        Some(s) => *s = true,
                    }
                }
                Ok(order)
            }
        }
    }
}

/// All indices of `scores` sorted by `(score, priority[index])`, lowest
/// first. `scores` and `priority` have the same length; NaN scores (which
/// [`Ranking::into_order`] rejects) sort last.
pub fn rank_by_score(scores: &[f64], priority: &[u64]) -> Vec<usize> {
    debug_assert_eq!(scores.len(), priority.len());
    let mut order: Vec<usize> = (0..scores.len().min(priority.len())).collect();
    order.sort_by(|&a, &b| {
        scores[a]
            .total_cmp(&scores[b])
            .then(priority[a].cmp(&priority[b]))
    });
    order
}

/// Per-clip scores from per-set scores (lower is better) for a method that
/// ranks motion sets: each clip takes the best score of the sets it belongs
/// to (`members[s]` are set `s`'s database indices); a clip in no set gets
/// `+inf`. Clips of one set tie, and the harness breaks those ties.
pub fn scores_from_sets(set_scores: &[f64], members: &[Vec<usize>], n_clips: usize) -> Vec<f64> {
    let mut out = vec![f64::INFINITY; n_clips];
    for (score, set) in set_scores.iter().zip(members) {
        for &c in set {
            if let Some(slot) = out.get_mut(c)
                && *score < *slot
            {
                *slot = *score;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_scores_are_ordered_by_priority_not_by_index() {
        let scores = [1.0, 0.5, 1.0, 1.0, f64::INFINITY];
        let priority = [30, 0, 10, 20, 5];
        assert_eq!(rank_by_score(&scores, &priority), vec![1, 2, 3, 0, 4]);
    }

    #[test]
    fn invalid_rankings_are_rejected() {
        let p = [0, 1, 2];
        assert_eq!(
            Ranking::Scores(vec![0.0, f64::NAN, 1.0]).into_order(&p),
            Err(RankingError::NaN { index: 1 })
        );
        assert!(matches!(
            Ranking::Scores(vec![0.0]).into_order(&p),
            Err(RankingError::ScoreCount { .. })
        ));
        assert_eq!(
            Ranking::Order(vec![2, 2]).into_order(&p),
            Err(RankingError::Duplicate { index: 2 })
        );
        assert!(matches!(
            Ranking::Order(vec![3]).into_order(&p),
            Err(RankingError::OutOfRange { .. })
        ));
        assert_eq!(Ranking::Order(vec![2, 0]).into_order(&p), Ok(vec![2, 0]));
    }

    #[test]
    fn a_clip_takes_the_best_score_of_its_sets() {
        let s = scores_from_sets(&[3.0, 1.0], &[vec![0, 1], vec![1, 2]], 4);
        assert_eq!(s, vec![3.0, 1.0, 1.0, f64::INFINITY]);
    }
}
