//! `pipeline` benchmark (issue 4): aligned IMU-pair samples per second through the live
//! pipeline's stages 1–9 (alignment, SPSE, platform rotation, retuned rotation filter,
//! counter-rotation fusion, alignment/ZARU, mechanisation, ZUPT, encoder), and the
//! error-state Kalman filter (stage 10) separately. Input is built at run time: a static
//! period with spinning platforms, then a straight drive and a stop, at 100 Hz.
//!
//! `cargo bench --bench pipeline -- --measurement-time 5`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use nalgebra::Vector3;
use rims_core::nav::kalman::{FusedFilter, FusedInput, KalmanConfig};
use rims_core::nav::{LivePipeline, NavConfig};
use rims_core::sample::{EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::setup::{ImuSetup, PlatformsSetup, Setup, TrolleySetup};
use rims_core::time::TimestampNs;

const N: usize = 20_000;

fn setup() -> Setup {
    Setup {
        trolley: TrolleySetup {
            encoder_counts_per_metre: 5000.0,
            platform_positions_m: [[0.0, 0.25], [0.0, -0.25]],
        },
        platforms: PlatformsSetup {
            steps_per_revolution: 3200,
        },
        imu1: ImuSetup::ideal([0.011, 0.004, 0.0]),
        imu2: ImuSetup::ideal([-0.011, 0.004, 0.0]),
        course: None,
    }
}

struct Input {
    imu: Vec<[ImuSample; 2]>,
    plat: Vec<PlatformSample>,
    enc: Vec<EncoderSample>,
}

fn input() -> Input {
    let w = std::f64::consts::TAU;
    let mut x = 0.0;
    let mut v: f64 = 0.0;
    let mut out = Input {
        imu: Vec::with_capacity(N),
        plat: Vec::with_capacity(N),
        enc: Vec::with_capacity(N),
    };
    for k in 0..N {
        let t = k as f64 * 0.01;
        let a = if (50.0..52.0).contains(&t) {
            0.2
        } else if (150.0..152.0).contains(&t) {
            -0.2
        } else {
            0.0
        };
        v += a * 0.01;
        x += v * 0.01;
        let tn = TimestampNs(1_700_000_000_000_000_000 + k as u64 * 10_000_000);
        let mut pair = [ImuSample {
            t: tn,
            gyro_body_rad_s: Vector3::zeros(),
            accel_body_m_s2: Vector3::zeros(),
        }; 2];
        for (i, sign) in [1.0, -1.0].into_iter().enumerate() {
            let (s, c) = (sign * w * t).sin_cos();
            pair[i] = ImuSample {
                t: tn,
                gyro_body_rad_s: Vector3::new(1e-4, -2e-4, sign * w + 3e-4),
                accel_body_m_s2: Vector3::new(c * a + 0.03, -s * a - 0.02, 9.81),
            };
        }
        out.imu.push(pair);
        let st = (w * t / w * 3200.0).round() as i64;
        out.plat.push(PlatformSample {
            t: tn,
            commanded_rate_rad_s: [w, -w],
            steps: [st, -st],
        });
        out.enc.push(EncoderSample {
            t: tn,
            count: (x * 5000.0).round() as i64,
        });
    }
    out
}

fn bench(c: &mut Criterion) {
    let inp = input();
    let setup = setup();
    let mut g = c.benchmark_group("pipeline");
    g.throughput(Throughput::Elements(N as u64));
    g.bench_function("stages_1_9_live_imu_pairs", |b| {
        b.iter_batched(
            || {
                let cfg = NavConfig {
                    live_fused: false,
                    ..NavConfig::default()
                };
                LivePipeline::new(&setup, &cfg).unwrap()
            },
            |mut live| {
                let mut n = 0usize;
                for k in 0..N {
                    live.push_platforms(&inp.plat[k]);
                    live.push_encoder(&inp.enc[k]);
                    live.push_imu(ImuId::Imu1, &inp.imu[k][0]);
                    live.push_imu(ImuId::Imu2, &inp.imu[k][1]);
                    while let Some(e) = live.poll() {
                        n += e.stationary as usize;
                    }
                }
                n
            },
            BatchSize::LargeInput,
        )
    });
    g.bench_function("kalman_forward_epochs", |b| {
        b.iter_batched(
            || FusedFilter::new(KalmanConfig::default(), [0.0; 2], 0.0, 0.01, 1e-3, 1e-4, 0),
            |mut f| {
                for k in 0..N {
                    let t = k as f64 * 0.01;
                    f.step(&FusedInput {
                        dt_s: 0.01,
                        omega_motion_rad_s: 1e-4,
                        omega_rot_rad_s: std::f64::consts::TAU,
                        accel_trolley_m_s2: [0.001, -0.002],
                        encoder_m: Some(inp.enc[k].count as f64 / 5000.0),
                        stationary: !(50.0..152.0).contains(&t),
                        rate_settled: true,
                    });
                }
                f.state
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
