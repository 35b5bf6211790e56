//! What cdhrm's tests share. [`CountingAllocator`]: the system allocator, counting each
//! thread's allocations, for the tests that prove a real-time tick allocates nothing (a
//! loop that allocates can wait on the allocator's locks and page faults). Per thread, so
//! that the test harness's threads, and helper threads such as async-io's timers, do not
//! count. A test binary installs it as its global allocator:
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOCATOR: cdhrm_test_support::CountingAllocator = cdhrm_test_support::CountingAllocator;
//! ```
//!
//! and reads [`allocations`] before and after the code under test.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

pub struct CountingAllocator;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is the system allocator's, with the same arguments; the count is a
// const-initialised thread-local Cell, which allocates nothing.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// This thread's allocations (and reallocations) so far, under [`CountingAllocator`].
pub fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}
