//! `GET /metrics`: the exposition parses, and its figures follow requests
//! and index builds (the worker is driven step by step).

use std::collections::{BTreeMap, HashMap};
use std::time::Duration;

use motiondb::service::indexer::Outcome;

use crate::helpers::*;

/// Samples by `name{sorted labels}`, after checking the text format: each
/// sample's family has `# TYPE` before it, values are numbers, and each
/// histogram's buckets grow to `+Inf`, which equals its `_count`.
fn parse(text: &str) -> HashMap<String, f64> {
    let mut types: HashMap<String, String> = HashMap::new();
    let mut samples = HashMap::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("# TYPE name kind");
            assert!(["counter", "gauge", "histogram"].contains(&kind), "{line}");
            assert!(
                types.insert(name.to_owned(), kind.to_owned()).is_none(),
                "family {name} declared twice"
            );
            continue;
        }
        if line.starts_with('#') || line.is_empty() {
            continue;
        }
        let (series, value) = line.rsplit_once(' ').expect("series value");
        let value: f64 = value
            .parse()
            .unwrap_or_else(|_| panic!("not a number: {line}"));
        let (name, labels) = match series.split_once('{') {
            Some((n, l)) => (n, l.strip_suffix('}').expect("closing brace")),
            None => (series, ""),
        };
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| {
                name.strip_suffix(s)
                    .filter(|f| types.get(*f).is_some_and(|k| k == "histogram"))
            })
            .unwrap_or(name);
        assert!(
            types.contains_key(family),
            "sample before its # TYPE: {line}"
        );
        let mut pairs: Vec<(String, String)> = Vec::new();
        for pair in labels.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = pair.split_once('=').expect("label=value");
            let v = v
                .strip_prefix('"')
                .and_then(|v| v.strip_suffix('"'))
                .unwrap_or_else(|| panic!("unquoted label value: {line}"));
            pairs.push((k.to_owned(), v.to_owned()));
        }
        pairs.sort();
        let key = format!(
            "{name}{{{}}}",
            pairs
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect::<Vec<_>>()
                .join(",")
        );
        assert!(samples.insert(key, value).is_none(), "series twice: {line}");
    }
    check_histograms(&samples);
    samples
}

fn check_histograms(samples: &HashMap<String, f64>) {
    // `name{labels without le}` -> (le, cumulative count)
    let mut buckets: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (key, v) in samples {
        let Some((name, labels)) = key.split_once("_bucket{") else {
            continue;
        };
        let labels = labels.strip_suffix('}').expect("closing brace");
        let le = labels
            .split(',')
            .find_map(|p| p.strip_prefix("le="))
            .expect("le label");
        let rest: Vec<&str> = labels
            .split(',')
            .filter(|p| !p.starts_with("le="))
            .collect();
        let le = if le == "+Inf" {
            f64::INFINITY
        } else {
            le.parse().expect("le number")
        };
        buckets
            .entry(format!("{name}_count{{{}}}", rest.join(",")))
            .or_default()
            .push((le, *v));
    }
    for (count_key, mut b) in buckets {
        b.sort_by(|x, y| x.0.total_cmp(&y.0));
        assert!(
            b.windows(2).all(|w| w[0].1 <= w[1].1),
            "{count_key}: buckets are cumulative"
        );
        assert_eq!(
            b.last().map(|x| x.0),
            Some(f64::INFINITY),
            "{count_key}: a +Inf bucket"
        );
        assert_eq!(
            b.last().map(|x| x.1),
            samples.get(&count_key).copied(),
            "{count_key}: +Inf equals the count"
        );
    }
}

async fn scrape(app: &TestApp) -> HashMap<String, f64> {
    let r = app.client.get(app.url("/metrics")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let ct = r
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    assert!(ct.starts_with("text/plain; version=0.0.4"), "{ct}");
    parse(&r.text().await.unwrap())
}

fn get(m: &HashMap<String, f64>, key: &str) -> f64 {
    m.get(key).copied().unwrap_or(0.0)
}

fn requests(route: &str, method: &str, status: u16) -> String {
    format!("motiondb_http_requests_total{{method={method},route={route},status={status}}}")
}

#[tokio::test]
async fn request_counters_and_latency_histograms_move_with_requests() {
    let app = spawn_app().await;
    let before = scrape(&app).await;
    for _ in 0..3 {
        app.client.get(app.url("/healthz")).send().await.unwrap();
    }
    app.client
        .get(app.url("/collections/nosuch"))
        .send()
        .await
        .unwrap();
    app.client
        .get(app.url("/no/such/route"))
        .send()
        .await
        .unwrap();
    app.client
        .get(app.url("/another/unknown"))
        .send()
        .await
        .unwrap();
    app.client
        .request(
            reqwest::Method::from_bytes(b"BREW").unwrap(),
            app.url("/collections"),
        )
        .send()
        .await
        .unwrap();
    let after = scrape(&app).await;

    let moved = |k: &str| get(&after, k) - get(&before, k);
    assert_eq!(moved(&requests("/healthz", "GET", 200)), 3.0);
    assert_eq!(
        moved("motiondb_http_request_duration_seconds_count{method=GET,route=/healthz}"),
        3.0
    );
    assert_eq!(
        moved(&requests("/collections/{collection}", "GET", 404)),
        1.0
    );
    assert_eq!(
        moved(&requests("unmatched", "GET", 404)),
        2.0,
        "unknown paths share one label"
    );
    assert_eq!(
        moved(&requests("/collections", "OTHER", 405)),
        1.0,
        "unknown methods share one label"
    );
    assert_eq!(
        get(&after, &requests("/metrics", "GET", 200)),
        1.0,
        "the first scrape is counted once it answered"
    );
    assert!(
        !after.keys().any(|k| k.contains("/no/such/route")),
        "raw paths never become labels"
    );
    assert_eq!(get(&after, "motiondb_collections{}"), 0.0);
}

#[tokio::test]
async fn collection_and_index_figures_follow_uploads_and_builds() {
    // The worker waits an hour after a change: this test drives it.
    let app = spawn_app_configured(|c| c.rebuild_debounce = Duration::from_secs(3600)).await;
    let files = bandai(20);
    let parts: Vec<(&str, Vec<u8>)> = files.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
    assert_eq!(
        app.upload_multipart("m", &parts).await.status().as_u16(),
        201
    );
    let (_, coll) = app.get_json("/collections/m").await;

    let m = scrape(&app).await;
    assert_eq!(get(&m, "motiondb_collections{}"), 1.0);
    assert_eq!(get(&m, "motiondb_collection_clips{collection=m}"), 20.0);
    assert_eq!(
        get(&m, "motiondb_collection_frames{collection=m}"),
        coll["frames"].as_f64().unwrap()
    );
    assert_eq!(
        get(&m, "motiondb_index_state{collection=m,state=queued}"),
        1.0
    );
    assert!(
        !m.contains_key("motiondb_index_generation{collection=m}"),
        "no generation is served yet"
    );
    assert_eq!(
        get(
            &m,
            &requests("/collections/{collection}/clips", "POST", 201)
        ),
        1.0
    );

    let built = app
        .indexer
        .try_execute_task()
        .await
        .expect("a queued build");
    assert!(
        matches!(built, Outcome::Built { generation: 1, .. }),
        "{built:?}"
    );
    let m = scrape(&app).await;
    assert_eq!(get(&m, "motiondb_index_generation{collection=m}"), 1.0);
    assert_eq!(
        get(&m, "motiondb_index_state{collection=m,state=ready}"),
        1.0
    );
    assert_eq!(
        get(&m, "motiondb_index_state{collection=m,state=queued}"),
        0.0
    );
    assert_eq!(
        get(&m, "motiondb_index_builds_total{outcome=succeeded}"),
        1.0
    );
    assert_eq!(get(&m, "motiondb_index_builds_total{outcome=failed}"), 0.0);
    assert_eq!(
        get(&m, "motiondb_index_build_duration_seconds_count{}"),
        1.0
    );
    let (_, status) = app.get_json("/collections/m/index").await;
    let seconds = get(&m, "motiondb_index_build_duration_seconds_sum{}");
    assert!(
        (seconds - status["build_seconds"].as_f64().unwrap()).abs() < 1e-9,
        "{seconds} vs {status}"
    );

    // Valid settings that cannot be built: more pose clusters than frames.
    let r = app
        .client
        .put(app.url("/collections/m"))
        .body(r#"{"clusters": {"k": 100000}}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let failed = app
        .indexer
        .try_execute_task()
        .await
        .expect("a queued build");
    assert!(matches!(failed, Outcome::Failed { .. }), "{failed:?}");
    let m = scrape(&app).await;
    assert_eq!(get(&m, "motiondb_index_builds_total{outcome=failed}"), 1.0);
    assert_eq!(
        get(&m, "motiondb_index_builds_total{outcome=succeeded}"),
        1.0
    );
    assert_eq!(
        get(&m, "motiondb_index_state{collection=m,state=failed}"),
        1.0
    );
    assert_eq!(
        get(&m, "motiondb_index_generation{collection=m}"),
        1.0,
        "the previous generation keeps serving"
    );
    assert_eq!(
        get(&m, "motiondb_index_build_duration_seconds_count{}"),
        1.0,
        "only successful builds are timed"
    );

    let r = app
        .client
        .post(app.url("/collections/m/index/rebuild"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    let m = scrape(&app).await;
    assert_eq!(
        get(
            &m,
            &requests("/collections/{collection}/index/rebuild", "POST", 202)
        ),
        1.0
    );
}
