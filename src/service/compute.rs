//! The pool that answers queries: one single-thread rayon pool per core,
//! apart from the pool of full builds (`indexer::BuildPool`) and the
//! global pool that incremental steps use, and a FIFO queue in front of
//! them.
//!
//! A query is CPU-bound for a few milliseconds and uses rayon inside (the
//! nearest-landmark blocks, the set scores). Run on tokio's blocking pool,
//! each of 8 concurrent queries is its own thread that hands every parallel
//! section to rayon's pool and sleeps on a latch until it returns: 8 query
//! threads and 2 workers contend for 2 cores, and a query's sections queue
//! behind a running build's. Sharing one pool of as many threads as cores
//! is no better under load: a worker that waits for its half of a join
//! takes any job it can find, a queued query too, so a short query can sit
//! behind a whole long one picked up in the middle of it.
//!
//! Here a query runs alone on its pool's one thread, its parallel sections
//! serially, and waits for a free pool in arrival order: under load its
//! latency is its own cost and the queue ahead of it, never a share of
//! another query's. A lone query uses one core (on an idle server it
//! answers a little later than with both). At 64x the sample, 8
//! closed-loop clients, alternating 15 s runs on one machine: 283 and 346
//! searches/s, p99 51 and 43 ms, against 275 and 270/s, p99 66 and 66 ms
//! for one shared pool with a spare query inside (docs/PERFORMANCE.md).

use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use axum::http::StatusCode;

use super::error::AppError;

pub struct QueryPool {
    pools: Vec<rayon::ThreadPool>,
    /// The pools no query holds; a permit of `running` is one of them.
    free: Arc<Mutex<Vec<usize>>>,
    /// One permit per pool, handed out first come, first served.
    running: Arc<tokio::sync::Semaphore>,
}

impl QueryPool {
    pub fn new() -> QueryPool {
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let pools = (0..threads)
            .map(|i| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(move |_| format!("query-{i}"))
                    .build()
                    .expect("a rayon pool of one thread starts")
            })
            .collect();
        QueryPool {
            pools,
            free: Arc::new(Mutex::new((0..threads).rev().collect())),
            running: Arc::new(tokio::sync::Semaphore::new(threads)),
        }
    }

    /// Runs `work` on a free pool and answers its result; a panic in
    /// `work` answers 500 (logged) instead of taking the process down.
    pub async fn run<T, F>(&self, work: F) -> Result<T, AppError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let asked = Instant::now();
        let permit = Arc::clone(&self.running)
            .acquire_owned()
            .await
            .map_err(|e| AppError::internal("query pool", e))?;
        let at = self
            .free
            .lock()
            .map_err(|e| AppError::internal("query pool", e))?
            .pop()
            .ok_or_else(|| AppError::internal("query pool", "a permit without a pool"))?;
        let free = Arc::clone(&self.free);
        let got = Instant::now();
        let work = move || {
            let began = Instant::now();
            let value = work();
            (value, began, Instant::now())
        };
        let release = move || {
            // The pool goes back before its permit, so a permit always
            // finds one.
            if let Ok(mut f) = free.lock() {
                f.push(at);
            }
            drop(permit);
        };
        let (value, began, ended) =
            on_pool(&self.pools[at], work, release)
                .await
                .map_err(|e| match e {
                    PoolError::Panicked(what) | PoolError::Lost(what) => {
                        AppError::internal("query task", what)
                    }
                })?;
        // Where a query's latency went, for `RUST_LOG=motiondb=debug`:
        // waiting for a free pool, for its thread to start, on the pool,
        // and for the runtime to pick the answer up. Under load the first
        // is most of it (docs/PERFORMANCE.md, session 23).
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        tracing::debug!(
            queue_ms = ms(asked, got),
            handoff_ms = ms(got, began),
            work_ms = ms(began, ended),
            wake_ms = ms(ended, Instant::now()),
            "query pool"
        );
        Ok(value)
    }

    /// [`run`](Self::run) for a search: `work` failing on its query (a
    /// clip the index cannot compare) answers 422 `query_failed`.
    pub async fn run_query<T, E, F>(&self, work: F) -> Result<T, AppError>
    where
        T: Send + 'static,
        E: std::fmt::Display + Send + 'static,
        F: FnOnce() -> Result<T, E> + Send + 'static,
    {
        self.run(work).await?.map_err(|e| {
            AppError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "query_failed",
                e.to_string(),
            )
        })
    }
}

/// Why work handed to a rayon pool gave no answer.
#[derive(Debug, PartialEq)]
pub(super) enum PoolError {
    /// It panicked (the panic's message).
    Panicked(String),
    /// Its answer never came back.
    Lost(String),
}

/// Runs `work` on `pool` under `catch_unwind`, then `after` (after a
/// panic too), and awaits the answer without holding a thread of the
/// runtime meanwhile.
pub(super) async fn on_pool<T, F, A>(
    pool: &rayon::ThreadPool,
    work: F,
    after: A,
) -> Result<T, PoolError>
where
    T: Send + 'static,
    F: FnOnce() -> T + Send + 'static,
    A: FnOnce() + Send + 'static,
{
    let (tx, rx) = tokio::sync::oneshot::channel();
    pool.spawn(move || {
        let result = std::panic::catch_unwind(AssertUnwindSafe(work));
        after();
        // The caller may have gone (a client closed): nothing to tell.
        let _ = tx.send(result);
    });
    match rx.await {
        Ok(Ok(value)) => Ok(value),
        Ok(Err(panic)) => Err(PoolError::Panicked(
            panic
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "a panic".to_owned()),
        )),
        Err(e) => Err(PoolError::Lost(e.to_string())),
    }
}

impl Default for QueryPool {
    fn default() -> Self {
        QueryPool::new()
    }
}
