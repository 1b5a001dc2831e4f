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

use std::panic::AssertUnwindSafe;

use super::error::AppError;

pub struct QueryPool {
    pool: rayon::ThreadPool,
}

impl QueryPool {
    pub fn new() -> QueryPool {
        let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("query-{i}"))
            .build()
            .expect("a rayon pool of a few threads starts");
        QueryPool { pool }
    }

    /// Runs `work` on the pool and answers its result; a panic in `work`
    /// answers 500 (logged) instead of taking the process down.
    pub async fn run<T, F>(&self, work: F) -> Result<T, AppError>
    where
        T: Send + 'static,
        F: FnOnce() -> T + Send + 'static,
    {
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.pool.spawn(move || {
            let result = std::panic::catch_unwind(AssertUnwindSafe(work));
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
