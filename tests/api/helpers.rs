//! Starts the real application on port 0 and talks to it over HTTP.

use std::path::{Path, PathBuf};

use motiondb::config::Config;
use motiondb::service::Application;
use tokio::sync::oneshot;

pub struct TestApp {
    pub base: String,
    pub indexer: std::sync::Arc<motiondb::service::indexer::Indexer>,
    pub client: reqwest::Client,
    pub data_dir: PathBuf,
    // Held so the folder lives as long as the app (None when the caller owns it).
    _tmp: Option<tempfile::TempDir>,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

/// A fresh server on a fresh data folder.
pub async fn spawn_app() -> TestApp {
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path().join("data");
    let mut app = spawn_app_with(Config::for_data_dir(dir)).await;
    app._tmp = Some(tmp);
    app
}

/// A server with the given configuration (its data folder is kept).
pub async fn spawn_app_with(config: Config) -> TestApp {
    let data_dir = config.data_dir.clone();
    let app = Application::build(config).await.expect("application starts");
    let base = format!("http://{}", app.local_addr());
    let indexer = app.indexer();
    let (tx, rx) = oneshot::channel::<()>();
    let handle = tokio::spawn(app.run_until(async move {
        let _ = rx.await;
    }));
    TestApp { base, indexer, client: reqwest::Client::new(), data_dir, _tmp: None, shutdown: Some(tx), handle: Some(handle) }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{}", self.base, path)
    }

    /// Stops the server and waits until it has released the data folder;
    /// answers the temp folder (if this app owned one) so a restart can reuse it.
    pub async fn stop(mut self) -> (PathBuf, Option<tempfile::TempDir>) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(h) = self.handle.take() {
            h.await.expect("server task").expect("server ran");
        }
        (self.data_dir.clone(), self._tmp.take())
    }

    pub async fn upload_raw(&self, collection: &str, name: &str, bytes: Vec<u8>) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/collections/{collection}/clips?name={name}")))
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .expect("request sent")
    }

    pub async fn upload_multipart(&self, collection: &str, files: &[(&str, Vec<u8>)]) -> reqwest::Response {
        let mut form = reqwest::multipart::Form::new();
        for (name, bytes) in files {
            form = form.part("file", reqwest::multipart::Part::bytes(bytes.clone()).file_name(name.to_string()));
        }
        self.client
            .post(self.url(&format!("/collections/{collection}/clips")))
            .multipart(form)
            .send()
            .await
            .expect("request sent")
    }

    pub async fn get_json(&self, path: &str) -> (u16, serde_json::Value) {
        let r = self.client.get(self.url(path)).send().await.expect("request sent");
        let status = r.status().as_u16();
        (status, r.json().await.expect("JSON body"))
    }

    pub async fn clip_total(&self, collection: &str) -> u64 {
        let (status, body) = self.get_json(&format!("/collections/{collection}/clips")).await;
        if status == 404 {
            return 0;
        }
        body["total"].as_u64().expect("total")
    }
}

/// `../shared/data/{sub}` next to the project; fails loudly when missing.
pub fn shared_data(sub: &str) -> PathBuf {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data").join(sub);
    assert!(p.is_dir(), "test data folder {} is missing: these tests need ../shared/data next to the project", p.display());
    p
}

pub fn bandai(n: usize) -> Vec<(String, Vec<u8>)> {
    let mut names: Vec<PathBuf> = std::fs::read_dir(shared_data("bandai-sample"))
        .expect("read bandai-sample")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "bvh"))
        .collect();
    names.sort();
    names
        .into_iter()
        .take(n)
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).expect("read clip")))
        .collect()
}

pub fn corpus(name: &str) -> Vec<u8> {
    std::fs::read(shared_data("bvh-corpus").join(name)).expect("read corpus file")
}

/// Asserts the API's error shape and answers the `error` object.
pub async fn expect_error(resp: reqwest::Response, status: u16, code: &str) -> serde_json::Value {
    assert_eq!(resp.status().as_u16(), status, "status");
    let ct = resp.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or("").to_owned();
    assert!(ct.starts_with("application/json"), "error content type {ct}");
    let body: serde_json::Value = resp.json().await.expect("JSON error body");
    assert_eq!(body["error"]["code"], code, "error body {body}");
    assert!(body["error"]["message"].as_str().is_some_and(|m| !m.is_empty()), "message in {body}");
    body["error"].clone()
}

/// An answer read off a bare connection.
pub struct RawResponse {
    pub status: u16,
    /// Header names in lower case.
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl RawResponse {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }

    /// The body as JSON, or `Null` when it is not JSON.
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body).unwrap_or(serde_json::Value::Null)
    }
}

/// Sends one request over a bare TCP connection, byte for byte: HTTP
/// clients normalise paths (`%2E%2E` becomes `..` and is resolved), which
/// would hide what a hostile client can send. `Connection: close` and, for a body,
/// `Content-Length` are added (unless `headers` has one) and the answer is read.
pub async fn raw_request(app: &TestApp, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> RawResponse {
    use tokio::io::AsyncWriteExt;
    let addr = app.base.trim_start_matches("http://");
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let mut req = format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if !body.is_empty() && !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("content-length")) {
        req.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).await.expect("write head");
    s.write_all(body).await.expect("write body");
    read_response(&mut s).await
}

/// Reads a whole HTTP/1.1 answer up to the server's close.
pub async fn read_response(s: &mut tokio::net::TcpStream) -> RawResponse {
    use tokio::io::AsyncReadExt;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.expect("read");
    let split = buf.windows(4).position(|w| w == b"\r\n\r\n").expect("end of headers");
    let head = String::from_utf8_lossy(&buf[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status: u16 = lines.next().and_then(|l| l.split(' ').nth(1)).and_then(|c| c.parse().ok()).expect("status line");
    let headers: Vec<(String, String)> =
        lines.filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_owned())).collect();
    let mut body = buf[split + 4..].to_vec();
    if headers.iter().any(|(k, v)| k == "transfer-encoding" && v.contains("chunked")) {
        body = dechunk(&body);
    }
    RawResponse { status, headers, body }
}

fn dechunk(mut data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    while let Some(eol) = data.windows(2).position(|w| w == b"\r\n") {
        let size = usize::from_str_radix(String::from_utf8_lossy(&data[..eol]).split(';').next().unwrap_or("").trim(), 16).expect("chunk size");
        if size == 0 {
            break;
        }
        out.extend_from_slice(&data[eol + 2..eol + 2 + size]);
        data = &data[eol + 2 + size + 2..];
    }
    out
}
