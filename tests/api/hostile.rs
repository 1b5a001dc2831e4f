//! Hostile and malformed HTTP: the one list. Every request here is sent
//! byte for byte over a bare connection (clients would normalise the
//! paths), gets a JSON error with the right status and code, stores
//! nothing, and leaves the server serving. Malformed BVH content is in
//! `errors.rs`; keys are in `auth.rs`.

use std::time::Duration;

use tokio::io::AsyncWriteExt;

use crate::helpers::*;

struct Case {
    what: String,
    method: &'static str,
    path: String,
    headers: Vec<(&'static str, String)>,
    body: Vec<u8>,
    status: u16,
    code: &'static str,
}

fn case(method: &'static str, path: impl Into<String>, status: u16, code: &'static str) -> Case {
    let path = path.into();
    Case {
        what: format!("{method} {path}"),
        method,
        path,
        headers: Vec::new(),
        body: Vec::new(),
        status,
        code,
    }
}

impl Case {
    fn header(mut self, k: &'static str, v: impl Into<String>) -> Case {
        self.headers.push((k, v.into()));
        self
    }

    fn body(mut self, b: impl Into<Vec<u8>>) -> Case {
        self.body = b.into();
        self
    }

    fn what(mut self, w: &str) -> Case {
        self.what = format!("{w}: {}", self.what);
        self
    }
}

/// Runs every case and answers what went wrong, one line per case, so one
/// run shows every wrong answer at once.
async fn run(app: &TestApp, cases: &[Case]) -> Vec<String> {
    let mut wrong = Vec::new();
    for c in cases {
        let headers: Vec<(&str, &str)> = c.headers.iter().map(|(k, v)| (*k, v.as_str())).collect();
        let r = raw_request(app, c.method, &c.path, &headers, &c.body).await;
        let body = r.json();
        let ct = r.header("content-type").unwrap_or("");
        let got = (
            r.status,
            body["error"]["code"].as_str().unwrap_or("<no JSON error>"),
        );
        if got != (c.status, c.code)
            || !ct.starts_with("application/json")
            || body["error"]["message"]
                .as_str()
                .is_none_or(|m| m.is_empty())
        {
            wrong.push(format!(
                "{}: expected {} {}, got {} {} ({ct}) {}",
                c.what,
                c.status,
                c.code,
                got.0,
                got.1,
                String::from_utf8_lossy(&r.body)
            ));
        }
        if r.header("x-request-id").is_none() {
            wrong.push(format!("{}: no x-request-id", c.what));
        }
    }
    wrong
}

fn simple() -> Vec<u8> {
    corpus("bvh_anim__test_simple.bvh")
}

const OCTET: (&str, &str) = ("content-type", "application/octet-stream");

/// Names that `CollectionName` refuses, as they appear in a path.
fn bad_names() -> Vec<String> {
    let mut v: Vec<String> = [
        "%2E%2E",
        "..",
        "%2E",
        ".hidden",
        "a%2Fb",
        "%2F",
        "%C3%A9t%C3%A9",
        "a%00b",
        "a%0Ab",
        "a%0D%0Ab",
        "a%20b",
        "-lead",
        "a%5Cb",
    ]
    .map(String::from)
    .into();
    v.push("x".repeat(65));
    v.push("y".repeat(10_000));
    v
}

fn bad_ids() -> Vec<String> {
    let mut v: Vec<String> = [
        "xyz",
        "..",
        "%2E%2E",
        "000000000000000G",
        "000000000000000A",
        "0000000000000000%2F",
        "00000000000000%00",
        "00000000000000%0A",
        "00000000000000%C3%A9",
        "-000000000000001",
    ]
    .map(String::from)
    .into();
    v.push("0".repeat(15));
    v.push("0".repeat(17));
    v.push("0".repeat(5_000));
    v
}

fn multipart(boundary: &str, disposition: &str, content: &str) -> Vec<u8> {
    format!("--{boundary}\r\nContent-Disposition: form-data; {disposition}\r\n\r\n{content}\r\n--{boundary}--\r\n").into_bytes()
}

fn cases() -> Vec<Case> {
    let id = "0000000000000001";
    let mut cases = Vec::new();
    for n in bad_names() {
        cases.push(case(
            "GET",
            format!("/collections/{n}"),
            400,
            "invalid_name",
        ));
        cases.push(case(
            "PUT",
            format!("/collections/{n}"),
            400,
            "invalid_name",
        ));
        cases.push(case(
            "DELETE",
            format!("/collections/{n}"),
            400,
            "invalid_name",
        ));
        cases.push(case(
            "GET",
            format!("/collections/{n}/clips"),
            400,
            "invalid_name",
        ));
        cases.push(
            case(
                "POST",
                format!("/collections/{n}/clips"),
                400,
                "invalid_name",
            )
            .header(OCTET.0, OCTET.1)
            .body(simple()),
        );
        cases.push(
            case(
                "POST",
                format!("/collections/{n}/search"),
                400,
                "invalid_name",
            )
            .header(OCTET.0, OCTET.1)
            .body(simple()),
        );
        cases.push(case(
            "GET",
            format!("/collections/{n}/index"),
            400,
            "invalid_name",
        ));
        cases.push(case(
            "POST",
            format!("/collections/{n}/index/rebuild"),
            400,
            "invalid_name",
        ));
        cases.push(case(
            "GET",
            format!("/collections/{n}/clips/{id}"),
            400,
            "invalid_name",
        ));
    }
    for i in bad_ids() {
        cases.push(case(
            "GET",
            format!("/collections/ok/clips/{i}"),
            400,
            "invalid_id",
        ));
        cases.push(case(
            "DELETE",
            format!("/collections/ok/clips/{i}"),
            400,
            "invalid_id",
        ));
        cases.push(case(
            "GET",
            format!("/collections/ok/clips/{i}/bvh"),
            400,
            "invalid_id",
        ));
        cases.push(case(
            "GET",
            format!("/collections/ok/clips/{i}/similar"),
            400,
            "invalid_id",
        ));
    }
    // Bytes that are not UTF-8 once decoded.
    cases.push(case("GET", "/collections/%FF", 400, "invalid_path"));
    cases.push(case(
        "GET",
        "/collections/ok/clips/%FF%FE",
        400,
        "invalid_path",
    ));

    let page = [
        "limit=0",
        "limit=1001",
        "limit=100000",
        "limit=-1",
        "limit=abc",
        "limit=99999999999999999999999",
        "offset=-1",
        "offset=abc",
        "limit=1&limit=2",
        "bogus=1",
    ];
    for q in page {
        cases.push(case(
            "GET",
            format!("/collections/ok/clips?{q}"),
            400,
            "invalid_parameter",
        ));
    }
    let search = [
        "limit=0",
        "limit=101",
        "offset=-1",
        "members=abc",
        "members=0",
        "members=101",
        "min_score=NaN",
        "min_score=inf",
        "min_score=-inf",
        "min_score=abc",
        "bogus=1",
    ];
    for q in search {
        cases.push(case(
            "GET",
            format!("/collections/ok/clips/{id}/similar?{q}"),
            400,
            "invalid_parameter",
        ));
        cases.push(
            case(
                "POST",
                format!("/collections/ok/search?{q}"),
                400,
                "invalid_parameter",
            )
            .header(OCTET.0, OCTET.1)
            .body(simple()),
        );
    }
    for q in [
        "sample=0",
        "sample=20001",
        "sample=1000000",
        "sample=abc",
        "sample=-1",
    ] {
        cases.push(case(
            "GET",
            format!("/collections/ok/index/embedding?{q}"),
            400,
            "invalid_parameter",
        ));
    }
    let n300 = "n".repeat(300);
    for q in [
        "name=%00",
        "name=..",
        "name=a%0Ab",
        "name=%2F",
        &format!("name={n300}"),
        "name=a&name=b",
        "bogus=1",
    ] {
        cases.push(
            case(
                "POST",
                format!("/collections/ok/clips?{q}"),
                400,
                "invalid_parameter",
            )
            .header(OCTET.0, OCTET.1)
            .body(simple()),
        );
    }

    for (path, ct) in [
        ("/collections/ok/clips", "application/json"),
        ("/collections/ok/clips", "image/png"),
        ("/collections/ok/search", "application/json"),
        ("/collections/ok/search", "text/html"),
    ] {
        cases.push(
            case("POST", path, 415, "unsupported_media_type")
                .header("content-type", ct)
                .body(simple()),
        );
    }

    let text = String::from_utf8(simple()).unwrap();
    for path in ["/collections/ok/clips", "/collections/ok/search"] {
        let mp = |b: &str| format!("multipart/form-data; boundary={b}");
        cases.push(
            case("POST", path, 400, "invalid_multipart")
                .what("no boundary")
                .header("content-type", "multipart/form-data")
                .body(multipart("XYZ", "name=\"file\"; filename=\"a.bvh\"", &text)),
        );
        cases.push(case("POST", path, 400, "invalid_multipart").what("truncated").header("content-type", mp("XYZ")).body("--XYZ\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.bvh\"\r\n\r\nHIER".to_string()));
        cases.push(
            case("POST", path, 400, "invalid_multipart")
                .what("not multipart")
                .header("content-type", mp("XYZ"))
                .body("just some bytes"),
        );
        cases.push(
            case("POST", path, 400, "invalid_multipart")
                .what("no file field")
                .header("content-type", mp("XYZ"))
                .body(multipart("XYZ", "name=\"note\"", "hello")),
        );
        cases.push(
            case("POST", path, 400, "invalid_multipart")
                .what("headers never end")
                .header("content-type", mp("XYZ"))
                .body("--XYZ\r\nContent-Disposition: form-data; name=\"file\"\r\n"),
        );
    }
    cases.push(
        case("POST", "/collections/ok/clips", 400, "invalid_parameter")
            .what("traversal in a file name")
            .header("content-type", "multipart/form-data; boundary=XYZ")
            .body(multipart("XYZ", "name=\"file\"; filename=\"../..\"", &text)),
    );

    cases.push(case("PUT", "/collections/ok", 400, "invalid_json").body("not json"));
    cases.push(
        case("PUT", "/collections/ok", 400, "invalid_json")
            .what("deep nesting")
            .body("[".repeat(100_000)),
    );
    cases.push(case("PUT", "/collections/ok", 400, "invalid_settings").body("[1]"));
    cases.push(
        case("PUT", "/collections/ok", 400, "invalid_settings")
            .body(r#"{"clusters": {"k": "many"}}"#),
    );
    cases.push(
        case("PUT", "/collections/ok", 400, "invalid_settings").body(r#"{"no_such_setting": 1}"#),
    );

    for path in [
        "/nope",
        "/collections/ok/clips/0000000000000001/bvh/extra",
        "/collections/a/b",
        "/collections/../healthz",
        "/%00",
        "/collections/ok/clips/0000000000000001/",
    ] {
        cases.push(case("GET", path, 404, "not_found"));
    }
    for (method, path) in [
        ("PATCH", "/collections"),
        ("DELETE", "/collections"),
        ("POST", "/healthz"),
        ("BREW", "/collections"),
        ("PUT", "/metrics"),
        ("PUT", "/collections/ok/clips"),
    ] {
        cases.push(case(method, path, 405, "method_not_allowed"));
    }
    cases
}

#[tokio::test]
async fn each_hostile_request_answers_a_json_error_stores_nothing_and_the_server_keeps_serving() {
    let app = spawn_app().await;
    app.create_paper_collection("ok").await;
    assert_eq!(
        app.upload_raw("ok", "a", simple()).await.status().as_u16(),
        201
    );
    let cases = cases();
    let wrong = run(&app, &cases).await;
    assert!(
        wrong.is_empty(),
        "{} of {} cases answered wrong:\n{}",
        wrong.len(),
        cases.len(),
        wrong.join("\n")
    );
    assert_eq!(
        app.clip_total("ok").await,
        1,
        "no hostile request stored a clip"
    );
    let (_, all) = app.get_json("/collections").await;
    assert_eq!(
        all["collections"].as_array().unwrap().len(),
        1,
        "no hostile request made a collection: {all}"
    );
    let (status, body) = app.get_json("/healthz").await;
    assert_eq!((status, body["status"].as_str()), (200, Some("ok")));
}

#[tokio::test]
async fn bodies_past_the_limit_answer_413_as_json_and_store_nothing() {
    let app = spawn_app_configured(|c| c.max_body_bytes = 4096).await;
    // The collection exists, so a search reaches its body.
    app.create_collection("big").await;
    let (_, big) = bandai(1).remove(0);
    assert!(big.len() > 4096);
    let text = String::from_utf8(big.clone()).unwrap();
    let mp = "multipart/form-data; boundary=XYZ";
    let declared = "1000000000000";
    let cases = vec![
        case("POST", "/collections/big/clips", 413, "payload_too_large")
            .header(OCTET.0, OCTET.1)
            .body(big.clone()),
        case("POST", "/collections/big/clips", 413, "payload_too_large")
            .header("content-type", mp)
            .body(multipart("XYZ", "name=\"file\"; filename=\"a.bvh\"", &text)),
        case("POST", "/collections/big/search", 413, "payload_too_large")
            .header(OCTET.0, OCTET.1)
            .body(big.clone()),
        case("POST", "/collections/big/search", 413, "payload_too_large")
            .header("content-type", mp)
            .body(multipart("XYZ", "name=\"file\"; filename=\"a.bvh\"", &text)),
        case("PUT", "/collections/big", 413, "payload_too_large")
            .body(format!("{{\"pad\": \"{}\"}}", "x".repeat(5000))),
        // A length far past the limit is refused before any body arrives.
        case("POST", "/collections/big/clips", 413, "payload_too_large")
            .what("declared only")
            .header(OCTET.0, OCTET.1)
            .header("content-length", declared),
        case("PUT", "/collections/big", 413, "payload_too_large")
            .what("declared only")
            .header("content-length", declared),
    ];
    let wrong = run(&app, &cases).await;
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    assert_eq!(app.clip_total("big").await, 0, "nothing was stored");
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
}

#[tokio::test]
async fn a_body_that_stops_arriving_answers_408_as_json() {
    let app = spawn_app_configured(|c| c.body_idle_timeout = Duration::from_secs(1)).await;
    app.create_collection("slow").await;
    let addr = app.base.trim_start_matches("http://").to_owned();
    let text = String::from_utf8(simple()).unwrap();
    let cases: [(&str, &str, &str, String); 4] = [
        (
            "POST",
            "/collections/slow/clips",
            "application/octet-stream",
            text.clone(),
        ),
        (
            "POST",
            "/collections/slow/clips",
            "multipart/form-data; boundary=XYZ",
            String::from_utf8(multipart("XYZ", "name=\"file\"; filename=\"a.bvh\"", &text))
                .unwrap(),
        ),
        (
            "POST",
            "/collections/slow/search",
            "application/octet-stream",
            text.clone(),
        ),
        (
            "PUT",
            "/collections/slow",
            "application/json",
            r#"{"clusters": {"k": 10}}"#.to_owned(),
        ),
    ];
    for (method, path, ct, body) in cases {
        let mut s = tokio::net::TcpStream::connect(&addr).await.unwrap();
        // Announce the whole body, send half of it, then stall.
        let head = format!(
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: {ct}\r\nContent-Length: {}\r\n\r\n",
            body.len()
        );
        s.write_all(head.as_bytes()).await.unwrap();
        s.write_all(&body.as_bytes()[..body.len() / 2])
            .await
            .unwrap();
        // A guard against a server that never answers, not a timing assertion.
        let r = tokio::time::timeout(Duration::from_secs(60), read_response(&mut s))
            .await
            .unwrap_or_else(|_| panic!("{method} {path}: no answer to a stalled body"));
        let err = r.json();
        assert_eq!(
            (r.status, err["error"]["code"].as_str()),
            (408, Some("timeout")),
            "{method} {path}: {}",
            String::from_utf8_lossy(&r.body)
        );
        assert!(r.header("x-request-id").is_some(), "{method} {path}");
    }
    let (_, coll) = app.get_json("/collections/slow").await;
    assert_eq!(
        (
            coll["clips"].as_u64(),
            coll["settings"]["clusters"]["k"].as_u64()
        ),
        (Some(0), Some(40)),
        "nothing was stored: {coll}"
    );
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
}
