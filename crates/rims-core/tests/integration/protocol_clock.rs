//! Clock mapping against a simulated device: 0–5 ms uniform random latency, ±50 ppm skew,
//! a wrapping u32 µs counter, stalls and a device reset.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rims_core::clock::{ClockMapper, ReceiveTimeSmoother};
use rims_core::time::TimestampNs;

const HOST0: u64 = 1_765_000_000_000_000_000;
const LIMIT_NS: i64 = 500_000;

struct Run {
    /// (true time since start ns, error ns) per sample.
    errors: Vec<(i64, i64)>,
}

impl Run {
    /// Time after which every error stays below `limit`.
    fn convergence_ns(&self, limit: i64) -> i64 {
        match self.errors.iter().rposition(|(_, e)| e.abs() >= limit) {
            None => 0,
            Some(i) => self.errors.get(i + 1).map_or(i64::MAX, |(t, _)| *t),
        }
    }

    fn max_abs_after(&self, t0: i64) -> i64 {
        self.errors
            .iter()
            .filter(|(t, _)| *t >= t0)
            .map(|(_, e)| e.abs())
            .max()
            .unwrap_or(0)
    }
}

/// A device sampling at `rate_hz` on its own clock (skew `skew_ppm`, counter starting at
/// `dev_start_us`), frames delivered with latency from `latency_ns(k, t)`.
fn simulate(
    rate_hz: f64,
    seconds: f64,
    skew_ppm: f64,
    dev_start_us: u32,
    mut latency_ns: impl FnMut(u64, i64) -> i64,
) -> Run {
    let mut m = ClockMapper::default();
    let n = (rate_hz * seconds) as u64;
    let mut errors = Vec::with_capacity(n as usize);
    for k in 0..n {
        // Device ticks exactly at its nominal rate; its clock runs (1 + skew) fast relative to
        // the host, so true (host) time of sample k is k·T/(1 + skew).
        let dev_ns = k as f64 * 1e9 / rate_hz;
        let t_true = (dev_ns / (1.0 + skew_ppm * 1e-6)).round() as i64;
        let dev_us = dev_start_us.wrapping_add((dev_ns / 1000.0) as u64 as u32);
        let rx = TimestampNs(HOST0 + (t_true + latency_ns(k, t_true)) as u64);
        let t = m.push_us32(dev_us, rx);
        errors.push((t_true, t.0 as i64 - (HOST0 as i64 + t_true)));
    }
    Run { errors }
}

#[test]
fn one_khz_with_jitter_and_skew_stays_within_half_a_millisecond() {
    for (seed, skew) in [(1u64, 50.0), (2, -50.0)] {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Counter wraps 5 s into the run.
        let run = simulate(1000.0, 120.0, skew, u32::MAX - 5_000_000, |_, _| {
            rng.random_range(0..5_000_000)
        });
        let conv = run.convergence_ns(LIMIT_NS);
        let after2 = run.max_abs_after(2_000_000_000);
        println!(
            "1 kHz, skew {skew} ppm: converged (< 0.5 ms) after {:.3} s; max |err| after 2 s = {:.1} µs",
            conv as f64 * 1e-9,
            after2 as f64 * 1e-3
        );
        assert!(conv <= 100_000_000, "convergence took {conv} ns");
        assert!(after2 < 100_000, "max error after 2 s: {after2} ns");
    }
}

#[test]
fn hundred_hz_device_clock_converges_within_a_second() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let run = simulate(100.0, 300.0, 50.0, 0, |_, _| rng.random_range(0..5_000_000));
    let conv = run.convergence_ns(LIMIT_NS);
    let after = run.max_abs_after(1_000_000_000);
    println!(
        "100 Hz: converged after {:.3} s; max |err| after 1 s = {:.1} µs",
        conv as f64 * 1e-9,
        after as f64 * 1e-3
    );
    assert!(conv <= 1_000_000_000, "convergence took {conv} ns");
    assert!(after < LIMIT_NS);
    let after10 = run.max_abs_after(10_000_000_000);
    println!(
        "100 Hz: max |err| after 10 s = {:.1} µs",
        after10 as f64 * 1e-3
    );
    assert!(after10 < 200_000);
}

#[test]
fn usb_stalls_do_not_move_the_envelope() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    // Every 10 s, a 300 ms stall: frames queue up and arrive together at its end.
    let run = simulate(1000.0, 60.0, 50.0, 12345, |_, t| {
        let phase = t % 10_000_000_000;
        let base = rng.random_range(0..5_000_000);
        if (5_000_000_000..5_300_000_000).contains(&phase) {
            5_300_000_000 - phase + base
        } else {
            base
        }
    });
    let after = run.max_abs_after(200_000_000);
    println!(
        "stalls: max |err| after 0.2 s = {:.1} µs",
        after as f64 * 1e-3
    );
    assert!(after < LIMIT_NS);
}

#[test]
fn device_reset_restarts_the_estimate() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut m = ClockMapper::default();
    let mut worst_after_recovery = 0i64;
    for k in 0..20_000u64 {
        let t_true = (k * 1_000_000) as i64;
        // The device reboots at 10 s: its counter restarts at 0.
        let dev_us = if k < 10_000 {
            7_000_000 + k * 1000
        } else {
            (k - 10_000) * 1000
        } as u32;
        let rx = TimestampNs(HOST0 + (t_true + rng.random_range(0..5_000_000)) as u64);
        let t = m.push_us32(dev_us, rx);
        if k >= 10_100 {
            worst_after_recovery =
                worst_after_recovery.max((t.0 as i64 - HOST0 as i64 - t_true).abs());
        }
    }
    assert_eq!(m.stats().resets, 1);
    assert!(worst_after_recovery < LIMIT_NS, "{worst_after_recovery}");
}

#[test]
fn receive_time_smoother_without_device_clock() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let rate = 100.0;
    let skew = 50e-6;
    let mut s = ReceiveTimeSmoother::new(rate);
    let mut errors = Vec::new();
    let mut declared = 0;
    for k in 0..30_000u64 {
        // Sample 5000 and 5001 are lost and declared; 15000..15003 are lost silently.
        if k == 5000 || k == 5001 {
            declared += 1;
            continue;
        }
        if declared == 2 {
            s.skip(2);
            declared = 0;
        }
        if (15_000..15_003).contains(&k) {
            continue;
        }
        let t_true = (k as f64 * 1e7 / (1.0 + skew)).round() as i64;
        let rx = TimestampNs(HOST0 + (t_true + rng.random_range(0..5_000_000)) as u64);
        let t = s.push(rx);
        errors.push((k, t.0 as i64 - HOST0 as i64 - t_true));
    }
    let bad: Vec<_> = errors
        .iter()
        .filter(|(k, e)| *k >= 100 && !(15_003..15_300).contains(k) && e.abs() >= LIMIT_NS)
        .collect();
    let max_after = errors
        .iter()
        .filter(|(k, _)| *k >= 100)
        .map(|(_, e)| e.abs())
        .max();
    println!(
        "smoother: {} bad, max |err| after 1 s incl. loss windows = {:?} ns",
        bad.len(),
        max_after
    );
    assert!(bad.is_empty(), "{:?}", &bad[..bad.len().min(10)]);
    assert_eq!(s.detected_losses(), 3);
    // After the silent loss is detected, stamps are good again.
    let worst_late = errors
        .iter()
        .filter(|(k, _)| *k >= 15_300)
        .map(|(_, e)| e.abs())
        .max()
        .unwrap();
    assert!(worst_late < LIMIT_NS, "{worst_late}");
}
