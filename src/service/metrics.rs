//! `GET /metrics` in the Prometheus text exposition format (0.0.4), encoded
//! by `prometheus-client`.
//!
//! Request figures are labelled by route template (axum's `MatchedPath`),
//! never by the raw path, and by a method from a fixed list, so a client
//! cannot grow the label set: unknown paths share the route `unmatched`,
//! unknown methods the method `OTHER`. Collection and build figures are read
//! from the store and the indexer at scrape time, by a collector that writes
//! them in the order it is given.

use std::fmt;

use axum::extract::State;
use axum::http::{Method, header};
use axum::response::IntoResponse;
use prometheus_client::collector::Collector;
use prometheus_client::encoding::{
    DescriptorEncoder, EncodeLabelSet, EncodeMetric, prometheus_text,
};
use prometheus_client::metrics::MetricType;
use prometheus_client::metrics::counter::{ConstCounter, Counter};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::{ConstGauge, Gauge};
use prometheus_client::metrics::histogram;
use prometheus_client::registry::Registry;

use super::AppState;
use super::error::{AppError, AppResult};
use super::indexer::{BuildTotals, State as IndexState};

/// The route label of requests that matched no route.
pub const UNMATCHED: &str = "unmatched";

/// Request latency bounds in seconds: from a cached read to a large upload.
pub const LATENCY_BOUNDS: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
];
/// Index build bounds in seconds: a few clips to many thousands.
pub const BUILD_BOUNDS: &[f64] = &[
    0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0,
];

/// A histogram with fixed bounds (`+Inf` is implicit). Clones share their
/// counts, as `prometheus-client`'s metrics do.
#[derive(Debug, Clone)]
pub struct Histogram(histogram::Histogram);

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Histogram {
        Histogram(histogram::Histogram::new(bounds.iter().copied()))
    }

    pub fn observe(&self, v: f64) {
        self.0.observe(v);
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram::new(BUILD_BOUNDS)
    }
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    route: String,
    method: &'static str,
    status: u16,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RouteLabels {
    route: String,
    method: &'static str,
}

fn latency_histogram() -> histogram::Histogram {
    histogram::Histogram::new(LATENCY_BOUNDS.iter().copied())
}

/// Request counters, shared by the telemetry middleware (which records)
/// and the `/metrics` handler (which renders).
pub struct Metrics {
    requests: Family<RequestLabels, Counter>,
    latency: Family<RouteLabels, histogram::Histogram, fn() -> histogram::Histogram>,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            requests: Family::default(),
            latency: Family::new_with_constructor(latency_histogram),
        }
    }
}

/// The method label: one of a fixed list.
fn method_label(m: &Method) -> &'static str {
    const KNOWN: &[&str] = &["GET", "HEAD", "PUT", "POST", "DELETE", "PATCH", "OPTIONS"];
    KNOWN
        .iter()
        .copied()
        .find(|k| *k == m.as_str())
        .unwrap_or("OTHER")
}

impl Metrics {
    pub fn record(&self, route: Option<&str>, method: &Method, status: u16, seconds: f64) {
        let route = route.unwrap_or(UNMATCHED).to_owned();
        let method = method_label(method);
        self.requests
            .get_or_create(&RequestLabels {
                route: route.clone(),
                method,
                status,
            })
            .inc();
        self.latency
            .get_or_create(&RouteLabels { route, method })
            .observe(seconds);
    }

    /// The request families (the registry adds the `.` ending each help).
    fn register(&self, registry: &mut Registry) {
        registry.register(
            "motiondb_http_requests",
            "HTTP requests answered, by route template, method and status",
            self.requests.clone(),
        );
        registry.register(
            "motiondb_http_request_duration_seconds",
            "Time from the request's arrival to its response headers, by route template and method",
            self.latency.clone(),
        );
    }
}

/// One collection's figures at scrape time.
#[derive(Debug)]
pub struct CollectionFigures {
    pub name: String,
    pub clips: u64,
    pub frames: u64,
    pub state: IndexState,
    /// The generation being served, if any.
    pub generation: Option<u64>,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct OutcomeLabel {
    outcome: &'static str,
}

/// The figures read at scrape time, written in the order they are given
/// (a `Family` would write its samples in hash order).
#[derive(Debug)]
struct ScrapeFigures {
    collections: Vec<CollectionFigures>,
    builds: BuildTotals,
}

impl ScrapeFigures {
    /// A gauge family with one sample per collection (none leaves the
    /// collection out).
    fn per_collection(
        &self,
        encoder: &mut DescriptorEncoder,
        name: &str,
        help: &str,
        value: impl Fn(&CollectionFigures) -> Option<u64>,
    ) -> fmt::Result {
        let mut family = encoder.encode_descriptor(name, help, None, MetricType::Gauge)?;
        for c in &self.collections {
            if let Some(v) = value(c) {
                let labels = [("collection", c.name.as_str())];
                ConstGauge::new(gauge_value(v)).encode(family.encode_family(&labels)?)?;
            }
        }
        Ok(())
    }
}

/// Gauges are `i64`; a count past `i64::MAX` is shown as that.
fn gauge_value(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

impl Collector for ScrapeFigures {
    fn encode(&self, mut encoder: DescriptorEncoder) -> fmt::Result {
        let count = u64::try_from(self.collections.len()).unwrap_or(u64::MAX);
        let family = encoder.encode_descriptor(
            "motiondb_collections",
            "Collections stored.",
            None,
            MetricType::Gauge,
        )?;
        ConstGauge::new(gauge_value(count)).encode(family)?;
        self.per_collection(
            &mut encoder,
            "motiondb_collection_clips",
            "Clips stored per collection.",
            |c| Some(c.clips),
        )?;
        self.per_collection(
            &mut encoder,
            "motiondb_collection_frames",
            "Frames stored per collection.",
            |c| Some(c.frames),
        )?;
        self.per_collection(
            &mut encoder,
            "motiondb_index_generation",
            "The index generation each collection serves (absent while none is served).",
            |c| c.generation,
        )?;
        let mut family = encoder.encode_descriptor(
            "motiondb_index_state",
            "1 for each collection's current index state, 0 for the others.",
            None,
            MetricType::Gauge,
        )?;
        for c in &self.collections {
            for s in IndexState::ALL {
                let labels = [("collection", c.name.as_str()), ("state", s.as_str())];
                ConstGauge::new(i64::from(c.state == s)).encode(family.encode_family(&labels)?)?;
            }
        }

        let mut family = encoder.encode_descriptor(
            "motiondb_index_builds",
            "Index builds since the server started, by outcome.",
            None,
            MetricType::Counter,
        )?;
        for (outcome, n) in [
            ("succeeded", self.builds.succeeded),
            ("failed", self.builds.failed),
        ] {
            ConstCounter::new(n).encode(family.encode_family(&OutcomeLabel { outcome })?)?;
        }
        let family = encoder.encode_descriptor(
            "motiondb_index_build_duration_seconds",
            "Duration of successful index builds (pipeline and stored generation).",
            None,
            MetricType::Histogram,
        )?;
        self.builds.seconds.0.encode(family)
    }
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct VersionLabel {
    version: &'static str,
}

/// The whole exposition: pure, so the handler only gathers.
pub fn render(
    metrics: &Metrics,
    collections: Vec<CollectionFigures>,
    builds: BuildTotals,
) -> Result<String, fmt::Error> {
    let mut registry = Registry::default();
    let info = Family::<VersionLabel, Gauge>::default();
    info.get_or_create(&VersionLabel {
        version: env!("CARGO_PKG_VERSION"),
    })
    .set(1);
    registry.register(
        "motiondb_build_info",
        "The running version (always 1)",
        info,
    );
    metrics.register(&mut registry);
    registry.register_collector(Box::new(ScrapeFigures {
        collections,
        builds,
    }));
    let mut out = String::new();
    prometheus_text::encode(&mut out, &registry)?;
    Ok(out)
}

pub async fn metrics(State(state): State<AppState>) -> AppResult<impl IntoResponse> {
    let records = state.store.collections()?;
    let collections: Vec<CollectionFigures> = records
        .into_iter()
        .map(|r| CollectionFigures {
            state: state.indexer.status(&r.name).state,
            generation: state.indexer.current(&r.name).map(|s| s.generation),
            clips: r.clips,
            frames: r.frames,
            name: r.name.to_string(),
        })
        .collect();
    let text = render(&state.metrics, collections, state.indexer.build_totals())
        .map_err(|e| AppError::internal("encoding the metrics", e))?;
    Ok((
        [(header::CONTENT_TYPE, prometheus_text::CONTENT_TYPE)],
        text,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn render_requests(m: &Metrics) -> String {
        let mut registry = Registry::default();
        m.register(&mut registry);
        let mut out = String::new();
        prometheus_text::encode(&mut out, &registry).unwrap();
        out
    }

    #[test]
    fn a_histogram_renders_cumulative_buckets_ending_in_its_count() {
        let builds = BuildTotals {
            seconds: Histogram::new(&[0.1, 1.0]),
            ..BuildTotals::default()
        };
        for v in [0.05, 0.5, 0.7, 5.0] {
            builds.seconds.observe(v);
        }
        let text = render(&Metrics::default(), Vec::new(), builds).unwrap();
        let start = text
            .find("motiondb_index_build_duration_seconds_bucket")
            .unwrap();
        let lines: Vec<&str> = text[start..].lines().collect();
        assert_eq!(
            lines,
            [
                "motiondb_index_build_duration_seconds_bucket{le=\"0.1\"} 1",
                "motiondb_index_build_duration_seconds_bucket{le=\"1\"} 3",
                "motiondb_index_build_duration_seconds_bucket{le=\"+Inf\"} 4",
                "motiondb_index_build_duration_seconds_sum 6.25",
                "motiondb_index_build_duration_seconds_count 4",
            ]
        );
    }

    #[test]
    fn collection_gauges_have_one_header_then_their_lines_per_collection() {
        let figures = |name: &str, clips, state, generation| CollectionFigures {
            name: name.to_owned(),
            clips,
            frames: clips * 100,
            state,
            generation,
        };
        let collections = vec![
            figures("a\"b", 2, IndexState::Ready, Some(3)),
            figures("c", 0, IndexState::Empty, None),
        ];
        let text = render(&Metrics::default(), collections, BuildTotals::default()).unwrap();
        let start = text.find("# HELP motiondb_collection_clips").unwrap();
        let end = text.find("# HELP motiondb_index_builds_total").unwrap();
        let expected = r#"# HELP motiondb_collection_clips Clips stored per collection.
# TYPE motiondb_collection_clips gauge
motiondb_collection_clips{collection="a\"b"} 2
motiondb_collection_clips{collection="c"} 0
# HELP motiondb_collection_frames Frames stored per collection.
# TYPE motiondb_collection_frames gauge
motiondb_collection_frames{collection="a\"b"} 200
motiondb_collection_frames{collection="c"} 0
# HELP motiondb_index_generation The index generation each collection serves (absent while none is served).
# TYPE motiondb_index_generation gauge
motiondb_index_generation{collection="a\"b"} 3
# HELP motiondb_index_state 1 for each collection's current index state, 0 for the others.
# TYPE motiondb_index_state gauge
motiondb_index_state{collection="a\"b",state="empty"} 0
motiondb_index_state{collection="a\"b",state="queued"} 0
motiondb_index_state{collection="a\"b",state="building"} 0
motiondb_index_state{collection="a\"b",state="ready"} 1
motiondb_index_state{collection="a\"b",state="failed"} 0
motiondb_index_state{collection="c",state="empty"} 1
motiondb_index_state{collection="c",state="queued"} 0
motiondb_index_state{collection="c",state="building"} 0
motiondb_index_state{collection="c",state="ready"} 0
motiondb_index_state{collection="c",state="failed"} 0
"#;
        assert_eq!(&text[start..end], expected);
        assert!(text.starts_with("# HELP motiondb_build_info"), "{text}");
        assert!(
            text.contains("# TYPE motiondb_index_builds_total counter\nmotiondb_index_builds_total{outcome=\"succeeded\"} 0\nmotiondb_index_builds_total{outcome=\"failed\"} 0\n"),
            "{text}"
        );
    }

    #[test]
    fn requests_are_counted_by_route_method_and_status() {
        let m = Metrics::default();
        m.record(Some("/healthz"), &Method::GET, 200, 0.002);
        m.record(Some("/healthz"), &Method::GET, 200, 0.02);
        let out = render_requests(&m);
        assert!(out.contains("# HELP motiondb_http_requests_total HTTP requests answered, by route template, method and status.\n# TYPE motiondb_http_requests_total counter\n"), "{out}");
        assert!(
            out.contains(
                "motiondb_http_requests_total{route=\"/healthz\",method=\"GET\",status=\"200\"} 2"
            ),
            "{out}"
        );
        assert!(out.contains("motiondb_http_request_duration_seconds_bucket{route=\"/healthz\",method=\"GET\",le=\"0.0025\"} 1"), "{out}");
        assert!(
            out.contains(
                "motiondb_http_request_duration_seconds_count{route=\"/healthz\",method=\"GET\"} 2"
            ),
            "{out}"
        );
    }

    #[test]
    fn unknown_methods_share_one_label() {
        let m = Metrics::default();
        m.record(None, &Method::from_bytes(b"BREW").unwrap(), 404, 0.001);
        m.record(None, &Method::from_bytes(b"STEEP").unwrap(), 404, 0.001);
        let out = render_requests(&m);
        assert!(out.contains("motiondb_http_requests_total{route=\"unmatched\",method=\"OTHER\",status=\"404\"} 2"), "{out}");
    }
}
