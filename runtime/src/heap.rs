//! Every process's allocator, counted: mimalloc, with the bytes and blocks live at any
//! moment kept beside it, so that a process can say in its log (its "done" line) whether
//! a change of its private memory is its own heap growing or the allocator keeping
//! pages. Each binary installs it:
//! `#[global_allocator] static ALLOCATOR: CountedMimalloc = CountedMimalloc;`
//!
//! Why not glibc's malloc: a burst of short-lived allocations (a walk of iceoryx2's node
//! directory, about 7 600 allocations, when a neighbour restarts) left glibc's heap a
//! step larger each time: in a 30-minute soak hal-sim grew 2.4 % in steps of 4-56 KiB at
//! the servo's restarts, kinematics 1 %, while their live heaps stayed flat; the planner
//! kept the 284 MB its planning of a 30-minute task had taken. Under mimalloc a run with
//! three servo restarts keeps hal-sim at 3 560 KiB to the 4 KiB, and in a 30-minute soak
//! the planner gave back 65 % of its planning's memory (331 → 117 MB).
//!
//! Why `no_thp` (the process opts out of transparent huge pages): with THP "always",
//! mimalloc's eagerly committed arena is backed by 2 MiB pages as soon as it is touched,
//! and every process's private memory was 10-21 MB against a live heap of 2-6 MB. Huge
//! pages buy nothing for heaps this small, and the kernel's compaction for them is a
//! known source of latency spikes in real-time processes.

use std::alloc::{GlobalAlloc, Layout};
use std::sync::atomic::{AtomicUsize, Ordering};

static LIVE_BYTES: AtomicUsize = AtomicUsize::new(0);
static LIVE_BLOCKS: AtomicUsize = AtomicUsize::new(0);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

/// mimalloc, counted (two relaxed atomic adds per allocation).
pub struct CountedMimalloc;

// SAFETY: every call is mimalloc's, with the same arguments; the counters only observe.
unsafe impl GlobalAlloc for CountedMimalloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { mimalloc::MiMalloc.alloc(layout) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(layout.size(), Ordering::Relaxed);
            LIVE_BLOCKS.fetch_add(1, Ordering::Relaxed);
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { mimalloc::MiMalloc.alloc_zeroed(layout) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(layout.size(), Ordering::Relaxed);
            LIVE_BLOCKS.fetch_add(1, Ordering::Relaxed);
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { mimalloc::MiMalloc.dealloc(ptr, layout) };
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
        LIVE_BLOCKS.fetch_sub(1, Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { mimalloc::MiMalloc.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            LIVE_BYTES.fetch_add(new_size, Ordering::Relaxed);
            LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }
}

/// What the process's heap holds, as [`CountedMimalloc`] counts it (all 0 under another
/// global allocator).
#[derive(Debug, Clone, Copy)]
pub struct Heap {
    /// Bytes and blocks allocated and not freed.
    pub live_bytes: usize,
    pub live_blocks: usize,
    /// Allocations since the start, freed or not.
    pub allocations: usize,
}

pub fn now() -> Heap {
    Heap {
        live_bytes: LIVE_BYTES.load(Ordering::Relaxed),
        live_blocks: LIVE_BLOCKS.load(Ordering::Relaxed),
        allocations: ALLOCATIONS.load(Ordering::Relaxed),
    }
}

/// This process's private resident memory (RssAnon), KiB, if /proc says.
pub fn private_kib() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status.lines().find_map(|l| l.strip_prefix("RssAnon:")?.trim().trim_end_matches("kB").trim().parse().ok())
}
