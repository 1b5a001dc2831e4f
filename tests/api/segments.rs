//! Segment search over HTTP: a long take uploaded beside short clips,
//! found by a clip it holds and by a range of itself.

use crate::helpers::*;
use crate::search::wait_ready;

use motiondb::core::bvh::{Clip, ParseLimits, parse, write};

/// Three sample clips of different contents played back to back, as BVH
/// text; the first frame of each part.
fn long_take(files: &[(String, Vec<u8>)]) -> (Vec<u8>, Vec<usize>) {
    let parts: Vec<Clip> = files
        .iter()
        .map(|(_, b)| parse(b, &ParseLimits::default()).unwrap())
        .collect();
    let refs: Vec<&Clip> = parts.iter().collect();
    let (take, starts) = crate::support::data::back_to_back(&refs);
    (write(&take).into_bytes(), starts)
}

#[tokio::test]
async fn a_clip_finds_its_moment_in_a_long_take_and_a_range_finds_the_clip() {
    let app = spawn_app().await;
    let files = bandai(350);
    // 39 clips of the sample and a take of three others.
    let short: Vec<(String, Vec<u8>)> = files.iter().step_by(9).take(40).cloned().collect();
    let in_take: Vec<(String, Vec<u8>)> =
        [100, 200, 300].iter().map(|&i| files[i].clone()).collect();
    let (take, starts) = long_take(&in_take);
    let mut parts: Vec<(&str, Vec<u8>)> =
        short.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    parts.push(("take.bvh", take.clone()));
    // The middle part of the take also stored on its own.
    parts.push((in_take[1].0.as_str(), in_take[1].1.clone()));
    assert_eq!(
        app.upload_multipart("long", &parts).await.status().as_u16(),
        201
    );
    let status = wait_ready(&app, "long").await;
    assert_eq!(status["clips"], short.len() as u64 + 2);

    let (_, list) = app.get_json("/collections/long/clips?limit=100").await;
    let id_of = |name: &str| {
        list["clips"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == name)
            .unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned()
    };
    let take_id = id_of("take.bvh");
    let part_id = id_of(&in_take[1].0);

    // The middle part, uploaded as a query, finds its copy and its range
    // in the take.
    let r = app
        .client
        .post(app.url("/collections/long/search/segments?limit=5"))
        .body(in_take[1].1.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let a: serde_json::Value = r.json().await.unwrap();
    assert_eq!(a["generation"], status["generation"]);
    let hits = a["segments"].as_array().unwrap();
    assert!(!hits.is_empty() && hits.len() <= 5);
    assert_eq!(hits[0]["id"], part_id.as_str(), "{a}");
    let part_frames = parse(&in_take[1].1, &ParseLimits::default())
        .unwrap()
        .frames as u64;
    assert_eq!(
        (hits[0]["start"].as_u64(), hits[0]["end"].as_u64()),
        (Some(0), Some(part_frames))
    );
    let in_take_hit = hits
        .iter()
        .find(|h| h["id"] == take_id.as_str())
        .expect("the take");
    let (s, e) = (
        in_take_hit["start"].as_u64().unwrap(),
        in_take_hit["end"].as_u64().unwrap(),
    );
    let (ts, te) = (starts[1] as u64, starts[1] as u64 + part_frames);
    assert!(
        s.abs_diff(ts) <= 8 && e.abs_diff(te) <= 8,
        "{s}..{e} against {ts}..{te}"
    );
    let ft = in_take_hit["start_s"].as_f64().unwrap() / s.max(1) as f64;
    assert!(
        s == 0 || (ft - 1.0 / 30.0).abs() < 1e-3,
        "start_s is start in seconds"
    );
    for h in hits {
        assert!(h["score"].as_f64().unwrap().is_finite());
        assert!(h["distance"].as_f64().unwrap() >= 0.0);
        assert!(h["end"].as_u64() > h["start"].as_u64());
    }

    // The take's middle range as the query: the range itself first, at no
    // distance, then the stored part.
    let (status_code, b) = app
        .get_json(&format!(
            "/collections/long/clips/{take_id}/segments/similar?start={ts}&end={te}&limit=5"
        ))
        .await;
    assert_eq!(status_code, 200, "{b}");
    assert_eq!(b["query"]["id"], take_id.as_str());
    let hits = b["segments"].as_array().unwrap();
    assert_eq!(hits[0]["id"], take_id.as_str(), "{b}");
    let (s0, e0) = (
        hits[0]["start"].as_u64().unwrap(),
        hits[0]["end"].as_u64().unwrap(),
    );
    let common = e0.min(te).saturating_sub(s0.max(ts));
    let iou = common as f64 / (e0.max(te) - s0.min(ts)) as f64;
    assert!(
        iou >= 0.8,
        "the range itself first: {s0}..{e0} against {ts}..{te}"
    );
    assert_eq!(hits[1]["id"], part_id.as_str(), "{b}");
    // With exclude_self the range is left out and the stored part is first.
    let (_, b) = app
        .get_json(&format!(
            "/collections/long/clips/{take_id}/segments/similar?start={ts}&end={te}&limit=5&exclude_self=true"
        ))
        .await;
    let hits = b["segments"].as_array().unwrap();
    assert_eq!(hits[0]["id"], part_id.as_str(), "{b}");
    for h in hits.iter().filter(|h| h["id"] == take_id.as_str()) {
        let (s, e) = (h["start"].as_u64().unwrap(), h["end"].as_u64().unwrap());
        let common = e.min(te).saturating_sub(s.max(ts));
        assert!(
            2 * common <= (e - s).min(te - ts),
            "own range left out: {s}..{e}"
        );
    }

    // Bad ranges and limits answer 400 naming the parameter.
    for (query, field) in [
        (format!("start={te}&end={ts}"), "start"),
        ("start=0&end=99999999".to_owned(), "end"),
        ("limit=0".to_owned(), "limit"),
        ("limit=101".to_owned(), "limit"),
    ] {
        let r = app
            .client
            .get(app.url(&format!(
                "/collections/long/clips/{take_id}/segments/similar?{query}"
            )))
            .send()
            .await
            .unwrap();
        let body = expect_error(r, 400, "invalid_parameter").await;
        assert_eq!(body["field"], field, "{query}: {body}");
    }
    let r = app
        .client
        .get(app.url("/collections/long/clips/00000000deadbeef/segments/similar"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 404);
}
