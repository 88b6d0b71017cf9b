//! The per-sample path does not allocate: a counting global allocator watches the simulator
//! produce events on the course (moving, turning, with platform rate ramps). Counts are per
//! thread, so the test harness cannot disturb them.

use rims_sim::scenario::RateChange;
use rims_sim::{Scenario, SimEvent, Simulator};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    /// Allocations made by this thread (the test's), whatever other threads do.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator; only counts calls while COUNTING is set.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn producing_events_does_not_allocate() {
    let mut scenario = Scenario {
        duration_s: Some(120.0),
        ..Scenario::default()
    };
    scenario.platforms.rate_changes = vec![RateChange {
        t_s: 60.0,
        f_rot_hz: 1.35,
        ramp_s: 2.0,
    }];
    let mut sim = Simulator::new(&scenario, 3).unwrap();
    // the counting allocator itself must see allocations (the test can fail)
    let before = allocations();
    let probe = vec![1_u8; 16];
    assert_eq!(allocations() - before, 1);
    drop(probe);

    let before = allocations();
    let (mut imu, mut marks, mut checksum) = (0_u64, 0_u64, 0.0);
    for e in sim.by_ref() {
        match e {
            SimEvent::Imu(_, s) => {
                imu += 1;
                checksum += s.accel_body_m_s2.x;
            }
            SimEvent::ControlPoint(_) => marks += 1,
            _ => {}
        }
    }
    let allocations = allocations() - before;
    assert_eq!(imu, 2 * 12_000);
    assert!(marks >= 3 && checksum.is_finite());
    assert_eq!(
        allocations, 0,
        "the per-sample path allocated {allocations} times"
    );
}
