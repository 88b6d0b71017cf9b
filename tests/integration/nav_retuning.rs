//! The README's central claim, tested: the rotation filter retuned to the measured rotation
//! rate beats one fixed at the nominal rate when the platform rate changes.
//!
//! Recordings of the independent simulator (`scripts/independent_sim.py`, written from the
//! documentation, not from `rims-sim`) with the rotation rate swinging ±35 % (80 s period) and
//! stepped (1 → 1.3 → 0.8 Hz), each analysed twice by the real pipeline: the default
//! (`FilterTracking::Retuned`) and the same configuration with the band stop fixed at the
//! nominal 1 Hz (`FilterTracking::Fixed(1.0)`). `rims_pair` must be better retuned: its mean
//! δ at most [`RETUNED_FACTOR`] times the fixed filter's, per recording. With a constant rate
//! (the paper scenario) both must give nearly the same δ (the retuned filter costs nothing
//! there). `rims_single` is printed, not asserted: its error is dominated by the
//! rotation-correlated gyro error, not by the filter (retuned 0.0172 / fixed 0.0169 under the
//! swing, 0.0136 / 0.0161 under the steps). On this simulator, whose lever arms the pipeline
//! compensates, the benefit of retuning is modest (≈ 20 %), not the ×2.3 of the README's
//! `rims-sim` table.

use crate::common;

use rims_core::nav::{FilterTracking, Method, NavConfig, NavOutput, Pipeline};
use rims_record::{Record, RecordingReader};
use std::path::Path;
use std::process::Command;

/// `rims_pair` retuned δ ≤ this × fixed δ on the rate-change recordings. Measured (seed 1):
/// swing 0.00119 vs 0.00148 (×0.80), steps 0.00203 vs 0.00258 (×0.79); the bound sits within
/// 1.13× of the larger ratio.
const RETUNED_FACTOR: f64 = 0.9;

fn simulate(py: &str, dir: &Path, args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/independent_sim.py");
    let out = Command::new(py)
        .arg(&script)
        .arg(dir)
        .args(["--floor-runs", "50", "--seed", "1"])
        .args(args)
        .output()
        .expect("run scripts/independent_sim.py");
    assert!(
        out.status.success(),
        "independent_sim.py {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn analyse(path: &Path, cfg: &NavConfig) -> NavOutput {
    let reader = RecordingReader::open(path).expect("open the recording");
    let setup = reader.setup().expect("setup metadata").setup;
    let mut nav = Pipeline::new(&setup, cfg).expect("pipeline");
    for r in reader {
        match r.expect("record") {
            Record::Imu { imu, sample, .. } => nav.push_imu(imu, &sample),
            Record::Encoder { sample, .. } => nav.push_encoder(&sample),
            Record::Platforms { sample, .. } => nav.push_platforms(&sample),
            Record::ControlPoint { sample, .. } => nav.push_control_point(&sample),
            Record::Other { .. } => {}
        }
    }
    nav.finish().expect("finish")
}

fn delta(out: &NavOutput, m: Method) -> f64 {
    let r = &out.method(m).metrics;
    r.mean_relative_position_difference
        .unwrap_or_else(|| panic!("{}: no mean δ: {:?}", m.name(), r.notes))
}

/// `(retuned, fixed)` mean δ of `rims_pair` and `rims_single` on a recording simulated with
/// `args`.
fn compare(py: &str, name: &str, args: &[&str]) -> [(f64, f64); 2] {
    let dir = tempfile::tempdir().unwrap();
    simulate(py, dir.path(), args);
    let run = dir.path().join("run.mcap");
    let retuned = analyse(&run, &NavConfig::default());
    let mut fixed_cfg = NavConfig::default();
    fixed_cfg.filter.tracking = FilterTracking::Fixed(1.0);
    let fixed = analyse(&run, &fixed_cfg);
    let out =
        [Method::RimsPair, Method::RimsSingle].map(|m| (delta(&retuned, m), delta(&fixed, m)));
    println!(
        "{name}: rims_pair δ retuned {:.5} fixed {:.5}; rims_single δ retuned {:.5} fixed {:.5}",
        out[0].0, out[0].1, out[1].0, out[1].1
    );
    out
}

#[test]
fn retuned_rotation_filter_beats_one_fixed_at_the_nominal_rate() {
    let Some(py) = common::python() else { return };
    let swing = compare(
        &py,
        "swing ±35 %, 80 s",
        &["--rate-change", "0.35", "--rate-change-period-s", "80"],
    );
    let steps = compare(
        &py,
        "steps 1.3 Hz at 50 s, 0.8 Hz at 95 s",
        &["--rate-step", "50:1.3:3", "--rate-step", "95:0.8:3"],
    );
    for (case, res) in [("swing", swing), ("steps", steps)] {
        let (retuned, fixed) = res[0];
        assert!(
            retuned <= RETUNED_FACTOR * fixed,
            "{case}: rims_pair retuned δ {retuned:.5} not ≤ {RETUNED_FACTOR} × fixed {fixed:.5}"
        );
    }
    let constant = compare(&py, "constant 1 Hz", &[]);
    for ((retuned, fixed), m) in constant.iter().zip(["rims_pair", "rims_single"]) {
        assert!(
            (retuned - fixed).abs() <= 0.1 * fixed + 2e-4,
            "constant rate: {m} retuned δ {retuned:.5} and fixed {fixed:.5} differ"
        );
    }
}
