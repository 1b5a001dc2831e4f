use crate::helpers::*;
use motiondb::config::Config;

#[tokio::test]
async fn a_restarted_server_returns_every_clip_byte_for_byte() {
    let app = spawn_app().await;
    let files = bandai(12);
    let mut ids = Vec::new();
    for (name, bytes) in &files[..8] {
        let c: serde_json::Value = app
            .upload_raw("keep", name, bytes.clone())
            .await
            .json()
            .await
            .unwrap();
        ids.push(c["id"].as_str().unwrap().to_owned());
    }
    let parts: Vec<(&str, Vec<u8>)> = files[8..]
        .iter()
        .map(|(n, b)| (n.as_str(), b.clone()))
        .collect();
    let body: serde_json::Value = app
        .upload_multipart("keep", &parts)
        .await
        .json()
        .await
        .unwrap();
    ids.extend(
        body["clips"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c["id"].as_str().unwrap().to_owned()),
    );

    let (dir, tmp) = app.stop().await;
    let app = spawn_app_with(Config::for_data_dir(dir)).await;
    assert_eq!(app.clip_total("keep").await, files.len() as u64);
    for (id, (name, bytes)) in ids.iter().zip(&files) {
        let got = app
            .client
            .get(app.url(&format!("/collections/keep/clips/{id}/bvh")))
            .send()
            .await
            .unwrap();
        assert_eq!(got.status().as_u16(), 200);
        assert_eq!(
            got.bytes().await.unwrap().as_ref(),
            bytes.as_slice(),
            "{name}"
        );
    }
    // New ids after a restart never collide with old ones.
    let (_, extra) = bandai(13).pop().unwrap();
    let c: serde_json::Value = app
        .upload_raw("keep", "new", extra)
        .await
        .json()
        .await
        .unwrap();
    assert!(!ids.contains(&c["id"].as_str().unwrap().to_owned()));
    app.stop().await;
    drop(tmp);
}
