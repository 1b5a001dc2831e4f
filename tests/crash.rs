//! Crash safety: the server binary runs as a child process on one data
//! folder while concurrent clients upload sample clips (raw bodies and
//! multipart batches), re-upload and delete them, and the index worker
//! rebuilds; the server is killed with SIGKILL at seeded random moments,
//! some of them in the middle of a rebuild, and restarted on the same
//! folder. After every restart:
//!
//! - every upload answered 2xx is there, byte for byte, under its id, and
//!   every delete answered 2xx stays deleted;
//! - a batch in flight at the kill is stored whole or not at all;
//! - nothing is half-stored: every listed clip has its metadata and its
//!   bytes (matching the metadata's length and SHA-256), and the listing,
//!   the collection's counts and the index's clip count agree;
//! - the index generation served before the kill is still served, and the
//!   collection becomes ready again and answers a search;
//! - the clips whose uploads were acknowledged last are each found first by
//!   a search with their own bytes: most of them reach the index through
//!   incremental generations (a full generation with a delta on top, issue
//!   16), and a kill between an upload's 2xx and its generation's swap must
//!   lose nothing.
//!
//! `cargo test --test crash -- --nocapture` prints the figures.

mod support;

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;
use sha2::{Digest, Sha256};

use support::process::ServerProcess;

const CLIPS: usize = 60;
const KILLS: usize = 24;
const CLIENTS: usize = 4;
/// The default seed; `MOTIONDB_CRASH_SEED` runs another sequence of kills.
const SEED: u64 = 6;
const DEBOUNCE_MS: u64 = 30;
const COLLECTION: &str = "crash";
/// How many of the last acknowledged uploads each restart searches for.
const LAST_ACKED: usize = 3;
/// Bounds on waiting for the server, so a hang fails the test instead of
/// stalling it; they are not claims about speed.
const READY_BOUND: Duration = Duration::from_secs(300);
const BUILD_START_BOUND: Duration = Duration::from_secs(30);

struct Pool {
    names: Vec<String>,
    bytes: Vec<Vec<u8>>,
    by_sha: HashMap<String, usize>,
}

/// What a client is doing to the store.
#[derive(Clone, Debug)]
enum Op {
    /// New items, one raw body or one multipart batch.
    Upload(Vec<usize>),
    /// A stored item again: must answer the existing clip.
    Duplicate(usize, u64),
    Delete(usize, u64),
}

struct InFlight {
    op: Op,
    /// Answered 2xx, but the body did not arrive before the kill.
    acknowledged: bool,
}

/// What the server has promised, kept by the clients and checked after
/// every restart.
#[derive(Default)]
struct Ledger {
    /// Items the server has, with their clip ids: answered 2xx, or found
    /// after a restart.
    stored: HashMap<usize, u64>,
    /// Items an operation in flight is about; no second operation touches
    /// them, so each item's fate after a kill has one explanation.
    busy: HashSet<usize>,
    inflight: HashMap<u64, InFlight>,
    next_request: u64,
    acked_clips: u64,
    acked_deletes: u64,
    acked_duplicates: u64,
    /// The items whose uploads were acknowledged last, newest last.
    last_acked: Vec<usize>,
}

impl Ledger {
    fn choose(&mut self, rng: &mut ChaCha8Rng, items: usize) -> Option<(u64, Op)> {
        let mut free_stored: Vec<(usize, u64)> = self
            .stored
            .iter()
            .filter(|(i, _)| !self.busy.contains(i))
            .map(|(&i, &id)| (i, id))
            .collect();
        free_stored.sort_unstable();
        let free_new: Vec<usize> = (0..items)
            .filter(|i| !self.stored.contains_key(i) && !self.busy.contains(i))
            .collect();
        // Deletes grow with the collection, so it churns around a size
        // whose rebuilds stay quick.
        let p_delete = 0.5 * self.stored.len() as f64 / items as f64;
        let r: f64 = rng.r#gen();
        let op = if r < p_delete && !free_stored.is_empty() {
            let (i, id) = free_stored[rng.gen_range(0..free_stored.len())];
            Op::Delete(i, id)
        } else if r < p_delete + 0.1 && !free_stored.is_empty() {
            let (i, id) = free_stored[rng.gen_range(0..free_stored.len())];
            Op::Duplicate(i, id)
        } else if !free_new.is_empty() {
            let n = rng.gen_range(1..=3).min(free_new.len());
            Op::Upload(free_new.choose_multiple(rng, n).copied().collect())
        } else {
            return None;
        };
        let touched = match &op {
            Op::Upload(v) => v.clone(),
            Op::Duplicate(i, _) | Op::Delete(i, _) => vec![*i],
        };
        self.busy.extend(touched);
        let req = self.next_request;
        self.next_request += 1;
        self.inflight.insert(
            req,
            InFlight {
                op: op.clone(),
                acknowledged: false,
            },
        );
        Some((req, op))
    }

    fn finish(&mut self, req: u64) {
        if let Some(f) = self.inflight.remove(&req) {
            match f.op {
                Op::Upload(v) => v.iter().for_each(|i| {
                    self.busy.remove(i);
                }),
                Op::Duplicate(i, _) | Op::Delete(i, _) => {
                    self.busy.remove(&i);
                }
            }
        }
    }
}

struct Round {
    http: reqwest::Client,
    base: String,
    pool: Arc<Pool>,
    ledger: Arc<Mutex<Ledger>>,
    stop: AtomicBool,
}

fn lock(l: &Mutex<Ledger>) -> std::sync::MutexGuard<'_, Ledger> {
    l.lock().unwrap_or_else(|e| e.into_inner())
}

/// One client: random operations with short pauses, so the worker's
/// debounce elapses and rebuilds start between and under uploads. Any
/// answer but the expected one fails the test; a transport error is
/// expected only once the round is stopping (the kill).
async fn client(round: Arc<Round>, seed: u64) -> Result<(), String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let clips_url = format!("{}/collections/{COLLECTION}/clips", round.base);
    while !round.stop.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(rng.gen_range(0..80))).await;
        let Some((req, op)) = lock(&round.ledger).choose(&mut rng, round.pool.bytes.len()) else {
            continue;
        };
        let sent = match &op {
            Op::Upload(items) if items.len() == 1 => {
                round
                    .http
                    .post(&clips_url)
                    .query(&[("name", &round.pool.names[items[0]])])
                    .body(round.pool.bytes[items[0]].clone())
                    .send()
                    .await
            }
            Op::Upload(items) => {
                let mut form = reqwest::multipart::Form::new();
                for &i in items {
                    form = form.part(
                        "file",
                        reqwest::multipart::Part::bytes(round.pool.bytes[i].clone())
                            .file_name(round.pool.names[i].clone()),
                    );
                }
                round.http.post(&clips_url).multipart(form).send().await
            }
            Op::Duplicate(i, _) => {
                round
                    .http
                    .post(&clips_url)
                    .query(&[("name", &round.pool.names[*i])])
                    .body(round.pool.bytes[*i].clone())
                    .send()
                    .await
            }
            Op::Delete(_, id) => {
                round
                    .http
                    .delete(format!("{clips_url}/{id:016x}"))
                    .send()
                    .await
            }
        };
        let resp = match sent {
            Ok(r) => r,
            Err(_) if round.stop.load(Ordering::SeqCst) => return Ok(()),
            Err(e) => return Err(format!("{op:?}: the server went away unasked: {e}")),
        };
        let status = resp.status().as_u16();
        let body = match resp.bytes().await {
            Ok(b) => b,
            Err(_) if round.stop.load(Ordering::SeqCst) && (200..300).contains(&status) => {
                if let Some(f) = lock(&round.ledger).inflight.get_mut(&req) {
                    f.acknowledged = true;
                }
                return Ok(());
            }
            Err(e) => return Err(format!("{op:?}: answer {status} cut off: {e}")),
        };
        let text = String::from_utf8_lossy(&body);
        let json: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
        let mut ledger = lock(&round.ledger);
        match &op {
            Op::Upload(items) => {
                if status != 201 {
                    return Err(format!("upload of {items:?} answered {status}: {text}"));
                }
                let answered: Vec<Value> = if items.len() == 1 {
                    vec![json]
                } else {
                    json["clips"].as_array().cloned().unwrap_or_default()
                };
                if answered.len() != items.len() {
                    return Err(format!(
                        "upload of {} files answered {} clips: {text}",
                        items.len(),
                        answered.len()
                    ));
                }
                for (&i, clip) in items.iter().zip(&answered) {
                    let sha = hex::encode(Sha256::digest(&round.pool.bytes[i]));
                    if clip["status"] != "created" || clip["sha256"] != sha.as_str() {
                        return Err(format!("item {i} answered {clip}"));
                    }
                    ledger.stored.insert(i, clip_id(clip)?);
                    ledger.acked_clips += 1;
                    ledger.last_acked.push(i);
                    let excess = ledger.last_acked.len().saturating_sub(LAST_ACKED);
                    ledger.last_acked.drain(..excess);
                }
            }
            Op::Duplicate(i, id) => {
                if status != 200 || json["status"] != "existing" || clip_id(&json)? != *id {
                    return Err(format!(
                        "re-upload of item {i} (clip {id:016x}) answered {status}: {text}"
                    ));
                }
                ledger.acked_duplicates += 1;
            }
            Op::Delete(i, id) => {
                if status != 204 {
                    return Err(format!(
                        "delete of item {i} (clip {id:016x}) answered {status}: {text}"
                    ));
                }
                ledger.stored.remove(i);
                ledger.acked_deletes += 1;
            }
        }
        ledger.finish(req);
    }
    Ok(())
}

fn clip_id(clip: &Value) -> Result<u64, String> {
    clip["id"]
        .as_str()
        .and_then(|s| u64::from_str_radix(s, 16).ok())
        .ok_or_else(|| format!("no clip id in {clip}"))
}

async fn get_json(http: &reqwest::Client, url: &str) -> Result<(u16, Value), String> {
    let r = http
        .get(url)
        .send()
        .await
        .map_err(|e| format!("GET {url}: {e}"))?;
    let status = r.status().as_u16();
    Ok((
        status,
        r.json()
            .await
            .map_err(|e| format!("GET {url}: body: {e}"))?,
    ))
}

#[derive(Default)]
struct Checked {
    found_inflight: u64,
    verified_clips: u64,
    /// Recent uploads found first by a search with their bytes.
    found_first: u64,
}

/// The checks of the module doc, after a restart. Settles the in-flight
/// operations of the killed server into the ledger.
async fn verify(
    http: &reqwest::Client,
    base: &str,
    pool: &Pool,
    ledger: &mut Ledger,
    served_before: Option<u64>,
) -> Result<(Checked, Option<u64>), String> {
    let mut checked = Checked::default();
    let (status, coll) = get_json(http, &format!("{base}/collections/{COLLECTION}")).await?;
    if status == 404 {
        if !ledger.stored.is_empty() {
            return Err(format!(
                "the collection is gone but {} acknowledged clips were in it",
                ledger.stored.len()
            ));
        }
        let acknowledged = ledger
            .inflight
            .values()
            .any(|f| f.acknowledged && matches!(f.op, Op::Upload(_)));
        if acknowledged {
            return Err("the collection is gone but an acknowledged upload created it".into());
        }
        ledger.inflight.clear();
        ledger.busy.clear();
        return Ok((checked, None));
    }
    let (_, listing) = get_json(
        http,
        &format!("{base}/collections/{COLLECTION}/clips?limit=1000"),
    )
    .await?;
    let listed = listing["clips"].as_array().cloned().unwrap_or_default();
    let mut problems = Vec::new();
    if listing["total"] != coll["clips"]
        || listed.len() as u64 != coll["clips"].as_u64().unwrap_or(u64::MAX)
    {
        problems.push(format!(
            "counts disagree: collection {} clips, listing total {}, {} listed",
            coll["clips"],
            listing["total"],
            listed.len()
        ));
    }
    // Every listed clip: known content, metadata and bytes both there and
    // agreeing with each other.
    let mut present: HashMap<usize, u64> = HashMap::new();
    let mut frames = 0;
    for clip in &listed {
        let id = clip_id(clip)?;
        let Some(&item) = clip["sha256"].as_str().and_then(|s| pool.by_sha.get(s)) else {
            problems.push(format!("clip {id:016x} holds bytes no client sent: {clip}"));
            continue;
        };
        if present.insert(item, id).is_some() {
            problems.push(format!("item {item} is stored twice"));
        }
        frames += clip["frames"].as_u64().unwrap_or(0);
        let (s, meta) = get_json(
            http,
            &format!("{base}/collections/{COLLECTION}/clips/{id:016x}"),
        )
        .await?;
        // The clip view adds the rig (mapped from the stored pose data,
        // which must therefore be whole) to the listed metadata.
        let mut meta = meta;
        let rig = meta.as_object_mut().and_then(|m| m.remove("rig"));
        if rig.as_ref().is_none_or(|r| r["family"] != "bandai") {
            problems.push(format!(
                "clip {id:016x}: no Bandai rig in its view: {rig:?}"
            ));
        }
        if s != 200 || &meta != clip {
            problems.push(format!(
                "clip {id:016x}: metadata answered {s} {meta}, listed as {clip}"
            ));
        }
        let r = http
            .get(format!(
                "{base}/collections/{COLLECTION}/clips/{id:016x}/bvh"
            ))
            .send()
            .await
            .map_err(|e| e.to_string())?;
        let s = r.status().as_u16();
        let bytes = r.bytes().await.map_err(|e| e.to_string())?;
        if s != 200 || bytes.as_ref() != pool.bytes[item].as_slice() || clip["bytes"] != bytes.len()
        {
            problems.push(format!("clip {id:016x} (item {item}): original bytes answered {s}, {} bytes, not the {} uploaded", bytes.len(), pool.bytes[item].len()));
        }
        checked.verified_clips += 1;
    }
    if coll["frames"] != frames {
        problems.push(format!(
            "collection counts {} frames, its clips {frames}",
            coll["frames"]
        ));
    }
    // Each item's fate against what the server promised.
    let inflight: Vec<InFlight> = ledger.inflight.drain().map(|(_, f)| f).collect();
    let mut settled: HashSet<usize> = HashSet::new();
    for f in &inflight {
        match &f.op {
            Op::Upload(items) => {
                let n = items.iter().filter(|i| present.contains_key(i)).count();
                if n != 0 && n != items.len() {
                    problems.push(format!(
                        "batch {items:?} in flight at the kill is half-stored: {n} of {} clips",
                        items.len()
                    ));
                }
                if f.acknowledged && n != items.len() {
                    problems.push(format!(
                        "LOSS: acknowledged batch {items:?} is missing {} clips",
                        items.len() - n
                    ));
                }
                for i in items {
                    if let Some(&id) = present.get(i) {
                        ledger.stored.insert(*i, id);
                        checked.found_inflight += 1;
                    }
                }
                settled.extend(items);
            }
            Op::Delete(i, _) => {
                if f.acknowledged && present.contains_key(i) {
                    problems.push(format!("LOSS: acknowledged delete of item {i} came undone"));
                }
                match present.get(i) {
                    Some(&id) => ledger.stored.insert(*i, id),
                    None => ledger.stored.remove(i),
                };
                settled.insert(*i);
            }
            Op::Duplicate(..) => {}
        }
    }
    ledger.busy.clear();
    for item in 0..pool.bytes.len() {
        if settled.contains(&item) {
            continue;
        }
        match (ledger.stored.get(&item), present.get(&item)) {
            (Some(want), Some(got)) if want != got => problems.push(format!(
                "LOSS: item {item} was clip {want:016x}, is {got:016x}"
            )),
            (Some(want), None) => problems.push(format!(
                "LOSS: acknowledged clip {want:016x} (item {item}) is missing"
            )),
            (None, Some(got)) => problems.push(format!(
                "clip {got:016x} (item {item}) is listed but was deleted or never acknowledged"
            )),
            _ => {}
        }
    }
    if !problems.is_empty() {
        return Err(problems.join("\n"));
    }
    let served = wait_ready(http, base, &coll, &pool.bytes[0], served_before).await?;
    // The last acknowledged uploads still stored: each its own first hit.
    let recent: Vec<(usize, u64)> = ledger
        .last_acked
        .iter()
        .filter_map(|i| ledger.stored.get(i).map(|&id| (*i, id)))
        .collect();
    if coll["clips"].as_u64().unwrap_or(0) >= 2 {
        for (item, id) in recent {
            let r = http
                .post(format!("{base}/collections/{COLLECTION}/search?limit=3"))
                .body(pool.bytes[item].clone())
                .send()
                .await
                .map_err(|e| e.to_string())?;
            let answer: Value = r.json().await.map_err(|e| e.to_string())?;
            let first = answer["clips"][0]["id"].as_str().map(str::to_owned);
            if first != Some(format!("{id:016x}")) {
                return Err(format!(
                    "LOSS: acknowledged clip {id:016x} (item {item}) is not the first hit of a search with its bytes after the restart: {answer}"
                ));
            }
            checked.found_first += 1;
        }
    }
    Ok((checked, served))
}

/// The generation served before the kill must still be served at start-up;
/// then the collection must become ready, count every clip, and answer a
/// search from the generation it reports.
async fn wait_ready(
    http: &reqwest::Client,
    base: &str,
    coll: &Value,
    query: &[u8],
    served_before: Option<u64>,
) -> Result<Option<u64>, String> {
    let url = format!("{base}/collections/{COLLECTION}/index");
    let (_, at_start) = get_json(http, &url).await?;
    if let Some(before) = served_before
        && at_start["generation"].as_u64().is_none_or(|g| g < before)
    {
        return Err(format!(
            "generation {before} was served before the kill; at start-up the status is {at_start}"
        ));
    }
    let clips = coll["clips"].as_u64().unwrap_or(0);
    if clips < 2 {
        return Ok(at_start["generation"].as_u64());
    }
    let started = Instant::now();
    let status = loop {
        let (_, s) = get_json(http, &url).await?;
        if s["state"] == "ready" && s["stale"] == false {
            break s;
        }
        if s["state"] == "failed" {
            return Err(format!("the rebuild failed: {s}"));
        }
        if started.elapsed() > READY_BOUND {
            return Err(format!("not ready after {READY_BOUND:?}: {s}"));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    if status["clips"].as_u64() != Some(clips) {
        return Err(format!(
            "the index holds {} clips, the collection {clips}",
            status["clips"]
        ));
    }
    let r = http
        .post(format!("{base}/collections/{COLLECTION}/search?limit=3"))
        .body(query.to_vec())
        .send()
        .await
        .map_err(|e| e.to_string())?;
    let s = r.status().as_u16();
    let answer: Value = r.json().await.map_err(|e| e.to_string())?;
    if s != 200
        || answer["generation"] != status["generation"]
        || answer["clips"].as_array().is_none_or(|c| c.is_empty())
    {
        return Err(format!("search answered {s}: {answer}; status {status}"));
    }
    Ok(status["generation"].as_u64())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn acknowledged_clips_survive_sigkill_at_random_moments() {
    let sample = support::data::bandai(350);
    let chosen: Vec<(String, Vec<u8>)> = sample
        .into_iter()
        .step_by(350 / CLIPS)
        .take(CLIPS)
        .collect();
    let by_sha = chosen
        .iter()
        .enumerate()
        .map(|(i, (_, b))| (hex::encode(Sha256::digest(b)), i))
        .collect();
    let (names, bytes) = chosen.into_iter().unzip();
    let pool = Arc::new(Pool {
        names,
        bytes,
        by_sha,
    });
    let tmp = tempfile::tempdir().expect("temp dir");
    let data = tmp.path().join("data");
    let log = tmp.path().join("server.log");
    let ledger = Arc::new(Mutex::new(Ledger::default()));
    let seed = std::env::var("MOTIONDB_CRASH_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(SEED);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let started = Instant::now();
    let mut cut_off = 0u64;
    let (mut kills, mut kills_building, mut found_inflight, mut verified) =
        (0u64, 0u64, 0u64, 0u64);
    let (mut kills_incremental, mut found_first) = (0u64, 0u64);
    let mut served: Option<u64> = None;
    let max_served = AtomicU64::new(0);
    let mut server = ServerProcess::start(&data, &log, DEBOUNCE_MS)
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    for round_no in 0..KILLS {
        let round = Arc::new(Round {
            http: reqwest::Client::new(),
            base: server.base.clone(),
            pool: pool.clone(),
            ledger: ledger.clone(),
            stop: AtomicBool::new(false),
        });
        let mut clients: Vec<_> = (0..CLIENTS)
            .map(|_| tokio::spawn(client(round.clone(), rng.r#gen())))
            .collect();
        let during_build = rng.gen_bool(0.4);
        let upload_for = Duration::from_millis(if during_build {
            rng.gen_range(100..600)
        } else {
            rng.gen_range(50..1500)
        });
        let status_url = format!("{}/collections/{COLLECTION}/index", server.base);
        let watch = |s: &Value| {
            if let Some(g) = s["generation"].as_u64() {
                max_served.fetch_max(g, Ordering::SeqCst);
            }
        };
        let until = Instant::now() + upload_for;
        while Instant::now() < until {
            if let Ok((200, s)) = get_json(&round.http, &status_url).await {
                watch(&s);
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
        let mut results = Vec::new();
        if during_build {
            // Let the clients finish, then kill at a random point of the
            // rebuild their changes cause.
            round.stop.store(true, Ordering::SeqCst);
            for c in clients.drain(..) {
                results.push(c.await.expect("client task"));
            }
            let waited = Instant::now();
            let mut build_seconds = 0.5;
            loop {
                let Ok((200, s)) = get_json(&round.http, &status_url).await else {
                    break;
                };
                watch(&s);
                build_seconds = s["build_seconds"].as_f64().unwrap_or(build_seconds);
                if s["state"] == "building"
                    || (s["state"] != "queued" && s["stale"] == false)
                    || waited.elapsed() > BUILD_START_BOUND
                {
                    break;
                }
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            tokio::time::sleep(Duration::from_secs_f64(
                rng.gen_range(0.0..1.2) * build_seconds,
            ))
            .await;
        }
        round.stop.store(true, Ordering::SeqCst);
        if let Ok((200, s)) = get_json(&round.http, &status_url).await {
            watch(&s);
            kills_building += u64::from(s["state"] == "building");
            kills_incremental += u64::from(s["kind"] == "incremental");
        }
        server.kill();
        kills += 1;
        if !during_build {
            for c in clients.drain(..) {
                results.push(c.await.expect("client task"));
            }
        }
        cut_off += lock(&ledger).inflight.len() as u64;
        for r in results {
            r.unwrap_or_else(|e| panic!("round {round_no}: {e}"));
        }
        served = served.max(Some(max_served.load(Ordering::SeqCst)).filter(|&g| g > 0));
        server = ServerProcess::start(&data, &log, DEBOUNCE_MS)
            .await
            .unwrap_or_else(|e| panic!("round {round_no}: {e}"));
        // The clients are done: the ledger is this task's until the next round.
        let mut l = std::mem::take(&mut *lock(&ledger));
        let verified_round = verify(&round.http, &server.base, &pool, &mut l, served).await;
        *lock(&ledger) = l;
        match verified_round {
            Ok((c, now_served)) => {
                found_inflight += c.found_inflight;
                verified += c.verified_clips;
                found_first += c.found_first;
                served = served.max(now_served);
            }
            Err(e) => panic!(
                "after kill {kills} (round {round_no}):\n{e}\nserver log:\n{}",
                server.log_tail(30)
            ),
        }
    }
    let l = lock(&ledger);
    println!(
        "crash test (seed {seed}): {kills} SIGKILLs ({kills_building} during a rebuild, {kills_incremental} with an incremental generation served), {found_first} recent uploads found first after a restart, {} uploads acknowledged, {} deletes acknowledged, {} re-uploads answered existing, \
         {cut_off} requests cut off by a kill (storing {found_inflight} clips), {verified} clip checks byte for byte, last generation {}, losses 0, {:.0} s",
        l.acked_clips,
        l.acked_deletes,
        l.acked_duplicates,
        served.unwrap_or(0),
        started.elapsed().as_secs_f64()
    );
    assert!(l.acked_clips > 0 && kills as usize == KILLS);
    assert!(
        kills_incremental > 0,
        "no kill came with an incremental generation served"
    );
}
