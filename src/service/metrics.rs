//! `GET /metrics` in the Prometheus text exposition format (0.0.4),
//! written by hand: a few counters and histograms need no crate.
//!
//! Request figures are labelled by route template (axum's `MatchedPath`),
//! never by the raw path, and by a method from a fixed list, so a client
//! cannot grow the label set: unknown paths share the route `unmatched`,
//! unknown methods the method `OTHER`. Collection figures are read from the
//! store and the indexer at scrape time.

use std::collections::{BTreeMap, HashMap};
use std::fmt::Write;
use std::sync::Mutex;

use axum::extract::State;
use axum::http::{Method, header};
use axum::response::IntoResponse;

use super::AppState;
use super::error::AppResult;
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

/// A Prometheus histogram: per-bucket counts (not yet cumulative), sum, count.
#[derive(Debug, Clone)]
pub struct Histogram {
    bounds: &'static [f64],
    counts: Vec<u64>,
    sum: f64,
    count: u64,
}

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Histogram {
        Histogram {
            bounds,
            counts: vec![0; bounds.len()],
            sum: 0.0,
            count: 0,
        }
    }

    pub fn observe(&mut self, v: f64) {
        if let Some(i) = self.bounds.iter().position(|&b| v <= b) {
            self.counts[i] += 1;
        }
        self.sum += v;
        self.count += 1;
    }

    /// `name_bucket`, `name_sum` and `name_count` lines; `labels` is empty or
    /// ends in a comma.
    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let mut cumulative = 0;
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            cumulative += c;
            let _ = writeln!(out, "{name}_bucket{{{labels}le=\"{b}\"}} {cumulative}");
        }
        let _ = writeln!(out, "{name}_bucket{{{labels}le=\"+Inf\"}} {}", self.count);
        let bare = labels.trim_end_matches(',');
        let _ = writeln!(out, "{name}_sum{{{bare}}} {}", self.sum);
        let _ = writeln!(out, "{name}_count{{{bare}}} {}", self.count);
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram::new(BUILD_BOUNDS)
    }
}

struct RouteStats {
    by_status: BTreeMap<u16, u64>,
    latency: Histogram,
}

/// Request counters, shared by the telemetry middleware (which records)
/// and the `/metrics` handler (which renders).
#[derive(Default)]
pub struct Metrics {
    // route template -> method -> figures
    requests: Mutex<HashMap<String, BTreeMap<&'static str, RouteStats>>>,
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
        let route = route.unwrap_or(UNMATCHED);
        let mut map = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        if !map.contains_key(route) {
            map.insert(route.to_owned(), BTreeMap::new());
        }
        let Some(methods) = map.get_mut(route) else {
            return;
        };
        let stats = methods
            .entry(method_label(method))
            .or_insert_with(|| RouteStats {
                by_status: BTreeMap::new(),
                latency: Histogram::new(LATENCY_BOUNDS),
            });
        *stats.by_status.entry(status).or_insert(0) += 1;
        stats.latency.observe(seconds);
    }

    fn render_requests(&self, out: &mut String) {
        let map = self.requests.lock().unwrap_or_else(|e| e.into_inner());
        let mut routes: Vec<(&String, &BTreeMap<&'static str, RouteStats>)> = map.iter().collect();
        routes.sort_by(|a, b| a.0.cmp(b.0));
        family(
            out,
            "motiondb_http_requests_total",
            "counter",
            "HTTP requests answered, by route template, method and status.",
        );
        for (route, methods) in &routes {
            for (method, s) in methods.iter() {
                for (status, n) in &s.by_status {
                    let _ = writeln!(
                        out,
                        "motiondb_http_requests_total{{route=\"{}\",method=\"{method}\",status=\"{status}\"}} {n}",
                        escape(route)
                    );
                }
            }
        }
        family(
            out,
            "motiondb_http_request_duration_seconds",
            "histogram",
            "Time from the request's arrival to its response headers, by route template and method.",
        );
        for (route, methods) in &routes {
            for (method, s) in methods.iter() {
                s.latency.render(
                    out,
                    "motiondb_http_request_duration_seconds",
                    &format!("route=\"{}\",method=\"{method}\",", escape(route)),
                );
            }
        }
    }
}

/// One collection's figures at scrape time.
pub struct CollectionFigures {
    pub name: String,
    pub clips: u64,
    pub frames: u64,
    pub state: IndexState,
    /// The generation being served, if any.
    pub generation: Option<u64>,
}

const STATES: &[(IndexState, &str)] = &[
    (IndexState::Empty, "empty"),
    (IndexState::Queued, "queued"),
    (IndexState::Building, "building"),
    (IndexState::Ready, "ready"),
    (IndexState::Failed, "failed"),
];

fn family(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A gauge family with samples per collection: `samples` answers a
/// collection's samples, each an optional second label (name, value) after
/// `collection` and its value; none leaves the collection out.
fn per_collection<I>(
    out: &mut String,
    collections: &[CollectionFigures],
    name: &str,
    help: &str,
    samples: impl Fn(&CollectionFigures) -> I,
) where
    I: IntoIterator<Item = (Option<(&'static str, &'static str)>, u64)>,
{
    family(out, name, "gauge", help);
    for c in collections {
        for (label, value) in samples(c) {
            let extra = label.map_or(String::new(), |(k, v)| format!(",{k}=\"{v}\""));
            let _ = writeln!(
                out,
                "{name}{{collection=\"{}\"{extra}}} {value}",
                escape(&c.name)
            );
        }
    }
}

/// A label value as the format wants it: `\`, `"` and newlines escaped.
fn escape(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The whole exposition: pure, so the handler only gathers.
pub fn render(
    metrics: &Metrics,
    collections: &[CollectionFigures],
    builds: &BuildTotals,
) -> String {
    let mut out = String::new();
    family(
        &mut out,
        "motiondb_build_info",
        "gauge",
        "The running version (always 1).",
    );
    let _ = writeln!(
        out,
        "motiondb_build_info{{version=\"{}\"}} 1",
        env!("CARGO_PKG_VERSION")
    );
    metrics.render_requests(&mut out);

    family(
        &mut out,
        "motiondb_collections",
        "gauge",
        "Collections stored.",
    );
    let _ = writeln!(out, "motiondb_collections {}", collections.len());
    per_collection(
        &mut out,
        collections,
        "motiondb_collection_clips",
        "Clips stored per collection.",
        |c| [(None, c.clips)],
    );
    per_collection(
        &mut out,
        collections,
        "motiondb_collection_frames",
        "Frames stored per collection.",
        |c| [(None, c.frames)],
    );
    per_collection(
        &mut out,
        collections,
        "motiondb_index_generation",
        "The index generation each collection serves (absent while none is served).",
        |c| c.generation.map(|g| (None, g)),
    );
    per_collection(
        &mut out,
        collections,
        "motiondb_index_state",
        "1 for each collection's current index state, 0 for the others.",
        |c| {
            let current = c.state;
            STATES
                .iter()
                .map(move |(s, label)| (Some(("state", *label)), u64::from(current == *s)))
        },
    );

    family(
        &mut out,
        "motiondb_index_builds_total",
        "counter",
        "Index builds since the server started, by outcome.",
    );
    let _ = writeln!(
        out,
        "motiondb_index_builds_total{{outcome=\"succeeded\"}} {}",
        builds.succeeded
    );
    let _ = writeln!(
        out,
        "motiondb_index_builds_total{{outcome=\"failed\"}} {}",
        builds.failed
    );
    family(
        &mut out,
        "motiondb_index_build_duration_seconds",
        "histogram",
        "Duration of successful index builds (pipeline and stored generation).",
    );
    builds
        .seconds
        .render(&mut out, "motiondb_index_build_duration_seconds", "");
    out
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
            name: r.name,
        })
        .collect();
    let text = render(&state.metrics, &collections, &state.indexer.build_totals());
    Ok((
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        text,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_histogram_renders_cumulative_buckets_ending_in_its_count() {
        let mut h = Histogram::new(&[0.1, 1.0]);
        for v in [0.05, 0.5, 0.7, 5.0] {
            h.observe(v);
        }
        let mut out = String::new();
        h.render(&mut out, "x", "a=\"b\",");
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines[0], "x_bucket{a=\"b\",le=\"0.1\"} 1");
        assert_eq!(lines[1], "x_bucket{a=\"b\",le=\"1\"} 3");
        assert_eq!(lines[2], "x_bucket{a=\"b\",le=\"+Inf\"} 4");
        assert_eq!(lines[3], "x_sum{a=\"b\"} 6.25");
        assert_eq!(lines[4], "x_count{a=\"b\"} 4");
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
        let collections = [
            figures("a\"b", 2, IndexState::Ready, Some(3)),
            figures("c", 0, IndexState::Empty, None),
        ];
        let text = render(&Metrics::default(), &collections, &BuildTotals::default());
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
    }

    #[test]
    fn unknown_methods_share_one_label() {
        let m = Metrics::default();
        m.record(None, &Method::from_bytes(b"BREW").unwrap(), 404, 0.001);
        m.record(None, &Method::from_bytes(b"STEEP").unwrap(), 404, 0.001);
        let mut out = String::new();
        m.render_requests(&mut out);
        assert!(out.contains("motiondb_http_requests_total{route=\"unmatched\",method=\"OTHER\",status=\"404\"} 2"), "{out}");
    }
}
