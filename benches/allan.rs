//! Overlapping Allan deviation throughput: a 6-hour static recording at 1 kHz
//! (21.6 M samples per axis), all six axes, 10 cluster times per decade.
//!
//! Target (issue 8): the whole six-axis curve set in under 10 s on the 2-core machine.
//! Run once with a short measurement:
//! `cargo bench --bench allan -- --warm-up-time 1 --measurement-time 20`
//! (`scripts/bench_allan.sh` does exactly that).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rims_core::allan::{log_spaced_cluster_sizes, AllanWorkspace};

const RATE_HZ: f64 = 1000.0;
const N: usize = 6 * 3600 * 1000;

fn static_axis(seed: u64) -> Vec<f64> {
    use rand::Rng;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // White noise plus a slow bias walk; the values do not change the cost, only realism.
    let mut bias = 0.01;
    (0..N)
        .map(|_| {
            bias += (rng.random::<f64>() - 0.5) * 1e-7;
            bias + (rng.random::<f64>() - 0.5) * 0.02
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    // Two distinct axes held in memory, each used for three of the six axes (with an offset,
    // so every pass builds its phase buffer afresh); 1.4 GB of input is not needed to time it.
    let axes = [static_axis(1), static_axis(2)];
    let sizes = log_spaced_cluster_sizes(N, 10);
    let mut ws = AllanWorkspace::with_capacity(N);
    let mut curve = Vec::with_capacity(sizes.len());
    let mut group = c.benchmark_group("allan");
    group.sample_size(10);
    group.throughput(Throughput::Elements((6 * N) as u64));
    group.bench_function("oadev_6h_1khz_6axes_10_per_decade", |b| {
        b.iter(|| {
            let mut total = 0.0;
            for axis in 0..6 {
                let offset = axis as f64;
                let y = &axes[axis % 2];
                ws.overlapping_adev(y.iter().map(|v| v + offset), RATE_HZ, &sizes, &mut curve)
                    .unwrap();
                total += curve.iter().map(|p| p.adev).sum::<f64>();
            }
            std::hint::black_box(total)
        })
    });
    // What `rims-cli allan` does on a 2-core machine: axes split over two threads, one
    // workspace each.
    let mut pair = [
        AllanWorkspace::with_capacity(N),
        AllanWorkspace::with_capacity(N),
    ];
    group.bench_function("oadev_6h_1khz_6axes_10_per_decade_2_threads", |b| {
        b.iter(|| {
            let sizes = &sizes;
            let axes = &axes;
            let totals: Vec<f64> = std::thread::scope(|s| {
                let handles: Vec<_> = pair
                    .iter_mut()
                    .enumerate()
                    .map(|(t, ws)| {
                        s.spawn(move || {
                            let mut curve = Vec::with_capacity(sizes.len());
                            let mut total = 0.0;
                            for axis in (t..6).step_by(2) {
                                let offset = axis as f64;
                                let y = &axes[axis % 2];
                                ws.overlapping_adev(
                                    y.iter().map(|v| v + offset),
                                    RATE_HZ,
                                    sizes,
                                    &mut curve,
                                )
                                .unwrap();
                                total += curve.iter().map(|p| p.adev).sum::<f64>();
                            }
                            total
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().unwrap()).collect()
            });
            std::hint::black_box(totals)
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
