//! glibc's malloc, tamed for a server that rebuilds indexes all day, and
//! counted, so that each build reports the most heap it needed.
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

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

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

/// The system allocator, counting the bytes it holds for the program, so a
/// build can report the most heap it needed (`peak_bytes` in a
/// collection's index status). `motiondb serve` installs it as the global
/// allocator; a program that does not (a test or benchmark binary) reads
/// `None` from [`heap_bytes`].
///
/// Two relaxed atomic additions per allocation, and a compare only when the
/// heap is at a new high: the search load benchmark shows no cost.
pub struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);

fn grew(by: usize) {
    let now = LIVE.fetch_add(by, Ordering::Relaxed) + by;
    if now > PEAK.load(Ordering::Relaxed) {
        PEAK.fetch_max(now, Ordering::Relaxed);
    }
}

// SAFETY: every call is forwarded to `System` unchanged; the counters are
// only arithmetic on the sizes the caller passes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator (so from `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded unchanged; `ptr` came from `System` with `layout`.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            if new_size >= layout.size() {
                grew(new_size - layout.size());
            } else {
                LIVE.fetch_sub(layout.size() - new_size, Ordering::Relaxed);
            }
        }
        p
    }
}

/// Marks the counting allocator as the program's global allocator; call it
/// where it is installed (`#[global_allocator]`), before reading figures.
pub fn counting_installed() {
    INSTALLED.store(true, Ordering::Relaxed);
}

/// Heap bytes the program holds now (`None` without the counting allocator).
pub fn heap_bytes() -> Option<usize> {
    INSTALLED
        .load(Ordering::Relaxed)
        .then(|| LIVE.load(Ordering::Relaxed))
}

/// The heap's high-water mark since [`PeakWatch::start`], above where it
/// started: what one build needed. Builds run one at a time (one index
/// worker); searches answered meanwhile are counted too, a few MiB at most.
pub struct PeakWatch {
    start: Option<usize>,
}

impl PeakWatch {
    pub fn start() -> PeakWatch {
        let start = heap_bytes();
        if let Some(now) = start {
            PEAK.store(now, Ordering::Relaxed);
        }
        PeakWatch { start }
    }

    /// Bytes above the start at the highest point so far.
    pub fn peak_bytes(&self) -> Option<usize> {
        self.start
            .map(|s| PEAK.load(Ordering::Relaxed).saturating_sub(s))
    }
}
