//! Playback positions: `GET .../clips/{id}/positions` for a stored clip and
//! `POST /positions` for a clip in the body, checked against forward
//! kinematics computed here with nalgebra, not with the code under test.

use nalgebra::{Rotation3, Vector3};
use serde_json::Value;

use crate::helpers::*;

const A_ANGLES: [f64; 3] = [30.0, -50.0, 70.0];
const B_ANGLES: [f64; 3] = [15.0, 25.0, -35.0];
const B_OFFSET: [f64; 3] = [1.0, 2.0, 3.0];
const SITE: [f64; 3] = [0.0, 0.0, 4.0];

/// Root A with position channels and rotations in `a_order`; child B at
/// `B_OFFSET` with rotations in `b_order` and an End Site at `SITE`; frame
/// time 0.1 s. Frame `f` moves A to `(f, 10 + f, -f)` and turns A and B by
/// `A_ANGLES` and `B_ANGLES` scaled by `f / 2` (frame 0 is the rest pose).
fn two_joint_bvh(a_order: &str, b_order: &str, frames: usize) -> Vec<u8> {
    let channels = |order: &str| {
        order
            .chars()
            .map(|c| format!("{c}rotation"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    let mut text = format!(
        "HIERARCHY\nROOT A\n{{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition {}\n  JOINT B\n  {{\n    OFFSET {} {} {}\n    CHANNELS 3 {}\n    End Site\n    {{\n      OFFSET {} {} {}\n    }}\n  }}\n}}\nMOTION\nFrames: {frames}\nFrame Time: 0.1\n",
        channels(a_order),
        B_OFFSET[0],
        B_OFFSET[1],
        B_OFFSET[2],
        channels(b_order),
        SITE[0],
        SITE[1],
        SITE[2],
    );
    for f in 0..frames {
        let (a, b) = angles(a_order, b_order, f);
        let p = root(f);
        let row: Vec<String> = p
            .iter()
            .chain(&a)
            .chain(&b)
            .map(|v| v.to_string())
            .collect();
        text += &row.join(" ");
        text.push('\n');
    }
    text.into_bytes()
}

fn root(f: usize) -> [f64; 3] {
    let f = f as f64;
    [f, 10.0 + f, -f]
}

/// The channel values of frame `f`, in each joint's channel order.
fn angles(a_order: &str, b_order: &str, f: usize) -> ([f64; 3], [f64; 3]) {
    let scale = f as f64 / 2.0;
    let pick = |order: &str, by_axis: [f64; 3]| {
        let mut out = [0.0; 3];
        for (k, c) in order.chars().enumerate() {
            out[k] = by_axis["XYZ".find(c).unwrap()] * scale;
        }
        out
    };
    (pick(a_order, A_ANGLES), pick(b_order, B_ANGLES))
}

/// Rotations about each listed axis multiplied in channel order.
fn rotation(order: &str, values: [f64; 3]) -> Rotation3<f64> {
    order
        .chars()
        .zip(values)
        .fold(Rotation3::identity(), |r, (axis, deg)| {
            let axis = match axis {
                'X' => Vector3::x_axis(),
                'Y' => Vector3::y_axis(),
                _ => Vector3::z_axis(),
            };
            r * Rotation3::from_axis_angle(&axis, deg.to_radians())
        })
}

/// World positions of A, B and B's End Site in frame `f`.
fn expected(a_order: &str, b_order: &str, f: usize) -> [Vector3<f64>; 3] {
    let (a, b) = angles(a_order, b_order, f);
    let ra = rotation(a_order, a);
    let rb = rotation(b_order, b);
    let pa = Vector3::from(root(f));
    let pb = pa + ra * Vector3::from(B_OFFSET);
    let site = pb + ra * rb * Vector3::from(SITE);
    [pa, pb, site]
}

fn point(row: &Value, i: usize) -> Vector3<f64> {
    let v = |k: usize| row[3 * i + k].as_f64().expect("a number");
    Vector3::new(v(0), v(1), v(2))
}

#[track_caller]
fn assert_near(got: Vector3<f64>, want: Vector3<f64>, what: &str) {
    // The answer is f32: seven digits.
    assert!(
        (got - want).norm() < 1e-4,
        "{what}: got {got:?}, expected {want:?}"
    );
}

async fn post_positions(app: &TestApp, query: &str, body: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/positions{query}")))
        .header("content-type", "application/octet-stream")
        .body(body)
        .send()
        .await
        .unwrap()
}

#[tokio::test]
async fn every_rotation_order_of_either_joint_gives_the_positions_nalgebra_computes() {
    let app = spawn_app().await;
    let orders = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"];
    for (i, a_order) in orders.iter().enumerate() {
        // B's order differs from A's: each joint turns by its own order.
        let b_order = orders[(i + 3) % 6];
        let r = post_positions(&app, "?fps=10", two_joint_bvh(a_order, b_order, 5)).await;
        assert_eq!(r.status().as_u16(), 200);
        let d: Value = r.json().await.unwrap();
        assert_eq!(d["frames"], 5);
        for f in 0..5 {
            let [pa, pb, site] = expected(a_order, b_order, f);
            let what = format!("{a_order}/{b_order} frame {f}");
            assert_near(point(&d["positions"][f], 0), pa, &format!("{what} A"));
            assert_near(point(&d["positions"][f], 1), pb, &format!("{what} B"));
            assert_near(
                point(&d["end_site_positions"][f], 0),
                site,
                &format!("{what} End Site"),
            );
        }
    }
}

#[tokio::test]
async fn a_stored_clip_answers_its_skeleton_and_positions_resampled_to_the_asked_rate() {
    let app = spawn_app().await;
    app.create_paper_collection("play").await;
    let r = app
        .upload_raw("play", "two.bvh", two_joint_bvh("ZXY", "YZX", 7))
        .await;
    assert_eq!(r.status().as_u16(), 201);
    let id = r.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let path = format!("/collections/play/clips/{id}/positions");

    // The default rate (30 fps) keeps every frame of a 10 fps clip.
    let (status, d) = app.get_json(&path).await;
    assert_eq!(status, 200, "{d}");
    assert_eq!(d["id"], id.as_str());
    assert_eq!(d["name"], "two.bvh");
    assert_eq!(d["joints"], serde_json::json!(["A", "B"]));
    assert_eq!(d["parents"], serde_json::json!([null, 0]));
    assert_eq!(d["end_sites"], serde_json::json!([1]));
    assert_eq!(
        (
            d["source_frames"].as_u64(),
            d["stride"].as_u64(),
            d["frames"].as_u64()
        ),
        (Some(7), Some(1), Some(7))
    );
    assert_eq!(d["frame_time"], 0.1);

    // At most 5 fps: every second frame, the first included.
    let (status, d) = app.get_json(&format!("{path}?fps=5")).await;
    assert_eq!(status, 200, "{d}");
    assert_eq!(
        (d["stride"].as_u64(), d["frames"].as_u64()),
        (Some(2), Some(4))
    );
    assert!((d["frame_time"].as_f64().unwrap() - 0.2).abs() < 1e-12);
    let rows = d["positions"].as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(row.as_array().unwrap().len(), 6);
        let [pa, pb, site] = expected("ZXY", "YZX", 2 * k);
        assert_near(point(row, 0), pa, "A");
        assert_near(point(row, 1), pb, "B");
        assert_near(point(&d["end_site_positions"][k], 0), site, "End Site");
    }
    // 3 fps needs every fourth frame (every third would be 3.33 fps).
    let (_, d) = app.get_json(&format!("{path}?fps=3")).await;
    assert_eq!(
        (d["stride"].as_u64(), d["frames"].as_u64()),
        (Some(4), Some(2))
    );
}

#[tokio::test]
async fn a_sample_clip_answers_one_row_per_frame_for_its_22_joints_and_5_end_sites() {
    let app = spawn_app().await;
    let (name, bytes) = bandai(1).remove(0);
    let r = app.upload_raw("bandai", &name, bytes).await;
    let clip: Value = r.json().await.unwrap();
    let (status, d) = app
        .get_json(&format!(
            "/collections/bandai/clips/{}/positions?fps=15",
            clip["id"].as_str().unwrap()
        ))
        .await;
    assert_eq!(status, 200);
    assert_eq!(d["joints"].as_array().unwrap().len(), 22);
    assert_eq!(d["stride"], 2, "30 fps at most 15");
    let frames = d["frames"].as_u64().unwrap() as usize;
    assert_eq!(
        frames,
        clip["frames"].as_u64().unwrap().div_ceil(2) as usize
    );
    let rows = d["positions"].as_array().unwrap();
    assert_eq!(rows.len(), frames);
    assert!(rows.iter().all(|r| r.as_array().unwrap().len() == 66));
    assert!(
        d["end_site_positions"]
            .as_array()
            .unwrap()
            .iter()
            .all(|r| r.as_array().unwrap().len() == 15)
    );
}

#[tokio::test]
async fn unknown_clips_are_404_and_bad_rates_are_400_naming_fps() {
    let app = spawn_app().await;
    app.create_paper_collection("play").await;
    let r = app
        .upload_raw("play", "two.bvh", two_joint_bvh("XYZ", "XYZ", 3))
        .await;
    let id = r.json::<Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();

    let r = app
        .client
        .get(app.url("/collections/play/clips/00000000000000ff/positions"))
        .send()
        .await
        .unwrap();
    expect_error(r, 404, "clip_not_found").await;
    let r = app
        .client
        .get(app.url(&format!("/collections/nowhere/clips/{id}/positions")))
        .send()
        .await
        .unwrap();
    expect_error(r, 404, "collection_not_found").await;

    for fps in ["0", "241", "-3", "2.5", "abc", ""] {
        let r = app
            .client
            .get(app.url(&format!("/collections/play/clips/{id}/positions?fps={fps}")))
            .send()
            .await
            .unwrap();
        let e = expect_error(r, 400, "invalid_parameter").await;
        assert_eq!(e["field"], "fps", "fps={fps}: {e}");
        let r = post_positions(&app, &format!("?fps={fps}"), two_joint_bvh("XYZ", "XYZ", 3)).await;
        assert_eq!(
            expect_error(r, 400, "invalid_parameter").await["field"],
            "fps"
        );
    }
    for fps in ["1", "240"] {
        let (status, _) = app
            .get_json(&format!("/collections/play/clips/{id}/positions?fps={fps}"))
            .await;
        assert_eq!(status, 200, "fps={fps}");
    }
}

#[tokio::test]
async fn a_posted_clip_that_does_not_parse_is_400_with_its_line_and_nothing_is_stored() {
    let app = spawn_app().await;
    let r = post_positions(
        &app,
        "",
        b"HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n".to_vec(),
    )
    .await;
    let e = expect_error(r, 400, "invalid_bvh").await;
    assert_eq!(e["line"], 5);
    let form = reqwest::multipart::Form::new()
        .part(
            "file",
            reqwest::multipart::Part::bytes(two_joint_bvh("XYZ", "XYZ", 2)).file_name("a.bvh"),
        )
        .part(
            "file",
            reqwest::multipart::Part::bytes(two_joint_bvh("XYZ", "XYZ", 3)).file_name("b.bvh"),
        );
    let r = app
        .client
        .post(app.url("/positions"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    expect_error(r, 400, "invalid_body").await;
    // A posted clip is named by its file name and never stored.
    let form = reqwest::multipart::Form::new().part(
        "file",
        reqwest::multipart::Part::bytes(two_joint_bvh("XYZ", "XYZ", 3)).file_name("query.bvh"),
    );
    let r = app
        .client
        .post(app.url("/positions"))
        .multipart(form)
        .send()
        .await
        .unwrap();
    let d: Value = r.json().await.unwrap();
    assert_eq!(d["name"], "query.bvh");
    assert!(d.get("id").is_none());
    let (_, all) = app.get_json("/collections").await;
    assert_eq!(all["collections"], serde_json::json!([]));
}
