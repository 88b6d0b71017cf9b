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
//! Group `pipeline` measures wall time; group `pipeline_cpu` runs `stages_1_9` and
//! `kalman_forward` again measured in the thread's CPU time (`CLOCK_THREAD_CPUTIME_ID`), the
//! per-core cost, which time spent descheduled on a busy shared machine does not inflate.
//!
//! `cargo bench --bench pipeline -- --measurement-time 3`
//!
//! [`NavInput::fused_input`]: rims_core::nav::NavInput::fused_input

use criterion::measurement::{Measurement, ValueFormatter, WallTime};
use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use rims_core::nav::kalman::{FusedFilter, FusedInput};
use rims_core::nav::{LivePipeline, NavConfig};
use rims_core::sample::ImuId;
use rims_core::setup::Setup;
use rims_sim::{Scenario, SimEvent, Simulator};
use std::sync::OnceLock;

/// Criterion measurement: CPU time of the calling thread, ns.
struct ThreadCpuTime;

fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

impl Measurement for ThreadCpuTime {
    type Intermediate = u64;
    type Value = u64;
    fn start(&self) -> u64 {
        thread_cpu_ns()
    }
    fn end(&self, start: u64) -> u64 {
        thread_cpu_ns() - start
    }
    fn add(&self, a: &u64, b: &u64) -> u64 {
        a + b
    }
    fn zero(&self) -> u64 {
        0
    }
    fn to_f64(&self, v: &u64) -> f64 {
        *v as f64
    }
    fn formatter(&self) -> &dyn ValueFormatter {
        // values are nanoseconds, as wall time's
        static WALL: WallTime = WallTime;
        WALL.formatter()
    }
}

fn events() -> (Setup, Vec<SimEvent>) {
    let sim = Simulator::new(&Scenario::default(), 1).expect("default scenario");
    let setup = sim.setup();
    let ev = sim
        .filter(|e| !matches!(e, SimEvent::Truth(_)))
        .collect::<Vec<_>>();
    (setup, ev)
}

mod common;

/// Push every event and poll every estimate (the daemon's loop); returns a checksum.
fn run(live: &mut LivePipeline, events: &[SimEvent]) -> usize {
    let mut n = 0usize;
    common::feed::feed(live, events, |e| n += e.stationary as usize);
    n
}

/// Everything the benchmarks feed, built once.
struct Inputs {
    setup: Setup,
    events: Vec<SimEvent>,
    epochs: usize,
    stages_1_9: NavConfig,
    live_cfg: NavConfig,
    fused: Vec<FusedInput>,
    filter: (f64, f64, f64),
}

fn inputs() -> &'static Inputs {
    static INPUTS: OnceLock<Inputs> = OnceLock::new();
    INPUTS.get_or_init(build_inputs)
}

fn build_inputs() -> Inputs {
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
    common::feed::feed(&mut live, &events, |e| {
        if e.input.front.dt_s > 0.0 {
            dt = e.input.front.dt_s;
        }
        inputs.push(e.input.fused_input(e.stationary, &live_cfg));
    });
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

    Inputs {
        setup,
        events,
        epochs,
        stages_1_9,
        live_cfg,
        fused: inputs,
        filter: (dt, accel_noise, gyro_noise),
    }
}

fn stages<M: Measurement>(g: &mut criterion::BenchmarkGroup<'_, M>, name: &str, cfg: &NavConfig) {
    let inp = inputs();
    g.throughput(Throughput::Elements(inp.epochs as u64));
    g.bench_function(name, |b| {
        b.iter_batched(
            || LivePipeline::new(&inp.setup, cfg).expect("pipeline"),
            |mut live| run(&mut live, &inp.events),
            BatchSize::LargeInput,
        )
    });
}

fn kalman<M: Measurement>(g: &mut criterion::BenchmarkGroup<'_, M>) {
    let inp = inputs();
    let (dt, accel_noise, gyro_noise) = inp.filter;
    let kcfg = inp.live_cfg.kalman;
    g.throughput(Throughput::Elements(inp.fused.len() as u64));
    g.bench_function("kalman_forward", |b| {
        b.iter_batched(
            || FusedFilter::new(kcfg, [0.0; 2], 0.0, dt, accel_noise, gyro_noise, 0),
            |mut f| {
                for u in &inp.fused {
                    f.step(u);
                }
                f.state
            },
            BatchSize::LargeInput,
        )
    });
}

fn bench(c: &mut Criterion) {
    let inp = inputs();
    let mut g = c.benchmark_group("pipeline");
    stages(&mut g, "stages_1_9", &inp.stages_1_9);
    stages(&mut g, "stages_1_10", &inp.live_cfg);
    kalman(&mut g);
    g.finish();
}

fn bench_cpu(c: &mut Criterion<ThreadCpuTime>) {
    let inp = inputs();
    let mut g = c.benchmark_group("pipeline_cpu");
    stages(&mut g, "stages_1_9", &inp.stages_1_9);
    kalman(&mut g);
    g.finish();
}

criterion_group!(benches, bench);
criterion_group! {
    name = cpu;
    config = Criterion::default().with_measurement(ThreadCpuTime);
    targets = bench_cpu
}
criterion_main!(benches, cpu);
