//! Search load (not a test): the release server in this process on a
//! fresh data folder, the 350 sample clips uploaded and indexed, then 8
//! concurrent HTTP clients sending `POST /search` with sample clips.
//!
//! ```text
//! cargo bench --bench load [-- --seconds 20 --clients 8]
//! ```

use std::path::Path;
use std::time::{Duration, Instant};

use motiondb::config::Config;
use motiondb::service::Application;

fn arg(name: &str, default: u64) -> u64 {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok()).unwrap_or(default)
}

#[tokio::main]
async fn main() {
    let seconds = arg("--seconds", 20);
    let clients = arg("--clients", 8) as usize;
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/bandai-sample");
    let mut files: Vec<_> = std::fs::read_dir(&dir).expect("bandai-sample").map(|e| e.unwrap().path()).collect();
    files.sort();
    let bodies: Vec<Vec<u8>> = files.iter().map(|f| std::fs::read(f).unwrap()).collect();

    let tmp = tempfile::tempdir().unwrap();
    let app = Application::build(Config::for_data_dir(tmp.path().join("data"))).await.unwrap();
    let base = format!("http://{}", app.local_addr());
    tokio::spawn(app.run_until(std::future::pending()));
    let http = reqwest::Client::new();
    for (i, chunk) in bodies.chunks(50).enumerate() {
        let mut form = reqwest::multipart::Form::new();
        for (j, b) in chunk.iter().enumerate() {
            form = form.part("file", reqwest::multipart::Part::bytes(b.clone()).file_name(format!("{i}-{j}.bvh")));
        }
        http.post(format!("{base}/collections/load/clips")).multipart(form).send().await.unwrap();
    }
    loop {
        let s: serde_json::Value = http.get(format!("{base}/collections/load/index")).send().await.unwrap().json().await.unwrap();
        if s["state"] == "ready" && s["stale"] == false {
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    println!("{} clips indexed; {clients} clients for {seconds} s", bodies.len());

    let deadline = Instant::now() + Duration::from_secs(seconds);
    let mut tasks = Vec::new();
    for c in 0..clients {
        let http = http.clone();
        let url = format!("{base}/collections/load/search");
        let bodies = bodies.clone();
        tasks.push(tokio::spawn(async move {
            let mut lat = Vec::new();
            let mut errors = 0usize;
            let mut i = c;
            while Instant::now() < deadline {
                let t = Instant::now();
                let r = http.post(&url).body(bodies[i % bodies.len()].clone()).send().await;
                match r {
                    Ok(r) if r.status().is_success() => {
                        let _ = r.bytes().await;
                        lat.push(t.elapsed().as_secs_f64() * 1e3);
                    }
                    _ => errors += 1,
                }
                i += clients;
            }
            (lat, errors)
        }));
    }
    let mut lat = Vec::new();
    let mut errors = 0;
    for t in tasks {
        let (l, e) = t.await.unwrap();
        lat.extend(l);
        errors += e;
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() as f64 - 1.0) * p) as usize];
    println!(
        "{} searches, {errors} errors: {:.0} per second; latency p50 {:.1} ms, p90 {:.1} ms, p99 {:.1} ms",
        lat.len(),
        lat.len() as f64 / seconds as f64,
        q(0.5),
        q(0.9),
        q(0.99)
    );
}
