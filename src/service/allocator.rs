//! glibc's malloc, tamed for a server that rebuilds indexes all day.
//!
//! glibc gives threads their own arenas, up to 8 per core, and an arena
//! returns freed memory to the system only from its top. A rebuild allocates
//! hundreds of MiB of short-lived matrices on whichever blocking and rayon
//! threads run it, so every rebuild could leave a new arena's worth of
//! fragments behind. Measured with `cargo bench --bench mixed` (5 minutes of
//! searches, listings and uploads with 81-110 rebuilds): resident memory grew
//! from 671 to 970 MiB (1.45 x) with the default arenas and stayed at
//! 453-463 MiB (1.02 x) with two. The cost is a shared lock on the hot
//! allocation paths, which the search load benchmark does not show.

/// Limits glibc to two malloc arenas unless `MALLOC_ARENA_MAX` is set (glibc
/// reads that itself). Call it before any thread starts: threads that
/// already have an arena keep it.
pub fn limit_malloc_arenas() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
        // SAFETY: mallopt only sets a malloc tunable; it takes no pointers
        // and is safe to call at any time.
        unsafe {
            libc::mallopt(libc::M_ARENA_MAX, 2);
        }
    }
}
