//! The steady cycle allocates nothing (issue 17): a bus of four axes, booted against vcan-sim's
//! drives, then stepped through moves for several seconds of virtual time while a counting
//! global allocator counts every allocation this thread makes. A heap allocation in the cycle
//! is a call into the allocator at 1 kHz on a real-time thread: its time is unbounded (a page
//! fault, a lock shared with the Modbus and logging threads), so it has no place there.
//!
//! What the steady cycle is: `tests/steady_bus` (SYNC, TPDOs, inputs check, computation with
//! the PLC's moves, RPDOs, protocol timeouts, events drained, heartbeats and status TPDOs).
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

mod steady_bus;
use steady_bus::{Rig, MOVE_EVERY};

/// Counts the allocations (and reallocations) made on the thread that set `COUNTING`.
struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator runs during thread teardown too, when the locals are gone.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is forwarded to the system allocator unchanged; the counting only touches
// const-initialised thread locals, which do not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations made by `f` on this thread.
fn allocations_in(f: impl FnOnce()) -> u64 {
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn the_counter_sees_an_allocation() {
    // Without this, a counter that never counts would pass the test below.
    let n = allocations_in(|| {
        std::hint::black_box(vec![1u8; 16]);
    });
    assert_eq!(n, 1);
}

#[test]
fn the_steady_cycle_of_a_bus_allocates_nothing() {
    let mut rig = Rig::online("line", 4);
    // Warm-up: the first moves fill every buffer to its working size.
    for _ in 0..4 * MOVE_EVERY {
        rig.step();
    }
    let cycles = 10 * MOVE_EVERY;
    let n = allocations_in(|| {
        for _ in 0..cycles {
            rig.step();
        }
    });
    rig.expect_healthy("allocation test");
    assert_eq!(n, 0, "{n} allocations in {cycles} steady cycles");
}
