//! Malformed BVH content answers a JSON error naming where it breaks, and
//! stores nothing. Malformed HTTP (paths, parameters, bodies, methods) is
//! the list in `hostile.rs`.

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
        (
            "no hierarchy",
            b"MOTION\nFrames: 1\nFrame Time: 0.1\n0\n".to_vec(),
            "missing_hierarchy",
        ),
        (
            "unknown channel",
            good.replacen("Xrotation", "Wrotation", 1).into_bytes(),
            "unknown_channel",
        ),
        ("truncated", good.as_bytes()[..good.len() / 2].to_vec(), ""),
        (
            "bad frame time",
            good.replace("Frame Time:", "Frame Time: -").into_bytes(),
            "bad_frame_time",
        ),
    ];
    for (what, body, reason) in cases {
        let r = app.upload_raw("bad", "x", body).await;
        let err = expect_error(r, 400, "invalid_bvh").await;
        assert!(err["line"].as_u64().is_some(), "{what}: no line in {err}");
        assert!(
            err["column"].as_u64().is_some(),
            "{what}: no column in {err}"
        );
        if !reason.is_empty() {
            assert_eq!(err["reason"], reason, "{what}: {err}");
        }
    }
    assert_eq!(app.clip_total("bad").await, 0);
    expect_error(
        app.client
            .get(app.url("/collections/bad"))
            .send()
            .await
            .unwrap(),
        404,
        "collection_not_found",
    )
    .await;
}
