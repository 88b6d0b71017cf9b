//! Profiling harness for the live pipeline's stages 1–9 (the `pipeline` benchmark's
//! `stages_1_9` workload: the default paper scenario, seed 1, pushed through
//! [`LivePipeline`] exactly as the daemon does, live fused filter off).
//!
//! `cargo run --release --example pipeline_profile -- [REPS]` prints the wall time per epoch;
//! under callgrind, count only the timed loop:
//!
//! ```sh
//! cargo build --release --example pipeline_profile
//! valgrind --tool=callgrind --collect-atstart=no --toggle-collect='*run_once*' \
//!     target/release/examples/pipeline_profile 1
//! ```
//!
//! and divide the instructions by the epochs it prints (deterministic, whatever else the
//! machine is doing).

use rims_core::nav::{LivePipeline, NavConfig};
use rims_core::sample::ImuId;
use rims_sim::{Scenario, SimEvent, Simulator};
use std::time::Instant;

#[path = "../benches/common/feed.rs"]
mod feed;

#[inline(never)]
fn run_once(live: &mut LivePipeline, events: &[SimEvent]) -> usize {
    let mut n = 0usize;
    feed::feed(live, events, |e| n += e.stationary as usize);
    n
}

fn main() {
    let reps: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("REPS must be a number"))
        .unwrap_or(5);
    let sim = Simulator::new(&Scenario::default(), 1).expect("default scenario");
    let setup = sim.setup();
    let events: Vec<SimEvent> = sim.filter(|e| !matches!(e, SimEvent::Truth(_))).collect();
    let epochs = events
        .iter()
        .filter(|e| matches!(e, SimEvent::Imu(ImuId::Imu1, _)))
        .count();
    let cfg = NavConfig {
        live_fused: false,
        ..NavConfig::live()
    };
    // FNV-1a over every estimate's poses and flag: changes show whether an optimisation
    // kept the results bit for bit (printed, not timed)
    let mut live = LivePipeline::new(&setup, &cfg).expect("pipeline");
    let mut hash = [0xcbf2_9ce4_8422_2325u64; 6];
    let mix = |h: &mut u64, v: u64| {
        *h ^= v;
        *h = h.wrapping_mul(0x0100_0000_01b3);
    };
    feed::feed(&mut live, &events, |e| {
        mix(&mut hash[5], e.stationary as u64);
        for (h, p) in hash.iter_mut().zip(&e.poses) {
            if let Some(p) = p {
                for v in [p.x_m, p.y_m, p.heading_rad, p.vx_m_s, p.vy_m_s] {
                    mix(h, v.to_bits());
                }
            }
        }
    });
    println!(
        "hash zupt {:016x} single {:016x} pair {:016x} encoder {:016x} flags {:016x}",
        hash[0], hash[1], hash[2], hash[3], hash[5]
    );
    let mut best = f64::INFINITY;
    let mut check = 0;
    for _ in 0..reps {
        let mut live = LivePipeline::new(&setup, &cfg).expect("pipeline");
        let t = Instant::now();
        check = run_once(&mut live, &events);
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!(
        "epochs {epochs}  stationary {check}  best of {reps}: {:.1} ns/epoch = {:.2} M epochs/s",
        best * 1e9 / epochs as f64,
        epochs as f64 / best * 1e-6
    );
}
