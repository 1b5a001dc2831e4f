//! The web page's files as the binary serves them, and the API features the
//! page relies on: the name filter of the clip list and the query's path
//! through the pose space.

use serde_json::Value;

use crate::helpers::*;
use crate::search::wait_ready;

async fn get(app: &TestApp, path: &str, etag: Option<&str>) -> reqwest::Response {
    let mut req = app.client.get(app.url(path));
    if let Some(e) = etag {
        req = req.header("if-none-match", e);
    }
    req.send().await.unwrap()
}

fn header(r: &reqwest::Response, name: &str) -> String {
    r.headers()
        .get(name)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned()
}

/// The `assets/...` URLs the page links, in order.
fn linked_assets(html: &str) -> Vec<String> {
    html.split('"')
        .filter(|s| s.starts_with("assets/"))
        .map(str::to_owned)
        .collect()
}

#[tokio::test]
async fn the_page_and_its_assets_are_served_with_their_types_and_cache_rules() {
    let app = spawn_app().await;
    let r = get(&app, "/", None).await;
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(header(&r, "content-type"), "text/html; charset=utf-8");
    assert_eq!(header(&r, "cache-control"), "no-cache");
    let etag = header(&r, "etag");
    let html = r.text().await.unwrap();
    assert!(html.contains("<canvas id=\"pose-plot\""));
    assert_eq!(
        get(&app, "/", Some(&etag)).await.status().as_u16(),
        304,
        "an unchanged page is not sent again"
    );

    let assets = linked_assets(&html);
    let names: Vec<&str> = assets
        .iter()
        .map(|a| a.trim_start_matches("assets/").split('?').next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "favicon.svg",
            "style.css",
            "api.js",
            "player.js",
            "plot.js",
            "app.js"
        ]
    );
    for url in &assets {
        assert!(url.contains("?v="), "{url} carries its version");
        let r = get(&app, &format!("/{url}"), None).await;
        assert_eq!(r.status().as_u16(), 200, "{url}");
        let expected = match url.split('?').next().unwrap().rsplit('.').next().unwrap() {
            "js" => "text/javascript; charset=utf-8",
            "css" => "text/css; charset=utf-8",
            _ => "image/svg+xml",
        };
        assert_eq!(header(&r, "content-type"), expected, "{url}");
        assert_eq!(
            header(&r, "cache-control"),
            "public, max-age=31536000, immutable",
            "{url}: a versioned URL never changes"
        );
        let etag = header(&r, "etag");
        assert!(!r.bytes().await.unwrap().is_empty());

        // Without its current version an asset is revalidated every time.
        let bare = url.split('?').next().unwrap();
        let r = get(&app, &format!("/{bare}?v=0000"), None).await;
        assert_eq!(header(&r, "cache-control"), "no-cache", "{bare}");
        let r = get(&app, &format!("/{bare}"), Some(&etag)).await;
        assert_eq!(r.status().as_u16(), 304, "{bare}");
    }
    let r = get(&app, "/assets/missing.js", None).await;
    expect_error(r, 404, "not_found").await;
}

/// `name: ['METHOD', '/path'],` lines of api.js's route table.
fn page_routes(api_js: &str) -> Vec<(String, String)> {
    api_js
        .lines()
        .filter_map(|l| {
            let (_, rest) = l.split_once(": ['")?;
            let (method, rest) = rest.split_once("', '")?;
            let (path, _) = rest.split_once("']")?;
            Some((method.to_owned(), path.to_owned()))
        })
        .collect()
}

#[tokio::test]
async fn every_request_the_page_makes_is_a_documented_route() {
    let app = spawn_app().await;
    let js = get(&app, "/assets/api.js", None)
        .await
        .text()
        .await
        .unwrap();
    let used = page_routes(&js);
    assert!(used.len() >= 10, "api.js lists its routes: {used:?}");
    let served: Vec<(String, String)> = motiondb::service::routes()
        .into_iter()
        .map(|(m, p)| (m.to_owned(), p.to_owned()))
        .collect();
    for r in &used {
        assert!(
            served.contains(r),
            "the page calls {r:?}, which the API does not serve"
        );
    }
    // And no request is built outside that table.
    for file in ["app.js", "player.js", "plot.js"] {
        let text = get(&app, &format!("/assets/{file}"), None)
            .await
            .text()
            .await
            .unwrap();
        assert!(
            !text.contains("fetch(") && !text.contains("XMLHttpRequest"),
            "{file} makes its own requests"
        );
    }
}

#[tokio::test]
async fn the_clip_list_filters_by_name_ignoring_case_and_pages_the_matches() {
    let app = spawn_app().await;
    let files = bandai(12);
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    assert_eq!(
        app.upload_multipart("lib", &parts).await.status().as_u16(),
        201
    );
    let want: Vec<&str> = files
        .iter()
        .map(|(n, _)| n.as_str())
        .filter(|n| n.contains("_active_"))
        .collect();
    assert!(
        want.len() >= 2 && want.len() < files.len(),
        "the sample's first files mix styles: {want:?}"
    );

    let (status, page) = app
        .get_json("/collections/lib/clips?name=ACTIVE&limit=1000")
        .await;
    assert_eq!(status, 200, "{page}");
    let names: Vec<&str> = page["clips"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, want, "matches in upload order");
    assert_eq!(page["total"], want.len());

    let (_, second) = app
        .get_json("/collections/lib/clips?name=active&limit=1&offset=1")
        .await;
    assert_eq!(second["total"], want.len());
    assert_eq!(second["clips"].as_array().unwrap().len(), 1);
    assert_eq!(second["clips"][0]["name"], want[1]);

    let (_, none) = app
        .get_json("/collections/lib/clips?name=no-such-clip")
        .await;
    assert_eq!(
        (
            none["total"].as_u64(),
            none["clips"].as_array().map(Vec::len)
        ),
        (Some(0), Some(0))
    );
    let (_, all) = app.get_json("/collections/lib/clips?name=%20").await;
    assert_eq!(all["total"], files.len(), "a blank filter is no filter");
}

#[tokio::test]
async fn a_search_answers_the_querys_path_through_the_pose_space_when_asked() {
    let app = spawn_app().await;
    let files = bandai(6);
    let parts: Vec<(&str, Vec<u8>)> = files[..5]
        .iter()
        .map(|(n, b)| (n.as_str(), b.clone()))
        .collect();
    assert_eq!(
        app.upload_multipart("path", &parts).await.status().as_u16(),
        201
    );
    wait_ready(&app, "path").await;
    let query = files[5].1.clone();

    let r = app
        .client
        .post(app.url("/collections/path/search?limit=2&path=true"))
        .body(query.clone())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let a: Value = r.json().await.unwrap();
    let dims = a["query"]["embedding_dims"].as_u64().unwrap() as usize;
    let path = a["query"]["path"].as_array().expect("query.path");
    let (frames, stride) = (
        a["query"]["frames"].as_u64().unwrap(),
        a["query"]["path_stride"].as_u64().unwrap(),
    );
    assert!(stride >= 1);
    assert_eq!(
        path.len() as u64,
        frames.div_ceil(stride),
        "one point per every path_stride-th query frame"
    );
    assert!(
        path.iter().all(|p| p.as_array().unwrap().len() == dims
            && p.as_array().unwrap().iter().all(Value::is_f64))
    );

    let r = app
        .client
        .post(app.url("/collections/path/search?limit=2"))
        .body(query)
        .send()
        .await
        .unwrap();
    let a: Value = r.json().await.unwrap();
    assert!(a["query"].get("path").is_none(), "the path is opt-in");

    let (_, list) = app.get_json("/collections/path/clips?limit=1").await;
    let id = list["clips"][0]["id"].as_str().unwrap();
    let (status, a) = app
        .get_json(&format!("/collections/path/clips/{id}/similar?path=true"))
        .await;
    assert_eq!(status, 200);
    assert_eq!(
        a["query"]["path"].as_array().unwrap().len() as u64,
        a["query"]["frames"]
            .as_u64()
            .unwrap()
            .div_ceil(a["query"]["path_stride"].as_u64().unwrap())
    );
    let r = app
        .client
        .get(app.url(&format!("/collections/path/clips/{id}/similar?path=maybe")))
        .send()
        .await
        .unwrap();
    expect_error(r, 400, "invalid_parameter").await;
}
