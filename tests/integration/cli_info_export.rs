//! Process-level tests of `rims-cli info` and `rims-cli export`: recordings built with the
//! `rims-record` writer, every output format, and each bad input with its exit code
//! (3 = bad recording, 4 = bad setup, 2 = usage).

use crate::common;

use common::{run_cli as run, text};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;
use rims_record::schema::*;
use rims_record::{msg, RecordingWriter, WriterOptions};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The example rig (`rims_core::setup::EXAMPLE_SETUP_TOML`) with a two-point course.
fn setup() -> String {
    format!(
        "{}[course]\ninitial_heading_deg = 90.0\n\
         control_points = [ {{ id = 1, x = 1.0, y = 0.0 }}, {{ id = 2, x = 11.0, y = 0.0 }} ]\n",
        rims_core::setup::EXAMPLE_SETUP_TOML
    )
}

const T0: u64 = 1_765_000_000_000_000_000;
const PERIOD_NS: u64 = 10_000_000;

fn imu_sample(i: u64, which: ImuId) -> ImuSample {
    let x = i as f64;
    ImuSample {
        t: TimestampNs(T0 + i * PERIOD_NS + which.index() as u64 * 2_000_000),
        gyro_body_rad_s: [
            0.001 * x,
            -0.1 / (x + 1.0),
            5.5 - which.index() as f64 * 11.0,
        ]
        .into(),
        accel_body_m_s2: [0.01 * x.sin(), 1.0 / 3.0, 9.80665].into(),
    }
}

/// 20 s at 100 Hz: both IMUs, platforms, encoder at 10 Hz, two control points, a few
/// `/nav/pose` messages. IMU2 misses ticks 500..510 (one gap, 10 dropped).
fn write_recording(path: &Path, setup: &str, options: WriterOptions) {
    let mut w = RecordingWriter::create(path, setup, options).unwrap();
    let mut buf = Vec::new();
    for i in 0..2000u64 {
        let t = TimestampNs(T0 + i * PERIOD_NS);
        let lt = t.offset_ns(300_000);
        w.write_imu(ImuId::Imu1, &imu_sample(i, ImuId::Imu1), lt)
            .unwrap();
        if !(500..510).contains(&i) {
            w.write_imu(ImuId::Imu2, &imu_sample(i, ImuId::Imu2), lt)
                .unwrap();
        }
        w.write_platforms(
            &PlatformSample {
                t,
                commanded_rate_rad_s: [5.5, -5.5],
                steps: [i as i64 * 28, -(i as i64) * 28],
            },
            lt,
        )
        .unwrap();
        if i % 10 == 0 {
            w.write_encoder(
                &EncoderSample {
                    t,
                    count: i as i64 * 3,
                },
                lt,
            )
            .unwrap();
        }
        if i == 400 || i == 1600 {
            w.write_control_point(
                &ControlPointMark {
                    t,
                    id: if i == 400 { 1 } else { 2 },
                },
                lt,
            )
            .unwrap();
        }
        if i % 500 == 0 {
            msg::encode_pose_stamped(
                &mut buf,
                t,
                NAV_FRAME_ID,
                &msg::Pose::planar(i as f64 * 0.01, -1.0, 0.25),
            );
            w.write_message(
                TOPIC_NAV_POSE,
                POSE_STAMPED_SCHEMA_NAME,
                POSE_STAMPED_SCHEMA,
                &buf,
                lt,
            )
            .unwrap();
        }
    }
    w.finish().unwrap();
}

fn recording(dir: &Path) -> PathBuf {
    let p = dir.join("run.mcap");
    write_recording(&p, &setup(), WriterOptions::default());
    p
}

#[test]
fn info_text_and_json() {
    let dir = tempfile::tempdir().unwrap();
    let p = recording(dir.path());
    let out = run(&["info", p.to_str().unwrap()]);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{}{}", stdout, text(&out.stderr));
    for needle in [
        "/imu1/data_raw",
        "sensor_msgs/msg/Imu",
        "rims_msgs/msg/PlatformState",
        "/nav/pose",
        "finished",
        "6366.2 counts/m",
        "3200 steps per revolution",
        "2 control points",
        "2025-12-06T05:",
    ] {
        assert!(stdout.contains(needle), "missing {needle:?} in\n{stdout}");
    }

    let out = run(&["info", p.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["finished"], true);
    assert_eq!(v["messages"], 2000 + 1990 + 2000 + 200 + 2 + 4);
    let ch = |topic: &str| {
        v["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .unwrap_or_else(|| panic!("{topic}"))
            .clone()
    };
    let imu1 = ch(TOPIC_IMU1);
    assert_eq!(imu1["messages"], 2000);
    assert_eq!(imu1["gaps"], 0);
    assert_eq!(imu1["dropped"], 0);
    assert!((imu1["rate_hz"].as_f64().unwrap() - 100.0).abs() < 1e-9);
    assert!((imu1["nominal_period_s"].as_f64().unwrap() - 0.01).abs() < 1e-12);
    let imu2 = ch(TOPIC_IMU2);
    assert_eq!(imu2["messages"], 1990);
    assert_eq!(imu2["gaps"], 1);
    assert_eq!(imu2["dropped"], 10);
    assert!((imu2["max_gap_s"].as_f64().unwrap() - 0.11).abs() < 1e-9);
    assert_eq!(ch(TOPIC_ENCODER)["messages"], 200);
    assert_eq!(ch(TOPIC_ENCODER)["dropped"], 0);
    assert_eq!(ch(TOPIC_CONTROL_POINT)["messages"], 2);
    assert!(ch(TOPIC_CONTROL_POINT)["gaps"].is_null());
    assert!((v["duration_s"].as_f64().unwrap() - 19.992).abs() < 1e-9);
    assert_eq!(v["setup"]["steps_per_revolution"], 3200);
    assert_eq!(v["setup"]["control_points"], 2);
    assert!(v["warnings"].as_array().unwrap().is_empty());
}

#[test]
fn info_reads_a_cut_off_recording_and_warns() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("full.mcap");
    write_recording(
        &p,
        &setup(),
        WriterOptions {
            flush_interval: Duration::from_millis(500),
            flush_on_wall_clock: false,
            ..WriterOptions::default()
        },
    );
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(&["info", cut.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stderr = text(&out.stderr);
    assert!(stderr.contains("cut off"), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["finished"], false);
    let n = v["messages"].as_u64().unwrap();
    assert!(n > 1000 && n < 6000, "{n}");
    let text_out = run(&["info", cut.to_str().unwrap()]);
    assert!(text(&text_out.stdout).contains("NOT finished"));
}

#[test]
fn export_csv_json_jsonl_round_trip_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let p = recording(dir.path());
    let ps = p.to_str().unwrap();

    // CSV to stdout: header, then exact values.
    let out = run(&["export", ps, "--topic", TOPIC_IMU2]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let csv = text(&out.stdout);
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "stamp_ns,log_time_ns,frame_id,gyro_x_rad_s,gyro_y_rad_s,gyro_z_rad_s,\
         accel_x_m_s2,accel_y_m_s2,accel_z_m_s2"
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 1990);
    let indices: Vec<u64> = (0..2000).filter(|i| !(500..510).contains(i)).collect();
    for (row, &i) in rows.iter().zip(&indices) {
        let s = imu_sample(i, ImuId::Imu2);
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f[0].parse::<u64>().unwrap(), s.t.0);
        assert_eq!(f[1].parse::<u64>().unwrap(), T0 + i * PERIOD_NS + 300_000);
        assert_eq!(f[2], "imu2");
        let vals: Vec<f64> = f[3..].iter().map(|x| x.parse().unwrap()).collect();
        assert_eq!(vals[..3], s.gyro_body_rad_s.as_slice()[..]);
        assert_eq!(vals[3..], s.accel_body_m_s2.as_slice()[..]);
    }

    // JSON array to a file.
    let out_path = dir.path().join("platforms.json");
    let out = run(&[
        "export",
        ps,
        "-t",
        TOPIC_PLATFORMS,
        "-o",
        out_path.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(out.stdout.is_empty());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 2000);
    assert_eq!(arr[7]["steps_1"], 7 * 28);
    assert_eq!(arr[7]["steps_2"], -7 * 28);
    assert_eq!(arr[7]["commanded_rate_2_rad_s"], -5.5);
    assert_eq!(arr[7]["stamp_ns"], T0 + 7 * PERIOD_NS);

    // JSON Lines of the control points and the extra /nav/pose channel.
    let out = run(&["export", ps, "-t", TOPIC_CONTROL_POINT, "-f", "jsonl"]);
    let cps: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(cps.len(), 2);
    assert_eq!(cps[1]["id"], 2);
    assert_eq!(cps[1]["stamp_ns"], T0 + 1600 * PERIOD_NS);
    let out = run(&["export", ps, "-t", TOPIC_NAV_POSE, "-f", "jsonl"]);
    let poses: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(poses.len(), 4);
    assert_eq!(poses[2]["x_m"], 10.0);
    assert_eq!(poses[2]["frame_id"], NAV_FRAME_ID);
    assert!((poses[2]["heading_rad"].as_f64().unwrap() - 0.25).abs() < 1e-12);

    // Encoder CSV.
    let out = run(&["export", ps, "-t", TOPIC_ENCODER]);
    let enc = text(&out.stdout);
    assert_eq!(enc.lines().count(), 201);
    assert_eq!(
        enc.lines().nth(4).unwrap(),
        format!(
            "{},{},90",
            T0 + 30 * PERIOD_NS,
            T0 + 30 * PERIOD_NS + 300_000
        )
    );
}

#[test]
fn bad_inputs_get_clear_messages_and_exit_codes() {
    let dir = tempfile::tempdir().unwrap();
    let good = recording(dir.path());

    // Not MCAP: 3.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, "not a recording at all").unwrap();
    for cmd in [
        vec!["info", junk.to_str().unwrap()],
        vec!["export", junk.to_str().unwrap(), "-t", TOPIC_IMU1],
    ] {
        let out = run(&cmd);
        assert_eq!(out.status.code(), Some(3), "{cmd:?}");
        let e = text(&out.stderr);
        assert!(e.contains("not an MCAP recording"), "{e}");
        assert!(!e.contains("panicked"), "{e}");
    }
    // Missing file: 3.
    let out = run(&["info", dir.path().join("nope.mcap").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    assert!(text(&out.stderr).contains("nope.mcap"));

    // Unknown topic: 3, names the channels present.
    let out = run(&["export", good.to_str().unwrap(), "-t", "/imu3/data_raw"]);
    assert_eq!(out.status.code(), Some(3));
    let e = text(&out.stderr);
    assert!(
        e.contains("/imu3/data_raw") && e.contains("/imu1/data_raw"),
        "{e}"
    );

    // Bad setup: 4, names the key.
    let bad = dir.path().join("bad_setup.mcap");
    write_recording(
        &bad,
        &setup().replace("encoder_counts_per_metre = 6366.2", ""),
        WriterOptions::default(),
    );
    let out = run(&["info", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(4), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("encoder_counts_per_metre"));
    // ... but its data still exports.
    let out = run(&["export", bad.to_str().unwrap(), "-t", TOPIC_IMU1]);
    assert!(out.status.success());

    // Wrong schema on a standard topic: 3.
    let wrong = dir.path().join("wrong.mcap");
    let mut raw = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let sid = raw
        .add_schema(IMU_SCHEMA_NAME, SCHEMA_ENCODING, IMU_SCHEMA.as_bytes())
        .unwrap();
    raw.add_channel(sid, TOPIC_PLATFORMS, MESSAGE_ENCODING, &Default::default())
        .unwrap();
    raw.finish().unwrap();
    std::fs::write(&wrong, raw.into_inner().into_inner()).unwrap();
    let out = run(&["info", wrong.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    let e = text(&out.stderr);
    assert!(
        e.contains("wrong schema") && e.contains("/platforms"),
        "{e}"
    );

    // Missing required channel: 3 (the report is still printed).
    let partial = dir.path().join("partial.mcap");
    let mut raw = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let sid = raw
        .add_schema(IMU_SCHEMA_NAME, SCHEMA_ENCODING, IMU_SCHEMA.as_bytes())
        .unwrap();
    raw.add_channel(sid, TOPIC_IMU1, MESSAGE_ENCODING, &Default::default())
        .unwrap();
    raw.finish().unwrap();
    std::fs::write(&partial, raw.into_inner().into_inner()).unwrap();
    let out = run(&["info", partial.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    assert!(text(&out.stderr).contains("missing required channel /imu2/data_raw"));
    assert!(text(&out.stdout).contains("MISSING"));

    // Usage errors: 2.
    let out = run(&["export", good.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let out = run(&["export", good.to_str().unwrap(), "-t", "/x", "-f", "xml"]);
    assert_eq!(out.status.code(), Some(2));
}
