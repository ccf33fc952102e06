//! A counting global allocator for proving that a loop thread does not allocate.
//!
//! A process installs [`CountingAlloc`] as its `#[global_allocator]`; a thread calls
//! [`arm`]`(true)` when its warm-up is over, and from then on every allocation, reallocation and
//! free *made on that thread* is counted, in that thread's own counters ([`counts`] reads the
//! calling thread's). Other threads (logging, clients, other tests) are neither counted nor able
//! to disturb the count. The cost is a thread-local read per allocation.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
    static FREES: Cell<u64> = const { Cell::new(0) };
}

/// The system allocator, counting on armed threads.
pub struct CountingAlloc;

fn count(cell: &'static std::thread::LocalKey<Cell<u64>>) {
    // `try_with`: during thread teardown the thread-locals may be gone; then nothing counts.
    if ARMED.try_with(Cell::get).unwrap_or(false) {
        let _ = cell.try_with(|c| c.set(c.get() + 1));
    }
}

// SAFETY: every call is forwarded unchanged to the system allocator.
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        count(&FREES);
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        count(&ALLOCS);
        unsafe { System.realloc(ptr, layout, size) }
    }
}

/// Starts (`true`) or stops counting on the calling thread.
pub fn arm(on: bool) {
    let _ = ARMED.try_with(|a| a.set(on));
}

/// Allocations and frees counted so far on the calling thread while it was armed.
pub fn counts() -> (u64, u64) {
    (
        ALLOCS.try_with(Cell::get).unwrap_or(0),
        FREES.try_with(Cell::get).unwrap_or(0),
    )
}
