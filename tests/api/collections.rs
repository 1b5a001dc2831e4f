use crate::helpers::*;

#[tokio::test]
async fn put_creates_a_collection_then_replaces_its_settings() {
    let app = spawn_app().await;
    let r = app
        .client
        .put(app.url("/collections/lab"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let r = app
        .client
        .put(app.url("/collections/lab"))
        .header("content-type", "application/json")
        .body(r#"{"clusters": {"k": 40}}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let (status, c) = app.get_json("/collections/lab").await;
    assert_eq!(status, 200);
    assert_eq!(c["settings"]["clusters"]["k"], 40);
    assert_eq!(
        c["settings"]["preset"], "default",
        "the fields not given come from the preset"
    );
    assert_eq!(c["clips"], 0);
    assert!(c["skeleton"].is_null());
    let (_, list) = app.get_json("/collections").await;
    assert_eq!(list["collections"].as_array().unwrap().len(), 1);
}

#[tokio::test]
async fn a_collection_shows_the_skeleton_of_its_clips() {
    let app = spawn_app().await;
    let (_, bytes) = bandai(1).remove(0);
    app.upload_raw("skel", "a", bytes).await;
    let (_, c) = app.get_json("/collections/skel").await;
    assert_eq!(c["clips"], 1);
    assert_eq!(c["skeleton"]["joints"], 22);
    assert_eq!(c["skeleton"]["names"][0], "joint_Root");
    assert!(c["frames"].as_u64().unwrap() > 0);
}

#[tokio::test]
async fn deleting_a_collection_removes_it_and_its_clips() {
    let app = spawn_app().await;
    let files = bandai(2);
    for (n, b) in &files {
        app.upload_raw("gone", n, b.clone()).await;
    }
    let r = app
        .client
        .delete(app.url("/collections/gone"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    expect_error(
        app.client
            .get(app.url("/collections/gone"))
            .send()
            .await
            .unwrap(),
        404,
        "collection_not_found",
    )
    .await;
    expect_error(
        app.client
            .delete(app.url("/collections/gone"))
            .send()
            .await
            .unwrap(),
        404,
        "collection_not_found",
    )
    .await;
    // The same files go into a new collection of that name as new clips.
    let r = app.upload_raw("gone", "a", files[0].1.clone()).await;
    assert_eq!(r.status().as_u16(), 201);
    assert_eq!(app.clip_total("gone").await, 1);
}

#[tokio::test]
async fn settings_that_are_not_a_json_object_are_refused() {
    let app = spawn_app().await;
    let r = app
        .client
        .put(app.url("/collections/lab"))
        .body("{not json")
        .send()
        .await
        .unwrap();
    let err = expect_error(r, 400, "invalid_json").await;
    assert_eq!(err["line"], 1);
    let r = app
        .client
        .put(app.url("/collections/lab"))
        .body("[1, 2]")
        .send()
        .await
        .unwrap();
    expect_error(r, 400, "invalid_settings").await;
    for (body, field) in [
        (r#"{"clusters": {"k": 0}}"#, "clusters"),
        (r#"{"hmm": {"states": "three"}}"#, "hmm.states"),
        (r#"{"embedding": {"dimz": 5}}"#, "embedding"),
        (r#"{"preset": "fastest"}"#, "preset"),
    ] {
        let r = app
            .client
            .put(app.url("/collections/lab"))
            .body(body)
            .send()
            .await
            .unwrap();
        let err = expect_error(r, 400, "invalid_settings").await;
        assert!(
            err["field"].as_str().is_some_and(|f| f.starts_with(field)),
            "{body}: {err}"
        );
    }
}
