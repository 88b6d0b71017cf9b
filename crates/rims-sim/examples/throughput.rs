//! Generates a one-hour run with both IMUs at 1 kHz (no writing) and prints how long it took:
//! `cargo run --release -p rims-sim --example throughput`.

use rims_sim::{Scenario, SimEvent, Simulator};
use std::time::Instant;

fn main() {
    let mut scenario = Scenario {
        duration_s: Some(3600.0),
        ..Scenario::default()
    };
    scenario.sampling.imu_rate_hz = 1000.0;
    let start = Instant::now();
    let sim = Simulator::new(&scenario, 1).expect("default scenario is valid");
    let (mut imu, mut other, mut check) = (0_u64, 0_u64, 0.0);
    for event in sim {
        match event {
            SimEvent::Imu(_, s) => {
                imu += 1;
                check += s.gyro_body_rad_s.z;
            }
            _ => other += 1,
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{imu} IMU samples + {other} other events in {secs:.2} s ({:.1} M IMU samples/s; checksum {check:.3})",
        imu as f64 / secs / 1e6
    );
}
