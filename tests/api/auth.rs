//! API keys: which requests need which key, and the 401 and 403 answers.

use clap::Parser;
use motiondb::config::{Config, Cors, ServeArgs};
use motiondb::keys::{ApiKey, Keys};

use crate::helpers::*;

const WRITE: &str = "write-key-0123456789abcdef";
const READ: &str = "read-key-0123456789abcdef";

async fn spawn_with_keys(write: Option<&str>, read: Option<&str>) -> TestApp {
    spawn_app_configured(|c| {
        c.keys = Keys {
            write: write.map(|k| ApiKey::parse(k).unwrap()),
            read: read.map(|k| ApiKey::parse(k).unwrap()),
        };
        c.cors = Cors::Any;
    })
    .await
}

/// A human clip: a default collection refuses a skeleton that is not a
/// body (the tiny corpus files).
fn clip() -> Vec<u8> {
    bandai(1).remove(0).1
}

/// `(method, path, body)` of each kind of write.
fn writes(id: &str) -> Vec<(reqwest::Method, String, Vec<u8>)> {
    vec![
        (
            reqwest::Method::POST,
            "/collections/c/clips?name=b".into(),
            clip(),
        ),
        (
            reqwest::Method::PUT,
            "/collections/c".into(),
            br#"{"clusters": {"k": 20}}"#.to_vec(),
        ),
        (
            reqwest::Method::POST,
            "/collections/c/index/rebuild".into(),
            Vec::new(),
        ),
        (
            reqwest::Method::DELETE,
            format!("/collections/c/clips/{id}"),
            Vec::new(),
        ),
        (reqwest::Method::DELETE, "/collections/c".into(), Vec::new()),
    ]
}

fn reads(id: &str) -> Vec<(reqwest::Method, String)> {
    [
        "/collections",
        "/collections/c",
        "/collections/c/clips",
        &format!("/collections/c/clips/{id}"),
        &format!("/collections/c/clips/{id}/bvh"),
        "/collections/c/index",
    ]
    .iter()
    .map(|p| (reqwest::Method::GET, p.to_string()))
    .collect()
}

async fn send(
    app: &TestApp,
    method: reqwest::Method,
    path: &str,
    key: Option<&str>,
    body: Vec<u8>,
) -> reqwest::Response {
    let mut r = app
        .client
        .request(method, app.url(path))
        .header("content-type", "application/octet-stream")
        .body(body);
    if let Some(k) = key {
        r = r.bearer_auth(k);
    }
    r.send().await.unwrap()
}

async fn expect_401(resp: reqwest::Response, reason: &str) {
    let challenge = resp
        .headers()
        .get("www-authenticate")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    assert!(
        challenge.starts_with("Bearer "),
        "WWW-Authenticate: {challenge:?}"
    );
    let err = expect_error(resp, 401, "unauthorized").await;
    assert_eq!(err["reason"], reason, "{err}");
}

/// `method path` refused with 401 both without a key and with a wrong one.
async fn expect_401_without_a_valid_key(
    app: &TestApp,
    method: &reqwest::Method,
    path: &str,
    body: &[u8],
) {
    expect_401(
        send(app, method.clone(), path, None, body.to_vec()).await,
        "missing_key",
    )
    .await;
    expect_401(
        send(
            app,
            method.clone(),
            path,
            Some("wrong-key-0123456789abcdef"),
            body.to_vec(),
        )
        .await,
        "invalid_key",
    )
    .await;
}

/// Uploads one clip with `key` and answers its id.
async fn seed(app: &TestApp, key: Option<&str>) -> String {
    let r = send(
        app,
        reqwest::Method::POST,
        "/collections/c/clips?name=a",
        key,
        clip(),
    )
    .await;
    assert_eq!(r.status().as_u16(), 201);
    let body: serde_json::Value = r.json().await.unwrap();
    body["id"].as_str().unwrap().to_owned()
}

#[tokio::test]
async fn with_a_write_key_writes_need_it_and_reads_stay_open() {
    let app = spawn_with_keys(Some(WRITE), None).await;
    expect_401(
        send(
            &app,
            reqwest::Method::POST,
            "/collections/c/clips?name=a",
            None,
            clip(),
        )
        .await,
        "missing_key",
    )
    .await;
    let id = seed(&app, Some(WRITE)).await;

    for (method, path, body) in writes(&id) {
        expect_401_without_a_valid_key(&app, &method, &path, &body).await;
    }
    let (_, c) = app.get_json("/collections/c").await;
    assert_eq!(
        (c["clips"].as_u64(), c["settings"]["clusters"]["k"].as_u64()),
        (Some(1), Some(40)),
        "no refused write changed anything: {c}"
    );

    for (method, path) in reads(&id) {
        let r = send(&app, method, &path, None, Vec::new()).await;
        assert_eq!(
            r.status().as_u16(),
            200,
            "{path} is open without a read key"
        );
    }
    let r = send(
        &app,
        reqwest::Method::POST,
        "/collections/c/search",
        None,
        clip(),
    )
    .await;
    assert_eq!(
        r.status().as_u16(),
        409,
        "a search is a read: it reaches the index, which is not ready"
    );
    for (path, status) in [("/healthz", 200), ("/metrics", 200), ("/nope", 404)] {
        assert_eq!(
            send(&app, reqwest::Method::GET, path, None, Vec::new())
                .await
                .status()
                .as_u16(),
            status,
            "{path}"
        );
    }
    // A method a route does not serve is no write: 405, whatever the key.
    expect_error(
        send(
            &app,
            reqwest::Method::PATCH,
            "/collections/c",
            None,
            Vec::new(),
        )
        .await,
        405,
        "method_not_allowed",
    )
    .await;

    for (method, path, body) in writes(&id) {
        let r = send(&app, method, &path, Some(WRITE), body).await;
        assert!(
            r.status().is_success(),
            "{path} with the write key: {}",
            r.status()
        );
    }
}

#[tokio::test]
async fn a_malformed_authorization_header_answers_401() {
    let app = spawn_with_keys(Some(WRITE), None).await;
    let path = "/collections/c/clips?name=a";
    for value in [
        "Basic d3JpdGU6a2V5",
        "Bearer",
        "Bearer ",
        &format!("Token {WRITE}"),
        &format!("Bearer {WRITE} extra"),
        WRITE,
    ] {
        let r = app
            .client
            .post(app.url(path))
            .header("authorization", value)
            .body(clip())
            .send()
            .await
            .unwrap();
        expect_401(r, "malformed_authorization").await;
    }
    // Not even text.
    let r = raw_request(
        &app,
        "POST",
        path,
        &[("Authorization", "Bearer caf\u{e9}")],
        &clip(),
    )
    .await;
    assert_eq!(
        (r.status, r.json()["error"]["reason"].as_str()),
        (401, Some("malformed_authorization"))
    );
    assert!(
        r.header("www-authenticate")
            .is_some_and(|v| v.starts_with("Bearer "))
    );
    // The scheme is case-insensitive; surrounding spaces are no part of the key.
    let r = app
        .client
        .post(app.url(path))
        .header("authorization", format!("bearer  {WRITE} "))
        .body(clip())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
}

#[tokio::test]
async fn with_a_read_key_reads_need_either_key_and_the_read_key_cannot_write() {
    let app = spawn_with_keys(Some(WRITE), Some(READ)).await;
    let id = seed(&app, Some(WRITE)).await;

    for (method, path) in reads(&id) {
        expect_401_without_a_valid_key(&app, &method, &path, &[]).await;
        for key in [READ, WRITE] {
            let r = send(&app, method.clone(), &path, Some(key), Vec::new()).await;
            assert_eq!(r.status().as_u16(), 200, "{path} with a key");
        }
    }
    expect_401(
        send(
            &app,
            reqwest::Method::POST,
            "/collections/c/search",
            None,
            clip(),
        )
        .await,
        "missing_key",
    )
    .await;
    let r = send(
        &app,
        reqwest::Method::POST,
        "/collections/c/search",
        Some(READ),
        clip(),
    )
    .await;
    assert_eq!(r.status().as_u16(), 409, "the read key may search");

    for (method, path, body) in writes(&id) {
        let r = send(&app, method, &path, Some(READ), body).await;
        let err = expect_error(r, 403, "forbidden").await;
        assert_eq!(err["reason"], "read_only_key");
    }
    let c: serde_json::Value = send(
        &app,
        reqwest::Method::GET,
        "/collections/c",
        Some(READ),
        Vec::new(),
    )
    .await
    .json()
    .await
    .unwrap();
    assert_eq!(c["clips"], 1, "no refused write changed anything: {c}");

    expect_401(
        send(&app, reqwest::Method::GET, "/metrics", None, Vec::new()).await,
        "missing_key",
    )
    .await;
    assert_eq!(
        send(
            &app,
            reqwest::Method::GET,
            "/metrics",
            Some(READ),
            Vec::new()
        )
        .await
        .status()
        .as_u16(),
        200
    );
    assert_eq!(
        send(&app, reqwest::Method::GET, "/healthz", None, Vec::new())
            .await
            .status()
            .as_u16(),
        200,
        "probes need no key"
    );
    expect_error(
        send(&app, reqwest::Method::GET, "/nope", None, Vec::new()).await,
        404,
        "not_found",
    )
    .await;
}

#[tokio::test]
async fn a_cors_preflight_needs_no_key_and_may_send_one() {
    let app = spawn_with_keys(Some(WRITE), Some(READ)).await;
    let r = app
        .client
        .request(reqwest::Method::OPTIONS, app.url("/collections/c/clips"))
        .header("origin", "http://example.test")
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization, content-type",
        )
        .send()
        .await
        .unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    let allowed = r
        .headers()
        .get("access-control-allow-headers")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_ascii_lowercase();
    assert!(allowed.contains("authorization"), "{allowed}");
}

fn check(args: &[&str]) -> Result<Config, String> {
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }
    let mut argv = vec!["motiondb", "--data-dir", "unused"];
    argv.extend_from_slice(args);
    Cli::try_parse_from(argv)
        .map_err(|e| e.to_string())?
        .serve
        .check()
        .map_err(|e| e.to_string())
}

#[test]
fn keys_come_from_flags_variables_or_files_and_bad_combinations_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let file = tmp.path().join("key");
    std::fs::write(&file, format!("{WRITE}\n")).unwrap();
    let file = file.to_str().unwrap();

    let c = check(&["--api-key-file", file]).unwrap();
    assert!(
        c.keys
            .write
            .as_ref()
            .is_some_and(|k| k.matches(WRITE.as_bytes())),
        "the file's trailing newline is no part of the key"
    );
    assert!(c.keys.read.is_none());
    let c = check(&["--api-key", WRITE, "--read-key", READ]).unwrap();
    assert!(
        c.keys
            .read
            .as_ref()
            .is_some_and(|k| k.matches(READ.as_bytes()))
    );
    assert!(check(&[]).unwrap().keys.write.is_none(), "no key: open");
    assert!(!format!("{c:?}").contains(WRITE), "Debug never shows a key");

    let refused = [
        (vec!["--api-key", WRITE, "--api-key-file", file], "both set"),
        (vec!["--read-key", READ], "without MOTIONDB_API_KEY"),
        (vec!["--api-key", WRITE, "--read-key", WRITE], "equals"),
        (vec!["--api-key", "short"], "shorter than 16"),
        (
            vec!["--api-key", "has a space in it, long enough"],
            "visible ASCII",
        ),
        (vec!["--api-key-file", "/nonexistent/key"], "cannot read"),
    ];
    for (args, says) in refused {
        let e = check(&args).expect_err(&format!("{args:?} is refused"));
        assert!(e.contains(says), "{args:?}: {e}");
    }
}

// Not keys, but the same flags: full builds' threads and priority.
#[test]
fn full_builds_default_to_every_core_at_nice_10_and_refuse_a_nice_out_of_range() {
    let c = check(&[]).unwrap();
    assert_eq!((c.build_threads, c.build_nice), (0, 10));
    let c = check(&["--build-threads", "1", "--build-nice", "0"]).unwrap();
    assert_eq!((c.build_threads, c.build_nice), (1, 0));
    for bad in ["--build-nice=20", "--build-nice=-1", "--build-nice=x"] {
        let e = check(&[bad]).unwrap_err();
        assert!(e.contains("build-nice"), "{e}");
    }
}
