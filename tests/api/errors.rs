//! Every bad request answers a JSON error with the right status, stores
//! nothing, and leaves the server serving.

use crate::helpers::*;

/// A valid small clip, as text, to break in several ways.
fn simple() -> String {
    String::from_utf8(corpus("bvh_anim__test_simple.bvh")).unwrap()
}

#[tokio::test]
async fn each_malformed_bvh_upload_answers_400_with_its_line_and_stores_nothing() {
    let app = spawn_app().await;
    let good = simple();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty", Vec::new(), "empty_input"),
        ("binary", vec![0xff, 0xfe, 0x00, 0x12, 0x80], "not_text"),
        ("no hierarchy", b"MOTION\nFrames: 1\nFrame Time: 0.1\n0\n".to_vec(), "missing_hierarchy"),
        ("unknown channel", good.replacen("Xrotation", "Wrotation", 1).into_bytes(), "unknown_channel"),
        ("truncated", good[..good.len() / 2].as_bytes().to_vec(), ""),
        ("bad frame time", good.replace("Frame Time:", "Frame Time: -").into_bytes(), "bad_frame_time"),
    ];
    for (what, body, reason) in cases {
        let r = app.upload_raw("bad", "x", body).await;
        let err = expect_error(r, 400, "invalid_bvh").await;
        assert!(err["line"].as_u64().is_some(), "{what}: no line in {err}");
        assert!(err["column"].as_u64().is_some(), "{what}: no column in {err}");
        if !reason.is_empty() {
            assert_eq!(err["reason"], reason, "{what}: {err}");
        }
    }
    assert_eq!(app.clip_total("bad").await, 0);
    expect_error(app.client.get(app.url("/collections/bad")).send().await.unwrap(), 404, "collection_not_found").await;
}

#[tokio::test]
async fn a_body_past_the_limit_answers_413_as_json() {
    let tmp = tempfile::tempdir().unwrap();
    let mut config = motiondb::config::Config::for_data_dir(tmp.path().join("data"));
    config.max_body_bytes = 4096;
    let app = spawn_app_with(config).await;
    let (_, bytes) = bandai(1).remove(0);
    assert!(bytes.len() > 4096);
    expect_error(app.upload_raw("big", "x", bytes.clone()).await, 413, "payload_too_large").await;
    expect_error(app.upload_multipart("big", &[("a.bvh", bytes)]).await, 413, "payload_too_large").await;
    assert_eq!(app.clip_total("big").await, 0);
    let (status, _) = app.get_json("/healthz").await;
    assert_eq!(status, 200);
}

#[tokio::test]
async fn a_body_of_the_wrong_content_type_answers_415() {
    let app = spawn_app().await;
    let r = app.client.post(app.url("/collections/ct/clips")).header("content-type", "application/json").body("{}").send().await.unwrap();
    expect_error(r, 415, "unsupported_media_type").await;
}

#[tokio::test]
async fn invalid_multipart_answers_400() {
    let app = spawn_app().await;
    let r = app
        .client
        .post(app.url("/collections/mp/clips"))
        .header("content-type", "multipart/form-data; boundary=XYZ")
        .body("--XYZ\r\nContent-Disposition: form-data; name=\"file\"; filename=\"a.bvh\"\r\n\r\nHIER")
        .send()
        .await
        .unwrap();
    expect_error(r, 400, "invalid_multipart").await;
    let form = reqwest::multipart::Form::new().text("note", "no file here");
    let r = app.client.post(app.url("/collections/mp/clips")).multipart(form).send().await.unwrap();
    expect_error(r, 400, "invalid_multipart").await;
}

#[tokio::test]
async fn bad_collection_names_and_clip_ids_answer_400() {
    let app = spawn_app().await;
    // Clients resolve a literal `..` segment themselves, so it is sent encoded.
    for name in ["%2E%2E", "%2E", ".hidden", "a%2Fb", "%C3%A9t%C3%A9", "a%00b", "a%0Ab", &"x".repeat(65)] {
        let (status, body) = raw_get(&app, &format!("/collections/{name}")).await;
        assert_eq!((status, body["error"]["code"].as_str()), (400, Some("invalid_name")), "{name}: {body}");
    }
    for id in ["xyz", "00000000000000001", "000000000000000G", "0000000000000000%2F"] {
        let r = app.client.get(app.url(&format!("/collections/ok/clips/{id}"))).send().await.unwrap();
        expect_error(r, 400, "invalid_id").await;
    }
    let r = app.upload_raw("ok", &"n".repeat(300), simple().into_bytes()).await;
    let err = expect_error(r, 400, "invalid_parameter").await;
    assert_eq!(err["field"], "name");
}

#[tokio::test]
async fn query_parameters_out_of_range_answer_400() {
    let app = spawn_app().await;
    app.upload_raw("q", "a", simple().into_bytes()).await;
    for q in ["limit=0", "limit=100000", "limit=-1", "offset=abc", "bogus=1"] {
        let r = app.client.get(app.url(&format!("/collections/q/clips?{q}"))).send().await.unwrap();
        let status = r.status().as_u16();
        assert_eq!(status, 400, "{q}");
        let body: serde_json::Value = r.json().await.unwrap();
        assert!(body["error"]["code"].as_str().unwrap().starts_with("invalid_"), "{q}: {body}");
    }
}

#[tokio::test]
async fn unknown_routes_and_methods_answer_json_404_and_405() {
    let app = spawn_app().await;
    expect_error(app.client.get(app.url("/nope")).send().await.unwrap(), 404, "not_found").await;
    let r = app.client.patch(app.url("/collections")).send().await.unwrap();
    expect_error(r, 405, "method_not_allowed").await;
    let r = app.client.post(app.url("/healthz")).send().await.unwrap();
    expect_error(r, 405, "method_not_allowed").await;
}
