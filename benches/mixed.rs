//! Mixed load (not a test): the release server binary as a child process
//! (so its memory is its own, read from `/proc/<pid>/status`) on a fresh
//! data folder with the default rebuild debounce. The 350 sample clips are
//! loaded and indexed; then, for `--seconds`, concurrently:
//!
//! - `--searchers` clients post sample clips to `/search`;
//! - one client lists clips (random pages), the collection and its index
//!   status;
//! - one uploader sends bursts of new clips (sample clips with a change
//!   below 1e-6 in their last value, so their bytes are new) and deletes
//!   its oldest ones beyond 30, so the collection stays stale, rebuilds
//!   keep running, and its size stays between 350 and 380 clips: memory
//!   that grows over the run is then a leak, not data.
//!
//! Every answer but the expected status is an error. Prints a table and
//! exits 1 when there were errors or the server's resident memory at the
//! end is more than 1.2 times that after the first minute (the first fifth
//! of a shorter run).
//!
//! ```text
//! cargo bench --bench mixed [-- --seconds 300 --searchers 4]
//! ```

#[path = "../tests/support/mod.rs"]
mod support;

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use support::process::ServerProcess;

const COLLECTION: &str = "mixed";
/// New clips the uploader keeps before it deletes its oldest.
const KEEP_NEW: usize = 30;

/// Mixed load against the server binary.
#[derive(clap::Parser)]
struct Args {
    /// Seconds of mixed load after the sample is indexed.
    #[arg(long, default_value_t = 300)]
    seconds: u64,
    /// Concurrent search clients.
    #[arg(long, default_value_t = 4)]
    searchers: u64,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

/// Latencies in milliseconds and errors of one kind of request.
#[derive(Default)]
struct Tally {
    ms: Vec<f64>,
    errors: Vec<String>,
}

impl Tally {
    fn record(&mut self, started: Instant, result: Result<(), String>) {
        match result {
            Ok(()) => self.ms.push(started.elapsed().as_secs_f64() * 1e3),
            Err(e) => self.errors.push(e),
        }
    }

    fn merge(&mut self, other: Tally) {
        self.ms.extend(other.ms);
        self.errors.extend(other.errors);
    }

    fn quantile(&self, sorted: &[f64], q: f64) -> f64 {
        if sorted.is_empty() {
            return f64::NAN;
        }
        sorted[((sorted.len() - 1) as f64 * q).round() as usize]
    }

    fn row(&self, what: &str, seconds: f64) -> String {
        let mut s = self.ms.clone();
        s.sort_by(f64::total_cmp);
        format!(
            "| {what} | {} | {:.1} | {} | {:.1} | {:.1} | {:.1} |",
            s.len(),
            s.len() as f64 / seconds,
            self.errors.len(),
            self.quantile(&s, 0.5),
            self.quantile(&s, 0.99),
            s.last().copied().unwrap_or(f64::NAN)
        )
    }
}

async fn expect(
    resp: Result<reqwest::Response, reqwest::Error>,
    status: u16,
) -> Result<Value, String> {
    let r = resp.map_err(|e| e.to_string())?;
    let got = r.status().as_u16();
    let body = r.bytes().await.map_err(|e| e.to_string())?;
    if got != status {
        return Err(format!(
            "{got} (wanted {status}): {}",
            String::from_utf8_lossy(&body)
        ));
    }
    Ok(serde_json::from_slice(&body).unwrap_or(Value::Null))
}

struct Load {
    http: reqwest::Client,
    base: String,
    clips: Vec<Vec<u8>>,
    stop: AtomicBool,
}

impl Load {
    fn url(&self, rest: &str) -> String {
        format!("{}/collections/{COLLECTION}{rest}", self.base)
    }
}

async fn searcher(load: Arc<Load>, seed: u64) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Tally::default();
    while !load.stop.load(Ordering::Relaxed) {
        let q = load.clips[rng.gen_range(0..load.clips.len())].clone();
        let started = Instant::now();
        let r = load
            .http
            .post(load.url("/search?limit=5&members=5"))
            .body(q)
            .send()
            .await;
        t.record(started, expect(r, 200).await.map(drop));
    }
    t
}

async fn lister(load: Arc<Load>, seed: u64) -> Tally {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Tally::default();
    while !load.stop.load(Ordering::Relaxed) {
        let offset = rng.gen_range(0..350);
        for path in [
            format!("/clips?limit=100&offset={offset}"),
            String::new(),
            "/index".to_owned(),
        ] {
            let started = Instant::now();
            let r = load.http.get(load.url(&path)).send().await;
            t.record(started, expect(r, 200).await.map(drop));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    t
}

/// Bursts of new clips with pauses longer than the debounce between them,
/// so each burst is followed by a rebuild; returns uploads and deletes.
async fn uploader(load: Arc<Load>, seed: u64, next_variant: Arc<AtomicU64>) -> (Tally, Tally) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut up, mut del) = (Tally::default(), Tally::default());
    let mut mine: VecDeque<String> = VecDeque::new();
    while !load.stop.load(Ordering::Relaxed) {
        for _ in 0..rng.gen_range(1..=4) {
            let k = next_variant.fetch_add(1, Ordering::Relaxed) as usize;
            let bytes =
                support::process::variant(&load.clips[rng.gen_range(0..load.clips.len())], k + 1);
            let started = Instant::now();
            let r = load
                .http
                .post(load.url("/clips"))
                .query(&[("name", format!("new-{k}.bvh"))])
                .body(bytes)
                .send()
                .await;
            match expect(r, 201).await {
                Ok(v) => {
                    up.record(started, Ok(()));
                    mine.extend(v["id"].as_str().map(str::to_owned));
                }
                Err(e) => up.record(started, Err(e)),
            }
        }
        while mine.len() > KEEP_NEW {
            let id = mine.pop_front().unwrap_or_default();
            let started = Instant::now();
            let r = load
                .http
                .delete(load.url(&format!("/clips/{id}")))
                .send()
                .await;
            del.record(started, expect(r, 204).await.map(drop));
        }
        let pause = Duration::from_millis(rng.gen_range(1500..4000));
        let until = Instant::now() + pause;
        while Instant::now() < until && !load.stop.load(Ordering::Relaxed) {
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    (up, del)
}

async fn status(load: &Load) -> Value {
    expect(load.http.get(load.url("/index")).send().await, 200)
        .await
        .unwrap_or(Value::Null)
}

#[tokio::main]
async fn main() {
    let Args {
        seconds, searchers, ..
    } = clap::Parser::parse();
    let clips: Vec<Vec<u8>> = support::data::bandai(350)
        .into_iter()
        .map(|(_, b)| b)
        .collect();
    let tmp = tempfile::tempdir().expect("temp dir");
    let log = tmp.path().join("server.log");
    let server = ServerProcess::start(&tmp.path().join("data"), &log, 1000)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    let load = Arc::new(Load {
        http: reqwest::Client::new(),
        base: server.base.clone(),
        clips,
        stop: AtomicBool::new(false),
    });

    let started = Instant::now();
    for (i, chunk) in load.clips.chunks(25).enumerate() {
        let mut form = reqwest::multipart::Form::new();
        for (j, b) in chunk.iter().enumerate() {
            form = form.part(
                "file",
                reqwest::multipart::Part::bytes(b.clone())
                    .file_name(format!("sample-{}.bvh", i * 25 + j)),
            );
        }
        expect(
            load.http
                .post(load.url("/clips"))
                .multipart(form)
                .send()
                .await,
            201,
        )
        .await
        .expect("sample upload");
    }
    let uploaded = started.elapsed().as_secs_f64();
    let base_status = loop {
        let s = status(&load).await;
        if s["state"] == "ready" && s["stale"] == false {
            break s;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    println!(
        "loaded 350 clips in {uploaded:.1} s, indexed after {:.1} s (build {:.2} s); mixed load for {seconds} s, {searchers} searchers, server pid {}",
        started.elapsed().as_secs_f64(),
        base_status["build_seconds"].as_f64().unwrap_or(f64::NAN),
        server.pid()
    );
    let builds_before = base_status["builds"].as_u64().unwrap_or(0);

    let next_variant = Arc::new(AtomicU64::new(0));
    let mut search_tasks = Vec::new();
    for c in 0..searchers {
        search_tasks.push(tokio::spawn(searcher(load.clone(), 100 + c)));
    }
    let list_task = tokio::spawn(lister(load.clone(), 1));
    let upload_task = tokio::spawn(uploader(load.clone(), 2, next_variant.clone()));

    let run_started = Instant::now();
    let checkpoint = Duration::from_secs(60.min(seconds / 5).max(1));
    let (mut rss_checkpoint, mut rss_peak) = (0u64, 0u64);
    let mut build_seconds_max: f64 = 0.0;
    let mut rss_series: Vec<String> = Vec::new();
    let mut window = (u64::MAX, 0u64);
    let mut states = std::collections::BTreeMap::<String, u64>::new();
    while run_started.elapsed() < Duration::from_secs(seconds) {
        tokio::time::sleep(Duration::from_secs(1)).await;
        let rss = server.rss_kib().unwrap_or(0);
        rss_peak = rss_peak.max(rss);
        // Builds come and go, so each 30 s window is shown as its lowest
        // and highest sample: the floor is what the server keeps.
        window = (window.0.min(rss), window.1.max(rss));
        let t = run_started.elapsed().as_secs();
        if t / 30 > rss_series.len() as u64 {
            rss_series.push(format!(
                "{t} s: {:.0}-{:.0}",
                window.0 as f64 / 1024.0,
                window.1 as f64 / 1024.0
            ));
            window = (u64::MAX, 0);
        }
        if rss_checkpoint == 0 && run_started.elapsed() >= checkpoint {
            rss_checkpoint = rss;
        }
        let s = status(&load).await;
        build_seconds_max = build_seconds_max.max(s["build_seconds"].as_f64().unwrap_or(0.0));
        *states
            .entry(s["state"].as_str().unwrap_or("?").to_owned())
            .or_default() += 1;
    }
    load.stop.store(true, Ordering::Relaxed);
    let rss_end = server.rss_kib().unwrap_or(0);
    let mut search = Tally::default();
    for t in search_tasks {
        search.merge(t.await.expect("searcher"));
    }
    let list = list_task.await.expect("lister");
    let (up, del) = upload_task.await.expect("uploader");
    let elapsed = run_started.elapsed().as_secs_f64();
    let end_status = status(&load).await;
    let builds = end_status["builds"].as_u64().unwrap_or(0) - builds_before;
    let coll = expect(load.http.get(load.url("")).send().await, 200)
        .await
        .unwrap_or(Value::Null);
    let log_errors = std::fs::read_to_string(&log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("ERROR") || l.contains("panicked"))
        .count();

    println!("\n| requests | count | per second | errors | p50 ms | p99 ms | max ms |");
    println!("|---|---|---|---|---|---|---|");
    println!("{}", search.row("search", elapsed));
    println!("{}", list.row("list / collection / status", elapsed));
    println!("{}", up.row("upload (new clip)", elapsed));
    println!("{}", del.row("delete", elapsed));
    let errors = search.errors.len() + list.errors.len() + up.errors.len() + del.errors.len();
    let ratio = rss_end as f64 / rss_checkpoint.max(1) as f64;
    println!("\n| figure | value |");
    println!("|---|---|");
    println!("| rebuilds during the run | {builds} (longest {build_seconds_max:.2} s) |");
    println!("| index state, sampled each second | {states:?} |");
    println!("| clips at the end | {} |", coll["clips"]);
    println!(
        "| server RSS after {} s | {:.0} MiB |",
        checkpoint.as_secs(),
        rss_checkpoint as f64 / 1024.0
    );
    println!(
        "| server RSS at the end | {:.0} MiB ({ratio:.2} x; peak {:.0} MiB) |",
        rss_end as f64 / 1024.0,
        rss_peak as f64 / 1024.0
    );
    println!("| server RSS every 30 s, MiB | {} |", rss_series.join(", "));
    println!("| errors | {errors} (server log: {log_errors} error lines) |");
    for e in search
        .errors
        .iter()
        .chain(&list.errors)
        .chain(&up.errors)
        .chain(&del.errors)
        .take(5)
    {
        println!("error: {e}");
    }
    let ok = errors == 0 && log_errors == 0 && ratio <= 1.2;
    println!(
        "\n{}",
        if ok {
            "PASS: no errors, memory at the end within 1.2 x the first minute"
        } else {
            "FAIL"
        }
    );
    server.kill();
    if !ok {
        std::process::exit(1);
    }
}
