//! Profiling harness for the live pipeline's stages 1–9 (the `pipeline` benchmark's
//! `stages_1_9` workload: the default paper scenario, seed 1, pushed through
//! [`LivePipeline`] exactly as the daemon does, live fused filter off), and for the
//! `filter_loop` benchmark's retuned order-4 band stop on 6 channels (`filter`).
//!
//! `cargo run --release --example pipeline_profile -- [REPS] [filter]` prints the wall time
//! per epoch (per channel-sample with `filter`); under callgrind, count only the timed loop:
//!
//! ```sh
//! cargo build --release --example pipeline_profile
//! valgrind --tool=callgrind --collect-atstart=no --toggle-collect='*run_once*' \
//!     target/release/examples/pipeline_profile 1
//! valgrind --tool=callgrind --collect-atstart=no --toggle-collect='*filter_once*' \
//!     target/release/examples/pipeline_profile 1 filter
//! ```
//!
//! and divide the instructions by the epochs (channel-samples) it prints (deterministic,
//! whatever else the machine is doing). `RIMS_SIMD=portable` runs the kernels of a CPU
//! without AVX2 and FMA (`benches/simd_modes.sh` compares both).

use rims_core::filter::{BankState, RotationFilter, RotationFilterSpec};
use rims_core::nav::{LivePipeline, NavConfig};
use rims_core::sample::ImuId;
use rims_sim::{Scenario, SimEvent, Simulator};
use std::hint::black_box;
use std::time::Instant;

#[path = "../benches/common/feed.rs"]
mod feed;
#[path = "../benches/common/filter_input.rs"]
mod filter_input;

#[inline(never)]
fn run_once(live: &mut LivePipeline, events: &[SimEvent]) -> usize {
    let mut n = 0usize;
    feed::feed(live, events, |e| n += e.stationary as usize);
    n
}

/// One pass of the `filter_loop` workload: the input block copied into `work` and filtered
/// with the coefficients retuned before every frame.
#[inline(never)]
fn filter_once(
    filter: &mut RotationFilter,
    state: &mut BankState,
    data: &[f64],
    rates: &[f64],
    work: &mut [f64],
) {
    work.copy_from_slice(data);
    filter.process_block_retuned(state, black_box(work), black_box(rates));
}

/// The `filter` workload: `filter_loop`'s `retuned/bandstop4/6ch`.
fn filter_main(reps: usize) {
    const CHANNELS: usize = 6;
    let spec = RotationFilterSpec::bandstop(4, [0.8, 1.25]);
    let (data, rates) = filter_input::input(CHANNELS);
    let mut filter = RotationFilter::new(&spec, filter_input::FS_HZ, 1.0).expect("filter");
    let mut state = filter.new_state(CHANNELS);
    state.init_steady(&data[..CHANNELS]);
    let mut work = data.clone();
    let samples = data.len();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        filter_once(&mut filter, &mut state, &data, &rates, &mut work);
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!(
        "channel-samples {samples}  reps {reps}  best: {:.2} ns/channel-sample = {:.0} M/s",
        best * 1e9 / samples as f64,
        samples as f64 / best * 1e-6
    );
}

fn main() {
    let mut args = std::env::args().skip(1);
    let reps: usize = args
        .next()
        .map(|s| s.parse().expect("REPS must be a number"))
        .unwrap_or(5);
    match args.next().as_deref() {
        None | Some("pipeline") => {}
        Some("filter") => return filter_main(reps),
        Some(other) => panic!("unknown workload {other} (pipeline or filter)"),
    }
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
