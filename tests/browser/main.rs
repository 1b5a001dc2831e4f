//! The web page in real headless Chromium (Debian's `chromium` and
//! `chromium-driver`; `scripts/test` installs them): a server on port 0
//! with a fresh data folder, driven the way a person would use the page.
//!
//! `cargo test --test browser -- --ignored` also rewrites the README's
//! screenshot (docs/search.png) from the whole sample.

// A binary in a folder of its own finds its modules in that folder, so the
// helpers shared with other test binaries are named by path.
#[path = "../support/mod.rs"]
mod support;
mod webdriver;

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde_json::json;

use support::app::{TestApp, expect_error, spawn_app_configured};
use support::data::{bandai, shared_data};
use webdriver::Browser;

const WAIT: Duration = Duration::from_secs(300);

async fn app() -> TestApp {
    spawn_app_configured(|c| c.rebuild_debounce = Duration::from_millis(50)).await
}

fn sample(names: &[&str]) -> Vec<PathBuf> {
    let dir = shared_data("bandai-sample");
    // chromedriver takes only canonical paths for file inputs.
    names
        .iter()
        .map(|n| {
            dir.join(n)
                .canonicalize()
                .unwrap_or_else(|e| panic!("{n}: {e}"))
        })
        .collect()
}

fn paths(files: &[PathBuf]) -> String {
    files
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join("\n")
}

/// Where the tests write their screenshots: `target/browser/`.
fn screenshot_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("target dir")
        .join("browser");
    std::fs::create_dir_all(&dir).expect("screenshot dir");
    dir
}

/// Creates a collection through the page's form and waits until it is picked.
async fn create_collection(b: &Browser, name: &str) {
    b.wait_for("the page to start", WAIT, "return document.getElementById('collection-select') && document.readyState === 'complete';").await;
    let input = b.find("#new-collection").await;
    b.send_keys(&input, name).await;
    b.click(&b.find("#collection-form button[type=submit]").await)
        .await;
    b.wait_for(
        "the new collection to be picked",
        WAIT,
        &format!("return document.getElementById('collection-select').value === {name:?} && !document.getElementById('library-list').textContent.includes('No collection');"),
    )
    .await;
}

async fn wait_index_ready(b: &Browser) {
    b.wait_for(
        "the index to be ready",
        WAIT,
        "const box = document.getElementById('index-box'); \
         if (box.dataset.state === 'failed') return 'failed: ' + document.getElementById('index-label').textContent; \
         return box.dataset.state === 'ready' && box.dataset.stale === 'false';",
    )
    .await;
}

/// Waits for ranked sets whose previews have loaded, then for every one of
/// the first few previews to show a later frame than it showed before.
async fn wait_playing_previews(b: &Browser) -> usize {
    let sets = b
        .wait_for(
            "ranked sets with loaded previews",
            WAIT,
            "const rows = document.querySelectorAll('#results .set-row'); \
             const loaded = document.querySelectorAll('#results .preview-view[data-loaded=true]'); \
             return rows.length > 0 && loaded.length === document.querySelectorAll('#results .preview-view').length ? rows.length : 0;",
        )
        .await;
    let before = b.run("return [...document.querySelectorAll('#results .preview-view')].slice(0, 3).map(p => Number(p.dataset.frame));", json!([])).await;
    b.wait_for(
        "the previews to advance",
        WAIT,
        &format!(
            "const before = {before}; \
             const now = [...document.querySelectorAll('#results .preview-view')].slice(0, 3).map(p => Number(p.dataset.frame)); \
             return now.length === before.length && now.every((f, i) => f !== before[i]);"
        ),
    )
    .await;
    sets.as_u64().expect("set count") as usize
}

async fn page_errors(b: &Browser) -> serde_json::Value {
    b.run("return window.motiondbErrors;", json!([])).await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_uploads_indexes_searches_plays_and_shows_the_pose_space() {
    let app = app().await;
    let b = Browser::start(1440, 900).await;
    b.goto(&format!("{}/", app.base)).await;
    create_collection(&b, "web").await;

    // Three clips through the file input; each file answers on its own row.
    let stored = sample(&[
        "dataset-2_walk_normal_001.bvh",
        "dataset-2_walk_normal_002.bvh",
        "dataset-2_run_normal_001.bvh",
    ]);
    b.send_keys(&b.find("#upload-input").await, &paths(&stored))
        .await;
    b.wait_for(
        "three stored files",
        WAIT,
        "return document.querySelectorAll('#upload-list li[data-status=stored]').length === 3;",
    )
    .await;
    wait_index_ready(&b).await;
    let batch = b.run("return document.getElementById('batch-progress').value / document.getElementById('batch-progress').max;", json!([])).await;
    assert_eq!(batch, 1.0, "the batch bar ends full");

    // The library lists them; the filter narrows by name.
    b.wait_for(
        "three clips in the library",
        WAIT,
        "return document.querySelectorAll('#library-list button.clip').length === 3;",
    )
    .await;
    b.send_keys(&b.find("#library-filter").await, "RUN").await;
    b.wait_for(
        "the filter to leave the run",
        WAIT,
        "const l = [...document.querySelectorAll('#library-list button.clip')]; return l.length === 1 && l[0].title.includes('_run_');",
    )
    .await;

    // Search with a fourth clip: ranked sets of playing previews.
    let query = sample(&["dataset-2_walk_normal_003.bvh"]);
    b.send_keys(&b.find("#search-input").await, &paths(&query))
        .await;
    let sets = wait_playing_previews(&b).await;
    assert!(sets >= 1);
    b.wait_for(
        "the query and its best match to play",
        WAIT,
        "return document.getElementById('query-player').dataset.loaded === 'true' && document.getElementById('main-player').dataset.loaded === 'true';",
    )
    .await;
    let scores = b.run("return [...document.querySelectorAll('#results .set-score')].map(s => Number(s.textContent.replace('score ', '')));", json!([])).await;
    assert!(
        scores
            .as_array()
            .unwrap()
            .iter()
            .all(|s| s.as_f64().is_some_and(f64::is_finite)),
        "every set shows its score: {scores}"
    );

    // The pose space shows the landmark points and the query's path.
    let plot = b.wait_for("points in the pose space", WAIT, "const c = document.getElementById('pose-plot'); return Number(c.dataset.points) > 0 && Number(c.dataset.path) > 0 ? [Number(c.dataset.points), Number(c.dataset.path)] : 0;").await;
    let clip = motiondb::core::bvh::parse(&std::fs::read(&query[0]).unwrap(), &Default::default())
        .unwrap();
    let frames = clip.frames;
    // The pose pipeline sees every round(fps / embedding.hz)-th frame.
    let stride =
        motiondb::core::index::IndexSettings::preset(motiondb::core::index::Preset::Default)
            .embedding
            .hz
            .map_or(1, |hz| {
                (1.0 / clip.frame_time / hz).round().max(1.0) as usize
            });
    assert_eq!(
        plot[1],
        frames.div_ceil(stride),
        "one path point per path_stride-th query frame: {plot}"
    );
    let lit = b
        .run(
            "const c = document.getElementById('pose-plot'); const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; \
         let n = 0; for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++; return n;",
            json!([]),
        )
        .await;
    assert!(
        lit.as_u64().unwrap() > 100,
        "the plot canvas has painted pixels: {lit}"
    );

    let png = b.screenshot().await;
    assert!(png.starts_with(b"\x89PNG"), "a PNG screenshot");
    std::fs::write(screenshot_dir().join("search.png"), &png).expect("write the screenshot");

    // Clicking a member plays it beside the query.
    let last = b
        .find("#results .set-row:last-child li:last-child .preview")
        .await;
    b.click(&last).await;
    let name = b.run("return document.querySelector('#results .set-row:last-child li:last-child .preview').title;", json!([])).await;
    let last = name.as_str().unwrap().trim_end_matches(".bvh").to_owned();
    b.wait_for(
        "the clicked member to play",
        WAIT,
        &format!("return document.getElementById('main-name').textContent === {last:?};"),
    )
    .await;
    // ... and shows its rig, from the clip view.
    b.wait_for(
        "the playing clip's rig",
        WAIT,
        "const t = document.getElementById('main-rig').textContent; return t.includes('Rig: bandai, mapped by names') ? t : '';",
    )
    .await;

    // A broken file is rejected with the server's own message.
    let broken_dir = tempfile::tempdir().unwrap();
    let broken = broken_dir.path().join("broken.bvh");
    let bytes = b"HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 1 Wrotation\n".to_vec();
    std::fs::write(&broken, &bytes).unwrap();
    let broken = broken.canonicalize().unwrap();
    let r = app
        .client
        .post(app.url("/collections/web/clips?name=broken.bvh"))
        .body(bytes)
        .send()
        .await
        .unwrap();
    let err = expect_error(r, 400, "invalid_bvh").await;
    let message = err["message"].as_str().unwrap().to_owned();
    assert!(message.contains("line 5"), "{message}");
    b.send_keys(
        &b.find("#upload-input").await,
        &broken.display().to_string(),
    )
    .await;
    let shown = b
        .wait_for("the rejection", WAIT, "const r = document.querySelector('#upload-list li[data-status=rejected] .result'); return r ? r.textContent : '';")
        .await;
    assert_eq!(shown.as_str().unwrap(), format!("rejected: {message}"));

    assert_eq!(page_errors(&b).await, json!([]), "the page met no errors");
    drop(b);
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_a_fresh_server_files_dropped_before_any_collection_go_into_a_new_default_one() {
    let app = app().await;
    let b = Browser::start(1280, 800).await;
    b.goto(&format!("{}/", app.base)).await;
    b.wait_for(
        "the page to say there is no collection",
        WAIT,
        "return document.readyState === 'complete' && document.getElementById('collection-select').disabled && document.getElementById('library-list').textContent.includes('No collection');",
    )
    .await;

    let files = sample(&["dataset-2_walk_normal_001.bvh"]);
    b.send_keys(&b.find("#upload-input").await, &paths(&files))
        .await;
    b.wait_for(
        "the file stored",
        WAIT,
        "return document.querySelectorAll('#upload-list li[data-status=stored]').length === 1;",
    )
    .await;
    b.wait_for(
        "the new collection picked, with its clip in the library",
        WAIT,
        "return document.getElementById('collection-select').value === 'default' && document.querySelectorAll('#library-list button.clip').length === 1;",
    )
    .await;

    let (status, body) = app.get_json("/collections").await;
    assert_eq!(status, 200);
    let names: Vec<&str> = body["collections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["default"], "{body}");
    assert_eq!(body["collections"][0]["clips"], 1, "{body}");
    assert_eq!(page_errors(&b).await, json!([]), "the page met no errors");
    drop(b);
    app.stop().await;
}

/// Sample clips played back to back as one long take, written as BVH into
/// `dir`; answers its path and the first frame of each part.
fn long_take(dir: &Path, name: &str, parts: &[PathBuf]) -> (PathBuf, Vec<usize>) {
    let limits = motiondb::core::bvh::ParseLimits::default();
    let clips: Vec<motiondb::core::bvh::Clip> = parts
        .iter()
        .map(|p| motiondb::core::bvh::parse(&std::fs::read(p).unwrap(), &limits).unwrap())
        .collect();
    let refs: Vec<&motiondb::core::bvh::Clip> = clips.iter().collect();
    let (take, starts) = support::data::back_to_back(&refs);
    let path = dir.join(name);
    std::fs::write(&path, motiondb::core::bvh::write(&take)).unwrap();
    (path.canonicalize().unwrap(), starts)
}

/// Records the main player's shown frame (in the clip's frames) at every
/// animation frame until it has wrapped around at least once.
const SAMPLE_UNTIL_WRAPPED: &str = "\
    const host = document.getElementById('main-player'); \
    window.rangeSamples = []; window.rangeWrapped = false; \
    const tick = () => { \
      const s = window.rangeSamples; s.push(Number(host.dataset.sourceFrame)); \
      if (s.length > 1 && s[s.length - 1] < s[s.length - 2]) window.rangeWrapped = true; \
      if (s.length < 20000 && !(window.rangeWrapped && s.length >= 30)) requestAnimationFrame(tick); \
    }; \
    requestAnimationFrame(tick);";

/// The main player's range as the page shows it: its data attributes and
/// the band on the timeline (left and width in percent of the clip).
async fn shown_range(b: &Browser) -> serde_json::Value {
    b.run(
        "const host = document.getElementById('main-player'); \
         const band = host.querySelector('.range-band'); \
         return {start: Number(host.dataset.rangeStart), end: Number(host.dataset.rangeEnd), \
                 band: !band.hidden && band.getBoundingClientRect().width > 0, \
                 left: parseFloat(band.style.left), width: parseFloat(band.style.width)};",
        json!([]),
    )
    .await
}

/// Moves the main player's scrubber to `frame` as a drag of it would (the
/// player pauses there) and waits until the frame is shown.
async fn scrub_to(b: &Browser, frame: u64) {
    b.run(
        "const s = document.querySelector('#main-player .scrub'); s.value = String(arguments[0]); \
         s.dispatchEvent(new Event('input', {bubbles: true}));",
        json!([frame]),
    )
    .await;
    b.wait_for(
        "the scrubbed frame to be shown",
        WAIT,
        &format!("return document.getElementById('main-player').dataset.frame === '{frame}';"),
    )
    .await;
}

/// Issue 12: a moment of a long take plays only its range, and a range
/// selected on the playing clip finds moments, itself first.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_moment_plays_only_its_range_and_a_selected_range_finds_itself_first() {
    let app = app().await;
    let b = Browser::start(1440, 1200).await;
    b.goto(&format!("{}/", app.base)).await;
    create_collection(&b, "takes").await;

    // A take of a walk, a run and a raised hand beside three short clips;
    // the run is then the query, so its range in the take is a moment.
    let dir = tempfile::tempdir().unwrap();
    let run = sample(&["dataset-2_run_normal_001.bvh"]);
    let parts = sample(&[
        "dataset-2_walk_normal_003.bvh",
        "dataset-2_run_normal_001.bvh",
        "dataset-2_raise-up-left-hand_normal_001.bvh",
    ]);
    let (take, starts) = long_take(dir.path(), "take.bvh", &parts);
    let mut files = sample(&[
        "dataset-2_walk_normal_001.bvh",
        "dataset-2_walk_normal_002.bvh",
        "dataset-2_raise-up-both-hands_normal_001.bvh",
    ]);
    files.push(take.clone());
    b.send_keys(&b.find("#upload-input").await, &paths(&files))
        .await;
    b.wait_for(
        "four stored files",
        WAIT,
        "return document.querySelectorAll('#upload-list li[data-status=stored]').length === 4;",
    )
    .await;
    wait_index_ready(&b).await;
    let (_, list) = app.get_json("/collections/takes/clips?name=take").await;
    let take_id = list["clips"][0]["id"].as_str().unwrap().to_owned();
    let take_frames = list["clips"][0]["frames"].as_u64().unwrap();

    // A segment search from the page: the Moments mode, then a query file.
    b.click(&b.find("input[name=search-mode][value=moments]").await)
        .await;
    b.send_keys(&b.find("#search-input").await, &paths(&run))
        .await;
    let hits = b
        .wait_for(
            "ranked moments with loaded previews",
            WAIT,
            "const hits = document.querySelectorAll('#moments .moment'); \
             const loaded = document.querySelectorAll('#moments .preview-view[data-loaded=true]'); \
             return hits.length > 0 && loaded.length === hits.length ? hits.length : 0;",
        )
        .await;
    let shown = b
        .run(
            "return [...document.querySelectorAll('#moments .moment')].map(m => ({id: m.dataset.id, \
             start: Number(m.dataset.start), end: Number(m.dataset.end), \
             range: m.querySelector('.moment-range').textContent, distance: m.querySelector('.moment-distance').textContent, \
             score: m.querySelector('.moment-score').textContent}));",
            json!([]),
        )
        .await;
    assert_eq!(shown.as_array().unwrap().len() as u64, hits);
    assert!(
        shown.as_array().unwrap().iter().all(|h| {
            h["range"].as_str().unwrap().ends_with(" s")
                && h["distance"].as_str().unwrap().starts_with("d ")
                && h["score"].as_str().unwrap().starts_with("score ")
        }),
        "each moment shows its range, distance and score: {shown}"
    );
    let in_take = shown
        .as_array()
        .unwrap()
        .iter()
        .find(|h| h["id"] == take_id.as_str())
        .unwrap_or_else(|| panic!("a moment of the take: {shown}"))
        .clone();
    let (start, end) = (
        in_take["start"].as_u64().unwrap(),
        in_take["end"].as_u64().unwrap(),
    );
    let (run_start, run_end) = (starts[1] as u64, starts[2] as u64);
    assert!(
        start > 0 && end < take_frames && start < end,
        "the take's moment is a part of it: {start}..{end} of {take_frames}"
    );
    let common = end.min(run_end).saturating_sub(start.max(run_start));
    assert!(
        2 * common >= end.max(run_end) - start.min(run_start),
        "the moment is the take's run: {start}..{end} against {run_start}..{run_end}"
    );

    // Clicking it plays only its range, looping, with the band shown (once
    // the best moment, which the page plays first, is playing).
    b.wait_for(
        "the best moment to play",
        WAIT,
        "return document.getElementById('main-name').textContent !== '';",
    )
    .await;
    b.click(&b.find("#moments .moment[title='take.bvh']").await)
        .await;
    b.wait_for(
        "the take to play from its moment",
        WAIT,
        &format!(
            "const h = document.getElementById('main-player'); const f = Number(h.dataset.sourceFrame); \
             return document.getElementById('main-name').textContent === 'take' && h.dataset.rangeStart === '{start}' \
             && h.dataset.rangeEnd === '{end}' && f >= {start} && f < {end};"
        ),
    )
    .await;
    let range = shown_range(&b).await;
    assert_eq!(
        (range["start"].as_u64(), range["end"].as_u64()),
        (Some(start), Some(end))
    );
    assert_eq!(range["band"], true, "the range's band is shown: {range}");
    let percent = |f: u64| 100.0 * f as f64 / take_frames as f64;
    assert!(
        (range["left"].as_f64().unwrap() - percent(start)).abs() < 0.01
            && (range["width"].as_f64().unwrap() - percent(end - start)).abs() < 0.01,
        "the band covers {start}..{end} of {take_frames} frames: {range}"
    );
    b.run(SAMPLE_UNTIL_WRAPPED, json!([])).await;
    b.wait_for(
        "the range to play through and loop",
        WAIT,
        "return window.rangeWrapped && window.rangeSamples.length >= 30;",
    )
    .await;
    let samples: Vec<u64> =
        serde_json::from_value(b.run("return window.rangeSamples;", json!([])).await).unwrap();
    assert!(
        samples.iter().all(|&f| (start..end).contains(&f)),
        "every frame shown lies in {start}..{end}: {samples:?}"
    );
    let mut distinct = samples.clone();
    distinct.sort_unstable();
    distinct.dedup();
    assert!(
        distinct.len() > 10,
        "the range plays, not a still: {distinct:?}"
    );

    std::fs::write(screenshot_dir().join("moments.png"), b.screenshot().await)
        .expect("write the screenshot");

    // A range selected with the scrubber and the two buttons (the take is
    // at 30 fps, so the player shows every frame) ...
    let frame_is_source = b.run("const h = document.getElementById('main-player'); return h.dataset.frame === h.dataset.sourceFrame;", json!([])).await;
    assert_eq!(frame_is_source, true, "a 30 fps clip plays every frame");
    scrub_to(&b, 30).await;
    b.click(&b.find("#range-start").await).await;
    scrub_to(&b, 119).await;
    b.click(&b.find("#range-end").await).await;
    let range = shown_range(&b).await;
    assert_eq!(
        (range["start"].as_u64(), range["end"].as_u64()),
        (Some(30), Some(120)),
        "start at the frame shown, end after it: {range}"
    );
    assert_eq!(range["band"], true, "{range}");
    let label = b
        .run(
            "return document.getElementById('range-label').textContent;",
            json!([]),
        )
        .await;
    assert_eq!(label, "Frames 30–120 · 1.00–4.00 s");

    // ... finds similar moments, the range itself first.
    b.click(&b.find("#find-moments").await).await;
    let first = b
        .wait_for(
            "moments like the selected range",
            WAIT,
            "const q = document.getElementById('query-player'); const m = document.querySelector('#moments .moment'); \
             return document.getElementById('moments').dataset.queryId && q.dataset.rangeStart === '30' && m \
             ? {id: m.dataset.id, start: Number(m.dataset.start), end: Number(m.dataset.end), own: m.dataset.own} : null;",
        )
        .await;
    assert_eq!(first["id"], take_id.as_str(), "{first}");
    let (s, e) = (
        first["start"].as_u64().unwrap(),
        first["end"].as_u64().unwrap(),
    );
    assert!(
        s.abs_diff(30) <= 3 && e.abs_diff(120) <= 3,
        "the first moment is the selected range: {s}..{e}"
    );
    assert_eq!(
        first["own"], "true",
        "and is marked as the query's: {first}"
    );
    assert_eq!(
        b.run(
            "return document.getElementById('query-player').dataset.rangeEnd;",
            json!([])
        )
        .await,
        "120",
        "the query player shows the range searched"
    );

    // Dragging on the strip under the scrubber selects a range too.
    let track = b.find("#main-player .range-track").await;
    let width = b
        .run("return document.querySelector('#main-player .range-track').getBoundingClientRect().width;", json!([]))
        .await
        .as_f64()
        .unwrap();
    let (from, to) = (
        (-0.25 * width).round() as i64,
        (0.25 * width).round() as i64,
    );
    b.drag_across(&track, from, to).await;
    let range = shown_range(&b).await;
    let tolerance = 2.0 * take_frames as f64 / width + 1.0;
    for (got, frac) in [(&range["start"], 0.25), (&range["end"], 0.75)] {
        let want = frac * take_frames as f64;
        assert!(
            (got.as_f64().unwrap() - want).abs() <= tolerance,
            "the dragged range spans a quarter to three quarters of the take: {range}"
        );
    }

    std::fs::write(
        screenshot_dir().join("moments-similar.png"),
        b.screenshot().await,
    )
    .expect("write the screenshot");
    assert_eq!(page_errors(&b).await, json!([]), "the page met no errors");
    drop(b);
    app.stop().await;
}

/// The README's screenshot: all but one sample clip stored, the one left
/// out as the query. Run by hand (`-- --ignored`); it writes docs/search.png.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "rewrites docs/search.png; run by hand"]
async fn readme_screenshot_of_a_search_over_the_sample() {
    let app = app().await;
    let query_name = "dataset-2_walk-turn-left_feminine_002.bvh";
    let files: Vec<(String, Vec<u8>)> = bandai(350)
        .into_iter()
        .filter(|(n, _)| n != query_name)
        .collect();
    for chunk in files.chunks(50) {
        let parts: Vec<(&str, Vec<u8>)> =
            chunk.iter().map(|(n, b)| (n.as_str(), b.clone())).collect();
        assert_eq!(
            app.upload_multipart("bandai", &parts)
                .await
                .status()
                .as_u16(),
            201
        );
    }
    let b = Browser::start(1440, 1000).await;
    b.goto(&format!("{}/", app.base)).await;
    wait_index_ready(&b).await;
    b.send_keys(
        &b.find("#search-input").await,
        &paths(&sample(&[query_name])),
    )
    .await;
    wait_playing_previews(&b).await;
    b.wait_for(
        "both players",
        WAIT,
        "return document.getElementById('query-player').dataset.loaded === 'true' && document.getElementById('main-player').dataset.loaded === 'true';",
    )
    .await;
    assert_eq!(page_errors(&b).await, json!([]));
    let png = b.screenshot().await;
    std::fs::write(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/search.png"),
        &png,
    )
    .expect("write docs/search.png");
    drop(b);
    app.stop().await;
}
