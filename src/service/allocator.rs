//! The global allocator of the server: mimalloc, told to give a build's
//! freed memory back when the build ends, and counted, so that each build
//! reports the most heap it needed.
//!
//! Why not glibc's malloc: a search allocates and frees a few hundred
//! buffers of all sizes (up to a few hundred KiB at 30 hours of clips) on
//! whichever thread runs it. Under 8 concurrent clients glibc spent about a
//! fifth of the server's CPU in `_int_malloc` and its consolidation (perf,
//! `cargo bench --bench load -- --scale 64`), and mimalloc answered 30 %
//! more searches per second in the same session (docs/PERFORMANCE.md).
//!
//! Why a collection after each build: a rebuild allocates hundreds of MiB
//! of short-lived matrices. With mimalloc's purge delay alone (1 s) the
//! server's resident memory grew 1.21 x over 5 minutes of constant
//! rebuilds (`cargo bench --bench mixed`, limit 1.2 x). A delay of 0 kept
//! it flat (0.95 x) but cost searches about a quarter of their rate (every
//! query's freed buffers went back to the system and faulted in again);
//! collecting once after each build keeps the delay for searches.

use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use mimalloc::MiMalloc as Inner;

/// Returns the pages of freed memory to the system now, instead of after
/// mimalloc's purge delay. The indexer calls it after each build: a build
/// frees hundreds of MiB at once, searches free a few at a time.
pub fn release_freed_memory() {
    // SAFETY: mi_collect only frees what no allocation holds.
    unsafe { libmimalloc_sys::mi_collect(true) };
}

/// mimalloc, counting the bytes it holds for the program, so a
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

// SAFETY: every call is forwarded to mimalloc unchanged; the counters are
// only arithmetic on the sizes the caller passes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let p = unsafe { Inner.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: forwarded with the caller's layout.
        let p = unsafe { Inner.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from this allocator (so from mimalloc) with `layout`.
        unsafe { Inner.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: forwarded unchanged; `ptr` came from mimalloc with `layout`.
        let p = unsafe { Inner.realloc(ptr, layout, new_size) };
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
/// Several watches at once (several servers in one test process) share the
/// mark: only the first resets it, so none reads below its own start (a
/// later start lowering it made an earlier watch read 0), and each then
/// counts the others' heap too.
pub struct PeakWatch {
    start: Option<usize>,
}

/// Watches alive now.
static WATCHES: AtomicUsize = AtomicUsize::new(0);

impl PeakWatch {
    pub fn start() -> PeakWatch {
        let start = heap_bytes();
        if WATCHES.fetch_add(1, Ordering::Relaxed) == 0 {
            if let Some(now) = start {
                PEAK.store(now, Ordering::Relaxed);
            }
        } else if let Some(now) = start {
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        PeakWatch { start }
    }

    /// Bytes above the start at the highest point so far.
    pub fn peak_bytes(&self) -> Option<usize> {
        self.start
            .map(|s| PEAK.load(Ordering::Relaxed).saturating_sub(s))
    }
}

impl Drop for PeakWatch {
    fn drop(&mut self) {
        WATCHES.fetch_sub(1, Ordering::Relaxed);
    }
}
