//! Incremental generations over HTTP (issue 16): an upload into an indexed
//! collection is searchable without a full build, a delete disappears, and
//! the index status tells which kind of generation is served.

use crate::helpers::*;
use crate::search::wait_ready;

async fn search_first(app: &TestApp, collection: &str, bytes: Vec<u8>) -> (u64, Vec<String>) {
    let r = app
        .client
        .post(app.url(&format!("/collections/{collection}/search?limit=20")))
        .body(bytes)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let a: serde_json::Value = r.json().await.unwrap();
    let ids = a["clips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_owned())
        .collect();
    (a["generation"].as_u64().unwrap(), ids)
}

/// Uploads `files` as one multipart batch.
async fn upload_all(
    app: &TestApp,
    collection: &str,
    files: &[(String, Vec<u8>)],
) -> reqwest::Response {
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    app.upload_multipart(collection, &parts).await
}

/// Deletes clip `id`; the answer's status.
async fn delete_one(app: &TestApp, collection: &str, id: &str) -> u16 {
    app.client
        .delete(app.url(&format!("/collections/{collection}/clips/{id}")))
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

/// Uploads one clip as the raw body and answers its id.
async fn upload_one(app: &TestApp, collection: &str, name: &str, bytes: &[u8]) -> String {
    let r = app.upload_raw(collection, name, bytes.to_vec()).await;
    assert_eq!(r.status().as_u16(), 201);
    r.json::<serde_json::Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned()
}

/// Asks for a full build.
async fn force_rebuild(app: &TestApp, collection: &str) {
    let r = app
        .client
        .post(app.url(&format!("/collections/{collection}/index/rebuild")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
}

/// Waits until the collection is ready with its `builds`-th full build
/// served, and answers its status.
async fn wait_full_build(app: &TestApp, collection: &str, builds: u64) -> serde_json::Value {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    loop {
        let s = wait_ready(app, collection).await;
        if s["builds"] == builds && s["kind"] == "full" {
            return s;
        }
        assert!(std::time::Instant::now() < deadline, "no full build: {s}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn an_upload_into_an_indexed_collection_is_searchable_without_a_full_build_and_a_delete_disappears()
 {
    let app = spawn_app().await;
    let files = bandai(46);
    assert_eq!(
        upload_all(&app, "inc", &files[..40])
            .await
            .status()
            .as_u16(),
        201
    );
    let full = wait_ready(&app, "inc").await;
    assert_eq!(full["kind"], "full", "{full}");
    assert_eq!(full["builds"], 1);
    assert_eq!(full["since_full_build"]["added"], 0);
    assert_eq!(full["next_full_build"]["after_changes"], 4, "{full}");

    // One clip: an incremental generation on top of the full one.
    let (name, bytes) = &files[40];
    let id = upload_one(&app, "inc", name, bytes).await;
    let status = wait_ready(&app, "inc").await;
    assert_eq!(status["kind"], "incremental", "{status}");
    assert_eq!(status["builds"], 1, "no full build: {status}");
    assert_eq!(status["incremental_steps"], 1);
    assert_eq!(status["clips"], 41);
    assert_eq!(status["since_full_build"]["generation"], full["generation"]);
    assert_eq!(status["since_full_build"]["added"], 1);
    assert_eq!(status["since_full_build"]["removed"], 0);
    assert_eq!(status["next_full_build"]["after_changes"], 3);
    assert_eq!(status["next_full_build"]["due"], false);
    assert!(status["generation"].as_u64() > full["generation"].as_u64());
    let (generation, ids) = search_first(&app, "inc", bytes.clone()).await;
    assert_eq!(generation, status["generation"].as_u64().unwrap());
    assert_eq!(ids[0], id, "the new clip finds itself first");
    let (s, similar) = app
        .get_json(&format!("/collections/inc/clips/{id}/similar"))
        .await;
    assert_eq!(s, 200, "{similar}");
    assert!(
        similar["clips"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["id"] != id.as_str())
    );

    // A delete of a clip of the full generation: gone from every answer.
    let (_, list) = app.get_json("/collections/inc/clips?limit=3").await;
    let gone = list["clips"][1]["id"].as_str().unwrap().to_owned();
    assert_eq!(delete_one(&app, "inc", &gone).await, 204);
    let status = wait_ready(&app, "inc").await;
    assert_eq!(status["since_full_build"]["removed"], 1, "{status}");
    assert_eq!(status["clips"], 40);
    assert_eq!(status["builds"], 1);
    let (_, ids) = search_first(&app, "inc", files[1].1.clone()).await;
    assert!(!ids.contains(&gone), "a deleted clip never appears");

    // The served generation survives a restart, delta and all.
    let (dir, tmp) = app.stop().await;
    let app = spawn_app_with(motiondb::config::Config::for_data_dir(dir)).await;
    let (_, after) = app.get_json("/collections/inc/index").await;
    assert_eq!(after["state"], "ready", "{after}");
    assert_eq!(after["kind"], "incremental");
    assert_eq!(after["generation"], status["generation"]);
    assert_eq!(after["clips"], 40);
    assert_eq!(after["builds"], 0);
    let (_, ids) = search_first(&app, "inc", bytes.clone()).await;
    assert_eq!(ids[0], id);

    // Past the rule (more than a tenth of the 40 clips): a full build
    // follows in the background.
    upload_all(&app, "inc", &files[41..46]).await;
    let rebuilt = wait_full_build(&app, "inc", 1).await;
    assert_eq!(rebuilt["clips"], 45, "{rebuilt}");
    assert_eq!(rebuilt["since_full_build"]["added"], 0);

    // A forced rebuild is a full one.
    force_rebuild(&app, "inc").await;
    wait_full_build(&app, "inc", 2).await;
    app.stop().await;
    drop(tmp);
}

/// Issues 14 and 16: the first clip of another skeleton in an indexed
/// collection is searchable after its incremental step, and asks for the
/// full build whose re-ranking leaves the room origin out (`rerank.mixed`:
/// a room's origin is one studio's); clips of one skeleton keep it.
#[tokio::test]
async fn a_clip_of_another_skeleton_is_searchable_at_once_and_brings_a_room_free_full_build() {
    let app = spawn_app().await;
    upload_all(&app, "skel", &bandai(40)).await;
    let full = wait_ready(&app, "skel").await;
    assert_eq!(full["room_free"], false, "one skeleton: {full}");
    assert_eq!(full["builds"], 1);

    let cmu = corpus("pybvh__cmu_12_01_walk.bvh");
    let id = upload_one(&app, "skel", "cmu-walk", &cmu).await;
    let rebuilt = wait_full_build(&app, "skel", 2).await;
    assert_eq!(rebuilt["room_free"], true, "two skeletons: {rebuilt}");
    assert_eq!(rebuilt["clips"], 41);
    assert!(
        rebuilt["incremental_steps"].as_u64() >= Some(1),
        "the clip was applied by a step before the build: {rebuilt}"
    );
    let (_, ids) = search_first(&app, "skel", cmu).await;
    assert_eq!(ids[0], id);
    app.stop().await;
}

#[tokio::test]
async fn a_clip_uploaded_when_a_full_build_starts_is_searchable_before_the_build_ends() {
    let app = spawn_app().await;
    let files = bandai(41);
    upload_all(&app, "busy", &files[..40]).await;
    let full = wait_ready(&app, "busy").await;
    assert_eq!(full["builds"], 1);

    // A forced rebuild and an upload right behind it: whichever the worker
    // sees first, the upload is applied to the old base while the build
    // runs, not held back until the build ends.
    force_rebuild(&app, "busy").await;
    let (name, bytes) = &files[40];
    let id = upload_one(&app, "busy", name, bytes).await;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(300);
    let seen = loop {
        let (_, s) = app.get_json("/collections/busy/index").await;
        if s["clips"] == 41 {
            break s;
        }
        assert!(std::time::Instant::now() < deadline, "never applied: {s}");
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    };
    assert_eq!(seen["kind"], "incremental", "applied by a step: {seen}");
    assert_eq!(seen["builds"], 1, "before the forced build ended: {seen}");
    assert_eq!(seen["next_full_build"]["running"], true, "{seen}");
    let (_, ids) = search_first(&app, "busy", bytes.clone()).await;
    assert_eq!(ids[0], id);

    // The build ends and is served with the clip in its base.
    let rebuilt = wait_full_build(&app, "busy", 2).await;
    assert_eq!(rebuilt["clips"], 41, "{rebuilt}");
    let (_, ids) = search_first(&app, "busy", bytes.clone()).await;
    assert_eq!(ids[0], id);
    app.stop().await;
}

#[tokio::test]
async fn a_clip_deleted_before_its_step_leaves_the_index_current_not_stale() {
    // The worker waits an hour before a full build; the test drives it.
    let tmp = tempfile::tempdir().unwrap();
    let mut config = motiondb::config::Config::for_data_dir(tmp.path().join("data"));
    config.rebuild_debounce = std::time::Duration::from_secs(3600);
    let app = spawn_app_with(config).await;
    let files = bandai(41);
    upload_all(&app, "gone", &files[..40]).await;
    while app.indexer.try_execute_task().await.is_some() {}
    let built = wait_ready(&app, "gone").await;
    // Uploaded and deleted at once: the step that follows finds the clips
    // it serves (when the worker took the upload alone first, a second
    // step removes it; either way the index must end current).
    let (name, bytes) = &files[40];
    let id = upload_one(&app, "gone", name, bytes).await;
    assert_eq!(delete_one(&app, "gone", &id).await, 204);
    while app.indexer.try_execute_task().await.is_some() {}
    let after = wait_ready(&app, "gone").await;
    assert_eq!(after["clips"], 40, "{after}");
    assert_eq!(after["builds"], built["builds"], "no full build: {after}");
    let (_, ids) = search_first(&app, "gone", bytes.clone()).await;
    assert!(!ids.contains(&id), "the deleted clip never appears");
    app.stop().await;
    drop(tmp);
}
