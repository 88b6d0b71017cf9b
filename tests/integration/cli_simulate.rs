//! Process-level tests of `rims-cli simulate`: the recording holds exactly what the simulator
//! produces (read back with `rims-record`), the setup is valid, runs are byte-identical per
//! seed, the truth CSV stays out of the recording, and bad input gets its exit code
//! (2 = usage, 3 = unreadable input, 4 = bad scenario).

use crate::common;

use rims_core::sample::ImuId;
use rims_core::setup::Setup;
use rims_core::time::TimestampNs;
use rims_record::{Record, RecordingReader};
use rims_sim::{Scenario, SimEvent, Simulator};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The `rims-cli` binary of this build.
fn cli() -> PathBuf {
    common::bin("rims-cli")
}

fn run(args: &[&str]) -> Output {
    Command::new(cli())
        .args(args)
        .output()
        .expect("run rims-cli")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

#[test]
fn recording_holds_exactly_the_simulated_events_and_a_valid_setup() {
    let dir = tempfile::tempdir().unwrap();
    let run_path = dir.path().join("run.mcap");
    let truth_path = dir.path().join("truth.csv");
    let out = run(&[
        "simulate",
        "--seed",
        "9",
        "--duration",
        "45",
        "--rate",
        "50",
        "-o",
        path_str(&run_path),
        "--truth",
        path_str(&truth_path),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));

    // The same run in-process.
    let mut scenario = Scenario {
        duration_s: Some(45.0),
        ..Scenario::default()
    };
    scenario.sampling.imu_rate_hz = 50.0;
    let sim = Simulator::new(&scenario, 9).unwrap();
    let expected_setup = sim.setup();
    let mut expected = Vec::new();
    let mut truth_rows = 0;
    for e in sim {
        match e {
            SimEvent::Truth(_) => truth_rows += 1,
            other => expected.push(other),
        }
    }

    let reader = RecordingReader::open(&run_path).unwrap();
    let setup = Setup::from_toml_str(reader.setup_toml().expect("setup metadata")).unwrap();
    assert!(setup.warnings.is_empty(), "{:?}", setup.warnings);
    assert_eq!(setup.setup, expected_setup);
    assert_eq!(setup.setup.course.as_ref().unwrap().control_points.len(), 9);
    let mut got: Vec<SimEvent> = Vec::new();
    for r in reader {
        got.push(match r.unwrap() {
            Record::Imu { imu, sample, .. } => SimEvent::Imu(imu, sample),
            Record::Encoder { sample, .. } => SimEvent::Encoder(sample),
            Record::Platforms { sample, .. } => SimEvent::Platforms(sample),
            Record::ControlPoint { sample, .. } => SimEvent::ControlPoint(sample),
            Record::Other { topic, .. } => panic!("unexpected channel {topic}"),
        });
    }
    got.sort_by_key(|e| e.t());
    let mut expected_sorted = expected.clone();
    expected_sorted.sort_by_key(|e| e.t());
    assert_eq!(got.len(), expected.len());
    assert_eq!(got, expected_sorted);
    let imu1 = got
        .iter()
        .filter(|e| matches!(e, SimEvent::Imu(ImuId::Imu1, _)))
        .count();
    assert_eq!(imu1, 45 * 50);
    // the clock starts at the scenario's epoch (2026-01-01T00:00:00Z)
    assert_eq!(got[0].t(), TimestampNs(1_767_225_600_000_000_000));
    // one control-point mark (CP1, during the initial static period)
    let marks: Vec<_> = got
        .iter()
        .filter_map(|e| match e {
            SimEvent::ControlPoint(m) => Some(m.id),
            _ => None,
        })
        .collect();
    assert_eq!(marks, [1]);

    let truth = std::fs::read_to_string(&truth_path).unwrap();
    let mut lines = truth.lines();
    assert_eq!(
        lines.next(),
        Some("t_ns,x_m,y_m,heading_rad,distance_m,speed_m_s")
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), truth_rows);
    let first: Vec<f64> = rows[0].split(',').map(|v| v.parse().unwrap()).collect();
    assert_eq!(first, [1.767_225_6e18, 1.0, 0.0, 0.0, 0.0, 0.0]);
    let last: Vec<f64> = rows[rows.len() - 1]
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        last[4] > 0.5,
        "the trolley has started moving by 45 s: {last:?}"
    );
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let paths: Vec<PathBuf> = ["a", "b", "c"]
        .iter()
        .map(|n| dir.path().join(format!("{n}.mcap")))
        .collect();
    for (p, seed) in paths.iter().zip(["3", "3", "4"]) {
        let out = run(&[
            "simulate",
            "--seed",
            seed,
            "--duration",
            "20",
            "-o",
            path_str(p),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let bytes: Vec<Vec<u8>> = paths.iter().map(|p| std::fs::read(p).unwrap()).collect();
    assert_eq!(bytes[0], bytes[1]);
    assert_ne!(bytes[0], bytes[2]);
}

#[test]
fn longer_duration_drives_more_laps_and_marks_every_stop() {
    let dir = tempfile::tempdir().unwrap();
    let run_path = dir.path().join("laps.mcap");
    // one lap ends at 40 s + 133.7 s; 320 s is two laps at a low rate to stay quick
    let out = run(&[
        "simulate",
        "--duration",
        "320",
        "--rate",
        "10",
        "-o",
        path_str(&run_path),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let ids: Vec<u32> = RecordingReader::open(&run_path)
        .unwrap()
        .filter_map(|r| match r.unwrap() {
            Record::ControlPoint { sample, .. } => Some(sample.id),
            _ => None,
        })
        .collect();
    let lap: Vec<u32> = (2..=9).collect();
    assert_eq!(ids[0], 1);
    assert_eq!(&ids[1..9], lap.as_slice());
    assert_eq!(&ids[9..17], lap.as_slice());
}

#[test]
fn scenario_files_and_print_scenario() {
    let dir = tempfile::tempdir().unwrap();
    // --print-scenario writes the effective scenario, which parses back to it
    let out = run(&["simulate", "--print-scenario", "--rate", "200", "--ideal"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let printed = Scenario::from_toml_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
    let mut expect = Scenario {
        ideal: true,
        ..Scenario::default()
    };
    expect.sampling.imu_rate_hz = 200.0;
    assert_eq!(printed, expect);
    // a shipped scenario runs
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/waypoints.toml");
    let run_path = dir.path().join("wp.mcap");
    let out = run(&[
        "simulate",
        "--scenario",
        scenario,
        "--rate",
        "10",
        "-o",
        path_str(&run_path),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let reader = RecordingReader::open(&run_path).unwrap();
    let setup = Setup::from_toml_str(reader.setup_toml().unwrap()).unwrap();
    assert_eq!(setup.setup.course.unwrap().control_points.len(), 6);
}

#[test]
fn bad_input_gets_a_clear_message_and_exit_code() {
    let dir = tempfile::tempdir().unwrap();
    let out_path = dir.path().join("x.mcap");
    let o = path_str(&out_path);

    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[platforms]\nf_rot_hz = 1.0\nspin_up_s = 3.0\n").unwrap();
    let out = run(&["simulate", "--scenario", path_str(&bad), "-o", o]);
    assert_eq!(out.status.code(), Some(4), "{}", stderr(&out));
    assert!(stderr(&out).contains("spin_up_s"), "{}", stderr(&out));
    assert!(stderr(&out).contains("line 3"), "{}", stderr(&out));

    let invalid = dir.path().join("invalid.toml");
    std::fs::write(&invalid, "[course]\ncorner_radius_m = 5.0\n").unwrap();
    let out = run(&["simulate", "--scenario", path_str(&invalid), "-o", o]);
    assert_eq!(out.status.code(), Some(4), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("course.corner_radius_m"),
        "{}",
        stderr(&out)
    );

    let missing = dir.path().join("missing.toml");
    let out = run(&["simulate", "--scenario", path_str(&missing), "-o", o]);
    assert_eq!(out.status.code(), Some(3), "{}", stderr(&out));
    assert!(stderr(&out).contains("missing.toml"), "{}", stderr(&out));

    for args in [
        ["--rate", "0"],
        ["--rate", "nan"],
        ["--duration", "-5"],
        ["--duration", "inf"],
    ] {
        let mut all = vec!["simulate", "-o", o];
        all.extend_from_slice(&args);
        let out = run(&all);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(stderr(&out).contains(args[0]), "{}", stderr(&out));
    }
    let out = run(&["simulate"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(!out_path.exists());

    let out = run(&[
        "simulate",
        "--duration",
        "1",
        "-o",
        path_str(&dir.path().join("no/such/dir/run.mcap")),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("no/such/dir"), "{}", stderr(&out));

    // a failure leaves neither the recording nor a partial file behind
    let good = dir.path().join("good.mcap");
    let out = run(&[
        "simulate",
        "--duration",
        "1",
        "-o",
        path_str(&good),
        "--truth",
        path_str(&dir.path().join("missing/truth.csv")),
    ]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("truth"), "{}", stderr(&out));
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("good"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// The default scenario's sensors with the slow dynamics (bias random walk, warm-up drift,
/// scale random walk, rotation-correlated z scale) and the Earth rate off: what is left is
/// the static error model to recover, white noise and quantisation (as in cli_calibrate.rs).
const STATIC_ERRORS_TOML: &str = "\
[earth]
enabled = false
[errors.gyro]
bias_random_walk_deg_s_sqrt_s = 0.0
warmup_bias_deg_s = 0.0
scale_random_walk_sqrt_s = 0.0
rotation_scale_z = 0.0
[errors.accel]
bias_random_walk_ug_sqrt_s = 0.0
warmup_bias_mg = 0.0
scale_random_walk_sqrt_s = 0.0
";

fn json_vec(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|x| match x.as_array() {
            Some(row) => row.iter().map(|y| y.as_f64().unwrap()).collect(),
            None => vec![x.as_f64().unwrap()],
        })
        .collect()
}

#[test]
fn six_position_scenario_calibrates_back_to_its_truth() {
    use rims_sim::calibration::{generate, CalibrationKind, CalibrationPlan};
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("static.toml");
    std::fs::write(&base, STATIC_ERRORS_TOML).unwrap();
    let rec = dir.path().join("x.mcap");
    let truth = dir.path().join("truth.toml");
    let out = run(&[
        "simulate",
        "--scenario",
        "six-position",
        "--base",
        path_str(&base),
        "--seed",
        "11",
        "-o",
        path_str(&rec),
        "--truth",
        path_str(&truth),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("six-position"), "{}", stderr(&out));

    // The same generator in-process: the truth to recover.
    let scenario = Scenario::from_toml_str(STATIC_ERRORS_TOML).unwrap();
    let cal = generate(
        &scenario,
        &CalibrationPlan::new(CalibrationKind::SixPosition),
        11,
    )
    .unwrap();
    // The recording holds the generator's IMU samples and its setup.
    let reader = RecordingReader::open(&rec).unwrap();
    let setup_toml = reader.setup_toml().unwrap().to_string();
    assert_eq!(Setup::from_toml_str(&setup_toml).unwrap().setup, cal.setup);
    let imu_msgs = cal
        .events
        .iter()
        .filter(|e| matches!(e, SimEvent::Imu(..)))
        .count();
    let read = reader
        .filter(|r| matches!(r, Ok(Record::Imu { .. })))
        .count();
    assert_eq!(read, imu_msgs);

    // --truth: the true models as [imu1]/[imu2] tables of the setup's format.
    let truth_text = std::fs::read_to_string(&truth).unwrap();
    let head = &setup_toml[..setup_toml.find("[imu1]").unwrap()];
    let merged = Setup::from_toml_str(&format!("{head}\n{truth_text}"))
        .unwrap_or_else(|e| panic!("{e}\n{truth_text}"))
        .setup;
    for i in 0..2 {
        let (gyro, accel) = &cal.true_models[i];
        let m = merged.imu(i);
        assert!((m.accel_model().unwrap().matrix - accel.matrix).abs().max() < 1e-15);
        assert!((m.gyro_model().unwrap().bias - gyro.bias).abs().max() < 1e-15);
    }

    // calibrate recovers the accel model: bias within 3σ, matrix within 1e-4.
    for imu in [1usize, 2] {
        let model = dir.path().join(format!("imu{imu}.toml"));
        let out = run(&[
            "calibrate",
            path_str(&rec),
            "--imu",
            &imu.to_string(),
            "-o",
            path_str(&model),
            "--json",
            "--gravity",
            &scenario.gravity_m_s2.to_string(),
        ]);
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(model.exists());
        let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rep = &doc["imus"][0];
        assert_eq!(rep["imu"], format!("imu{imu}"), "{doc}");
        let accel = &cal.true_models[imu - 1].1;
        let a = &rep["accel"];
        let (bias, std) = (json_vec(&a["bias_m_s2"]), json_vec(&a["bias_std_m_s2"]));
        for k in 0..3 {
            let e = bias[k] - accel.bias[k];
            assert!(
                std[k] > 0.0 && e.abs() < 3.0 * std[k],
                "imu{imu} bias[{k}] off by {e:e}, σ {:e}",
                std[k]
            );
        }
        let matrix = json_vec(&a["matrix"]);
        for (k, v) in matrix.iter().enumerate() {
            let e = v - accel.matrix[(k / 3, k % 3)];
            assert!(
                e.abs() < 1e-4,
                "imu{imu} accel matrix[{}][{}] off by {e:e}",
                k / 3,
                k % 3
            );
        }
    }
}

#[test]
fn rotating_platform_scenario_and_calibration_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rot.mcap");
    let out = run(&[
        "simulate",
        "--scenario",
        "rotating-platform",
        "--rate",
        "50",
        "-o",
        path_str(&rec),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let reader = RecordingReader::open(&rec).unwrap();
    let platforms = reader
        .filter(|r| matches!(r, Ok(Record::Platforms { .. })))
        .count();
    assert!(platforms > 0);

    let o = path_str(&rec);
    let out = run(&[
        "simulate",
        "--scenario",
        "six-position",
        "--duration",
        "10",
        "-o",
        o,
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--duration"), "{}", stderr(&out));
    let out = run(&["simulate", "--base", "x.toml", "-o", o]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(stderr(&out).contains("--base"), "{}", stderr(&out));
}

/// A scale residual of 1 can cancel a diagonal of the calibrated matrix (truth ± residual):
/// refused as a setup error that names the key, whatever the seed, never a panic.
#[test]
fn singular_calibrated_matrix_is_a_setup_error() {
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("residual.toml");
    std::fs::write(&scenario, "[errors.gyro]\nresidual_scale = 1.0\n").unwrap();
    let out_path = dir.path().join("x.mcap");
    for seed in ["1", "2"] {
        let out = run(&[
            "simulate",
            "--scenario",
            path_str(&scenario),
            "--seed",
            seed,
            "--duration",
            "1",
            "-o",
            path_str(&out_path),
        ]);
        assert_eq!(out.status.code(), Some(4), "{}", stderr(&out));
        assert!(
            stderr(&out).contains("errors.gyro.residual_scale"),
            "{}",
            stderr(&out)
        );
        assert!(
            stderr(&out).contains("must be below 0.1"),
            "{}",
            stderr(&out)
        );
        assert!(!out_path.exists());
    }
}
