//! The background index and similarity search on the real sample.

use std::time::{Duration, Instant};

use crate::helpers::*;

/// Polls the index status (no fixed sleeps) until it is ready and not stale.
pub async fn wait_ready(app: &TestApp, collection: &str) -> serde_json::Value {
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let (status, body) = app
            .get_json(&format!("/collections/{collection}/index"))
            .await;
        assert_eq!(status, 200, "{body}");
        if body["state"] == "ready" && body["stale"] == false {
            return body;
        }
        assert_ne!(body["state"], "failed", "{body}");
        assert!(Instant::now() < deadline, "index not ready in time: {body}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn content(name: &str) -> &str {
    name.split('_').nth(1).unwrap_or("")
}

#[tokio::test]
async fn the_sample_collection_becomes_ready_and_every_clip_finds_clips_of_its_kind() {
    // The served default debounce (1 s), not the tests' 200 ms: the burst
    // check is about the default, and a debug build's 50-clip batches can
    // be more than 200 ms apart on a busy machine.
    motiondb::service::allocator::counting_installed();
    let app = spawn_app_configured(|c| c.rebuild_debounce = Duration::from_millis(1000)).await;
    let files = bandai(350);
    for chunk in files.chunks(50) {
        let parts: Vec<(&str, Vec<u8>)> =
            chunk.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
        assert_eq!(
            app.upload_multipart("sample", &parts)
                .await
                .status()
                .as_u16(),
            201
        );
    }
    let status = wait_ready(&app, "sample").await;
    assert_eq!(status["clips"], 350);
    assert!(
        status["builds"].as_u64().unwrap() <= 2,
        "a burst of uploads gives one or two builds: {status}"
    );
    assert!(status["sets"].as_u64().unwrap() > 0 && status["landmarks"].as_u64().unwrap() > 0);
    // The build's peak heap: at least the 350 clips it read (74 MB of text,
    // about 29 MB parsed), far below a GiB.
    let peak = status["peak_bytes"].as_u64().unwrap();
    assert!((20 << 20..1 << 30).contains(&peak), "peak_bytes {peak}");

    let (_, list) = app.get_json("/collections/sample/clips?limit=1000").await;
    let clips = list["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 350);
    let mut precision = 0.0;
    for c in clips {
        let id = c["id"].as_str().unwrap();
        let (status, a) = app
            .get_json(&format!("/collections/sample/clips/{id}/similar"))
            .await;
        assert_eq!(status, 200, "{a}");
        assert!(!a["sets"].as_array().unwrap().is_empty());
        let flat = a["clips"].as_array().unwrap();
        assert!(flat.len() >= 10);
        assert!(
            flat.iter().all(|h| h["id"] != id),
            "a clip is left out of its own answer"
        );
        for s in a["sets"].as_array().unwrap() {
            assert!(s["score"].as_f64().unwrap().is_finite());
        }
        let name = c["name"].as_str().unwrap();
        let hits = flat
            .iter()
            .take(10)
            .filter(|h| content(h["name"].as_str().unwrap()) == content(name))
            .count();
        precision += hits as f64 / 10.0;
    }
    let p10 = precision / 350.0;
    // `motiondb eval` measures P@10 0.881 for these settings (README), with
    // a fifth of the clips held out; a stored clip sees all the others.
    eprintln!("P@10 over all 350 similar queries: {p10:.3}");
    assert!(
        p10 >= 0.861,
        "P@10 over all 350 similar queries is {p10:.3}"
    );

    // An uploaded (not stored) clip.
    let (_, query) = files[7].clone();
    let r = app
        .client
        .post(app.url("/collections/sample/search?limit=3&members=2"))
        .body(query)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let a: serde_json::Value = r.json().await.unwrap();
    assert_eq!(a["generation"], status["generation"]);
    assert_eq!(a["sets"].as_array().unwrap().len(), 3);
    assert!(
        a["sets"]
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s["members"].as_array().unwrap().len() <= 2)
    );
    assert!(a["query"]["frames"].as_u64().unwrap() > 0);
    assert!(!a["query"]["string"].as_array().unwrap().is_empty());

    // Another rig (CMU) is a query like any other...
    let r = app
        .client
        .post(app.url("/collections/sample/search?limit=3"))
        .body(corpus("bvh11__131_01.bvh"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    // ... and a skeleton that does not map onto the canonical body answers
    // 422 naming the canonical joints not found.
    let r = app
        .client
        .post(app.url("/collections/sample/search"))
        .body(corpus("bvh_anim__test_simple.bvh"))
        .send()
        .await
        .unwrap();
    let err = expect_error(r, 422, "skeleton_unmapped").await;
    assert!(
        err["message"].as_str().unwrap().contains("left_knee"),
        "{err}"
    );

    // The pose-space sample for plotting.
    let (status, e) = app
        .get_json("/collections/sample/index/embedding?sample=100")
        .await;
    assert_eq!(status, 200);
    let pts = e["points"].as_array().unwrap();
    assert!(!pts.is_empty() && pts.len() <= 100);
    assert!(pts[0]["x"].is_number() && pts[0]["cluster"].is_number() && pts[0]["clip"].is_string());
}

#[tokio::test]
async fn a_collection_without_a_ready_index_answers_409_with_its_state() {
    let app = spawn_app().await;
    let (_, bytes) = bandai(1).remove(0);
    app.upload_raw("one", "a", bytes.clone()).await;
    let r = app
        .client
        .post(app.url("/collections/one/search"))
        .body(bytes)
        .send()
        .await
        .unwrap();
    let err = expect_error(r, 409, "index_not_ready").await;
    assert!(err["message"].as_str().unwrap().contains("state"));
    let r = app
        .client
        .post(app.url("/collections/one/index/rebuild"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
}

/// Uploads the first `n` sample clips and waits for the index.
async fn ready_collection(app: &TestApp, name: &str, n: usize) -> serde_json::Value {
    let files = bandai(n);
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    assert_eq!(
        app.upload_multipart(name, &parts).await.status().as_u16(),
        201
    );
    wait_ready(app, name).await
}

#[tokio::test]
async fn a_restarted_server_serves_the_same_generation_and_answers_without_rebuilding() {
    let app = spawn_app().await;
    let before = ready_collection(&app, "keep", 40).await;
    let (_, list) = app.get_json("/collections/keep/clips?limit=3").await;
    let id = list["clips"][2]["id"].as_str().unwrap().to_owned();
    let (_, answer) = app
        .get_json(&format!("/collections/keep/clips/{id}/similar"))
        .await;

    let (dir, tmp) = app.stop().await;
    let app = spawn_app_with(motiondb::config::Config::for_data_dir(dir)).await;
    let (_, after) = app.get_json("/collections/keep/index").await;
    assert_eq!(after["state"], "ready", "{after}");
    assert_eq!(after["generation"], before["generation"]);
    assert_eq!(after["stale"], false);
    assert_eq!(after["builds"], 0, "served from the store, not rebuilt");
    let (_, again) = app
        .get_json(&format!("/collections/keep/clips/{id}/similar"))
        .await;
    assert_eq!(again, answer, "the same answers after a restart");
    app.stop().await;
    drop(tmp);
}

#[tokio::test]
async fn a_failed_rebuild_is_reported_and_the_previous_generation_keeps_serving() {
    let app = spawn_app().await;
    let before = ready_collection(&app, "fail", 30).await;
    // Valid settings that cannot be built: more pose clusters than frames.
    let r = app
        .client
        .put(app.url("/collections/fail"))
        .body(r#"{"clusters": {"k": 100000}}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let deadline = Instant::now() + Duration::from_secs(300);
    let status = loop {
        let (_, s) = app.get_json("/collections/fail/index").await;
        if s["state"] == "failed" {
            break s;
        }
        assert!(Instant::now() < deadline, "the build did not fail: {s}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(
        status["last_error"].as_str().is_some_and(|e| !e.is_empty()),
        "{status}"
    );
    assert_eq!(status["generation"], before["generation"]);
    let (_, bytes) = bandai(1).remove(0);
    let r = app
        .client
        .post(app.url("/collections/fail/search"))
        .body(bytes)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200, "the old generation still answers");
    let a: serde_json::Value = r.json().await.unwrap();
    assert_eq!(a["generation"], before["generation"]);
}

#[tokio::test]
async fn a_search_during_a_rebuild_answers_from_the_previous_generation() {
    // The worker waits an hour after a change: this test drives it.
    let tmp = tempfile::tempdir().unwrap();
    let mut config = motiondb::config::Config::for_data_dir(tmp.path().join("data"));
    config.rebuild_debounce = Duration::from_secs(3600);
    let app = spawn_app_with(config).await;
    let files = bandai(151);
    let parts: Vec<(&str, Vec<u8>)> = files[..100]
        .iter()
        .map(|(n, b)| (n.as_str(), b.clone()))
        .collect();
    app.upload_multipart("gen", &parts).await;
    let first = app
        .indexer
        .try_execute_task()
        .await
        .expect("a queued build");
    assert!(
        matches!(
            first,
            motiondb::service::indexer::Outcome::Built { generation: 1, .. }
        ),
        "{first:?}"
    );
    assert!(
        app.indexer.try_execute_task().await.is_none(),
        "one build for one batch"
    );

    let parts: Vec<(&str, Vec<u8>)> = files[100..150]
        .iter()
        .map(|(n, b)| (n.as_str(), b.clone()))
        .collect();
    app.upload_multipart("gen", &parts).await;
    // Half again as many clips: applied at once as an incremental
    // generation, then (past the rule, a tenth of the clips) a full build.
    let applied = app.indexer.try_execute_task().await.expect("a step");
    assert!(
        matches!(
            applied,
            motiondb::service::indexer::Outcome::Applied {
                generation: 2,
                added: 50,
                ..
            }
        ),
        "{applied:?}"
    );
    let indexer = app.indexer.clone();
    let build = tokio::spawn(async move { indexer.try_execute_task().await });
    // Wait for the build to be under way, then search while it runs.
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let (_, s) = app.get_json("/collections/gen/index").await;
        if s["state"] == "building" {
            assert_eq!(s["generation"], 2);
            assert_eq!(s["kind"], "incremental");
            break;
        }
        assert!(
            !build.is_finished() && Instant::now() < deadline,
            "the build was never seen running: {s}"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    let r = app
        .client
        .post(app.url("/collections/gen/search"))
        .body(files[120].1.clone())
        .send()
        .await
        .unwrap();
    let a: serde_json::Value = r.json().await.unwrap();
    assert_eq!(
        a["generation"], 2,
        "a search during the rebuild answers from the complete generation"
    );
    // Uploads are answered while the build runs (it is on the blocking pool),
    // and go into the next generation.
    let (name, bytes) = &files[150];
    let r = app.upload_raw("gen", name, bytes.clone()).await;
    assert_eq!(
        r.status().as_u16(),
        201,
        "an upload during the rebuild is stored"
    );
    let (_, s) = app.get_json("/collections/gen/index").await;
    assert_eq!(
        s["state"], "building",
        "the upload was answered before the build ended: {s}"
    );
    let second = build.await.unwrap().expect("the second build");
    assert!(
        matches!(
            second,
            motiondb::service::indexer::Outcome::Built { generation: 3, .. }
        ),
        "{second:?}"
    );
    let r = app
        .client
        .post(app.url("/collections/gen/search"))
        .body(files[120].1.clone())
        .send()
        .await
        .unwrap();
    let a: serde_json::Value = r.json().await.unwrap();
    assert_eq!(a["generation"], 3);
    let (_, s) = app.get_json("/collections/gen/index").await;
    assert_eq!(
        (s["clips"].as_u64(), s["stale"].as_bool()),
        (Some(150), Some(true)),
        "the upload waits for the next generation: {s}"
    );
}
