//! End to end (issue 6, CI): `rims-emulator` + `rims-daemon` for about 20 s with faults
//! injected (jitter, clock skew, an unplugged IMU, garbage, bit flips, a silent IMU, button
//! presses), then the recording is checked by `rims-cli info` and by the Python `mcap_ros2`
//! decoder (`common::python()`: bootstrapped, or skipped only under `RIMS_SKIP_PYTHON=1`).

use crate::daemon_support;

use daemon_support::*;
use rims_core::sample::ImuId;
use std::process::Command;
use std::time::Duration;

/// The tests' Python (see `common::python`), `None` under the deliberate opt-out.
fn python() -> Option<String> {
    daemon_support::common::python()
}

/// Decodes every message of every channel with `mcap_ros2` and prints `{topic: count}` plus
/// the button marks and the last `/status` state, checksum errors and clock mappings as JSON.
const DECODE_PY: &str = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
counts, marks, last_state, errors, clock = {}, [], None, {}, {}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, decoded in reader.iter_decoded_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/control_point":
            marks.append(decoded.id)
        if channel.topic == "/status":
            last_state = decoded.state
            errors = dict(zip(decoded.ports, decoded.checksum_errors))
            clock = dict(zip(decoded.ports, zip(decoded.clock_source, decoded.clock_skew_ppm, decoded.clock_offset_ns)))
print(json.dumps({"counts": counts, "marks": marks, "last_state": last_state, "checksum_errors": errors, "clock": clock}))
"#;

#[test]
fn emulator_daemon_twenty_seconds_with_faults_then_cli_and_python_read_it() {
    let _g = serial();
    let faults = [
        "0 jitter all 2",
        "0 skew imu1 40",
        "0 skew mcu -30",
        "3 unplug imu2 0.4",
        "5 garbage imu1 2000",
        "6 bitflip mcu 0.002 1",
        "8 silent imu1 1.3",
        "11 press",
        "13 press",
    ];
    let mut args = vec!["--imu-rate-hz", "200", "--mcu-rate-hz", "200"];
    for f in &faults {
        args.extend(["--fault", f]);
    }
    let rig = Rig::start(&args);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    // The emulator's clock started before the daemon; run until ~16 s of emulator time.
    wait_for(Duration::from_secs(25), || {
        rig.state()["t_s"].as_f64().unwrap_or(0.0) > 16.0
    });
    assert!(d.stop().success(), "{}", d.log());
    let files = rig.recordings();
    assert_eq!(files.len(), 1, "{files:?}");
    let file = &files[0];
    let name = file.file_name().unwrap().to_string_lossy().to_string();
    // Named by date when the machine's clock is synchronised, else by run number.
    let log = d.log();
    let form = if log.contains("system clock synchronized") {
        "rims-YYYYMMDD-HHMMSS.mcap"
    } else {
        assert!(log.contains("files are named by run number"), "{log}");
        "rims-runNNNNNN.mcap"
    };
    assert!(
        name.starts_with(&form[..5]) && name.len() == form.len(),
        "{name} vs {form}"
    );
    assert!(has_summary(file));

    // What the daemon's own counters say.
    let (records, _) = read_all(file);
    // Read chunk by chunk, forwards and backwards, and through the mcap crate's index.
    crate::record_chunks::check_chunked(file);
    let last = statuses(file).pop().unwrap();
    assert!(
        last.checksum_errors[0] > 0 && last.checksum_errors[2] > 0,
        "{last:?}"
    );
    assert!(last.reconnects[1] >= 1, "{last:?}");
    assert_eq!(last.queue_drops, vec![0, 0, 0]);
    assert!(
        max_gap_s(&imu_times(&records, ImuId::Imu1)) > 1.2,
        "imu1 silence recorded as a gap"
    );

    // rims-cli info reads it.
    let out = Command::new(&bins().2)
        .args(["info", "--json"])
        .arg(file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["finished"], true, "{info}");
    let cli_count = |topic: &str| -> u64 {
        info["channels"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["topic"] == topic)
            .map_or(0, |c| c["messages"].as_u64().unwrap())
    };
    for topic in [
        "/imu1/data_raw",
        "/imu2/data_raw",
        "/encoder",
        "/platforms",
        "/status",
    ] {
        assert!(cli_count(topic) > 10, "{topic}: {info}");
    }
    assert_eq!(cli_count("/control_point"), 2, "two button presses");
    assert_eq!(
        cli_count("/imu1/data_raw"),
        imu_times(&records, ImuId::Imu1).len() as u64
    );

    // As a rosbag2 bag, `rosbags` decodes every topic to the values our reader decodes.
    let bag_counts = crate::interop_rosbag2::check_bag(file);
    assert_eq!(bag_counts["/control_point"], 2, "{bag_counts:?}");
    assert!(bag_counts["/status"] > 10, "{bag_counts:?}");

    // The Python ROS 2 decoder reads every message of every channel.
    let Some(py) = python() else { return };
    let out = Command::new(&py)
        .args(["-c", DECODE_PY])
        .arg(file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "mcap_ros2 failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let py: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for c in info["channels"].as_array().unwrap() {
        let topic = c["topic"].as_str().unwrap();
        assert_eq!(
            py["counts"][topic].as_u64().unwrap_or(0),
            c["messages"].as_u64().unwrap(),
            "{topic}: {py}"
        );
    }
    assert_eq!(py["marks"], serde_json::json!([1, 2]), "{py}");
    assert_eq!(py["last_state"], "stopping", "{py}");
    assert!(py["checksum_errors"]["imu1"].as_u64().unwrap() > 0, "{py}");
    // The clock mappings decode the same with the independent decoder.
    for (i, port) in ["imu1", "imu2", "mcu"].iter().enumerate() {
        let c = &py["clock"][port];
        assert_eq!(c[0], "device", "{port}: {py}");
        assert_eq!(
            c[1].as_f64().unwrap(),
            last.clock_skew_ppm[i],
            "{port}: {py}"
        );
        assert_eq!(
            c[2].as_i64().unwrap(),
            last.clock_offset_ns[i],
            "{port}: {py}"
        );
    }
}
