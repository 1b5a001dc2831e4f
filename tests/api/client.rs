//! `motiondb import` / `export` (src/client.rs) against the real server:
//! the summary of a folder with good, duplicate and broken files, a rerun
//! that uploads nothing, an export identical to the originals, and the
//! command line's output and exit status.

use std::path::{Path, PathBuf};

use motiondb::client::{self, Progress, Remote, RemoteArgs};

use crate::helpers::{TestApp, bandai, corpus, spawn_app};

fn remote(app: &TestApp, collection: &str, api_key: Option<&str>) -> Remote {
    Remote::new(&RemoteArgs {
        collection: collection.into(),
        server: app.base.clone(),
        api_key: api_key.map(str::to_owned),
    })
    .expect("remote")
}

/// A folder of four good clips (one with an upper-case extension, one in a
/// subfolder), a copy of one of them, a truncated file, a clip of another
/// skeleton, and files that are not imported (not `.bvh`, hidden).
fn library(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let clips = bandai(4);
    std::fs::create_dir_all(root.join("sub")).unwrap();
    let good = vec![
        (root.join("a-walk.bvh"), clips[0].1.clone()),
        (root.join("b-run.BVH"), clips[1].1.clone()),
        (root.join("sub/c-jump.bvh"), clips[2].1.clone()),
        (root.join("sub/d-kick.bvh"), clips[3].1.clone()),
    ];
    for (p, b) in &good {
        std::fs::write(p, b).unwrap();
    }
    std::fs::write(root.join("e-copy-of-walk.bvh"), &clips[0].1).unwrap();
    std::fs::write(root.join("f-truncated.bvh"), &clips[1].1[..600]).unwrap();
    std::fs::write(
        root.join("g-unmappable.bvh"),
        corpus("bvh_anim__test_simple.bvh"),
    )
    .unwrap();
    std::fs::write(root.join("notes.txt"), b"not a clip").unwrap();
    std::fs::write(root.join(".hidden.bvh"), b"left out").unwrap();
    good
}

/// A fresh server and the folder of `library`, under a temp folder that
/// lives as long as the returned guard.
async fn app_with_library() -> (TestApp, tempfile::TempDir, PathBuf, Vec<(PathBuf, Vec<u8>)>) {
    let app = spawn_app().await;
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("lib");
    let good = library(&root);
    (app, tmp, root, good)
}

fn names(paths: &[PathBuf], root: &Path) -> Vec<String> {
    paths
        .iter()
        .map(|p| p.strip_prefix(root).unwrap().to_string_lossy().into_owned())
        .collect()
}

#[tokio::test]
async fn import_reports_stored_duplicate_and_rejected_files_and_a_rerun_uploads_nothing() {
    let (app, _tmp, root, _) = app_with_library().await;
    let remote = remote(&app, "lib", None);

    let first = client::import(&remote, &root, 2, &mut Progress::hidden())
        .await
        .expect("import runs");
    assert_eq!(
        names(&first.stored, &root),
        [
            "a-walk.bvh",
            "b-run.BVH",
            "sub/c-jump.bvh",
            "sub/d-kick.bvh"
        ]
    );
    assert_eq!(names(&first.duplicates, &root), ["e-copy-of-walk.bvh"]);
    assert!(first.skipped.is_empty());
    let rejected: Vec<(String, u16, &str)> = first
        .rejected
        .iter()
        .map(|(p, r)| {
            (
                p.strip_prefix(&root)
                    .unwrap()
                    .to_string_lossy()
                    .into_owned(),
                r.status,
                r.code.as_str(),
            )
        })
        .collect();
    assert_eq!(
        rejected,
        [
            ("f-truncated.bvh".to_owned(), 400, "invalid_bvh"),
            ("g-unmappable.bvh".to_owned(), 422, "skeleton_unmapped")
        ]
    );
    let truncated = &first.rejected[0].1;
    assert!(
        truncated.line.is_some() && !truncated.message.is_empty(),
        "{truncated:?}"
    );
    assert_eq!(app.clip_total("lib").await, 4);

    let (_, before) = app.get_json("/collections/lib").await;
    let second = client::import(&remote, &root, 2, &mut Progress::hidden())
        .await
        .expect("rerun");
    assert!(
        second.stored.is_empty() && second.duplicates.is_empty(),
        "{second:?}"
    );
    assert_eq!(
        names(&second.skipped, &root),
        [
            "a-walk.bvh",
            "b-run.BVH",
            "e-copy-of-walk.bvh",
            "sub/c-jump.bvh",
            "sub/d-kick.bvh"
        ]
    );
    assert_eq!(
        second.rejected.len(),
        2,
        "broken files are tried again: they are not there"
    );
    let (_, after) = app.get_json("/collections/lib").await;
    assert_eq!(before, after, "the rerun changed the collection");
}

#[tokio::test]
async fn export_writes_every_original_file_back_byte_for_byte() {
    let (app, tmp, root, good) = app_with_library().await;
    let remote = remote(&app, "lib", None);
    client::import(&remote, &root, 2, &mut Progress::hidden())
        .await
        .expect("import runs");
    // Two clips of one name, and one named by the server.
    let extra = bandai(6);
    assert_eq!(
        app.upload_raw("lib", "a-walk.bvh", extra[4].1.clone())
            .await
            .status(),
        201
    );
    let unnamed = app
        .client
        .post(app.url("/collections/lib/clips"))
        .header("content-type", "application/octet-stream")
        .body(extra[5].1.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(unnamed.status(), 201);

    let out = tmp.path().join("out");
    let summary = client::export(&remote, &out, &mut Progress::hidden())
        .await
        .expect("export runs");
    assert_eq!(summary.written.len(), 6);
    let mut expected: Vec<(String, Vec<u8>)> = good
        .iter()
        .map(|(p, b)| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                b.clone(),
            )
        })
        .collect();
    let (_, listing) = app.get_json("/collections/lib/clips").await;
    let clips = listing["clips"].as_array().unwrap();
    let second_walk = clips[4]["id"].as_str().unwrap();
    let server_named = clips[5]["name"].as_str().unwrap();
    expected.push((format!("a-walk-{second_walk}.bvh"), extra[4].1.clone()));
    expected.push((format!("{server_named}.bvh"), extra[5].1.clone()));
    let mut written: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    written.sort();
    let mut want: Vec<String> = expected.iter().map(|(n, _)| n.clone()).collect();
    want.sort();
    assert_eq!(written, want);
    for (name, bytes) in &expected {
        assert!(
            std::fs::read(out.join(name)).unwrap() == *bytes,
            "{name} differs from the original"
        );
    }

    let again = client::export(&remote, &out, &mut Progress::hidden())
        .await
        .expect("second export");
    assert!(again.written.is_empty() && again.unchanged.len() == 6);
    std::fs::write(out.join("a-walk.bvh"), b"edited").unwrap();
    let err = client::export(&remote, &out, &mut Progress::hidden())
        .await
        .expect_err("a changed file is not overwritten");
    assert!(err.to_string().contains("a-walk.bvh"), "{err}");
    assert_eq!(std::fs::read(out.join("a-walk.bvh")).unwrap(), b"edited");
}

async fn run_cli(args: Vec<String>) -> std::process::Output {
    tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_motiondb"))
            .args(args)
            .env_remove("MOTIONDB_API_KEY")
            .output()
            .expect("motiondb runs")
    })
    .await
    .unwrap()
}

#[tokio::test]
async fn the_import_command_lists_each_rejection_and_exits_1_then_export_exits_0() {
    let (app, tmp, root, _) = app_with_library().await;
    let dir = root.to_string_lossy().into_owned();
    let out = run_cli(vec![
        "import".into(),
        dir.clone(),
        "--collection".into(),
        "cli".into(),
        "--server".into(),
        app.base.clone(),
    ])
    .await;
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(
        out.status.code(),
        Some(1),
        "stdout {stdout} stderr {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("stored 4, already there 0, duplicate 1, rejected 2"),
        "{stdout}"
    );
    let line = stdout
        .lines()
        .find(|l| l.contains("f-truncated.bvh"))
        .expect("the truncated file is listed");
    assert!(
        line.starts_with("rejected ") && line.contains("400 invalid_bvh") && line.contains("line "),
        "{line}"
    );
    assert!(
        stdout
            .lines()
            .any(|l| l.contains("g-unmappable.bvh") && l.contains("422 skeleton_unmapped")),
        "{stdout}"
    );

    let export_dir = tmp.path().join("out").to_string_lossy().into_owned();
    let out = run_cli(vec![
        "export".into(),
        "--collection".into(),
        "cli".into(),
        export_dir,
        "--server".into(),
        app.base.clone(),
    ])
    .await;
    assert_eq!(
        out.status.code(),
        Some(0),
        "stderr {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("written 4, unchanged 0"));

    let out = run_cli(vec![
        "import".into(),
        dir,
        "--collection".into(),
        "cli".into(),
        "--server".into(),
        "http://127.0.0.1:1".into(),
    ])
    .await;
    assert_eq!(
        out.status.code(),
        Some(2),
        "an unreachable server stops the run"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot reach the server"));
}

#[tokio::test]
async fn the_client_sends_its_api_key_as_a_bearer_token() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let base = format!("http://{}", listener.local_addr().unwrap());
    let server = tokio::spawn(async move {
        let (mut s, _) = listener.accept().await.unwrap();
        let mut buf = Vec::new();
        let mut chunk = [0u8; 1024];
        while !buf.windows(4).any(|w| w == b"\r\n\r\n") {
            let n = s.read(&mut chunk).await.unwrap();
            assert!(n > 0, "the request ended before its headers");
            buf.extend_from_slice(&chunk[..n]);
        }
        let body = r#"{"error":{"code":"collection_not_found","message":"no collection"}}"#;
        let resp = format!(
            "HTTP/1.1 404 Not Found\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
        s.write_all(resp.as_bytes()).await.unwrap();
        String::from_utf8_lossy(&buf).into_owned()
    });
    let remote = Remote::new(&RemoteArgs {
        collection: "c".into(),
        server: base,
        api_key: Some("s3cret".into()),
    })
    .unwrap();
    assert!(
        remote
            .list_clips()
            .await
            .expect("an unknown collection lists as empty")
            .is_empty()
    );
    let request = server.await.unwrap().to_ascii_lowercase();
    assert!(
        request.contains("\r\nauthorization: bearer s3cret\r\n"),
        "{request}"
    );
}
