//! The calibration's σ are honest: over 20 seeds of the simulator's `six-position` and
//! `rotating-platform` recordings and of a platform recording with instantaneous rate steps
//! (no ramps), each parameter's normalised error `(estimate − truth) / σ`, pooled over the
//! seeds and both IMUs, has an RMS between 0.7 and 1.4. Runs in-process (simulator →
//! `rims_core::calib::calibrate`), with short rests to keep it cheap.
//!
//! The scenario keeps white noise and quantisation but switches off the slow sensor dynamics
//! and the Earth rate, so the static error model is a well-defined truth.

use crate::common;
use rims_core::calib::{calibrate, CalibrationOptions, CalibrationReport};
use rims_core::sample::{ImuId, ImuSample, PlatformSample};
use rims_sim::calibration::{generate, CalibrationKind, CalibrationPlan};
use rims_sim::SimEvent;
use std::collections::BTreeMap;

const SEEDS: u64 = 20;

/// Platform rates, rad/s: not whole steps per platform sample (π rad/s would be exactly 16
/// steps per 10 ms and hide the step quantisation the σ account for); each seed scales them
/// slightly (see `check`).
const RATES: [f64; 4] = [3.0, -3.0, 6.1, -6.1];

/// Normalised errors per parameter name, appended to `z`.
fn collect(plan: &CalibrationPlan, seed: u64, z: &mut BTreeMap<String, Vec<f64>>) {
    let scenario = common::static_errors_scenario();
    let run = generate(&scenario, plan, seed).unwrap();
    let platforms: Vec<PlatformSample> = run
        .events
        .iter()
        .filter_map(|e| match e {
            SimEvent::Platforms(p) => Some(*p),
            _ => None,
        })
        .collect();
    let spr = run.setup.platforms.steps_per_revolution;
    for (i, id) in [ImuId::Imu1, ImuId::Imu2].into_iter().enumerate() {
        let samples: Vec<ImuSample> = run
            .events
            .iter()
            .filter_map(|e| match e {
                SimEvent::Imu(x, s) if *x == id => Some(*s),
                _ => None,
            })
            .collect();
        let platform = (!platforms.is_empty()).then_some((platforms.as_slice(), i, spr));
        let mut opts = CalibrationOptions::default();
        opts.accel.gravity_m_s2 = scenario.gravity_m_s2;
        let rep: CalibrationReport = calibrate(&samples, platform, &opts).unwrap();
        let (gyro, accel) = &run.true_models[i];
        for p in &rep.parameters {
            let truth = truth_of(&p.name, gyro, accel);
            assert!(p.std > 0.0 && p.std.is_finite(), "{}: σ {}", p.name, p.std);
            z.entry(p.name.clone())
                .or_default()
                .push((p.value - truth) / p.std);
        }
    }
}

fn truth_of(
    name: &str,
    gyro: &rims_core::setup::ErrorModel,
    accel: &rims_core::setup::ErrorModel,
) -> f64 {
    let idx: Vec<usize> = name
        .split(['[', ']'])
        .filter_map(|s| s.parse().ok())
        .collect();
    match (name.split('[').next().unwrap(), idx.as_slice()) {
        ("accel_bias_m_s2", [i]) => accel.bias[*i],
        ("accel_matrix", [i, j]) => accel.matrix[(*i, *j)],
        ("gyro_bias_rad_s", [i]) => gyro.bias[*i],
        ("gyro_matrix", [i, j]) => gyro.matrix[(*i, *j)],
        _ => panic!("unknown parameter {name}"),
    }
}

fn check(label: &str, plan: &CalibrationPlan, expect_params: usize) {
    let mut z = BTreeMap::new();
    for seed in 0..SEEDS {
        // The step counts' quantisation is a deterministic function of the schedule: vary
        // the platform rates and rest lengths a little per seed so each seed draws its own.
        let mut plan = plan.clone();
        let jitter = 1.0 + 0.013 * seed as f64 / SEEDS as f64;
        for r in &mut plan.platform_rates_rad_s {
            *r *= jitter;
        }
        plan.rest_s += 0.0731 * seed as f64;
        collect(&plan, 1000 + seed, &mut z);
    }
    assert_eq!(z.len(), expect_params, "{label}: {:?}", z.keys());
    let mut bad = Vec::new();
    for (name, v) in &z {
        assert_eq!(v.len() as u64, 2 * SEEDS, "{label} {name}");
        let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        eprintln!("{label} {name:<22} rms z {rms:.2}  mean z {mean:+.2}");
        if !(0.7..=1.4).contains(&rms) {
            bad.push(format!("{name}: rms {rms:.2}"));
        }
    }
    assert!(bad.is_empty(), "{label}: σ not honest: {bad:?}");
}

#[test]
fn six_position_sigma_is_honest() {
    let mut plan = CalibrationPlan::new(CalibrationKind::SixPosition);
    plan.rest_s = 8.0;
    // 3 accel biases + 9 accel matrix, 3 gyro biases + 9 gyro matrix (turns).
    check("six-position", &plan, 24);
}

#[test]
fn rotating_platform_sigma_is_honest() {
    let mut plan = CalibrationPlan::new(CalibrationKind::RotatingPlatform);
    plan.rest_s = 8.0;
    plan.platform_rates_rad_s = RATES.to_vec();
    // 3 gyro biases + the z column.
    check("rotating-platform", &plan, 6);
}

#[test]
fn rate_steps_sigma_is_honest() {
    let mut plan = CalibrationPlan::rate_steps(8.0);
    plan.platform_rates_rad_s = RATES.to_vec();
    check("rate-steps", &plan, 6);
}
