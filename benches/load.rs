//! Search load (not a test): the release server in this process on a
//! fresh data folder, the 350 sample clips uploaded and indexed, then
//! 8 HTTP clients sending `POST /search` with sample clips:
//!
//! 1. closed loop: each client sends its next query when the last one is
//!    answered, for `--seconds`: the server's capacity. With 8 clients
//!    always waiting on 2 cores, latency here is `8 / throughput` by
//!    Little's law whatever the server does, so it measures queueing.
//! 2. open loop at `--rate` queries per second in all (default 300),
//!    spread evenly over the clients: each query has a scheduled send time
//!    and its latency counts from that time, so a slow answer that delays
//!    the next send is charged (no coordinated omission).
//! 3. uploads while a rebuild runs: a rebuild is forced and clips are
//!    uploaded one at a time until it ends; each upload's latency.
//!
//! ```text
//! cargo bench --bench load [-- --seconds 20 --clients 8 --rate 300]
//! ```

use std::path::Path;
use std::time::{Duration, Instant};

use bytes::Bytes;
use motiondb::config::Config;
use motiondb::service::Application;

/// Search load against the server in this process.
#[derive(clap::Parser)]
struct Args {
    /// Seconds of each load phase.
    #[arg(long, default_value_t = 20)]
    seconds: u64,
    /// HTTP clients.
    #[arg(long, default_value_t = 8)]
    clients: usize,
    /// Searches per second offered in all by the open loop.
    #[arg(long, default_value_t = 300.0)]
    rate: f64,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

struct Run {
    latencies_ms: Vec<f64>,
    errors: usize,
    seconds: f64,
}

impl Run {
    fn report(mut self, what: &str) {
        self.latencies_ms.sort_by(f64::total_cmp);
        let l = &self.latencies_ms;
        let q = |p: f64| {
            if l.is_empty() {
                f64::NAN
            } else {
                l[((l.len() as f64 - 1.0) * p) as usize]
            }
        };
        println!(
            "{what}: {} answered, {} errors, {:.0} per second; latency p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
            l.len(),
            self.errors,
            l.len() as f64 / self.seconds,
            q(0.5),
            q(0.9),
            q(0.99),
            q(1.0)
        );
    }
}

/// `clients` tasks sending searches until `seconds` pass; with `rate`, each
/// client sends on its own schedule of `rate / clients` per second.
async fn searches(
    http: &reqwest::Client,
    url: &str,
    bodies: &[Bytes],
    clients: usize,
    seconds: u64,
    rate: Option<f64>,
) -> Run {
    let start = Instant::now();
    let deadline = start + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for c in 0..clients {
        let (http, url, bodies) = (http.clone(), url.to_owned(), bodies.to_vec());
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut errors = 0usize;
            // Client c's k-th query is due at start + (k * clients + c) / rate.
            let period = rate.map(|r| Duration::from_secs_f64(clients as f64 / r));
            let mut due =
                start + period.map_or(Duration::ZERO, |p| p.mul_f64(c as f64 / clients as f64));
            let mut i = c;
            while due < deadline && Instant::now() < deadline {
                if period.is_some() {
                    tokio::time::sleep_until(due.into()).await;
                }
                let sent = if period.is_some() {
                    due
                } else {
                    Instant::now()
                };
                let ok = match http
                    .post(&url)
                    .body(bodies[i % bodies.len()].clone())
                    .send()
                    .await
                {
                    Ok(r) => r.status().is_success() && r.bytes().await.is_ok(),
                    Err(_) => false,
                };
                if ok {
                    lat.push(sent.elapsed().as_secs_f64() * 1e3);
                } else {
                    errors += 1;
                }
                i += clients;
                if let Some(p) = period {
                    due += p;
                }
            }
            (lat, errors)
        }));
    }
    let mut run = Run {
        latencies_ms: Vec::new(),
        errors: 0,
        seconds: 0.0,
    };
    for t in tasks {
        let (l, e) = t.await.unwrap();
        run.latencies_ms.extend(l);
        run.errors += e;
    }
    run.seconds = start.elapsed().as_secs_f64();
    run
}

async fn status(http: &reqwest::Client, base: &str) -> serde_json::Value {
    http.get(format!("{base}/collections/load/index"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

#[tokio::main]
async fn main() {
    let Args {
        seconds,
        clients,
        rate,
        ..
    } = clap::Parser::parse();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .expect("bandai-sample")
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    // `Bytes`, so each request shares its body instead of copying 200 KB.
    let bodies: Vec<Bytes> = files
        .iter()
        .map(|f| Bytes::from(std::fs::read(f).unwrap()))
        .collect();

    let tmp = tempfile::tempdir().unwrap();
    let app = Application::build(Config::for_data_dir(tmp.path().join("data")))
        .await
        .unwrap();
    let base = format!("http://{}", app.local_addr());
    tokio::spawn(app.run_until(std::future::pending()));
    let http = reqwest::Client::new();
    for (i, chunk) in bodies.chunks(50).enumerate() {
        let mut form = reqwest::multipart::Form::new();
        for (j, b) in chunk.iter().enumerate() {
            form = form.part(
                "file",
                reqwest::multipart::Part::bytes(b.to_vec()).file_name(format!("{i}-{j}.bvh")),
            );
        }
        http.post(format!("{base}/collections/load/clips"))
            .multipart(form)
            .send()
            .await
            .unwrap();
    }
    loop {
        let s = status(&http, &base).await;
        if s["state"] == "ready" && s["stale"] == false {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!(
        "{} clips indexed; {clients} clients, {seconds} s per run, {} threads",
        bodies.len(),
        rayon::current_num_threads()
    );

    let url = format!("{base}/collections/load/search");
    // A short warm-up, so the first run does not pay for cold caches.
    searches(&http, &url, &bodies, clients, 2, None).await;
    searches(&http, &url, &bodies, clients, seconds, None)
        .await
        .report("closed loop");
    searches(&http, &url, &bodies, clients, seconds, Some(rate))
        .await
        .report(&format!("open loop at {rate:.0}/s"));

    // Uploads during a rebuild: each new clip (a sample clip with k + 1 blank lines
    // appended, so its bytes are new) must be answered while the
    // status still says `building`.
    http.post(format!("{base}/collections/load/index/rebuild"))
        .send()
        .await
        .unwrap();
    let wait = Instant::now();
    while status(&http, &base).await["state"] != "building" {
        assert!(
            wait.elapsed() < Duration::from_secs(60),
            "the forced rebuild never started"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let mut uploads = Run {
        latencies_ms: Vec::new(),
        errors: 0,
        seconds: 0.0,
    };
    let (start, mut during) = (Instant::now(), 0usize);
    for (k, body) in bodies.iter().enumerate() {
        let before = status(&http, &base).await["state"] == "building";
        let mut b = body.to_vec();
        b.extend(std::iter::repeat_n(b'\n', k + 1));
        let t = Instant::now();
        match http
            .post(format!("{base}/collections/load/clips?name=extra-{k}"))
            .body(b)
            .send()
            .await
        {
            Ok(r) if r.status().is_success() => {
                uploads.latencies_ms.push(t.elapsed().as_secs_f64() * 1e3)
            }
            _ => uploads.errors += 1,
        }
        let after = status(&http, &base).await["state"] == "building";
        if before && after {
            during += 1;
        }
        if !after && k > 0 {
            break;
        }
    }
    uploads.seconds = start.elapsed().as_secs_f64();
    uploads.report(&format!(
        "uploads while rebuilding ({during} answered with the build running before and after)"
    ));
}
