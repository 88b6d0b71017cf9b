//! Process-level tests of `rims-cli allan` on a simulated static recording: the white-noise
//! densities of the simulator's sensor model come back, the JSON curve is the core's, the
//! HTML report is self-contained with an inline log-log SVG, and the fitted densities land
//! in a setup and a scenario fragment that the simulator reads back.

use crate::common;

use common::{run_cli, text};
use rims_record::{RecordingWriter, WriterOptions};
use rims_sim::calibration::{generate, CalibrationKind, CalibrationPlan};
use rims_sim::{Scenario, SimEvent};
use std::path::{Path, PathBuf};
use std::process::Output;

fn allan(args: &[&str]) -> Output {
    run_cli(&[&["allan"], args].concat())
}

/// A 10-minute static recording of both IMUs (the trolley stands, platforms still).
fn static_recording(dir: &Path) -> (Scenario, PathBuf) {
    let scenario = Scenario::default();
    let mut plan = CalibrationPlan::new(CalibrationKind::RotatingPlatform);
    plan.platform_rates_rad_s.clear();
    plan.rest_s = 300.0;
    let run = generate(&scenario, &plan, 21).unwrap();
    let path = dir.join("static.mcap");
    let mut w =
        RecordingWriter::create(&path, &run.setup.to_toml_string(), WriterOptions::default())
            .unwrap();
    for e in &run.events {
        match e {
            SimEvent::Imu(id, s) => w.write_imu(*id, s, s.t).unwrap(),
            SimEvent::Platforms(p) => w.write_platforms(p, p.t).unwrap(),
            _ => {}
        }
    }
    w.finish().unwrap();
    (scenario, path)
}

#[test]
fn allan_recovers_noise_and_writes_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let (scenario, rec) = static_recording(dir.path());
    let html = dir.path().join("allan.html");
    let setup = dir.path().join("imu.toml");
    std::fs::write(&setup, "[imu1]\nlever_arm_m = [0.01, 0.0, 0.0]\n").unwrap();
    let frag = dir.path().join("noise.toml");
    let kalibr = dir.path().join("kalibr.yaml");
    let out = allan(&[
        "--kalibr",
        kalibr.to_str().unwrap(),
        rec.to_str().unwrap(),
        "--json",
        "--report",
        html.to_str().unwrap(),
        "--into",
        setup.to_str().unwrap(),
        "--scenario-out",
        frag.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let axes = doc["axes"].as_array().unwrap();
    assert_eq!(axes.len(), 12, "both IMUs, six axes each");
    let deg = 1f64.to_radians();
    let gyro_n = scenario.errors.gyro.noise_density_deg_s_sqrt_hz * deg;
    let accel_n = scenario.errors.accel.noise_density_ug_sqrt_hz * 1e-6 * 9.80665;
    for a in axes {
        let name = format!("{} {}", a["imu"], a["axis"]);
        let n = a["fit"]["white"]["value"].as_f64().unwrap();
        let truth = if a["axis"].as_str().unwrap().starts_with("gyro") {
            gyro_n
        } else {
            accel_n
        };
        eprintln!(
            "{name}: N = {n:.4e}, simulated {truth:.4e} ({:+.2} %)",
            (n / truth - 1.0) * 100.0
        );
        assert!((n / truth - 1.0).abs() < 0.05, "{name}: N {n} vs {truth}");
        // The curve starts at one sample (τ = 10 ms) and is log-spaced.
        let c = a["curve"].as_array().unwrap();
        assert_eq!(c[0]["cluster_size"], 1);
        assert!((c[0]["tau_s"].as_f64().unwrap() - 0.01).abs() < 1e-9);
    }
    // HTML: self-contained, two charts per IMU, no external references.
    let page = std::fs::read_to_string(&html).unwrap();
    assert_eq!(
        page.matches("<svg").count(),
        4,
        "gyro and accel charts for both IMUs"
    );
    assert!(!page.contains("http://") || !page.contains("src=\"http"));
    assert!(!page.contains("<script src") && !page.contains("<link"));
    // Setup: the noise keys were added and the other keys kept.
    let s = std::fs::read_to_string(&setup).unwrap();
    assert!(s.contains("lever_arm_m"), "{s}");
    for key in [
        "gyro_noise_density_rad_s_sqrt_hz",
        "accel_noise_density_m_s2_sqrt_hz",
        "gyro_bias_instability_rad_s",
        "accel_bias_instability_m_s2",
    ] {
        assert!(s.contains(key), "{key} missing:\n{s}");
    }
    assert!(s.contains("[imu2]"));
    // Scenario fragment: the simulator reads it back, with the fitted densities.
    let f = std::fs::read_to_string(&frag).unwrap();
    let sc = Scenario::from_toml_str(&f).unwrap_or_else(|e| panic!("{e}\n{f}"));
    let g = sc.errors.gyro.noise_density_deg_s_sqrt_hz;
    assert!(
        (g / scenario.errors.gyro.noise_density_deg_s_sqrt_hz - 1.0).abs() < 0.05,
        "{g}"
    );
    let a = sc.errors.accel.noise_density_ug_sqrt_hz;
    assert!(
        (a / scenario.errors.accel.noise_density_ug_sqrt_hz - 1.0).abs() < 0.05,
        "{a}"
    );

    // Kalibr YAML, one file per IMU, read back with a YAML library: the white-noise
    // densities are the fit's means over the axes (within 5 % of the simulated ones), the
    // random walks positive, topic and rate those of the recording.
    for imu in ["imu1", "imu2"] {
        let path = dir.path().join(format!("kalibr-{imu}.yaml"));
        let text = std::fs::read_to_string(&path).unwrap();
        let y: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(&text).unwrap_or_else(|e| panic!("{e}\n{text}"));
        let f = |key: &str| {
            y[key]
                .as_f64()
                .unwrap_or_else(|| panic!("{key} is not a number:\n{text}"))
        };
        let mean = |prefix: &str| {
            let v: Vec<f64> = axes
                .iter()
                .filter(|a| a["imu"] == imu && a["axis"].as_str().unwrap().starts_with(prefix))
                .map(|a| a["fit"]["white"]["value"].as_f64().unwrap())
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        assert!(
            (f("gyroscope_noise_density") / mean("gyro") - 1.0).abs() < 1e-6,
            "{text}"
        );
        assert!(
            (f("accelerometer_noise_density") / mean("accel") - 1.0).abs() < 1e-6,
            "{text}"
        );
        assert!(
            (f("gyroscope_noise_density") / gyro_n - 1.0).abs() < 0.05,
            "{text}"
        );
        assert!(
            (f("accelerometer_noise_density") / accel_n - 1.0).abs() < 0.05,
            "{text}"
        );
        assert!(f("gyroscope_random_walk") > 0.0 && f("accelerometer_random_walk") > 0.0);
        assert_eq!(
            y["rostopic"].as_str(),
            Some(format!("/{imu}/data_raw").as_str())
        );
        assert!((f("update_rate") - 100.0).abs() < 1e-6);
    }

    // A capture holding only /imu1/data_raw: `allan` without `--imu` takes it; asking for
    // IMU2 is exit 3, naming the channel.
    let mut plan = CalibrationPlan::new(CalibrationKind::RotatingPlatform);
    plan.platform_rates_rad_s.clear();
    plan.rest_s = 30.0;
    let run = generate(&scenario, &plan, 22).unwrap();
    let only1 = dir.path().join("imu1-only.mcap");
    crate::cli_calibrate::write_only_imu1(&run, &only1);
    let out = allan(&[only1.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["axes"].as_array().unwrap().len(), 6);
    let out = allan(&[only1.to_str().unwrap(), "--imu", "2"]);
    assert_eq!(out.status.code(), Some(3));
    assert!(
        text(&out.stderr).contains("no /imu2/data_raw channel"),
        "{}",
        text(&out.stderr)
    );

    // The text table names every axis; same input, same output.
    let t1 = allan(&[rec.to_str().unwrap(), "--imu", "2"]);
    let t2 = allan(&[rec.to_str().unwrap(), "--imu", "2"]);
    assert!(t1.status.success(), "{}", text(&t1.stderr));
    assert_eq!(t1.stdout, t2.stdout);
    let table = text(&t1.stdout);
    assert!(
        table.contains("imu2") && table.contains("accel_z") && !table.contains("imu1 "),
        "{table}"
    );
}

#[test]
fn allan_refuses_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"\x89MCAP0\r\nbroken").unwrap();
    let out = allan(&[junk.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let missing = dir.path().join("missing.mcap");
    let out = allan(&[missing.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let out = allan(&[junk.to_str().unwrap(), "--points-per-decade", "0"]);
    assert_eq!(out.status.code(), Some(2));
}
