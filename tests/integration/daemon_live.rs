//! Live navigation in the daemon (issue 7): `/nav/pose` (`fused`), `/nav/rims_pair/pose` and
//! `/nav/rotation_rate` are recorded at ≥ 10 Hz while the rig runs on the emulator, and the
//! recorded poses equal what `rims-cli analyze --causal` recomputes from the same recording
//! to 1e-9 (the copper-rs record/re-sim check).

use crate::daemon_support;

use daemon_support::*;
use rims_record::msg::{decode_pose_stamped, decode_rotation_rate};
use rims_record::{schema, ReadOptions, RecordingReader};
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

const EMU_200HZ: [&str; 4] = ["--imu-rate-hz", "200", "--mcu-rate-hz", "200"];

/// `(topic, t_ns, x, y, heading, frame)` of every live pose, and `(t_ns, ω_rot, f_rot)`.
type Poses = Vec<(String, u64, f64, f64, f64, String)>;

fn live_topics(path: &Path) -> (Poses, Vec<(u64, f64, f64)>) {
    let mut r = RecordingReader::open_with(path, ReadOptions::default()).expect("open");
    let mut poses = Vec::new();
    let mut rates = Vec::new();
    while let Some(m) = r.next_raw() {
        let m = m.expect("message");
        match m.channel.topic.as_str() {
            schema::TOPIC_NAV_POSE | schema::TOPIC_NAV_PAIR_POSE => {
                assert_eq!(m.channel.schema_name, schema::POSE_STAMPED_SCHEMA_NAME);
                let (t, frame, p) = decode_pose_stamped(m.data).expect("PoseStamped");
                assert_eq!(t, m.log_time);
                poses.push((
                    m.channel.topic.clone(),
                    t.0,
                    p.position_m[0],
                    p.position_m[1],
                    p.heading_rad(),
                    frame.to_string(),
                ));
            }
            schema::TOPIC_NAV_ROTATION_RATE => {
                assert_eq!(m.channel.schema_name, schema::ROTATION_RATE_SCHEMA_NAME);
                let r = decode_rotation_rate(m.data).expect("RotationRate");
                assert_eq!(r.t, m.log_time);
                rates.push((r.t.0, r.omega_rot_smoothed_rad_s, r.f_rot_hz));
            }
            _ => {}
        }
    }
    (poses, rates)
}

fn wrap_pi(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}

#[test]
fn live_poses_are_recorded_and_equal_analyze_causal() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let cfg = rig.config("rims", &[("live", "pose_rate_hz = 20.0")]);
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    std::thread::sleep(Duration::from_secs(6));

    // The live position is in `status` while running.
    let o = Command::new(&bins().2)
        .args(["status", "--json", "--socket"])
        .arg(rig.path("rims-daemon.sock"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let live = &s["live"];
    assert_eq!(live["running"], true, "{live}");
    assert!(live["estimates"].as_u64().unwrap() > 200, "{live}");
    assert!(live["last"]["fused"]["x_m"].is_f64(), "{live}");
    assert_eq!(live["samples_skipped"], 0, "{live}");

    assert!(d.stop().success(), "{}", d.log());
    let rec = rig.recordings()[0].clone();
    let (poses, rates) = live_topics(&rec);
    for topic in ["/nav/pose", "/nav/rims_pair/pose"] {
        let t: Vec<u64> = poses.iter().filter(|p| p.0 == topic).map(|p| p.1).collect();
        assert!(t.len() > 50, "{topic}: {} poses", t.len());
        let span = (t[t.len() - 1] - t[0]) as f64 * 1e-9;
        let rate = (t.len() - 1) as f64 / span;
        assert!(rate >= 10.0, "{topic} at {rate:.1} Hz");
        assert!(
            max_gap_s(&t) <= 0.1 + 1e-6,
            "{topic}: gap {}",
            max_gap_s(&t)
        );
    }
    assert!(poses.iter().all(|p| p.5 == schema::NAV_FRAME_ID));
    // The rotation estimate reaches the commanded 180 °/s and tunes the filter to 0.5 Hz.
    // (median: the platforms ramp up at the start and down before the file is closed)
    assert!(rates.len() > 50, "{} rotation-rate records", rates.len());
    let (_, w, f) = rates[rates.len() / 2];
    assert!(
        (w.to_degrees() - 180.0).abs() < 5.0,
        "ω_rot {} °/s",
        w.to_degrees()
    );
    assert!((f - 0.5).abs() < 0.02, "f_rot {f} Hz");
    // Nothing was skipped (else live and offline would rightly differ).
    for st in statuses(&rec) {
        assert!(
            !st.events.iter().any(|e| e.contains("fell behind")),
            "{:?}",
            st.events
        );
    }

    // Recompute offline, causally, every epoch, and compare.
    let csv = rig.path("traj.csv");
    let out = Command::new(&bins().2)
        .arg("analyze")
        .arg(&rec)
        .args(["--causal", "--quiet", "--methods", "rims_pair,fused"])
        .args(["--trajectory-rate-hz", "1000000", "--trajectory"])
        .arg(&csv)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "analyze --causal: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut offline: HashMap<(String, u64), (f64, f64, f64)> = HashMap::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let topic = match f[0] {
            "fused" => "/nav/pose",
            "rims_pair" => "/nav/rims_pair/pose",
            other => panic!("unexpected method {other}"),
        };
        offline.insert(
            (topic.to_string(), f[1].parse().unwrap()),
            (
                f[2].parse().unwrap(),
                f[3].parse().unwrap(),
                f[4].parse().unwrap(),
            ),
        );
    }
    let mut worst = 0.0f64;
    let mut moved = 0.0f64;
    for (topic, t, x, y, h, _) in &poses {
        let (ox, oy, oh) = offline
            .get(&(topic.clone(), *t))
            .unwrap_or_else(|| panic!("{topic} at {t}: no offline epoch"));
        worst = worst
            .max((x - ox).abs())
            .max((y - oy).abs())
            .max(wrap_pi(h - oh).abs());
        moved = moved.max(x.hypot(*y));
    }
    eprintln!(
        "{} live poses matched offline epochs; worst difference {worst:e}",
        poses.len()
    );
    assert!(
        worst <= 1e-9,
        "live vs analyze --causal differ by {worst:e}"
    );
    assert!(moved > 0.0, "the comparison saw a moving estimate");
}
