//! Incremental generations (issue 16; not a test). Two measurements:
//!
//! 1. `--quality` (in process, no server): the evaluation of
//!    `motiondb eval` on the Bandai sample (5 folds, content labels), once
//!    with every fold's index built on its whole database and once built on
//!    95 % of it with the other 5 % added through `Delta::apply`, one clip
//!    a step as uploads come: P@10 and mAP of both.
//! 2. the default: the release server in this process on the load bench's
//!    collection (`--scale N --data-dir DIR`, as `benches/load.rs` stores
//!    it; a folder without it gets it uploaded first), then `--uploads`
//!    new clips (two sample clips of different motions back to back: takes
//!    the library does not hold) uploaded one after another while `--clients`
//!    clients search without pause. For each: the time from its upload's
//!    answer until a search with its bytes answers it first. Then
//!    `--deletes` of them deleted, each timed until a search with its
//!    bytes no longer answers it; the rest are deleted too, so a kept
//!    folder holds the same collection for the next run.
//!
//! ```text
//! cargo bench --bench incremental -- --quality
//! cargo bench --bench incremental -- --scale 16 --data-dir /tmp/inc-16x
//! ```

#[path = "common/load_collection.rs"]
mod load_collection;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use bytes::Bytes;
use load_collection::{delete, delete_named, status};
use motiondb::config::Config;
use motiondb::core::bvh::Clip;
use motiondb::core::eval::{
    Dataset, EvalParams, MethodError, Plan, Ranking, RetrievalIndex, Retriever, evaluate_retrieval,
};
use motiondb::core::index::methods::PipelineRetriever;
use motiondb::core::index::{Delta, Index, IndexSettings, build};
use motiondb::service::Application;

/// How long a new clip may take to be its own first hit before it is
/// counted as missed (the target is 2 s).
const FIRST_BOUND: Duration = Duration::from_secs(10);

#[derive(clap::Parser)]
struct Args {
    /// Only the in-process P@10 comparison.
    #[arg(long)]
    quality: bool,
    /// Copies of the sample in the collection (as the load bench's).
    #[arg(long, default_value_t = 1)]
    scale: usize,
    #[arg(long)]
    data_dir: Option<std::path::PathBuf>,
    #[arg(long, default_value_t = 50)]
    uploads: usize,
    #[arg(long, default_value_t = 10)]
    deletes: usize,
    #[arg(long, default_value_t = 8)]
    clients: usize,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

/// Builds on 95 % of a database (every 20th clip held out) and adds the
/// rest one clip a step.
struct Incremental;

struct Live {
    index: Index,
    delta: Delta,
    /// Database position of each clip number (base first, then added).
    order: Vec<usize>,
}

impl Retriever for Incremental {
    fn name(&self) -> &str {
        "incremental"
    }

    fn build(&self, database: &[&Clip], seed: u64) -> Result<Box<dyn RetrievalIndex>, MethodError> {
        let settings = IndexSettings {
            seed,
            ..IndexSettings::default()
        }
        .check()?;
        let (mut base, mut later) = (Vec::new(), Vec::new());
        for i in 0..database.len() {
            if i % 20 == 19 {
                later.push(i);
            } else {
                base.push(i);
            }
        }
        let clips: Vec<&Clip> = base.iter().map(|&i| database[i]).collect();
        let index = build(&clips, &settings, &|_, _| {})?;
        let mut delta = Delta::empty(&index);
        let frame_time = |c: usize| database[base[c]].frame_time;
        for &i in &later {
            delta = delta.apply(&index, &[database[i]], &[], &frame_time)?;
        }
        let order = base.into_iter().chain(later).collect();
        Ok(Box::new(Live {
            index,
            delta,
            order,
        }))
    }
}

impl RetrievalIndex for Live {
    fn query(&self, query: &Clip) -> Result<Ranking, MethodError> {
        let a = self.delta.query(&self.index, query, None)?;
        Ok(Ranking::Order(
            a.clips.iter().map(|h| self.order[h.clip]).collect(),
        ))
    }
}

fn quality() {
    let opts = motiondb::evaluate::EvalOptions {
        dir: Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample"),
        label_field: Some(2),
        fine_label_field: Some(3),
        ..Default::default()
    };
    let (clips, labels) = motiondb::evaluate::load(&opts).expect("the sample loads");
    let data = Dataset::new(&clips, &labels).unwrap();
    let plan = Plan::new(&data, &EvalParams::default().check().unwrap()).unwrap();
    let full = PipelineRetriever::new("full", IndexSettings::default());
    for method in [&full as &dyn Retriever, &Incremental] {
        let started = Instant::now();
        let out = evaluate_retrieval(&data, &plan, method).unwrap();
        println!(
            "{:>11}: P@10 {:.4}, mAP {:.4}, P@1 {:.4} ({} queries, {:.0} s)",
            out.method,
            out.metrics.p10,
            out.metrics.map,
            out.metrics.p1,
            out.per_query.len(),
            started.elapsed().as_secs_f64()
        );
    }
}

async fn wait_ready(http: &reqwest::Client, base: &str) -> serde_json::Value {
    loop {
        let s = status(http, base).await;
        if s["state"] == "ready" && s["stale"] == false {
            return s;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The ids of a search's clips, best first.
async fn search(http: &reqwest::Client, base: &str, body: Bytes) -> Vec<String> {
    let r = http
        .post(format!("{base}/collections/load/search?limit=10"))
        .body(body)
        .send()
        .await
        .unwrap();
    let a: serde_json::Value = r.json().await.unwrap_or_default();
    a["clips"]
        .as_array()
        .map(|c| {
            c.iter()
                .filter_map(|h| h["id"].as_str().map(str::to_owned))
                .collect()
        })
        .unwrap_or_default()
}

fn quantiles(mut v: Vec<f64>) -> String {
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() as f64 - 1.0) * p).round() as usize];
    format!(
        "p50 {:.2} s, p99 {:.2} s, max {:.2} s over {}",
        q(0.5),
        q(0.99),
        q(1.0),
        v.len()
    )
}

/// As in `motiondb serve` (mimalloc, counting): the server in this process
/// allocates as the served one does.
#[global_allocator]
static ALLOC: motiondb::service::allocator::Counting = motiondb::service::allocator::Counting;

#[tokio::main]
async fn main() {
    let args: Args = clap::Parser::parse();
    // With RUST_LOG set, the server's log lines (each step's costs among
    // them) go to stderr.
    if std::env::var_os("RUST_LOG").is_some() {
        let logs = motiondb::service::telemetry::log_subscriber(
            motiondb::config::LogFormat::Text,
            motiondb::service::telemetry::env_filter(),
            std::io::stderr,
        );
        tracing::subscriber::set_global_default(logs).expect("the only subscriber");
    }
    if args.quality {
        quality();
        return;
    }
    let files = load_collection::sample_files();
    let bodies: Vec<Bytes> = files
        .iter()
        .map(|f| Bytes::from(std::fs::read(f).unwrap()))
        .collect();
    let tmp = tempfile::tempdir().unwrap();
    let data = args
        .data_dir
        .clone()
        .unwrap_or_else(|| tmp.path().join("data"));
    let config = Config::for_data_dir(data);
    let app = Application::build(config).await.unwrap();
    let base = format!("http://{}", app.local_addr());
    tokio::spawn(app.run_until(std::future::pending()));
    let http = reqwest::Client::new();
    let have = match http.get(format!("{base}/collections/load")).send().await {
        Ok(r) if r.status().is_success() => r.json::<serde_json::Value>().await.unwrap()["clips"]
            .as_u64()
            .unwrap_or(0) as usize,
        _ => 0,
    };
    // A run cut short leaves its new clips: delete them first.
    let leftovers = delete_named(&http, &base, "inc-").await;
    let have = have - leftovers;
    let want = bodies.len() * args.scale.max(1);
    assert_eq!(
        have, want,
        "the data folder holds {have} clips of the load bench's collection, not {want}: \
         store it with `cargo bench --bench load -- --scale {} --data-dir DIR --searches-only`",
        args.scale
    );
    let started = Instant::now();
    let mut s = wait_ready(&http, &base).await;
    // A folder kept across runs gathers each run's uploads and deletes in
    // the delta until a full build is due (`REBUILD_STEPS`, ten runs or
    // so): that build would then run during the measurement, which is not
    // what this measures. Build first, and say so.
    if s["next_full_build"]["due"] == true {
        println!("a full build is due; building first");
        http.post(format!("{base}/collections/load/index/rebuild"))
            .send()
            .await
            .unwrap();
        loop {
            tokio::time::sleep(Duration::from_millis(500)).await;
            s = status(&http, &base).await;
            if s["kind"] == "full" && s["stale"] == false && s["state"] == "ready" {
                break;
            }
        }
    }
    println!(
        "{} clips ready ({} kind, {} frames, {} sets) after {:.0} s; {} clients searching",
        s["clips"],
        s["kind"],
        s["frames"],
        s["sets"],
        started.elapsed().as_secs_f64(),
        args.clients
    );

    // New clips: two sample clips of different motions played back to
    // back, so each is a take the library does not hold. (A sample clip
    // with a little noise is not new: the collection holds 64 copies of it
    // that differ by +-0.5 degrees, the copies' sets are full, and its own
    // set can rank below theirs, with a full build as with a delta.)
    let news: Vec<Bytes> = (0..args.uploads)
        .map(|k| {
            let parse = |i: usize| {
                motiondb::core::bvh::parse(&bodies[i % bodies.len()], &Default::default()).unwrap()
            };
            let (a, b) = (parse(k * 7), parse(k * 7 + 101));
            let mut take = a.clone();
            take.motion.extend_from_slice(&b.motion);
            take.frames = a.frames + b.frames;
            Bytes::from(motiondb::core::bvh::write(&take).into_bytes())
        })
        .collect();

    // Searches from `clients` clients for the whole run.
    let stop = Arc::new(AtomicBool::new(false));
    let mut load = Vec::new();
    for c in 0..args.clients {
        let (http, base, bodies, stop) = (
            http.clone(),
            base.clone(),
            bodies.clone(),
            Arc::clone(&stop),
        );
        load.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut i = c;
            while !stop.load(Ordering::SeqCst) {
                let t = Instant::now();
                let ok = http
                    .post(format!("{base}/collections/load/search"))
                    .body(bodies[i % bodies.len()].clone())
                    .send()
                    .await
                    .is_ok_and(|r| r.status().is_success());
                if ok {
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                }
                i += 8;
            }
            lat
        }));
    }
    let load_started = Instant::now();

    let mut visible = Vec::new();
    let mut missed = Vec::new();
    let mut ids = Vec::new();
    for (k, body) in news.iter().enumerate() {
        let r = http
            .post(format!("{base}/collections/load/clips?name=inc-{k}"))
            .body(body.clone())
            .send()
            .await
            .unwrap();
        assert_eq!(r.status().as_u16(), 201, "upload {k}");
        let answered = Instant::now();
        let id = r.json::<serde_json::Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_owned();
        // First within `FIRST_BOUND`, or counted apart with the rank it
        // has in its own answer then (in the index, not first). An upload's
        // answer changes only with the served generation, so the probe
        // polls the status (cheap) and searches once per new generation: a
        // probe that searched every 20 ms with these long takes would be a
        // load of its own beside the clients'.
        let mut rank = None;
        let mut searched = None;
        loop {
            let generation = status(&http, &base).await["generation"].clone();
            if searched.as_ref() != Some(&generation) {
                let hits = search(&http, &base, body.clone()).await;
                rank = hits.iter().position(|h| *h == id).or(rank);
                if rank == Some(0) {
                    visible.push(answered.elapsed().as_secs_f64());
                    break;
                }
                searched = Some(generation);
            }
            if answered.elapsed() > FIRST_BOUND {
                let seen = loop {
                    let s = status(&http, &base).await;
                    if s["stale"] == false {
                        break s["clips"].clone();
                    }
                    tokio::time::sleep(Duration::from_millis(50)).await;
                };
                eprintln!(
                    "upload {k} ({id}): not first after {FIRST_BOUND:?} (rank {rank:?} of the top 10; the index holds {seen} clips)"
                );
                missed.push(k);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        ids.push(id);
    }
    let mut gone = Vec::new();
    for (k, id) in ids.iter().enumerate().take(args.deletes) {
        delete(&http, &base, id).await;
        let answered = Instant::now();
        while search(&http, &base, news[k].clone()).await.contains(id) {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        gone.push(answered.elapsed().as_secs_f64());
    }
    stop.store(true, Ordering::SeqCst);
    let load_seconds = load_started.elapsed().as_secs_f64();
    let mut lat = Vec::new();
    for t in load {
        lat.extend(t.await.unwrap());
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p) as usize];
    let s = status(&http, &base).await;
    if s["next_full_build"]["running"] == true || s["kind"] == "full" {
        println!("note: a full build ran during the measurement");
    }
    println!(
        "uploads: each new clip first in a search with its bytes after its upload's answer: {}; {} not first within {FIRST_BOUND:?}: {missed:?}",
        quantiles(visible),
        missed.len()
    );
    println!(
        "deletes: gone from a search with its bytes after the delete's answer: {}",
        quantiles(gone)
    );
    println!(
        "searches meanwhile: {} in {load_seconds:.0} s, {:.1} per second; p50 {:.0} ms, p99 {:.0} ms",
        lat.len(),
        lat.len() as f64 / load_seconds,
        q(0.5),
        q(0.99)
    );
    println!(
        "served: {} generation {}, since the full build {}",
        s["kind"], s["generation"], s["since_full_build"]
    );
    for id in ids.iter().skip(args.deletes) {
        delete(&http, &base, id).await;
    }
    wait_ready(&http, &base).await;
}
