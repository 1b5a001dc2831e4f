use crate::helpers::*;

#[tokio::test]
async fn a_raw_upload_is_stored_and_answers_its_metadata() {
    let app = spawn_app().await;
    let (name, bytes) = bandai(1).remove(0);
    let resp = app.upload_raw("demo", "walk", bytes.clone()).await;
    assert_eq!(resp.status().as_u16(), 201);
    let location = resp
        .headers()
        .get("location")
        .expect("location header")
        .to_str()
        .unwrap()
        .to_owned();
    let clip: serde_json::Value = resp.json().await.unwrap();
    assert_eq!(clip["name"], "walk");
    assert_eq!(clip["status"], "created");
    assert_eq!(clip["joints"], 22, "{name}: joint_Root and 21 joints");
    assert!(clip["frames"].as_u64().unwrap() > 0);
    assert!((clip["frame_time"].as_f64().unwrap() - 1.0 / 30.0).abs() < 1e-6);
    let expected = clip["frames"].as_f64().unwrap() * clip["frame_time"].as_f64().unwrap();
    assert!((clip["duration_s"].as_f64().unwrap() - expected).abs() < 1e-9);
    assert_eq!(clip["sha256"].as_str().unwrap().len(), 64);
    assert!(clip["created_at"].as_str().unwrap().contains('T'));
    let id = clip["id"].as_str().unwrap();
    assert_eq!(location, format!("/collections/demo/clips/{id}"));

    let (status, meta) = app.get_json(&format!("/collections/demo/clips/{id}")).await;
    assert_eq!(status, 200);
    assert_eq!(meta["id"], id);
    assert_eq!(meta["sha256"], clip["sha256"]);
}

#[tokio::test]
async fn the_original_bytes_come_back_unchanged() {
    let app = spawn_app().await;
    // CRLF line ends and no final newline: the download must keep both.
    let bytes = corpus("pybvh__bvh_test2.bvh");
    let clip: serde_json::Value = app
        .upload_raw("raw", "t2", bytes.clone())
        .await
        .json()
        .await
        .unwrap();
    let id = clip["id"].as_str().unwrap();
    let got = app
        .client
        .get(app.url(&format!("/collections/raw/clips/{id}/bvh")))
        .send()
        .await
        .unwrap();
    assert_eq!(got.status().as_u16(), 200);
    assert_eq!(got.bytes().await.unwrap().as_ref(), bytes.as_slice());
}

#[tokio::test]
async fn a_multipart_upload_stores_every_file_named_by_its_file_name() {
    let app = spawn_app().await;
    let files = bandai(3);
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    let resp = app.upload_multipart("multi", &parts).await;
    assert_eq!(resp.status().as_u16(), 201);
    let body: serde_json::Value = resp.json().await.unwrap();
    let clips = body["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 3);
    for (c, (name, _)) in clips.iter().zip(&files) {
        assert_eq!(c["name"], name.as_str());
        assert_eq!(c["status"], "created");
    }
    assert_eq!(app.clip_total("multi").await, 3);
}

#[tokio::test]
async fn the_same_bytes_uploaded_again_answer_200_with_the_existing_clip() {
    let app = spawn_app().await;
    let (_, bytes) = bandai(1).remove(0);
    let first: serde_json::Value = app
        .upload_raw("dup", "a", bytes.clone())
        .await
        .json()
        .await
        .unwrap();
    let again = app.upload_raw("dup", "b", bytes.clone()).await;
    assert_eq!(again.status().as_u16(), 200);
    let again: serde_json::Value = again.json().await.unwrap();
    assert_eq!(again["id"], first["id"]);
    assert_eq!(again["status"], "existing");
    assert_eq!(again["name"], "a", "the stored clip keeps its first name");
    assert_eq!(app.clip_total("dup").await, 1);
}

#[tokio::test]
async fn a_paper_collection_refuses_a_clip_with_another_skeleton_with_422_naming_the_joint() {
    let app = spawn_app().await;
    let r = app
        .client
        .put(app.url("/collections/skel"))
        .body(r#"{"preset": "paper"}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let (_, bytes) = bandai(1).remove(0);
    assert_eq!(
        app.upload_raw("skel", "a", bytes).await.status().as_u16(),
        201
    );
    let err = expect_error(
        app.upload_raw("skel", "b", corpus("bvh11__131_01.bvh"))
            .await,
        422,
        "skeleton_mismatch",
    )
    .await;
    assert!(
        err["joint"].as_str().is_some_and(|j| !j.is_empty()),
        "{err}"
    );
    assert!(
        err["message"].as_str().unwrap().contains("paper preset"),
        "{err}"
    );
    assert_eq!(app.clip_total("skel").await, 1, "nothing stored");
}

#[tokio::test]
async fn a_multipart_upload_with_one_bad_file_stores_none_and_names_the_file_and_line() {
    let app = spawn_app().await;
    let mut files = bandai(2);
    let mut broken = files[1].1.clone();
    // Corrupt one value in the first frame line after MOTION.
    let text = String::from_utf8(broken.clone()).unwrap();
    let frame_time_line = text
        .lines()
        .position(|l| l.starts_with("Frame Time"))
        .unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    lines[frame_time_line + 1] = lines[frame_time_line + 1].replacen(' ', " abc ", 1);
    broken = lines.join("\n").into_bytes();
    files[1].1 = broken;
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    let err = expect_error(
        app.upload_multipart("mixed", &parts).await,
        400,
        "invalid_bvh",
    )
    .await;
    assert_eq!(err["file"], files[1].0.as_str());
    assert_eq!(
        err["line"].as_u64(),
        Some(frame_time_line as u64 + 2),
        "{err}"
    );
    assert_eq!(app.clip_total("mixed").await, 0);
}

#[tokio::test]
async fn clips_are_listed_in_upload_order_and_paginated() {
    let app = spawn_app().await;
    let files = bandai(5);
    let mut ids = Vec::new();
    for (name, bytes) in &files {
        let c: serde_json::Value = app
            .upload_raw("page", name, bytes.clone())
            .await
            .json()
            .await
            .unwrap();
        ids.push(c["id"].as_str().unwrap().to_owned());
    }
    let (status, page) = app
        .get_json("/collections/page/clips?limit=2&offset=1")
        .await;
    assert_eq!(status, 200);
    assert_eq!(page["total"], 5);
    assert_eq!(page["limit"], 2);
    assert_eq!(page["offset"], 1);
    let got: Vec<&str> = page["clips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert_eq!(got, vec![ids[1].as_str(), ids[2].as_str()]);
    let (_, all) = app.get_json("/collections/page/clips").await;
    let got: Vec<&str> = all["clips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert_eq!(got, ids.iter().map(String::as_str).collect::<Vec<_>>());
}

#[tokio::test]
async fn a_deleted_clip_is_gone_and_can_be_uploaded_again() {
    let app = spawn_app().await;
    let (_, bytes) = bandai(1).remove(0);
    let c: serde_json::Value = app
        .upload_raw("del", "a", bytes.clone())
        .await
        .json()
        .await
        .unwrap();
    let id = c["id"].as_str().unwrap();
    let r = app
        .client
        .delete(app.url(&format!("/collections/del/clips/{id}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let r = app
        .client
        .get(app.url(&format!("/collections/del/clips/{id}")))
        .send()
        .await
        .unwrap();
    expect_error(r, 404, "clip_not_found").await;
    let r = app
        .client
        .delete(app.url(&format!("/collections/del/clips/{id}")))
        .send()
        .await
        .unwrap();
    expect_error(r, 404, "clip_not_found").await;
    assert_eq!(app.clip_total("del").await, 0);
    let again = app.upload_raw("del", "a", bytes).await;
    assert_eq!(
        again.status().as_u16(),
        201,
        "the hash index forgot the deleted clip"
    );
}
