//! Retrieval metrics over one ranked list, and their means over queries.
//! A list is given as relevance flags in rank order (`relevant[r]` for the
//! clip at rank `r + 1`); clips a method did not retrieve are simply absent.

use super::report::{CrossMetrics, RetrievalMetrics};

/// How deep average precision looks (`map` is AP@100).
pub const AP_DEPTH: usize = 100;

/// Precision at `k`: relevant clips among the first `k`, over `k` (a list
/// shorter than `k` counts its missing ranks as misses).
pub fn precision_at(relevant: &[bool], k: usize) -> f64 {
    if k == 0 {
        return 0.0;
    }
    let hits = relevant.iter().take(k).filter(|&&r| r).count();
    hits as f64 / k as f64
}

/// Average precision at `depth`: the sum of precision@r over the ranks `r
/// <= depth` that hold a relevant clip, over `min(depth, n_relevant)`, where
/// `n_relevant` counts every relevant clip in the database (retrieved or
/// not). `None` when the database holds no relevant clip.
pub fn average_precision(relevant: &[bool], depth: usize, n_relevant: usize) -> Option<f64> {
    let denom = depth.min(n_relevant);
    if denom == 0 {
        return None;
    }
    let mut hits = 0usize;
    let mut sum = 0.0;
    for (r, _) in relevant
        .iter()
        .take(depth)
        .enumerate()
        .filter(|(_, rel)| **rel)
    {
        hits += 1;
        sum += hits as f64 / (r + 1) as f64;
    }
    Some(sum / denom as f64)
}

/// Metrics of one held-out query.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryResult {
    /// The query's index in the dataset.
    pub query: usize,
    pub fold: usize,
    pub p1: f64,
    pub p5: f64,
    pub p10: f64,
    /// AP@100; `None` when no database clip shares the query's label.
    pub ap: Option<f64>,
    /// P@10 with relevance "same label and same fine label".
    pub p10_fine: Option<f64>,
    /// AP@100 with relevance "same label and same fine label"; `None`
    /// without fine labels or when no database clip shares the query's cell.
    pub ap_fine: Option<f64>,
    /// With the query's fine-label clips removed from the list.
    pub cross: Option<CrossResult>,
    /// Wall time of the method's `query`, milliseconds.
    pub ms: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct CrossResult {
    pub p1: f64,
    pub p10: f64,
    pub ap: Option<f64>,
}

/// The means over `results` (in their order, so serial and parallel runs
/// agree to the bit). `map` averages over the queries that have an AP.
pub fn summarise(results: &[QueryResult]) -> RetrievalMetrics {
    let mean = |v: &mut dyn Iterator<Item = f64>| {
        let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
        if n == 0 { 0.0 } else { sum / n as f64 }
    };
    let any = |v: &mut dyn Iterator<Item = f64>| {
        let items: Vec<f64> = v.collect();
        if items.is_empty() {
            None
        } else {
            Some(mean(&mut items.into_iter()))
        }
    };
    let cross: Vec<&CrossResult> = results.iter().filter_map(|r| r.cross.as_ref()).collect();
    RetrievalMetrics {
        p1: mean(&mut results.iter().map(|r| r.p1)),
        p5: mean(&mut results.iter().map(|r| r.p5)),
        p10: mean(&mut results.iter().map(|r| r.p10)),
        map: mean(&mut results.iter().filter_map(|r| r.ap)),
        p10_fine: any(&mut results.iter().filter_map(|r| r.p10_fine)),
        map_fine: any(&mut results.iter().filter_map(|r| r.ap_fine)),
        cross: (!cross.is_empty()).then(|| CrossMetrics {
            p1: mean(&mut cross.iter().map(|c| c.p1)),
            p10: mean(&mut cross.iter().map(|c| c.p10)),
            map: mean(&mut cross.iter().filter_map(|c| c.ap)),
        }),
    }
}

/// The median of `values` (mean of the middle two for an even count);
/// `None` for an empty slice.
pub fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some((v[n / 2 - 1] + v[n / 2]) / 2.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: bool = true;
    const F: bool = false;

    #[test]
    fn precision_at_k_counts_hits_in_the_first_k() {
        let rel = [T, F, T, T, F, F, F, F, F, T];
        assert_eq!(precision_at(&rel, 1), 1.0);
        assert_eq!(precision_at(&rel, 5), 0.6);
        assert_eq!(precision_at(&rel, 10), 0.4);
        // A list of 3 asked for 10 counts 7 misses.
        assert_eq!(precision_at(&[T, T, T], 10), 0.3);
    }

    #[test]
    fn average_precision_matches_a_hand_computation() {
        // Hits at ranks 1, 3, 4: (1/1 + 2/3 + 3/4) / R.
        let rel = [T, F, T, T, F];
        let sum = 1.0 + 2.0 / 3.0 + 3.0 / 4.0;
        assert!((average_precision(&rel, 100, 3).unwrap() - sum / 3.0).abs() < 1e-12);
        // Two relevant clips never retrieved still count in the denominator.
        assert!((average_precision(&rel, 100, 5).unwrap() - sum / 5.0).abs() < 1e-12);
        // Depth 3 sees only ranks 1..3, and divides by min(3, R).
        let d3 = (1.0 + 2.0 / 3.0) / 3.0;
        assert!((average_precision(&rel, 3, 5).unwrap() - d3).abs() < 1e-12);
        assert_eq!(average_precision(&rel, 100, 0), None);
        assert_eq!(average_precision(&[T, T], 100, 2), Some(1.0));
    }

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }
}
