//! Many rigs in one collection (issue 14): a default collection takes a
//! Bandai clip and CMU-rig clips from ../shared/data/bvh-corpus, the clip
//! view shows each one's rig, its index spans both, and a skeleton that
//! does not map onto the canonical body answers 422 naming the canonical
//! joints not found, storing nothing; the paper preset (one skeleton) is
//! refused for such a collection.

use crate::helpers::*;
use crate::search::wait_ready;

async fn rig_of(app: &TestApp, collection: &str, id: &str) -> serde_json::Value {
    let (status, clip) = app
        .get_json(&format!("/collections/{collection}/clips/{id}"))
        .await;
    assert_eq!(status, 200, "{clip}");
    clip["rig"].clone()
}

#[tokio::test]
async fn a_collection_takes_bandai_and_cmu_rigs_shows_each_rig_and_refuses_an_unmappable_file() {
    let app = spawn_app().await;
    let (_, walk) = bandai(1).remove(0);
    let r = app.upload_raw("rigs", "bandai", walk).await;
    assert_eq!(r.status().as_u16(), 201);
    let bandai_id = r.json::<serde_json::Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();
    let r = app
        .upload_raw("rigs", "cmu", corpus("bvh11__131_01.bvh"))
        .await;
    assert_eq!(r.status().as_u16(), 201, "a CMU clip beside a Bandai one");
    let cmu_id = r.json::<serde_json::Value>().await.unwrap()["id"]
        .as_str()
        .unwrap()
        .to_owned();

    let rig = rig_of(&app, "rigs", &bandai_id).await;
    assert_eq!(rig["family"], "bandai", "{rig}");
    assert_eq!(rig["method"], "names");
    assert_eq!(rig["up_axis"], "y");
    assert_eq!(rig["joints"], 22);
    assert_eq!(rig["mapped"]["left_hip"], "UpperLeg_L");
    assert_eq!(rig["mapped"].as_object().unwrap().len(), 21);
    let rig = rig_of(&app, "rigs", &cmu_id).await;
    assert_eq!(rig["family"], "cmu", "{rig}");
    assert_eq!(rig["method"], "names");
    assert_eq!(rig["up_axis"], "y");
    // bvh11's CMU file names its thighs LeftHip / RightHip.
    assert_eq!(rig["mapped"]["left_hip"], "LeftHip", "{rig}");
    assert_eq!(rig["mapped"]["right_knee"], "RightKnee", "{rig}");
    assert_eq!(rig["mapped"]["pelvis"], "Hips", "{rig}");
    assert!(rig["joints"].as_u64().unwrap() > 22, "{rig}");

    // A tiny corpus file (2 joints) maps onto no body: 422 naming the
    // missing canonical joints and the file; nothing stored.
    let err = expect_error(
        app.upload_raw("rigs", "tiny", corpus("bvh_anim__test_simple.bvh"))
            .await,
        422,
        "skeleton_unmapped",
    )
    .await;
    let message = err["message"].as_str().unwrap();
    assert!(
        message.contains("left_knee") && message.contains("right_hand"),
        "{err}"
    );
    assert_eq!(err["file"], "tiny", "{err}");
    assert_eq!(app.clip_total("rigs").await, 2);

    // The paper preset's angles need one skeleton: refused, nothing changed.
    let r = app
        .client
        .put(app.url("/collections/rigs"))
        .body(r#"{"preset": "paper"}"#)
        .send()
        .await
        .unwrap();
    expect_error(r, 409, "mixed_rigs").await;
    let (_, c) = app.get_json("/collections/rigs").await;
    assert_eq!(c["settings"]["preset"], "default", "{c}");

    // One multipart batch of both rigs, then an index over them all that
    // a CMU clip queries.
    let mut parts: Vec<(String, Vec<u8>)> = bandai(4).into_iter().skip(1).collect();
    parts.push(("cmu-walk.bvh".into(), corpus("pybvh__cmu_12_01_walk.bvh")));
    let parts: Vec<(&str, Vec<u8>)> = parts.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    let r = app.upload_multipart("rigs", &parts).await;
    assert_eq!(r.status().as_u16(), 201);
    assert_eq!(app.clip_total("rigs").await, 6);
    wait_ready(&app, "rigs").await;
    let (status, a) = app
        .get_json(&format!("/collections/rigs/clips/{cmu_id}/similar"))
        .await;
    assert_eq!(status, 200, "{a}");
    assert_eq!(a["clips"].as_array().unwrap().len(), 5, "{a}");
}

#[tokio::test]
async fn joint_overrides_in_the_settings_map_the_collections_rigs() {
    let app = spawn_app().await;
    let put = |name: &'static str, body: serde_json::Value| {
        let app = &app;
        async move {
            app.client
                .put(app.url(&format!("/collections/{name}")))
                .json(&body)
                .send()
                .await
                .unwrap()
        }
    };
    // The arms' sides swapped by override (a rig whose L and R are the
    // wrong way round): the clip view says so and names them.
    let r = put(
        "ov",
        serde_json::json!({"rig": {
            "left_clavicle": "Shoulder_R", "left_upper_arm": "UpperArm_R",
            "left_forearm": "LowerArm_R", "left_hand": "Hand_R",
            "right_clavicle": "Shoulder_L", "right_upper_arm": "UpperArm_L",
            "right_forearm": "LowerArm_L", "right_hand": "Hand_L",
        }}),
    )
    .await;
    assert!(r.status().is_success(), "{}", r.status());
    let (_, walk) = bandai(1).remove(0);
    let r = app.upload_raw("ov", "bandai", walk.clone()).await;
    let status = r.status().as_u16();
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{body}");
    let id = body["id"].as_str().unwrap().to_owned();
    let rig = rig_of(&app, "ov", &id).await;
    assert_eq!(rig["method"], "override", "{rig}");
    assert_eq!(rig["mapped"]["left_hand"], "Hand_R", "{rig}");
    assert_eq!(rig["mapped"]["right_hand"], "Hand_L", "{rig}");
    let (_, c) = app.get_json("/collections/ov").await;
    assert_eq!(c["settings"]["rig"]["left_hand"], "Hand_R", "{c}");

    // An unknown canonical joint is a bad setting.
    let r = put(
        "ov2",
        serde_json::json!({"rig": {"left_elbow": "LowerArm_L"}}),
    )
    .await;
    let e = expect_error(r, 400, "invalid_settings").await;
    assert!(e["message"].as_str().unwrap().contains("left_elbow"), "{e}");

    // An override naming a joint the skeleton lacks: the upload answers
    // 422 naming it, and nothing is stored.
    let r = put(
        "ov3",
        serde_json::json!({"rig": {"left_hand": "NoSuchJoint"}}),
    )
    .await;
    assert!(r.status().is_success());
    let e = expect_error(
        app.upload_raw("ov3", "bandai", walk).await,
        422,
        "skeleton_unmapped",
    )
    .await;
    assert!(
        e["message"].as_str().unwrap().contains("NoSuchJoint"),
        "{e}"
    );
    assert_eq!(app.clip_total("ov3").await, 0);
}
