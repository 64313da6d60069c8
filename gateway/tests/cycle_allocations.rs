//! The steady cycle allocates nothing (issue 17): a bus of four axes, booted against vcan-sim's
//! drives, then stepped through 10 000 cycles of moves that a PLC on another thread writes to
//! the process image (and reads the status from), while a counting global allocator counts
//! every allocation the cycle's thread makes. A heap allocation in the cycle
//! is a call into the allocator at 1 kHz on a real-time thread: its time is unbounded (a page
//! fault, a lock shared with the Modbus and logging threads), so it has no place there.
//!
//! What the steady cycle is: `tests/steady_bus` (SYNC, TPDOs, the PLC's commands taken from
//! the image, inputs check, computation, RPDOs through the bus link, protocol timeouts, the
//! controller check, events drained, the status published to the image).
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

mod steady_bus;
use steady_bus::{plc_move, Rig, MOVE_EVERY};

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

/// Cycles counted (after the warm-up).
const CYCLES: u64 = 10_000;

#[test]
fn the_steady_cycle_of_a_bus_allocates_nothing() {
    let mut rig = Rig::online("line", 4);
    // Warm-up: the first moves fill every buffer to its working size.
    for _ in 0..4 * MOVE_EVERY {
        rig.step();
    }
    // The PLC, on threads of its own as the Modbus server's are: one writes a move whenever
    // the published cycle counter passes the next multiple of MOVE_EVERY; one reads the status
    // as fast as it can, holding each snapshot a moment (a request being answered).
    let image = rig.external_plc();
    let stop = Arc::new(AtomicBool::new(false));
    let first_move = 5;
    let writer = {
        let (image, stop) = (image.clone(), stop.clone());
        let base = rig.cycle();
        let targets: Vec<f64> = (0..64).map(|n| rig.move_target(n)).collect();
        std::thread::spawn(move || {
            let mut n = first_move;
            while !stop.load(Ordering::Relaxed) {
                let cycle = u64::from(image.status().gateway.cycle_counter);
                if cycle >= base + u64::from(n - first_move + 1) * MOVE_EVERY {
                    plc_move(&image, targets[n as usize % targets.len()], n);
                    n += 1;
                }
                std::thread::yield_now();
            }
        })
    };
    let reads = Arc::new(AtomicU64::new(0));
    let reader = {
        let (image, stop, reads) = (image.clone(), stop.clone(), reads.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                let s = image.status();
                std::hint::black_box(&s);
                std::thread::yield_now();
                drop(s);
                reads.fetch_add(1, Ordering::Relaxed);
            }
        })
    };
    let seen_before = rig.commands_seen();
    let before_snap = rig.snapshots_allocated();
    let n = allocations_in(|| {
        for k in 1..=CYCLES {
            rig.step();
            // At each move's cycle, wait until the cycle has taken the PLC's write in (a real
            // condition, with a bound: a PLC thread that never writes fails the test).
            if k % MOVE_EVERY == 1 {
                let wanted = seen_before + k / MOVE_EVERY;
                let t0 = std::time::Instant::now();
                while rig.commands_seen() < wanted && t0.elapsed().as_secs() < 10 {
                    std::thread::yield_now();
                    rig.step();
                }
            }
        }
    });
    stop.store(true, Ordering::Relaxed);
    writer.join().expect("the PLC writer");
    reader.join().expect("the PLC reader");
    rig.expect_healthy("allocation test");
    let writes = rig.commands_seen() - seen_before;
    // The loop waited for one write per MOVE_EVERY cycles up to its last wait (k = 9501).
    let waited_for = (CYCLES - 1) / MOVE_EVERY;
    assert!(
        writes >= waited_for,
        "the cycle took in {writes} PLC writes, at least {waited_for} expected"
    );
    assert!(reads.load(Ordering::Relaxed) > 0, "the PLC never read");
    assert_eq!(
        n,
        0,
        "{n} allocations in {CYCLES} steady cycles ({writes} PLC writes, {} status reads; snapshots allocated {before_snap} before, {} after)",
        reads.load(Ordering::Relaxed),
        rig.snapshots_allocated()
    );
}
