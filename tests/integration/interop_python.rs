//! Interoperability with the reference Python implementation (`mcap` + `mcap-ros2-support`),
//! both ways:
//! - a recording written by RIMS decodes with `mcap_ros2`'s decoder to exactly the values
//!   written, on every channel (`scripts/interop/decode_rims.py`);
//! - a recording written with `mcap_ros2.writer` (`scripts/interop/write_ros2.py`, its own copy
//!   of the message definitions) is read by `rims-cli info` / `rims-cli export` and by
//!   `RecordingReader` to exactly the values written.
//!
//! The interpreter is `common::python()`: `$RIMS_PYTHON`, or the venv of
//! `scripts/requirements-test.txt` that it bootstraps into `target/py-venv`; these tests FAIL
//! if it cannot, and are skipped (counted, with a note) only under `RIMS_SKIP_PYTHON=1`.

use crate::common;

use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;
use rims_record::schema::*;
use rims_record::{msg, Record, RecordingReader, RecordingWriter, WriterOptions};
use serde_json::Value;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const SETUP: &str = rims_core::setup::EXAMPLE_SETUP_TOML;

const T0: u64 = 1_765_000_000_000_000_000;

fn python() -> Option<String> {
    common::python()
}

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scripts/interop")
        .join(name)
}

/// The `rims-cli` binary of this build.
fn cli() -> PathBuf {
    common::bin("rims-cli")
}

fn checked(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed ({:?}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

/// A Python float printed with repr(), parsed exactly.
fn pf(v: &Value) -> f64 {
    v.as_str()
        .unwrap_or_else(|| panic!("float as string, got {v}"))
        .parse()
        .unwrap()
}

fn vec3(v: &Value) -> [f64; 3] {
    [pf(&v["x"]), pf(&v["y"]), pf(&v["z"])]
}

fn stamp_ns(h: &Value) -> u64 {
    h["stamp"]["sec"].as_u64().unwrap() * 1_000_000_000 + h["stamp"]["nanosec"].as_u64().unwrap()
}

fn imu_sample(i: u64, k: ImuId) -> ImuSample {
    let x = i as f64;
    let sign = if k == ImuId::Imu1 { 1.0 } else { -1.0 };
    ImuSample {
        t: TimestampNs(T0 + i * 10_000_000 + k.index() as u64 * 1_700_000),
        gyro_body_rad_s: [1e-3 * x.sin(), -7e-4 * x, sign * std::f64::consts::TAU].into(),
        accel_body_m_s2: [0.3 * x.cos(), -1.0 / 3.0, 9.80665 + 1e-7 * x].into(),
    }
}

#[test]
fn rims_recording_decodes_with_mcap_ros2_to_the_same_values() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rims.mcap");
    let mut w = RecordingWriter::create(&path, SETUP, WriterOptions::default()).unwrap();
    let n = 300u64;
    let mut buf = Vec::new();
    for i in 0..n {
        let t = TimestampNs(T0 + i * 10_000_000);
        let lt = t.offset_ns(250_000 + i as i64);
        for k in [ImuId::Imu1, ImuId::Imu2] {
            w.write_imu(k, &imu_sample(i, k), lt).unwrap();
        }
        w.write_platforms(
            &PlatformSample {
                t,
                commanded_rate_rad_s: [0.5 * std::f64::consts::TAU, -0.5 * std::f64::consts::TAU],
                steps: [16 * i as i64, -16 * i as i64 - 1],
            },
            lt,
        )
        .unwrap();
        if i % 5 == 0 {
            w.write_encoder(
                &EncoderSample {
                    t,
                    count: i as i64 * 13 - 40,
                },
                lt,
            )
            .unwrap();
        }
        if i % 100 == 99 {
            w.write_control_point(
                &ControlPointMark {
                    t,
                    id: (i / 100) as u32 + 1,
                },
                lt,
            )
            .unwrap();
        }
        if i % 50 == 0 {
            let pose = msg::Pose::planar(0.01 * i as f64, -0.5, -0.1 * i as f64);
            msg::encode_pose_stamped(&mut buf, t, NAV_FRAME_ID, &pose);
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

    let out = Command::new(&py)
        .arg(script("decode_rims.py"))
        .arg(&path)
        .output()
        .unwrap();
    let text = checked(out, "decode_rims.py");
    let mut lines = text.lines();
    let head: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    assert_eq!(head["profile"], "ros2");
    assert_eq!(head["metadata"]["rims.setup"]["setup.toml"], SETUP);
    for (topic, schema) in [
        (TOPIC_IMU1, IMU_SCHEMA_NAME),
        (TOPIC_IMU2, IMU_SCHEMA_NAME),
        (TOPIC_ENCODER, ENCODER_SCHEMA_NAME),
        (TOPIC_PLATFORMS, PLATFORMS_SCHEMA_NAME),
        (TOPIC_CONTROL_POINT, CONTROL_POINT_SCHEMA_NAME),
        (TOPIC_NAV_POSE, POSE_STAMPED_SCHEMA_NAME),
    ] {
        let c = &head["channels"][topic];
        assert_eq!(c["schema"], schema, "{topic}");
        assert_eq!(c["schema_encoding"], "ros2msg", "{topic}");
        assert_eq!(c["message_encoding"], "cdr", "{topic}");
    }

    let mut counts: HashMap<String, u64> = HashMap::new();
    for line in lines {
        let v: Value = serde_json::from_str(line).unwrap();
        let topic = v["topic"].as_str().unwrap().to_string();
        let seq = v["sequence"].as_u64().unwrap();
        *counts.entry(topic.clone()).or_default() += 1;
        let m = &v["msg"];
        let h = &m["header"];
        match topic.as_str() {
            TOPIC_IMU1 | TOPIC_IMU2 => {
                let k = if topic == TOPIC_IMU1 {
                    ImuId::Imu1
                } else {
                    ImuId::Imu2
                };
                let s = imu_sample(seq, k);
                assert_eq!(stamp_ns(h), s.t.0);
                assert_eq!(h["frame_id"], k.name());
                let q = &m["orientation"];
                for c in ["x", "y", "z", "w"] {
                    assert_eq!(pf(&q[c]), 0.0);
                }
                let oc: Vec<f64> = m["orientation_covariance"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(pf)
                    .collect();
                assert_eq!(oc.len(), 9);
                assert_eq!(oc[0], -1.0);
                assert!(oc[1..].iter().all(|&x| x == 0.0));
                for cov in [
                    "angular_velocity_covariance",
                    "linear_acceleration_covariance",
                ] {
                    let c: Vec<f64> = m[cov].as_array().unwrap().iter().map(pf).collect();
                    assert_eq!(c, vec![0.0; 9], "{cov}");
                }
                assert_eq!(
                    vec3(&m["angular_velocity"])[..],
                    s.gyro_body_rad_s.as_slice()[..]
                );
                assert_eq!(
                    vec3(&m["linear_acceleration"])[..],
                    s.accel_body_m_s2.as_slice()[..]
                );
            }
            TOPIC_PLATFORMS => {
                let i = seq;
                assert_eq!(stamp_ns(h), T0 + i * 10_000_000);
                assert_eq!(h["frame_id"], TROLLEY_FRAME_ID);
                assert_eq!(pf(&m["commanded_rate_1"]), 0.5 * std::f64::consts::TAU);
                assert_eq!(pf(&m["commanded_rate_2"]), -0.5 * std::f64::consts::TAU);
                assert_eq!(m["steps_1"].as_i64().unwrap(), 16 * i as i64);
                assert_eq!(m["steps_2"].as_i64().unwrap(), -16 * i as i64 - 1);
            }
            TOPIC_ENCODER => {
                let i = seq * 5;
                assert_eq!(stamp_ns(h), T0 + i * 10_000_000);
                assert_eq!(m["count"].as_i64().unwrap(), i as i64 * 13 - 40);
            }
            TOPIC_CONTROL_POINT => {
                let i = seq * 100 + 99;
                assert_eq!(stamp_ns(h), T0 + i * 10_000_000);
                assert_eq!(m["id"].as_u64().unwrap(), seq + 1);
            }
            TOPIC_NAV_POSE => {
                let i = seq * 50;
                let pose = msg::Pose::planar(0.01 * i as f64, -0.5, -0.1 * i as f64);
                assert_eq!(stamp_ns(h), T0 + i * 10_000_000);
                assert_eq!(h["frame_id"], NAV_FRAME_ID);
                let p = &m["pose"];
                assert_eq!(vec3(&p["position"]), pose.position_m);
                let q = &p["orientation"];
                assert_eq!(
                    [pf(&q["x"]), pf(&q["y"]), pf(&q["z"]), pf(&q["w"])],
                    pose.orientation_xyzw
                );
            }
            other => panic!("unexpected topic {other}"),
        }
        let lt = v["log_time"].as_u64().unwrap();
        assert!(lt > T0, "{lt}");
    }
    let expect = [
        (TOPIC_IMU1, n),
        (TOPIC_IMU2, n),
        (TOPIC_PLATFORMS, n),
        (TOPIC_ENCODER, n / 5),
        (TOPIC_CONTROL_POINT, 3),
        (TOPIC_NAV_POSE, n / 50),
    ];
    for (topic, count) in expect {
        assert_eq!(counts.get(topic).copied(), Some(count), "{topic}");
    }
}

#[test]
fn mcap_ros2_written_recording_is_read_by_rims() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("python.mcap");
    let setup_path = dir.path().join("setup.toml");
    std::fs::write(&setup_path, SETUP).unwrap();
    let out = Command::new(&py)
        .arg(script("write_ros2.py"))
        .arg(&path)
        .arg(&setup_path)
        .output()
        .unwrap();
    let written: Vec<Value> = checked(out, "write_ros2.py")
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let by_topic =
        |topic: &str| -> Vec<&Value> { written.iter().filter(|w| w["topic"] == topic).collect() };

    // rims-cli info: the file is a valid recording with a valid setup.
    let info = checked(
        Command::new(cli())
            .args(["info", "--json"])
            .arg(&path)
            .output()
            .unwrap(),
        "rims-cli info",
    );
    let info: Value = serde_json::from_str(&info).unwrap();
    assert_eq!(info["messages"].as_u64().unwrap(), written.len() as u64);
    assert_eq!(info["setup"]["steps_per_revolution"], 3200);
    for c in info["channels"].as_array().unwrap() {
        let topic = c["topic"].as_str().unwrap();
        assert_eq!(
            c["messages"].as_u64().unwrap(),
            by_topic(topic).len() as u64
        );
        if topic != TOPIC_CONTROL_POINT {
            assert_eq!(c["dropped"], 0, "{topic}");
        }
    }

    // rims-cli export, CSV: exact values on every channel.
    let export = |topic: &str| -> Vec<Vec<String>> {
        let csv = checked(
            Command::new(cli())
                .arg("export")
                .arg(&path)
                .args(["--topic", topic])
                .output()
                .unwrap(),
            "rims-cli export",
        );
        csv.lines()
            .skip(1)
            .map(|l| l.split(',').map(str::to_string).collect())
            .collect()
    };
    for topic in [TOPIC_IMU1, TOPIC_IMU2] {
        let rows = export(topic);
        let exp = by_topic(topic);
        assert_eq!(rows.len(), exp.len());
        for (r, e) in rows.iter().zip(exp) {
            let f = &e["fields"];
            assert_eq!(
                r[0].parse::<u64>().unwrap(),
                f["stamp_ns"].as_u64().unwrap()
            );
            assert_eq!(
                r[1].parse::<u64>().unwrap(),
                e["log_time"].as_u64().unwrap()
            );
            assert_eq!(r[2], f["frame_id"].as_str().unwrap());
            for j in 0..3 {
                assert_eq!(r[3 + j].parse::<f64>().unwrap(), pf(&f["gyro"][j]));
                assert_eq!(r[6 + j].parse::<f64>().unwrap(), pf(&f["accel"][j]));
            }
        }
    }
    let rows = export(TOPIC_PLATFORMS);
    let exp = by_topic(TOPIC_PLATFORMS);
    assert_eq!(rows.len(), exp.len());
    for (r, e) in rows.iter().zip(exp) {
        let f = &e["fields"];
        assert_eq!(
            r[0].parse::<u64>().unwrap(),
            f["stamp_ns"].as_u64().unwrap()
        );
        assert_eq!(r[2].parse::<f64>().unwrap(), pf(&f["rates"][0]));
        assert_eq!(r[3].parse::<f64>().unwrap(), pf(&f["rates"][1]));
        assert_eq!(
            r[4].parse::<i64>().unwrap(),
            f["steps"][0].as_i64().unwrap()
        );
        assert_eq!(
            r[5].parse::<i64>().unwrap(),
            f["steps"][1].as_i64().unwrap()
        );
    }
    let rows = export(TOPIC_ENCODER);
    let exp = by_topic(TOPIC_ENCODER);
    assert_eq!(rows.len(), exp.len());
    for (r, e) in rows.iter().zip(exp) {
        assert_eq!(
            r[2].parse::<i64>().unwrap(),
            e["fields"]["count"].as_i64().unwrap()
        );
    }
    let rows = export(TOPIC_CONTROL_POINT);
    let ids: Vec<&str> = rows.iter().map(|r| r[2].as_str()).collect();
    assert_eq!(ids, ["1", "2"]);

    // And the library reader, as the analysis uses it.
    let mut reader = RecordingReader::open(&path).unwrap();
    assert_eq!(reader.setup_toml(), Some(SETUP));
    reader.setup().unwrap();
    let mut imu_seen = 0;
    for rec in reader.by_ref() {
        if let Record::Imu { imu, sample, .. } = rec.unwrap() {
            let topic = if imu == ImuId::Imu1 {
                TOPIC_IMU1
            } else {
                TOPIC_IMU2
            };
            let e = by_topic(topic)[imu_seen / 2]["fields"].clone();
            assert_eq!(sample.t.0, e["stamp_ns"].as_u64().unwrap());
            assert_eq!(sample.gyro_body_rad_s.z, pf(&e["gyro"][2]));
            imu_seen += 1;
        }
    }
    assert_eq!(imu_seen, by_topic(TOPIC_IMU1).len() * 2);
    assert!(reader.warnings().is_empty(), "{:?}", reader.warnings());
}
