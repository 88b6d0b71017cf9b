//! Throughput of the rotation filter bank (issue 2 target: retuned-every-sample order-4 band
//! stop on 6 channels ≥ 300 M channel-samples/s), in channel-samples per second:
//! order-4 and order-8 band stops (0.8…1.25·f_rot), 4 and 6 interleaved channels, fixed
//! coefficients vs retuned before every frame. `benches/compare_scipy.py` times
//! `scipy.signal.sosfilt` on the same workload.
//!
//! Each timed iteration also copies the 4096-frame input block into the work buffer (so every
//! iteration filters the same signal, the state carrying on); that copy is part of the
//! reported time, as scipy's allocation of its output array is part of its number.
//!
//! Run: `cargo bench --bench filter_loop -- --measurement-time 3`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rims_core::filter::{RotationFilter, RotationFilterSpec};
use std::hint::black_box;

#[path = "common/filter_input.rs"]
mod filter_input;

use filter_input::{input, FRAMES, FS_HZ};

fn filter_loop(c: &mut Criterion) {
    let mut g = c.benchmark_group("filter_loop");
    for order in [4, 8] {
        for n_channels in [4, 6] {
            let spec = RotationFilterSpec::bandstop(order, [0.8, 1.25]);
            let (data, rates) = input(n_channels);
            let mut filter = RotationFilter::new(&spec, FS_HZ, 1.0).unwrap();
            let mut state = filter.new_state(n_channels);
            state.init_steady(&data[..n_channels]);
            let mut work = data.clone();
            g.throughput(Throughput::Elements((FRAMES * n_channels) as u64));
            let id = format!("bandstop{order}/{n_channels}ch");
            g.bench_function(BenchmarkId::new("fixed", &id), |b| {
                b.iter(|| {
                    work.copy_from_slice(&data);
                    filter.process_block(&mut state, black_box(&mut work));
                    black_box(&work);
                })
            });
            g.bench_function(BenchmarkId::new("retuned", &id), |b| {
                b.iter(|| {
                    work.copy_from_slice(&data);
                    filter.process_block_retuned(
                        &mut state,
                        black_box(&mut work),
                        black_box(&rates),
                    );
                    black_box(&work);
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, filter_loop);
criterion_main!(benches);
