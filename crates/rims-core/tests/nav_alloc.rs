//! The live per-sample path allocates nothing (counting global allocator), across a static
//! period, a drive and a stop, with all five methods running.
#![allow(unsafe_code)] // implementing GlobalAlloc is unsafe by definition; it only forwards to System.

mod nav_synth;

use nav_synth::Ev;
use rims_core::nav::{LivePipeline, NavConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    // Only the test's own thread counts (the harness may allocate on others).
    static COUNTING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if COUNTING.with(|c| c.get()) {
        ALLOCS.fetch_add(1, Ordering::SeqCst);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn live_pipeline_does_not_allocate_per_sample() {
    let setup = nav_synth::setup(true, 2.0);
    let events = nav_synth::events(50.0, 2.0, true, true, true);
    let mut live = LivePipeline::new(&setup, &NavConfig::default()).unwrap();
    let feed = |live: &mut LivePipeline, e: &Ev, seen: &mut usize| {
        match e {
            Ev::Imu(id, s) => live.push_imu(*id, s),
            Ev::Enc(s) => live.push_encoder(s),
            Ev::Plat(s) => live.push_platforms(s),
            Ev::Mark(s) => live.push_control_point(s),
        }
        while let Some(est) = live.poll() {
            *seen += 1;
            std::hint::black_box(est);
        }
    };
    let mut seen = 0;
    // The first two IMU1 epochs fix the sample rate and build the filter bank.
    let warm = 40;
    for e in &events[..warm] {
        feed(&mut live, e, &mut seen);
    }
    let before = ALLOCS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    for e in &events[warm..] {
        feed(&mut live, e, &mut seen);
    }
    COUNTING.with(|c| c.set(false));
    let after = ALLOCS.load(Ordering::SeqCst);
    assert!(seen > 4000, "estimates seen: {seen}");
    assert_eq!(after - before, 0, "allocations on the per-sample path");
}
