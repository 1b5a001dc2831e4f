//! Request ids on every answer, and one log line per request.

use std::sync::{Arc, Mutex};

use motiondb::config::{Config, Cors, LogFormat};
use motiondb::service::telemetry::log_subscriber;
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::MakeWriter;

use crate::helpers::*;

fn request_id(r: &reqwest::Response) -> String {
    r.headers()
        .get("x-request-id")
        .and_then(|v| v.to_str().ok())
        .expect("x-request-id on the answer")
        .to_owned()
}

fn is_generated(id: &str) -> bool {
    id.len() == 32 && id.bytes().all(|b| b.is_ascii_hexdigit())
}

#[tokio::test]
async fn every_answer_carries_a_generated_request_id_or_the_clients_own() {
    let app = spawn_app().await;
    let a = request_id(&app.client.get(app.url("/healthz")).send().await.unwrap());
    let b = request_id(&app.client.get(app.url("/healthz")).send().await.unwrap());
    assert!(is_generated(&a) && is_generated(&b) && a != b, "{a} {b}");

    let r = app
        .client
        .get(app.url("/healthz"))
        .header("x-request-id", "client-chose-this.1")
        .send()
        .await
        .unwrap();
    assert_eq!(request_id(&r), "client-chose-this.1");

    // Ids that could break a log line or a header are replaced.
    for bad in ["has space", &"x".repeat(129), "tab\there"] {
        let r = app
            .client
            .get(app.url("/healthz"))
            .header("x-request-id", bad)
            .send()
            .await
            .unwrap();
        assert!(is_generated(&request_id(&r)), "{bad:?} was replaced");
    }
}

#[tokio::test]
async fn error_answers_carry_the_request_id_too() {
    let tmp = tempfile::tempdir().unwrap();
    let mut config = Config::for_data_dir(tmp.path().join("data"));
    config.max_body_bytes = 1024;
    config.cors = Cors::Any;
    let app = spawn_app_with(config).await;
    let requests = [
        (app.client.get(app.url("/nope")), 404),
        (app.client.get(app.url("/collections/nosuch")), 404),
        (app.client.get(app.url("/collections/ok/clips/xyz")), 400),
        (app.client.patch(app.url("/collections")), 405),
        (
            app.client
                .post(app.url("/collections/big/clips"))
                .body(vec![b'x'; 4096]),
            413,
        ),
        (
            app.client
                .post(app.url("/collections/ct/clips"))
                .header("content-type", "application/json")
                .body("{}"),
            415,
        ),
    ];
    for (i, (req, status)) in requests.into_iter().enumerate() {
        let id = format!("err-{i}");
        let r = req
            .header("x-request-id", &id)
            .header("origin", "http://example.test")
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), status);
        assert_eq!(request_id(&r), id);
        let exposed = r
            .headers()
            .get("access-control-expose-headers")
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_ascii_lowercase();
        assert!(
            exposed.contains("x-request-id"),
            "browsers may read the id: {exposed:?}"
        );
    }
}

/// Log output captured in memory.
#[derive(Clone, Default)]
struct Captured(Arc<Mutex<Vec<u8>>>);

impl std::io::Write for Captured {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<'a> MakeWriter<'a> for Captured {
    type Writer = Captured;
    fn make_writer(&'a self) -> Captured {
        self.clone()
    }
}

impl Captured {
    fn lines(&self) -> Vec<String> {
        String::from_utf8_lossy(&self.0.lock().unwrap())
            .lines()
            .map(str::to_owned)
            .collect()
    }
}

// The test runtime has one thread, which runs the server's tasks too, so a
// thread-local subscriber sees the server's log lines.
#[tokio::test]
async fn each_request_logs_one_line_with_method_route_status_latency_and_id() {
    let json = Captured::default();
    let guard = tracing::subscriber::set_default(log_subscriber(
        LogFormat::Json,
        EnvFilter::new("motiondb=info"),
        json.clone(),
    ));
    let app = spawn_app().await;
    let r = app
        .client
        .get(app.url("/collections/nosuch"))
        .header("x-request-id", "json-line-1")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 404);
    app.stop().await;
    drop(guard);
    let lines: Vec<serde_json::Value> = json
        .lines()
        .iter()
        .map(|l| {
            serde_json::from_str(l)
                .unwrap_or_else(|e| panic!("a log line that is not JSON ({e}): {l}"))
        })
        .collect();
    let mine: Vec<&serde_json::Value> = lines
        .iter()
        .filter(|l| l["fields"]["request_id"] == "json-line-1")
        .collect();
    assert_eq!(mine.len(), 1, "one line per request: {lines:?}");
    let f = &mine[0]["fields"];
    assert_eq!(
        (
            f["method"].as_str(),
            f["route"].as_str(),
            f["status"].as_u64()
        ),
        (Some("GET"), Some("/collections/{collection}"), Some(404)),
        "{f}"
    );
    assert_eq!(f["path"], "/collections/nosuch");
    assert!(f["latency_ms"].as_f64().is_some_and(|ms| ms >= 0.0), "{f}");
    assert_eq!(mine[0]["level"], "INFO");

    let text = Captured::default();
    let guard = tracing::subscriber::set_default(log_subscriber(
        LogFormat::Text,
        EnvFilter::new("motiondb=info"),
        text.clone(),
    ));
    let app = spawn_app().await;
    app.client
        .get(app.url("/nope"))
        .header("x-request-id", "text-line-1")
        .send()
        .await
        .unwrap();
    app.stop().await;
    drop(guard);
    let mine: Vec<String> = text
        .lines()
        .into_iter()
        .filter(|l| l.contains("request_id=text-line-1"))
        .collect();
    assert_eq!(mine.len(), 1, "{mine:?}");
    assert!(
        mine[0].contains("route=\"unmatched\"") || mine[0].contains("route=unmatched"),
        "{}",
        mine[0]
    );
    assert!(
        mine[0].contains("status=404") && mine[0].contains("method=GET"),
        "{}",
        mine[0]
    );
}
