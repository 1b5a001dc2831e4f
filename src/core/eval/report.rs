//! The evaluation report: exactly the JSON the `eval` command writes.
//!
//! ```json
//! {"retrieval": {"dtw": {"p1": 0.9, "p5": 0.9, "p10": 0.9, "map": 0.7,
//!                        "p10_fine": 0.5, "map_fine": 0.4,
//!                        "cross": {"p1": 0.9, "p10": 0.9, "map": 0.7}}},
//!  "recognition": {"le": {"1": 0.9, "2": 0.95}},
//!  "build_seconds": 1.2, "query_ms_median": 3.4}
//! ```
//! Methods appear only when run; `p10_fine`, `map_fine` and `cross` only when the
//! clips have fine labels; `build_seconds` (mean index build time per fold)
//! and `query_ms_median` only when the `default` method ran.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RetrievalMetrics {
    pub p1: f64,
    pub p5: f64,
    pub p10: f64,
    /// Mean AP@100.
    pub map: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p10_fine: Option<f64>,
    /// Mean AP@100 with relevance "same label and same fine label": the
    /// same-cell figure where P@10 fine is capped by small cells.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map_fine: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cross: Option<CrossMetrics>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CrossMetrics {
    pub p1: f64,
    pub p10: f64,
    pub map: f64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Method name -> metrics.
    pub retrieval: BTreeMap<String, RetrievalMetrics>,
    /// Classifier family (`le`, `pca`, `mds`) -> variant (`"3"` states) ->
    /// cross-validated recognition rate.
    pub recognition: BTreeMap<String, BTreeMap<String, f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub build_seconds: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub query_ms_median: Option<f64>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_report_serialises_to_the_documented_shape() {
        let m = RetrievalMetrics {
            p1: 1.0,
            p5: 0.5,
            p10: 0.25,
            map: 0.125,
            p10_fine: Some(0.5),
            map_fine: Some(0.375),
            cross: Some(CrossMetrics {
                p1: 1.0,
                p10: 0.5,
                map: 0.25,
            }),
        };
        let mut report = Report {
            build_seconds: Some(2.0),
            query_ms_median: Some(4.0),
            ..Report::default()
        };
        report.retrieval.insert("default".into(), m);
        report.recognition.insert(
            "le".into(),
            BTreeMap::from([("1".to_owned(), 0.75), ("3".to_owned(), 1.0)]),
        );
        let json = serde_json::to_value(&report).unwrap();
        let expected = serde_json::json!({
            "retrieval": {"default": {
                "p1": 1.0, "p5": 0.5, "p10": 0.25, "map": 0.125, "p10_fine": 0.5,
                "map_fine": 0.375, "cross": {"p1": 1.0, "p10": 0.5, "map": 0.25}
            }},
            "recognition": {"le": {"1": 0.75, "3": 1.0}},
            "build_seconds": 2.0,
            "query_ms_median": 4.0
        });
        assert_eq!(json, expected);
        let back: Report = serde_json::from_value(json).unwrap();
        assert_eq!(back, report);
    }
}
