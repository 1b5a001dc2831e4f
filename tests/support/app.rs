//! The real application in this process, on port 0 with a fresh data
//! folder, and the requests tests send it.

use std::path::PathBuf;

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
    spawn_app_configured(|_| {}).await
}

/// A fresh server on a fresh data folder, its configuration changed by
/// `configure` first: `spawn_app_configured(|c| c.max_body_bytes = 4096)`.
pub async fn spawn_app_configured(configure: impl FnOnce(&mut Config)) -> TestApp {
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut config = Config::for_data_dir(tmp.path().join("data"));
    configure(&mut config);
    let mut app = spawn_app_with(config).await;
    app._tmp = Some(tmp);
    app
}

/// A server with the given configuration (its data folder is kept).
pub async fn spawn_app_with(config: Config) -> TestApp {
    let data_dir = config.data_dir.clone();
    // A server stopped in this process a moment ago may not have let go of
    // the folder yet: sled closes it from its own background thread after
    // the last handle is dropped. A new process (a real restart) never
    // meets this; a test restarting in place waits for it.
    let started = std::time::Instant::now();
    let app = loop {
        match Application::build(config.clone()).await {
            Err(e)
                if e.to_string().contains("could not acquire lock")
                    && started.elapsed() < std::time::Duration::from_secs(10) =>
            {
                tokio::time::sleep(std::time::Duration::from_millis(20)).await;
            }
            other => break other.expect("application starts"),
        }
    };
    let base = format!("http://{}", app.local_addr());
    let indexer = app.indexer();
    let (tx, rx) = oneshot::channel::<()>();
    let handle = tokio::spawn(app.run_until(async move {
        let _ = rx.await;
    }));
    TestApp {
        base,
        indexer,
        client: reqwest::Client::new(),
        data_dir,
        _tmp: None,
        shutdown: Some(tx),
        handle: Some(handle),
    }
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

    /// Creates the collection with default settings and checks the 201.
    pub async fn create_collection(&self, name: &str) {
        let r = self
            .client
            .put(self.url(&format!("/collections/{name}")))
            .send()
            .await
            .expect("request sent");
        assert_eq!(r.status().as_u16(), 201, "creating collection {name}");
    }

    /// A collection on the paper preset, whose skeleton-bound features
    /// take clips of one skeleton of any shape (the default preset's
    /// canonical body refuses a skeleton that is not a human body, as the
    /// tiny test files are).
    pub async fn create_paper_collection(&self, name: &str) {
        let r = self
            .client
            .put(self.url(&format!("/collections/{name}")))
            .body(r#"{"preset": "paper"}"#)
            .send()
            .await
            .expect("request sent");
        assert_eq!(r.status().as_u16(), 201, "creating collection {name}");
    }

    pub async fn upload_raw(
        &self,
        collection: &str,
        name: &str,
        bytes: Vec<u8>,
    ) -> reqwest::Response {
        self.client
            .post(self.url(&format!("/collections/{collection}/clips?name={name}")))
            .header("content-type", "application/octet-stream")
            .body(bytes)
            .send()
            .await
            .expect("request sent")
    }

    pub async fn upload_multipart(
        &self,
        collection: &str,
        files: &[(&str, Vec<u8>)],
    ) -> reqwest::Response {
        let mut form = reqwest::multipart::Form::new();
        for (name, bytes) in files {
            form = form.part(
                "file",
                reqwest::multipart::Part::bytes(bytes.clone()).file_name(name.to_string()),
            );
        }
        self.client
            .post(self.url(&format!("/collections/{collection}/clips")))
            .multipart(form)
            .send()
            .await
            .expect("request sent")
    }

    pub async fn get_json(&self, path: &str) -> (u16, serde_json::Value) {
        let r = self
            .client
            .get(self.url(path))
            .send()
            .await
            .expect("request sent");
        let status = r.status().as_u16();
        (status, r.json().await.expect("JSON body"))
    }

    pub async fn clip_total(&self, collection: &str) -> u64 {
        let (status, body) = self
            .get_json(&format!("/collections/{collection}/clips"))
            .await;
        if status == 404 {
            return 0;
        }
        body["total"].as_u64().expect("total")
    }
}

/// Asserts the API's error shape and answers the `error` object.
pub async fn expect_error(resp: reqwest::Response, status: u16, code: &str) -> serde_json::Value {
    assert_eq!(resp.status().as_u16(), status, "status");
    let ct = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    assert!(
        ct.starts_with("application/json"),
        "error content type {ct}"
    );
    let body: serde_json::Value = resp.json().await.expect("JSON error body");
    assert_eq!(body["error"]["code"], code, "error body {body}");
    assert!(
        body["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty()),
        "message in {body}"
    );
    body["error"].clone()
}
