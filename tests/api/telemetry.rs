//! Request ids on every answer (the log line per request is tested in
//! tests/request_log.rs, its own process).

use motiondb::config::{Config, Cors};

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
