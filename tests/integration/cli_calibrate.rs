//! Process-level tests of `rims-cli calibrate` on simulated calibration recordings
//! (`rims_sim::calibration`): the simulator's true error model must come back within the
//! estimator's noise (bias within 3σ of the reported uncertainty, scale and misalignment
//! within 1e-4), and bad recordings must be refused with a clear reason and exit code 5.

use crate::common;

use common::{run_cli, text};
use rims_core::setup::ErrorModel;
use rims_record::{RecordingWriter, WriterOptions};
use rims_sim::calibration::{generate, CalibrationKind, CalibrationPlan, CalibrationRun};
use rims_sim::SimEvent;
use std::path::Path;
use std::process::Output;

fn calibrate(args: &[&str]) -> Output {
    run_cli(&[&["calibrate"], args].concat())
}

fn write(run: &CalibrationRun, path: &Path) {
    let mut w =
        RecordingWriter::create(path, &run.setup.to_toml_string(), WriterOptions::default())
            .unwrap();
    for e in &run.events {
        match e {
            SimEvent::Imu(id, s) => w.write_imu(*id, s, s.t).unwrap(),
            SimEvent::Platforms(p) => w.write_platforms(p, p.t).unwrap(),
            _ => {}
        }
    }
    w.finish().unwrap();
}

/// An MCAP holding only `/imu1/data_raw` (no setup, no other channel), the usual static or
/// calibration capture of one sensor; with no IMU1 samples in `run`, a file with no channel.
pub(crate) fn write_only_imu1(run: &CalibrationRun, path: &Path) {
    use rims_record::schema::{IMU_SCHEMA, IMU_SCHEMA_NAME, MESSAGE_ENCODING, SCHEMA_ENCODING};
    let mut raw = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let mut channel = None;
    let mut buf = Vec::new();
    for (seq, e) in run.events.iter().enumerate() {
        if let SimEvent::Imu(id @ rims_core::sample::ImuId::Imu1, s) = e {
            let cid = *channel.get_or_insert_with(|| {
                let sid = raw
                    .add_schema(IMU_SCHEMA_NAME, SCHEMA_ENCODING, IMU_SCHEMA.as_bytes())
                    .unwrap();
                raw.add_channel(
                    sid,
                    rims_record::schema::TOPIC_IMU1,
                    MESSAGE_ENCODING,
                    &Default::default(),
                )
                .unwrap()
            });
            buf.clear();
            rims_record::msg::encode_imu(&mut buf, *id, s);
            raw.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: cid,
                    sequence: seq as u32,
                    log_time: s.t.0,
                    publish_time: s.t.0,
                },
                &buf,
            )
            .unwrap();
        }
    }
    raw.finish().unwrap();
}

fn arr3(v: &serde_json::Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [0, 1, 2].map(|i| a[i].as_f64().unwrap())
}

fn mat3(v: &serde_json::Value) -> [[f64; 3]; 3] {
    let a = v.as_array().unwrap();
    [0, 1, 2].map(|i| arr3(&a[i]))
}

fn check_bias(name: &str, est: [f64; 3], std: [f64; 3], truth: &ErrorModel) {
    for i in 0..3 {
        let e = est[i] - truth.bias[i];
        eprintln!("{name} bias[{i}]: error {e:+.3e} (σ {:.3e})", std[i]);
        assert!(
            std[i] > 0.0 && e.abs() < 3.0 * std[i],
            "{name} bias[{i}] off by {e:e}, σ {:e}",
            std[i]
        );
    }
}

fn check_matrix(name: &str, est: [[f64; 3]; 3], truth: &ErrorModel, tol: f64) -> f64 {
    let mut worst = 0.0f64;
    for (i, row) in est.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let e = v - truth.matrix[(i, j)];
            worst = worst.max(e.abs());
            assert!(e.abs() < tol, "{name}[{i}][{j}] off by {e:e}");
        }
    }
    eprintln!("{name}: worst element error {worst:.2e}");
    worst
}

#[test]
fn six_position_recovers_the_simulated_model() {
    let scenario = common::static_errors_scenario();
    let run = generate(
        &scenario,
        &CalibrationPlan::new(CalibrationKind::SixPosition),
        11,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("six.mcap");
    write(&run, &rec);
    for imu in [1usize, 2] {
        let toml_path = dir.path().join(format!("imu{imu}.toml"));
        let out = calibrate(&[
            rec.to_str().unwrap(),
            "--imu",
            &imu.to_string(),
            "-o",
            toml_path.to_str().unwrap(),
            "--json",
            "--gravity",
            &scenario.gravity_m_s2.to_string(),
        ]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rep = &doc["imus"][0];
        let (gyro, accel) = &run.true_models[imu - 1];
        let a = &rep["accel"];
        assert_eq!(a["method"], "six-position");
        check_bias(
            "accel",
            arr3(&a["bias_m_s2"]),
            arr3(&a["bias_std_m_s2"]),
            accel,
        );
        check_matrix("accel matrix", mat3(&a["matrix"]), accel, 1e-4);
        let gb = &rep["gyro_bias"];
        check_bias(
            "gyro",
            arr3(&gb["bias_rad_s"]),
            arr3(&gb["std_rad_s"]),
            gyro,
        );
        // Three whole turns about the vertical (x, y, z up) give the full gyro matrix.
        let used = rep["rotations"]["rotations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| r["rejected"].is_null())
            .count();
        assert_eq!(used, 3, "{}", rep["rotations"]);
        check_matrix("gyro matrix", mat3(&rep["gyro_matrix"]), gyro, 1e-4);
        // The written table is the setup's format and parses as part of a setup.
        let written = std::fs::read_to_string(&toml_path).unwrap();
        assert!(written.contains(&format!("[imu{imu}]")), "{written}");
        for key in [
            "accel_bias_m_s2",
            "accel_matrix",
            "gyro_bias_rad_s",
            "gyro_matrix",
        ] {
            assert!(written.contains(key), "{key} missing:\n{written}");
        }
        let mut setup = run.setup.clone();
        let other = if imu == 1 { "[imu2]" } else { "[imu1]" };
        let full = setup.to_toml_string();
        let keep: String = full[full.find(other).unwrap()..]
            .split("\n[")
            .next()
            .unwrap()
            .to_string();
        let head: String = full[..full.find("[imu1]").unwrap()].to_string();
        let merged = format!("{head}\n{keep}\n{written}");
        let parsed = rims_core::setup::Setup::from_toml_str(&merged)
            .unwrap_or_else(|e| panic!("{e}\n{merged}"))
            .setup;
        setup = parsed;
        let m = setup.imu(imu - 1).accel_model().unwrap();
        assert!((m.matrix - accel.matrix).abs().max() < 1e-4);
    }
}

#[test]
fn rotating_platform_gives_the_z_gyro_scale() {
    let scenario = common::static_errors_scenario();
    let run = generate(
        &scenario,
        &CalibrationPlan::new(CalibrationKind::RotatingPlatform),
        12,
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("platform.mcap");
    write(&run, &rec);
    for imu in [1usize, 2] {
        let out = calibrate(&[rec.to_str().unwrap(), "--imu", &imu.to_string(), "--json"]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let rep = &doc["imus"][0];
        // One orientation only: no accelerometer fit, said so.
        assert!(rep["accel"].is_null());
        assert!(
            rep["accel_note"].as_str().unwrap().contains("orientation"),
            "{}",
            rep["accel_note"]
        );
        let p = &rep["platform"];
        assert_eq!(p["platform"].as_u64().unwrap() as usize, imu - 1);
        let (gyro, _) = &run.true_models[imu - 1];
        let col = arr3(&p["z_column"]);
        let std = arr3(&p["z_column_std"]);
        for i in 0..3 {
            let e = col[i] - gyro.matrix[(i, 2)];
            eprintln!("imu{imu} z column[{i}]: error {e:+.2e} (σ {:.2e})", std[i]);
            assert!(e.abs() < 1e-4, "z column[{i}] off by {e:e}");
            assert!(
                e.abs() < 4.0 * std[i],
                "z column[{i}] off by {e:e}, σ {:e}",
                std[i]
            );
        }
        check_bias(
            "platform gyro",
            arr3(&p["bias_rad_s"]),
            arr3(&p["bias_std_rad_s"]),
            gyro,
        );
        let est = rep["gyro_matrix_estimated"].as_array().unwrap();
        assert_eq!(est[2][2], true);
        assert_eq!(est[0][0], false);
    }
}

#[test]
fn refuses_recordings_that_cannot_calibrate() {
    let dir = tempfile::tempdir().unwrap();
    // Too few orientations: the platform recording without its platform channel is one
    // static orientation; the refusal names the reason and exits with 5.
    let scenario = common::static_errors_scenario();
    let mut run = generate(
        &scenario,
        &CalibrationPlan::new(CalibrationKind::RotatingPlatform),
        13,
    )
    .unwrap();
    run.events.retain(|e| matches!(e, SimEvent::Imu(..)));
    let rec = dir.path().join("one-pose.mcap");
    write(&run, &rec);
    let out = calibrate(&[rec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(5), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(
        err.contains("distinct static orientation") && err.contains("at least 6"),
        "{err}"
    );

    // Only IMU1 (the usual single-sensor capture): calibrated without `--imu`; asking for
    // IMU2 names the missing channel (exit 3); a recording without any IMU is exit 3 too.
    let six = generate(
        &scenario,
        &CalibrationPlan::new(CalibrationKind::SixPosition),
        14,
    )
    .unwrap();
    let mut only1 = six.clone();
    only1
        .events
        .retain(|e| matches!(e, SimEvent::Imu(id, _) if *id == rims_core::sample::ImuId::Imu1));
    let rec1 = dir.path().join("imu1-only.mcap");
    write_only_imu1(&only1, &rec1);
    let html = dir.path().join("cal.html");
    let out = calibrate(&[
        rec1.to_str().unwrap(),
        "--json",
        "--report",
        html.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let imus = doc["imus"].as_array().unwrap();
    assert_eq!(imus.len(), 1);
    assert_eq!(imus[0]["imu"], "imu1");
    // Every parameter with a positive σ.
    let params = imus[0]["parameters"].as_array().unwrap();
    assert_eq!(params.len(), 24);
    assert!(params.iter().all(|p| p["std"].as_f64().unwrap() > 0.0));
    // The report: self-contained, with the four figures.
    let page = std::fs::read_to_string(&html).unwrap();
    assert!(page.starts_with("<!DOCTYPE html>") && !page.contains("<script src"));
    for id in ["imu1-static", "imu1-accel", "imu1-turns"] {
        assert!(
            page.contains(&format!("id=\"{id}\"")),
            "figure {id} missing"
        );
    }
    assert!(page.matches("<svg").count() >= 3);
    let out = calibrate(&[rec1.to_str().unwrap(), "--imu", "2"]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("no /imu2/data_raw channel"));
    let mut none = six.clone();
    none.events.clear();
    let rec0 = dir.path().join("no-imu.mcap");
    write_only_imu1(&none, &rec0);
    let out = calibrate(&[rec0.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("no IMU channel"),
        "{}",
        text(&out.stderr)
    );

    // Not a recording: exit 3.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let out = calibrate(&[junk.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));

    // Bad arguments: exit 2.
    let out = calibrate(&[rec.to_str().unwrap(), "--imu", "3"]);
    assert_eq!(out.status.code(), Some(2));
    let out = calibrate(&[rec.to_str().unwrap(), "--gravity", "3.7"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("gravity"));
}
