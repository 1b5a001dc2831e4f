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
//! cargo bench --bench load -- --scale 64 --data-dir /tmp/load-64x   # 22,400 clips
//! ```
//!
//! `--scale N` stores the sample and N - 1 noisy copies of it (the index
//! bench's copies: +-0.5 degrees on every rotation channel, written back as
//! BVH text), uploaded 50 to a request. With `--data-dir`, the data folder
//! is kept, and a later run that finds the collection complete there skips
//! the upload and the first build. The queries are always the 350 sample
//! clips in turn: 19 to 466 frames (0.6 to 15.5 s), a mix of lengths.
//!
//! ```text
//! ```

#[path = "common/load_collection.rs"]
mod load_collection;

#[path = "common/cpu.rs"]
mod cpu;

use std::time::{Duration, Instant};

use bytes::Bytes;
use cpu::cpu_seconds;
use load_collection::{delete_named, status};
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
    /// Copies of the sample in the collection (1: the sample alone).
    #[arg(long, default_value_t = 1)]
    scale: usize,
    /// Only the two search runs: no forced rebuild with uploads (which
    /// costs a kept data folder a rebuild at the next start).
    #[arg(long)]
    searches_only: bool,
    /// Keep the server's data folder here (reused when already complete).
    #[arg(long)]
    data_dir: Option<std::path::PathBuf>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

struct Run {
    latencies_ms: Vec<f64>,
    errors: usize,
    seconds: f64,
    /// CPU seconds of the whole process (server and clients) over the run.
    cpu_seconds: f64,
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
        // The process's CPU per request, server and clients together: a
        // change's cost that a machine running fast or slow moves less
        // than the rate (the rate is about the cores over this).
        let cpu_ms = self.cpu_seconds * 1e3 / l.len().max(1) as f64;
        let cpu = if cpu_ms.is_finite() {
            format!("; CPU {cpu_ms:.2} ms per request")
        } else {
            String::new()
        };
        println!(
            "{what}: {} answered, {} errors, {:.0} per second; latency p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms, max {:.1} ms{cpu}",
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
    let cpu_start = cpu_seconds();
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
        cpu_seconds: 0.0,
    };
    for t in tasks {
        let (l, e) = t.await.unwrap();
        run.latencies_ms.extend(l);
        run.errors += e;
    }
    run.seconds = start.elapsed().as_secs_f64();
    run.cpu_seconds = cpu_seconds() - cpu_start;
    run
}

/// The sample and `scale - 1` noisy copies of it, 50 files to a request.
async fn upload_copies(
    http: &reqwest::Client,
    base: &str,
    files: &[std::path::PathBuf],
    scale: usize,
) {
    use rand::SeedableRng;
    let sample: Vec<motiondb::core::bvh::Clip> = files
        .iter()
        .map(|f| {
            motiondb::core::bvh::parse(&std::fs::read(f).unwrap(), &Default::default()).unwrap()
        })
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let started = Instant::now();
    let mut bytes = 0usize;
    for t in 0..scale {
        for (i, chunk) in sample.chunks(50).enumerate() {
            let mut form = reqwest::multipart::Form::new();
            for (j, c) in chunk.iter().enumerate() {
                let body = if t == 0 {
                    std::fs::read(&files[i * 50 + j]).unwrap()
                } else {
                    motiondb::core::bvh::write(&c.jittered(&mut rng, 0.5)).into_bytes()
                };
                bytes += body.len();
                form = form.part(
                    "file",
                    reqwest::multipart::Part::bytes(body).file_name(format!("{t}-{i}-{j}.bvh")),
                );
            }
            let r = http
                .post(format!("{base}/collections/load/clips"))
                .multipart(form)
                .send()
                .await
                .unwrap();
            assert!(r.status().is_success(), "upload: {}", r.status());
        }
        if scale > 1 {
            eprintln!(
                "copy {}/{scale} stored ({:.0} MB in {:.0} s)",
                t + 1,
                bytes as f64 / 1e6,
                started.elapsed().as_secs_f64()
            );
        }
    }
}

/// As in `motiondb serve`: the status shows each build's peak heap.
#[global_allocator]
static ALLOC: motiondb::service::allocator::Counting = motiondb::service::allocator::Counting;

#[tokio::main]
async fn main() {
    motiondb::service::allocator::counting_installed();
    let Args {
        seconds,
        clients,
        rate,
        scale,
        searches_only,
        data_dir,
        ..
    } = clap::Parser::parse();
    let files = load_collection::sample_files();
    // `Bytes`, so each request shares its body instead of copying 200 KB.
    let bodies: Vec<Bytes> = files
        .iter()
        .map(|f| Bytes::from(std::fs::read(f).unwrap()))
        .collect();

    let tmp = tempfile::tempdir().unwrap();
    let data = data_dir.unwrap_or_else(|| tmp.path().join("data"));
    let mut config = Config::for_data_dir(data);
    // Uploading copies takes minutes: no builds of the half-stored collection.
    if scale > 1 {
        config.rebuild_debounce = Duration::from_secs(10);
    }
    let app = Application::build(config).await.unwrap();
    let base = format!("http://{}", app.local_addr());
    tokio::spawn(app.run_until(std::future::pending()));
    let http = reqwest::Client::new();
    let stored = http
        .get(format!("{base}/collections/load"))
        .send()
        .await
        .unwrap();
    let have = if stored.status().is_success() {
        stored.json::<serde_json::Value>().await.unwrap()["clips"]
            .as_u64()
            .unwrap_or(0) as usize
    } else {
        0
    };
    let want = bodies.len() * scale.max(1);
    // A kept folder holds the last run's rebuild-phase uploads too.
    let have = have - delete_named(&http, &base, "extra-").await;
    if have != want {
        assert_eq!(
            have, 0,
            "the data folder holds {have} clips, not {want}: use another"
        );
        upload_copies(&http, &base, &files, scale.max(1)).await;
    }
    loop {
        let s = status(&http, &base).await;
        if s["state"] == "ready" && s["stale"] == false {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let s = status(&http, &base).await;
    println!(
        "{want} clips indexed ({} frames, {} sets, build {:.1} s, peak heap {:.0} MiB); {clients} clients, {seconds} s per run, {} threads",
        s["frames"],
        s["sets"],
        s["build_seconds"].as_f64().unwrap_or(f64::NAN),
        s["peak_bytes"].as_f64().unwrap_or(f64::NAN) / (1024.0 * 1024.0),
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
    if searches_only {
        return;
    }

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
        // Most of the process's CPU meanwhile is the rebuild's.
        cpu_seconds: f64::NAN,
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
    delete_named(&http, &base, "extra-").await;
}
