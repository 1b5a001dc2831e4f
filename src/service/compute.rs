//! The pool that answers queries: as many rayon threads as cores, apart
//! from the global pool that index builds use.
//!
//! A query is CPU-bound for a few milliseconds and uses rayon inside (the
//! nearest-landmark blocks, the set scores). Run on tokio's blocking pool,
//! each of 8 concurrent queries is its own thread that hands every parallel
//! section to rayon's pool and sleeps on a latch until it returns: 8 query
//! threads and 2 workers contend for 2 cores, and a query's sections queue
//! behind a running build's. On its own pool a query runs on a worker
//! thread, its parallel sections go to that worker's deque (stolen only by
//! an idle worker), and builds never hold it up; the operating system
//! shares the cores between this pool and a build's.
//!
//! At most one query per thread, and one more, is in the pool at a time;
//! the others wait in a FIFO semaphore. A rayon worker that waits for its
//! half of a join takes any job it can find, a queued query too, so with
//! every waiting query in the pool a short query could sit behind a whole
//! long one that its own worker picked up in the middle of it. The one
//! extra is that spare job: a waiting worker finds something to do, and no
//! more than one query can be caught behind it. At 64x the sample, 8
//! closed-loop clients (alternating 15 s runs): one extra 429 and 459
//! searches/s, p99 42 and 40 ms, max 69 and 65 ms; no limit 483 and 362/s
//! (456-473 earlier), p99 53-63 ms, max 129-204 ms; one per thread 325-396
//! searches/s, p99 39-51 ms; two per thread 457 and 453/s, p99 46 and 48 ms.

use std::panic::AssertUnwindSafe;

use super::error::AppError;

pub struct QueryPool {
    pool: rayon::ThreadPool,
    /// One permit per thread and one more: the queries inside the pool.
    running: std::sync::Arc<tokio::sync::Semaphore>,
}

impl QueryPool {
    pub fn new() -> QueryPool {
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("query-{i}"))
            .build()
            .expect("a rayon pool of a few threads starts");
        QueryPool {
            pool,
            running: std::sync::Arc::new(tokio::sync::Semaphore::new(threads + 1)),
        }
    }

    /// Runs `work` on the pool and answers its result; a panic in `work`
    /// answers 500 (logged) instead of taking the process down.
    pub async fn run<T, F>(&self, work: F) -> Result<T, AppError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let permit = std::sync::Arc::clone(&self.running)
            .acquire_owned()
            .await
            .map_err(|e| AppError::internal("query pool", e))?;
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.pool.spawn(move || {
            let result = std::panic::catch_unwind(AssertUnwindSafe(work));
            drop(permit);
            // The request may have gone (client closed): nothing to tell.
            let _ = tx.send(result);
        });
        match rx.await {
            Ok(Ok(value)) => Ok(value),
            Ok(Err(panic)) => {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| (*s).to_owned())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".to_owned());
                Err(AppError::internal("query task", what))
            }
            Err(e) => Err(AppError::internal("query task", e)),
        }
    }
}

impl Default for QueryPool {
    fn default() -> Self {
        QueryPool::new()
    }
}
