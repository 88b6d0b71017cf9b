//! `pipeline` benchmark (issue 4): aligned IMU-pair samples per second through the live
//! pipeline's stages 1–9 (time alignment, SPSE, platform rotation, retuned rotation filter,
//! counter-rotation fusion, alignment/ZARU, mechanisation, ZUPT, encoder), and the
//! error-state Kalman filter (stage 10) separately.
//!
//! The input is the simulator's default paper scenario (seed 1), generated once before
//! timing: noisy IMUs with IMU2 sampled 2.5 ms after IMU1 (so every epoch interpolates),
//! fractional step counts and an encoder at their own instants, the course's turns and
//! stops. `stages_1_9` pushes every event through [`LivePipeline`] exactly as the daemon
//! does (push, then poll every estimate) with the live fused filter off; `stages_1_10` is
//! the daemon's full live configuration ([`NavConfig::live`]); `kalman_forward` steps the
//! fused filter alone over the very inputs the live pipeline hands it
//! ([`NavInput::fused_input`]). Throughput counts IMU-pair epochs.
//!
//! `cargo bench --bench pipeline -- --measurement-time 3`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rims_core::nav::kalman::{FusedFilter, FusedInput};
use rims_core::nav::{LivePipeline, NavConfig};
use rims_core::sample::ImuId;
use rims_core::setup::Setup;
use rims_sim::{Scenario, SimEvent, Simulator};

fn events() -> (Setup, Vec<SimEvent>) {
    let sim = Simulator::new(&Scenario::default(), 1).expect("default scenario");
    let setup = sim.setup();
    let ev = sim
        .filter(|e| !matches!(e, SimEvent::Truth(_)))
        .collect::<Vec<_>>();
    (setup, ev)
}

/// Push every event and poll every estimate (the daemon's loop); returns a checksum.
fn run(live: &mut LivePipeline, events: &[SimEvent]) -> usize {
    let mut n = 0usize;
    for ev in events {
        match ev {
            SimEvent::Imu(id, s) => live.push_imu(*id, s),
            SimEvent::Encoder(s) => live.push_encoder(s),
            SimEvent::Platforms(s) => live.push_platforms(s),
            SimEvent::ControlPoint(s) => live.push_control_point(s),
            SimEvent::Truth(_) => {}
        }
        while let Some(e) = live.poll() {
            n += e.stationary as usize;
        }
    }
    n
}

fn bench(c: &mut Criterion) {
    let (setup, events) = events();
    let epochs = events
        .iter()
        .filter(|e| matches!(e, SimEvent::Imu(ImuId::Imu1, _)))
        .count();
    let stages_1_9 = NavConfig {
        live_fused: false,
        ..NavConfig::live()
    };
    // the fused filter's inputs, exactly as the live pipeline builds them
    let live_cfg = NavConfig::live();
    let mut live = LivePipeline::new(&setup, &live_cfg).expect("pipeline");
    let mut inputs: Vec<FusedInput> = Vec::with_capacity(epochs);
    let mut dt = 0.01;
    for ev in &events {
        match ev {
            SimEvent::Imu(id, s) => live.push_imu(*id, s),
            SimEvent::Encoder(s) => live.push_encoder(s),
            SimEvent::Platforms(s) => live.push_platforms(s),
            SimEvent::ControlPoint(s) => live.push_control_point(s),
            SimEvent::Truth(_) => {}
        }
        while let Some(e) = live.poll() {
            if e.input.front.dt_s > 0.0 {
                dt = e.input.front.dt_s;
            }
            inputs.push(e.input.fused_input(e.stationary, &live_cfg));
        }
    }
    let kcfg = live_cfg.kalman;
    let noise = |a: Option<f64>, b: Option<f64>, d: f64| match (a, b) {
        (Some(a), Some(b)) => 0.5 * (a * a + b * b).sqrt(),
        _ => d,
    };
    let accel_noise = noise(
        setup.imu1.accel_noise_density_m_s2_sqrt_hz,
        setup.imu2.accel_noise_density_m_s2_sqrt_hz,
        1e-3,
    );
    let gyro_noise = noise(
        setup.imu1.gyro_noise_density_rad_s_sqrt_hz,
        setup.imu2.gyro_noise_density_rad_s_sqrt_hz,
        1e-4,
    );

    let mut g = c.benchmark_group("pipeline");
    g.throughput(Throughput::Elements(epochs as u64));
    for (name, cfg) in [("stages_1_9", &stages_1_9), ("stages_1_10", &live_cfg)] {
        g.bench_function(name, |b| {
            b.iter_batched(
                || LivePipeline::new(&setup, cfg).expect("pipeline"),
                |mut live| run(&mut live, &events),
                BatchSize::LargeInput,
            )
        });
    }
    g.throughput(Throughput::Elements(inputs.len() as u64));
    g.bench_function("kalman_forward", |b| {
        b.iter_batched(
            || FusedFilter::new(kcfg, [0.0; 2], 0.0, dt, accel_noise, gyro_noise, 0),
            |mut f| {
                for u in &inputs {
                    f.step(u);
                }
                f.state
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
