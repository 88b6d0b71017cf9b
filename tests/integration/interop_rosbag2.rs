//! rosbag2 compatibility: `rims-cli export --rosbag2 DIR` makes a bag directory that the
//! Python `rosbags` package (independent of RIMS and of the `mcap` package) opens, with
//! every topic decoded to exactly the values our reader decodes; every channel carries
//! rosbag2's `offered_qos_profiles`; `ros/rims_msgs/msg/*.msg` are the root definitions of the
//! schemas in the recordings. `check_bag` runs on a simulator recording here and on the
//! daemon's recording in `daemon_e2e`.

use crate::common::{self, run_cli, text};
use rims_record::schema::{channel_metadata, schema_text, QOS_METADATA_KEY};
use rims_record::{msg, run, ReadOptions, RecordingReader};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A Python float printed with repr(), parsed exactly.
fn pf(v: &Value) -> f64 {
    v.as_str()
        .unwrap_or_else(|| panic!("float as string, got {v}"))
        .parse()
        .unwrap()
}

fn stamp(h: &Value) -> u64 {
    h["sec"].as_u64().unwrap() * 1_000_000_000 + h["nanosec"].as_u64().unwrap()
}

fn xyz(v: &Value) -> [f64; 3] {
    [pf(&v["x"]), pf(&v["y"]), pf(&v["z"])]
}

/// The root definition of a schema text (before the first dependency).
fn schema_root(text: &str) -> &str {
    text.split(&format!("{}\n", "=".repeat(80))).next().unwrap()
}

/// The `.msg` file of a `rims_msgs` type equals the root of the recording's schema.
fn check_msg_file(schema_name: &str, schema: &str) {
    let name = schema_name.strip_prefix("rims_msgs/msg/").unwrap();
    let path = root().join("ros/rims_msgs/msg").join(format!("{name}.msg"));
    let file = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (every rims_msgs type needs its .msg)",
            path.display()
        )
    });
    assert_eq!(
        file,
        schema_root(schema),
        "{} differs from the schema",
        path.display()
    );
    let cmake = std::fs::read_to_string(root().join("ros/rims_msgs/CMakeLists.txt")).unwrap();
    assert!(
        cmake.contains(&format!("\"msg/{name}.msg\"")),
        "CMakeLists.txt lacks {name}"
    );
}

/// Export `recording` as a bag, open it with `rosbags` and compare every message with our
/// reader's decoding. Returns the messages per topic.
pub fn check_bag(recording: &Path) -> BTreeMap<String, u64> {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag");
    let out = run_cli(&[
        "export",
        recording.to_str().unwrap(),
        "--rosbag2",
        bag.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let name = recording.file_name().unwrap();
    assert!(bag.join("metadata.yaml").is_file());
    // No copy where a link will do (same file system here: a hard link).
    let linked = std::fs::read(bag.join(name)).unwrap() == std::fs::read(recording).unwrap();
    assert!(linked);
    assert!(
        text(&out.stderr).contains("hard-linked"),
        "{}",
        text(&out.stderr)
    );

    // Our side: every message, per topic, in file order.
    let mut reader = RecordingReader::open_with(recording, ReadOptions::lenient()).unwrap();
    for c in reader.channels() {
        assert_eq!(
            c.metadata.get(QOS_METADATA_KEY),
            channel_metadata().get(QOS_METADATA_KEY),
            "{}: offered_qos_profiles",
            c.topic
        );
        if c.schema_name.starts_with("rims_msgs/") {
            check_msg_file(&c.schema_name, &c.schema_text);
        }
    }
    let mut ours: BTreeMap<String, Vec<(u64, String, Vec<u8>)>> = BTreeMap::new();
    while let Some(m) = reader.next_raw() {
        let m = m.unwrap();
        ours.entry(m.channel.topic.clone()).or_default().push((
            m.log_time.0,
            m.channel.schema_name.clone(),
            m.data.to_vec(),
        ));
    }

    let Some(py) = common::python() else {
        return ours
            .iter()
            .map(|(k, v)| (k.clone(), v.len() as u64))
            .collect();
    };
    let out = Command::new(py)
        .arg(root().join("scripts/interop/read_rosbag2.py"))
        .arg(&bag)
        .output()
        .unwrap();
    assert!(out.status.success(), "rosbags: {}", text(&out.stderr));
    let stdout = text(&out.stdout);
    let mut lines = stdout.lines();
    let head: Value = serde_json::from_str(lines.next().unwrap()).unwrap();
    let total: usize = ours.values().map(Vec::len).sum();
    assert_eq!(head["message_count"], total as u64);
    let mut theirs: BTreeMap<String, Vec<Value>> = BTreeMap::new();
    for l in lines {
        let v: Value = serde_json::from_str(l).unwrap();
        theirs
            .entry(v["topic"].as_str().unwrap().to_string())
            .or_default()
            .push(v);
    }
    for (topic, msgs) in &ours {
        let meta = &head["topics"][topic];
        assert_eq!(meta["count"], msgs.len() as u64, "{topic}");
        assert!(
            meta["qos"].as_str().unwrap().contains("RELIABLE"),
            "{topic}: {meta}"
        );
        let got = theirs.get(topic).map_or(&[][..], Vec::as_slice);
        assert_eq!(got.len(), msgs.len(), "{topic}");
        for ((log_time, schema, data), v) in msgs.iter().zip(got) {
            assert_eq!(v["t_ns"], *log_time, "{topic}");
            let m = &v["msg"];
            match schema.as_str() {
                "sensor_msgs/msg/Imu" => {
                    let (s, frame) = msg::decode_imu(data).unwrap();
                    assert_eq!(stamp(&m["header"]["stamp"]), s.t.0);
                    assert_eq!(m["header"]["frame_id"], frame);
                    assert_eq!(
                        xyz(&m["angular_velocity"]),
                        <[f64; 3]>::from(s.gyro_body_rad_s)
                    );
                    assert_eq!(
                        xyz(&m["linear_acceleration"]),
                        <[f64; 3]>::from(s.accel_body_m_s2)
                    );
                    assert_eq!(pf(&m["orientation_covariance"][0]), -1.0);
                }
                "rims_msgs/msg/EncoderCount" => {
                    let s = msg::decode_encoder(data).unwrap();
                    assert_eq!(stamp(&m["header"]["stamp"]), s.t.0);
                    assert_eq!(m["count"], s.count);
                }
                "rims_msgs/msg/PlatformState" => {
                    let s = msg::decode_platforms(data).unwrap();
                    assert_eq!(stamp(&m["header"]["stamp"]), s.t.0);
                    assert_eq!(pf(&m["commanded_rate_1"]), s.commanded_rate_rad_s[0]);
                    assert_eq!(pf(&m["commanded_rate_2"]), s.commanded_rate_rad_s[1]);
                    assert_eq!(m["steps_1"], s.steps[0]);
                    assert_eq!(m["steps_2"], s.steps[1]);
                }
                "rims_msgs/msg/ControlPoint" => {
                    let s = msg::decode_control_point(data).unwrap();
                    assert_eq!(stamp(&m["header"]["stamp"]), s.t.0);
                    assert_eq!(m["id"], s.id);
                }
                "rims_msgs/msg/Note" => {
                    let n = run::decode_note(data).unwrap();
                    assert_eq!(stamp(&m["stamp"]), n.t.0);
                    assert_eq!(m["text"], n.text.as_str());
                }
                "geometry_msgs/msg/PoseStamped" => {
                    let (t, frame, p) = msg::decode_pose_stamped(data).unwrap();
                    assert_eq!(stamp(&m["header"]["stamp"]), t.0);
                    assert_eq!(m["header"]["frame_id"], frame);
                    assert_eq!(xyz(&m["pose"]["position"]), p.position_m);
                    let q = &m["pose"]["orientation"];
                    let q = [pf(&q["x"]), pf(&q["y"]), pf(&q["z"]), pf(&q["w"])];
                    assert_eq!(q, p.orientation_xyzw);
                }
                "rims_msgs/msg/RotationRate" => {
                    let r = msg::decode_rotation_rate(data).unwrap();
                    assert_eq!(stamp(&m["stamp"]), r.t.0);
                    assert_eq!(pf(&m["omega_rot_rad_s"]), r.omega_rot_rad_s);
                    assert_eq!(
                        pf(&m["omega_rot_smoothed_rad_s"]),
                        r.omega_rot_smoothed_rad_s
                    );
                    assert_eq!(pf(&m["f_rot_hz"]), r.f_rot_hz);
                }
                "rims_msgs/msg/DaemonStatus" => {
                    // Decoded by rosbags from the bag's own definition; its stamp is the
                    // first field of the CDR body.
                    let t = rims_record::cdr::Decoder::new(data)
                        .unwrap()
                        .time()
                        .unwrap();
                    assert_eq!(stamp(&m["stamp"]), t.0);
                    assert!(m["state"].is_string(), "{m}");
                    assert_eq!(m["ports"], serde_json::json!(["imu1", "imu2", "mcu"]));
                }
                other => panic!("{topic}: no comparison for {other}"),
            }
        }
    }
    ours.iter()
        .map(|(k, v)| (k.clone(), v.len() as u64))
        .collect()
}

#[test]
fn simulator_recording_opens_as_a_rosbag2_bag_with_the_same_values() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("sim.mcap");
    let out = run_cli(&[
        "simulate",
        "--seed",
        "5",
        "--duration",
        "40",
        "--rate",
        "20",
        "-q",
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let counts = check_bag(&rec);
    for topic in ["/imu1/data_raw", "/imu2/data_raw", "/encoder", "/platforms"] {
        assert!(counts[topic] >= 800, "{topic}: {counts:?}");
    }
    assert!(counts["/control_point"] >= 1, "{counts:?}");
}

#[test]
fn rims_msgs_package_matches_the_recording_schemas() {
    for name in [
        "rims_msgs/msg/EncoderCount",
        "rims_msgs/msg/PlatformState",
        "rims_msgs/msg/ControlPoint",
        "rims_msgs/msg/RotationRate",
    ] {
        check_msg_file(name, schema_text(name).unwrap());
    }
    check_msg_file(run::NOTE_SCHEMA_NAME, run::NOTE_SCHEMA);
    let pkg = std::fs::read_to_string(root().join("ros/rims_msgs/package.xml")).unwrap();
    let doc = roxmltree::Document::parse(&pkg).unwrap();
    let name = doc.descendants().find(|n| n.has_tag_name("name")).unwrap();
    assert_eq!(name.text(), Some("rims_msgs"));
    assert!(doc.descendants().any(
        |n| n.has_tag_name("member_of_group") && n.text() == Some("rosidl_interface_packages")
    ));
}

#[test]
fn rosbag2_export_refuses_what_rosbag2_cannot_use() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("sim.mcap");
    let out = run_cli(&[
        "simulate",
        "--seed",
        "5",
        "--duration",
        "5",
        "--rate",
        "50",
        "-q",
        "-o",
        rec.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    // A file without its summary: exit 3, pointing at recover.
    let bytes = std::fs::read(&rec).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 200]).unwrap();
    let bag = dir.path().join("bag");
    let out = run_cli(&[
        "export",
        cut.to_str().unwrap(),
        "--rosbag2",
        bag.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("rims-cli recover"),
        "{}",
        text(&out.stderr)
    );
    assert!(!bag.exists());
    // A directory that is not empty: exit 2.
    std::fs::create_dir(&bag).unwrap();
    std::fs::write(bag.join("other"), b"x").unwrap();
    let out = run_cli(&[
        "export",
        rec.to_str().unwrap(),
        "--rosbag2",
        bag.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    // --topic and --rosbag2 together: usage error.
    let out = run_cli(&[
        "export",
        rec.to_str().unwrap(),
        "--rosbag2",
        "x",
        "--topic",
        "/encoder",
    ]);
    assert_eq!(out.status.code(), Some(2));
}
