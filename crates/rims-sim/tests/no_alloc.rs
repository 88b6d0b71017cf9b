//! The per-sample path does not allocate: `allocation_counter` (a counting allocator) watches the simulator
//! produce events on the course (moving, turning, with platform rate ramps). Counts are per
//! thread, so the test harness cannot disturb them.

use allocation_counter::measure;
use rims_sim::scenario::RateChange;
use rims_sim::{Scenario, SimEvent, Simulator};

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
    let probe = measure(|| drop(std::hint::black_box(vec![1_u8; 16])));
    assert_eq!(probe.count_total, 1);

    let (mut imu, mut marks, mut checksum) = (0_u64, 0_u64, 0.0);
    let allocations = measure(|| {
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
    })
    .count_total;
    assert_eq!(imu, 2 * 12_000);
    assert!(marks >= 3 && checksum.is_finite());
    assert_eq!(
        allocations, 0,
        "the per-sample path allocated {allocations} times"
    );
}
