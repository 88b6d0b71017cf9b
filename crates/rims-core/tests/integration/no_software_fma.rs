//! No kernel reaches the C library's `fma` (issue 17: on a CPU without hardware FMA that is
//! a software emulation, many times slower than a multiply and an add).
//!
//! Rust's [`f64::mul_add`] becomes a call of the C function `fma` wherever the code is not
//! compiled for hardware FMA. This binary defines `fma` itself: a symbol defined in the
//! executable wins over the C library's for every call from the executable's code (the
//! kernels of `rims-core` included), so the definition below sees every call, counts those
//! of its own thread, and forwards to the C library's (`dlsym(RTLD_NEXT)`), which keeps any
//! caller's results exact.
//!
//! The workload covers every kernel entry: the live pipeline (per-sample four-channel
//! calls, both configurations), the offline pipeline (zero-phase and causal) and the filter
//! bank's frame, block and retuned-block calls with a spec that needs the general code
//! (second harmonic and an odd lowpass). It runs in this process (the mode it was started
//! in: on an AVX2 + FMA machine the wide copies) and, on x86-64, again in a child process of
//! this test binary started with `RIMS_SIMD=portable` (the path of a CPU without AVX2 and
//! FMA: the portable copy of the baseline build).

use crate::nav_synth;

use nav_synth::Ev;
use rims_core::dsp::SimdMode;
use rims_core::filter::retune::{RotationFilter, RotationFilterSpec};
use rims_core::nav::{LivePipeline, NavConfig, Pipeline};
use std::cell::Cell;
use std::ffi::{c_char, c_void};

thread_local! {
    static FMA_CALLS: Cell<u64> = const { Cell::new(0) };
}

/// The C library's `fma`, found once past this executable's definition.
fn libm_fma() -> extern "C" fn(f64, f64, f64) -> f64 {
    extern "C" {
        fn dlsym(handle: *mut c_void, symbol: *const c_char) -> *mut c_void;
    }
    /// glibc's `RTLD_NEXT`: the next object in the search order after the caller's.
    const RTLD_NEXT: *mut c_void = -1isize as *mut c_void;
    static NEXT: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let p = *NEXT.get_or_init(|| {
        // SAFETY: dlsym with a NUL-terminated name; the result is checked for null below
        #[allow(unsafe_code)]
        let p = unsafe { dlsym(RTLD_NEXT, c"fma".as_ptr()) };
        assert!(!p.is_null(), "the C library's fma not found");
        p as usize
    });
    // SAFETY: `fma` of the C library has exactly this signature
    #[allow(unsafe_code)]
    unsafe {
        std::mem::transmute::<usize, extern "C" fn(f64, f64, f64) -> f64>(p)
    }
}

/// Interposes the C library's `fma` (module docs): counts this thread's calls.
#[allow(unsafe_code)]
#[no_mangle]
pub extern "C" fn fma(x: f64, y: f64, z: f64) -> f64 {
    FMA_CALLS.with(|c| c.set(c.get() + 1));
    libm_fma()(x, y, z)
}

/// Calls of `fma` by this thread while `f` runs.
fn fma_calls_during(f: impl FnOnce()) -> u64 {
    let before = FMA_CALLS.with(Cell::get);
    f();
    FMA_CALLS.with(Cell::get) - before
}

fn feed_live(live: &mut LivePipeline, events: &[Ev]) -> usize {
    let mut seen = 0;
    for e in events {
        match e {
            Ev::Imu(id, s) => live.push_imu(*id, s),
            Ev::Enc(s) => live.push_encoder(s),
            Ev::Plat(s) => live.push_platforms(s),
            Ev::Mark(s) => live.push_control_point(s),
        }
        while let Some(est) = live.poll() {
            seen += 1;
            std::hint::black_box(est);
        }
    }
    seen
}

/// The live pipelines, both configurations: `(outputs, fma calls)`.
fn live_workload() -> (usize, u64) {
    let setup = nav_synth::setup(true, 2.0);
    let events = nav_synth::events(20.0, 2.0, true, true, true);
    let mut seen = 0;
    let mut calls = 0;
    for cfg in [NavConfig::default(), NavConfig::live()] {
        let mut live = LivePipeline::new(&setup, &cfg).expect("live pipeline");
        calls += fma_calls_during(|| seen += feed_live(&mut live, &events));
    }
    (seen, calls)
}

/// Every other kernel entry once (module docs); returns a count of outputs, so that
/// nothing is optimised away.
fn workload() -> usize {
    let setup = nav_synth::setup(true, 2.0);
    let events = nav_synth::events(20.0, 2.0, true, true, true);
    let mut seen = 0;
    for causal in [false, true] {
        let cfg = NavConfig {
            causal,
            ..NavConfig::default()
        };
        let mut nav = Pipeline::new(&setup, &cfg).expect("pipeline");
        for e in &events {
            match e {
                Ev::Imu(id, s) => nav.push_imu(*id, s),
                Ev::Enc(s) => nav.push_encoder(s),
                Ev::Plat(s) => nav.push_platforms(s),
                Ev::Mark(s) => nav.push_control_point(s),
            }
        }
        seen += nav.finish().expect("finish").methods.len();
    }
    let general = RotationFilterSpec::bandstop(4, [0.8, 1.25])
        .with_second_harmonic(2, [0.9, 1.1])
        .with_lowpass(3, 0.5);
    for spec in [RotationFilterSpec::bandstop(4, [0.8, 1.25]), general] {
        let mut f = RotationFilter::new(&spec, 100.0, 1.0).expect("filter");
        for nch in [4, 6, 9] {
            let mut st = f.new_state(nch);
            let mut data: Vec<f64> = (0..300 * nch).map(|i| (i as f64 * 0.37).sin()).collect();
            let rates: Vec<f64> = (0..300).map(|i| 0.8 + 0.001 * i as f64).collect();
            f.process_block_retuned(&mut st, &mut data, &rates);
            f.process_block(&mut st, &mut data);
            for frame in data.chunks_exact_mut(nch).take(20) {
                f.retune(1.1);
                f.process(&mut st, frame);
            }
            seen += data.iter().filter(|x| x.is_finite()).count();
        }
        let mut st = f.new_state(4);
        for n in 0..200 {
            let mut frame = [n as f64, 1.0, -2.0, 0.5];
            f.retune_process4(0.9 + 0.001 * n as f64, &mut st, &mut frame);
            // (in the wide mode these two are for code compiled for FMA only: the live
            // drain's AVX2 copy, which the live pipelines above ran)
            if !SimdMode::kernels().contains("fma") {
                f.retune_live4(0.9);
                f.process_live4(&mut st, &mut frame);
            }
            seen += frame.iter().filter(|x| x.is_finite()).count();
        }
    }
    seen
}

/// The kernels of this process's mode never call `fma`.
#[test]
fn kernels_of_this_process_never_call_fma() {
    let (live_seen, live_calls) = live_workload();
    let mut seen = 0;
    let calls = fma_calls_during(|| seen = workload());
    println!(
        "kernels: {}; outputs {seen} + {live_seen} live; fma calls {calls} + {live_calls} live",
        SimdMode::kernels()
    );
    assert!(
        live_seen > 1000,
        "the live workload ran: {live_seen} outputs"
    );
    assert!(seen > 1000, "the workload ran: {seen} outputs");
    // every epoch of the live pipelines, the first included, runs the drain's copy of the
    // mode: with FMA the rotation filter's multiply-adds are instructions there
    assert_eq!(
        live_calls,
        0,
        "the {} live pipelines called the C library's fma",
        SimdMode::kernels()
    );
    assert_eq!(
        calls,
        0,
        "the {} kernels called the C library's fma",
        SimdMode::kernels()
    );
}

/// The interposer works: an `f64::mul_add` outside FMA code is counted (where the build has
/// no FMA of its own; with FMA in the build's target it is an instruction, not a call).
#[test]
fn the_interposed_fma_sees_mul_add() {
    let (a, b, c) = std::hint::black_box((0.1f64, 10.0f64, -1.0f64));
    let mut r = 0.0;
    let calls = fma_calls_during(|| r = std::hint::black_box(a.mul_add(b, c)));
    // exact: 0.1 is 0.1000000000000000055511151231257827…, so 0.1·10 − 1 = 2^-54 exactly
    assert_eq!(r, 2f64.powi(-54));
    if cfg!(target_feature = "fma") || cfg!(target_arch = "aarch64") {
        assert_eq!(calls, 0);
    } else {
        assert_eq!(calls, 1, "mul_add did not reach the interposed fma");
    }
}

/// The same workload in a child process with `RIMS_SIMD=portable`: the kernels of a CPU
/// without AVX2 and FMA, which on an x86-64 baseline build must not fuse through the C
/// library.
#[cfg(target_arch = "x86_64")]
#[test]
fn portable_kernels_never_call_fma() {
    let exe = std::env::current_exe().expect("test binary");
    let out = std::process::Command::new(exe)
        .args([
            "--exact",
            "no_software_fma::kernels_of_this_process_never_call_fma",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(SimdMode::ENV, "portable")
        .output()
        .expect("run the test binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "child failed:\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("kernels: portable") && stdout.contains("1 passed"),
        "the child did not run the portable workload:\n{stdout}"
    );
}
