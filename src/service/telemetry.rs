//! The outermost middleware: a request id for every request, one log line
//! per request, and the request figures of `/metrics`.
//!
//! The id comes from the client's `x-request-id` when it is sane (1 to 128
//! visible ASCII characters, so it cannot break a log line or a header) and
//! is generated otherwise; every response carries it back, errors included.
//! Events logged while the request runs sit in a `request` span holding it.
//! `log_subscriber` is the process's log output, text or JSON lines.

use std::sync::Arc;
use std::time::Instant;

use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderName, HeaderValue};
use axum::middleware::Next;
use axum::response::Response;
use tracing::Instrument;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;

use super::metrics::{Metrics, UNMATCHED};
use crate::config::LogFormat;

pub const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

pub const MAX_ID_LEN: usize = 128;
/// Paths are logged up to this many characters, control and invisible
/// characters escaped, so a path cannot forge a log line.
const MAX_LOGGED_PATH: usize = 256;

/// `RUST_LOG`, or the service's own info lines and tower-http's.
pub fn env_filter() -> EnvFilter {
    EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| EnvFilter::new("motiondb=info,tower_http=info"))
}

/// Log lines in `format` to `writer`; `main` installs it for the process,
/// tests capture it.
pub fn log_subscriber<W>(
    format: LogFormat,
    filter: EnvFilter,
    writer: W,
) -> Box<dyn tracing::Subscriber + Send + Sync>
where
    W: for<'w> MakeWriter<'w> + Send + Sync + 'static,
{
    // No colour codes: logs mostly end up in files, journald or docker.
    let fmt = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(false);
    match format {
        LogFormat::Text => Box::new(fmt.finish()),
        LogFormat::Json => Box::new(fmt.json().finish()),
    }
}

/// The client's id, if it is one we can log and send back unchanged.
pub fn incoming_id(value: Option<&HeaderValue>) -> Option<String> {
    let bytes = value?.as_bytes();
    let sane =
        !bytes.is_empty() && bytes.len() <= MAX_ID_LEN && bytes.iter().all(u8::is_ascii_graphic);
    sane.then(|| String::from_utf8_lossy(bytes).into_owned())
}

/// 128 random bits as 32 hex digits.
pub fn generate_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

pub async fn track(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let id = incoming_id(req.headers().get(&REQUEST_ID)).unwrap_or_else(generate_id);
    let method = req.method().clone();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|m| m.as_str().to_owned());
    let path: String = req.uri().path().chars().take(MAX_LOGGED_PATH).collect();

    let span = tracing::info_span!("request", request_id = %id);
    let mut resp = next.run(req).instrument(span).await;

    let seconds = started.elapsed().as_secs_f64();
    let status = resp.status().as_u16();
    if let Ok(v) = HeaderValue::from_str(&id) {
        resp.headers_mut().insert(REQUEST_ID, v);
    }
    metrics.record(route.as_deref(), &method, status, seconds);
    tracing::info!(
        target: "motiondb::request",
        method = %method,
        route = route.as_deref().unwrap_or(UNMATCHED),
        path = %path.escape_debug(),
        status,
        latency_ms = seconds * 1000.0,
        request_id = %id,
        "request"
    );
    resp
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_sane_incoming_ids_are_kept() {
        let v = |s: &str| HeaderValue::from_str(s).unwrap();
        assert_eq!(
            incoming_id(Some(&v("abc-123_x.Y"))).as_deref(),
            Some("abc-123_x.Y")
        );
        assert_eq!(incoming_id(Some(&v(""))), None);
        assert_eq!(incoming_id(Some(&v("has space"))), None);
        assert_eq!(incoming_id(Some(&v(&"a".repeat(MAX_ID_LEN + 1)))), None);
        assert_eq!(
            incoming_id(Some(&HeaderValue::from_bytes(b"caf\xc3\xa9").unwrap())),
            None
        );
        assert_eq!(incoming_id(None), None);
        assert_eq!(generate_id().len(), 32);
    }
}
