//! The live per-sample path allocates nothing (`allocation_counter`, per thread), across a static
//! period, a drive and a stop, with all five methods running.

use crate::nav_synth;

use allocation_counter::measure;
use nav_synth::Ev;
use rims_core::nav::{LivePipeline, NavConfig};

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
    let info = measure(|| {
        for e in &events[warm..] {
            feed(&mut live, e, &mut seen);
        }
    });
    assert!(seen > 4000, "estimates seen: {seen}");
    assert_eq!(info.count_total, 0, "allocations on the per-sample path");
}
