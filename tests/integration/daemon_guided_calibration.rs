//! The guided calibration end to end, through pseudo-terminals: `rims-cli guided-calibration`
//! starts it in `rims-daemon`; the test plays the operator, moving the emulator's IMUs through
//! each pose and turn the daemon announces in `status` (`pose …`/`turn …` on the emulator's
//! control socket) while the daemon commands the platform rates itself; the daemon records
//! the session under `out/calibration/`, computes the calibration and writes its result; the
//! recovered parameters must match the emulator's true error models (`truth.json`): each
//! within 3.5σ of the reported uncertainty (measured worst 2.50σ of 48), and the normalised
//! errors' RMS within 0.6–1.4 (measured 0.92), so the σ are honest; `rims-cli calibrate
//! --apply` then merges the result into the setup after a confirmation, keeping a backup.

use crate::daemon_support::{bins, common, control_status, serial, wait_for, Daemon, Rig};
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The emulator's scenario: the static error model only (as `calib_honest`), a still, level
/// trolley (a calibration table).
fn scenario_file(dir: &std::path::Path) -> std::path::PathBuf {
    let mut s = common::static_errors_scenario();
    s.course.kind = rims_sim::scenario::CourseKind::Static;
    s.trolley.tilt_roll_deg = 0.0;
    s.trolley.tilt_pitch_deg = 0.0;
    let path = dir.join("calibration-scenario.toml");
    std::fs::write(&path, s.to_toml_string()).unwrap();
    path
}

/// `(name, index…)` of a parameter name such as `gyro_matrix[1][2]`.
fn truth_of(truth: &serde_json::Value, name: &str) -> f64 {
    let (key, rest) = name.split_once('[').expect("indexed parameter");
    let idx: Vec<usize> = rest
        .trim_end_matches(']')
        .split("][")
        .map(|i| i.parse().unwrap())
        .collect();
    let mut v = &truth[key];
    for i in idx {
        v = &v[i];
    }
    v.as_f64().unwrap_or_else(|| panic!("no truth for {name}"))
}

#[test]
fn guided_calibration_recovers_the_emulated_imus_and_applies() {
    let _g = serial();
    let scen_dir = tempfile::tempdir().unwrap();
    let scen = scenario_file(scen_dir.path());
    let rig = Rig::start(&[
        "--scenario",
        scen.to_str().unwrap(),
        "--imu-rate-hz",
        "200",
        "--mcu-rate-hz",
        "200",
        "--seed",
        "7",
    ]);
    let cfg = rig.config("rims", &[]);
    let mut text = std::fs::read_to_string(&cfg).unwrap();
    // the local gravity is the emulated one (the fit's scale is relative to it)
    text.push_str(&format!(
        "[calibration]\nhold_s = 3.0\nplatform_hold_s = 3.0\nstep_timeout_s = 60.0\n\
         platform_rates_deg_s = [180.0, -180.0, 360.0, -360.0]\ngravity_m_s2 = {}\n",
        common::static_errors_scenario().gravity_m_s2
    ));
    std::fs::write(&cfg, text).unwrap();
    let mut daemon = Daemon::start(&rig, &cfg);
    daemon.wait_ready();
    let sock = rig.path("rims-daemon.sock");
    let cli_err = rig.path("guided.stderr");
    let mut cli = Command::new(&bins().2)
        .args(["guided-calibration", "--json", "--socket"])
        .arg(&sock)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&cli_err).unwrap())
        .spawn()
        .expect("start rims-cli guided-calibration");

    // Play the operator: do what each step asks, once.
    let start = Instant::now();
    let mut acted = 0u64;
    let mut seen_hold = false;
    loop {
        let st = control_status(&rig);
        let c = &st["calibration"];
        match c["state"].as_str() {
            Some("recording") => {}
            Some("computing" | "done") => break,
            Some(other) => panic!("calibration {other}: {c}\ndaemon log:\n{}", daemon.log()),
            None => {}
        }
        let cur = &c["current"];
        if let Some(step) = cur["step"].as_u64() {
            seen_hold |= cur["indication"] == "hold";
            if step > acted {
                acted = step;
                let axis = cur["axis"].as_str().unwrap_or("+z");
                match cur["kind"].as_str() {
                    Some("pose") => rig.fault(&format!("pose both {axis} 1.0")),
                    Some("turn") => rig.fault("turn both 1 2.0"),
                    Some("mounted") => rig.fault("pose both mounted 1.0"),
                    _ => {} // platform steps: the daemon turns them
                }
            }
        }
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "guided calibration not done after 300 s: {c}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(seen_hold, "status never said hold");
    // The CLI follows to the end and prints the final state.
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = cli.try_wait().unwrap() {
            break s;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "rims-cli did not finish"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut out = String::new();
    std::io::Read::read_to_string(cli.stdout.as_mut().unwrap(), &mut out).unwrap();
    let err = std::fs::read_to_string(&cli_err).unwrap();
    assert!(
        status.success(),
        "guided-calibration failed: {err}\n{}",
        daemon.log()
    );
    eprintln!("{err}");
    assert!(err.contains("step 1/"), "{err}");
    let fin: serde_json::Value = serde_json::from_str(out.trim()).expect("final JSON");
    assert_eq!(fin["state"], "done", "{fin}");
    let result = std::path::PathBuf::from(fin["result"].as_str().unwrap());
    let report = std::path::PathBuf::from(fin["report"].as_str().unwrap());
    assert!(
        result.starts_with(rig.out().join("calibration")),
        "{result:?}"
    );
    assert!(result.with_extension("mcap").exists());
    // `rims-cli info` shows the session's run record, every step done as a note.
    let info = common::run_cli(&["info", result.with_extension("mcap").to_str().unwrap()]);
    let shown = common::text(&info.stdout);
    assert!(
        info.status.success(),
        "{shown}{}",
        common::text(&info.stderr)
    );
    assert!(shown.contains("complete (closed cleanly)"), "{shown}");
    assert!(shown.contains("guided calibration started"), "{shown}");
    assert!(shown.contains("calibration step 15 of 15 done"), "{shown}");
    // a run was going on: it continues in a new file
    wait_for(Duration::from_secs(5), || {
        control_status(&rig)["recording"]["active"] == true
    });

    // Recovered parameters against the emulator's truth.
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rig.path("truth.json")).unwrap()).unwrap();
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let mut worst = 0.0f64;
    let mut z2 = Vec::new();
    for imu in doc["imus"].as_array().unwrap() {
        let name = imu["imu"].as_str().unwrap();
        let params = imu["parameters"].as_array().unwrap();
        let estimated: Vec<_> = params
            .iter()
            .filter(|p| p["std"].as_f64().unwrap() > 0.0)
            .collect();
        assert_eq!(
            estimated.len(),
            24,
            "{name}: every bias, scale and misalignment estimated: {params:?}"
        );
        for p in estimated {
            let pname = p["name"].as_str().unwrap();
            let (v, s) = (p["value"].as_f64().unwrap(), p["std"].as_f64().unwrap());
            let e = v - truth_of(&truth[name], pname);
            eprintln!("{name} {pname}: error {e:+.3e}, σ {s:.2e} ({:+.2}σ)", e / s);
            worst = worst.max((e / s).abs());
            z2.push((e / s).powi(2));
            assert!(e.abs() < 3.5 * s, "{name} {pname}: off by {e:e}, σ {s:e}");
        }
    }
    let rms = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
    eprintln!("worst |error|/σ {worst:.2}, RMS {rms:.2} over {}", z2.len());
    assert!(
        (0.6..=1.4).contains(&rms),
        "normalised errors' RMS {rms:.2}"
    );

    // --apply: refused without confirmation, applied with --yes, backup kept.
    let setup_path = rig.path("setup.toml");
    let before = std::fs::read_to_string(&setup_path).unwrap();
    let mut child = Command::new(&bins().2)
        .args(["calibrate", "--apply"])
        .arg(&result)
        .arg("--config")
        .arg(&cfg)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"n\n").unwrap();
    let no = child.wait_with_output().unwrap();
    assert_eq!(no.status.code(), Some(2), "{}", common::text(&no.stderr));
    let shown = common::text(&no.stderr);
    assert!(shown.contains("+ imu1.gyro_bias_rad_s"), "{shown}");
    assert_eq!(std::fs::read_to_string(&setup_path).unwrap(), before);
    let yes = common::run_cli(&[
        "calibrate",
        "--apply",
        result.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--yes",
    ]);
    assert!(yes.status.success(), "{}", common::text(&yes.stderr));
    let after = std::fs::read_to_string(&setup_path).unwrap();
    let merged = rims_core::setup::Setup::from_toml_str(&after)
        .unwrap()
        .setup;
    let res: toml::Table = toml::from_str(&std::fs::read_to_string(&result).unwrap()).unwrap();
    let want: rims_core::setup::ImuSetup = res["imu2"].clone().try_into().unwrap();
    assert_eq!(merged.imu2.gyro_matrix, want.gyro_matrix);
    assert_eq!(merged.imu2.accel_bias_m_s2, want.accel_bias_m_s2);
    assert_eq!(merged.imu2.lever_arm_m, want.lever_arm_m);
    let backups: Vec<_> = std::fs::read_dir(rig.dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("setup.toml.bak-")
        })
        .collect();
    assert_eq!(backups.len(), 1);
    assert_eq!(std::fs::read_to_string(backups[0].path()).unwrap(), before);
    assert!(daemon.stop().success(), "{}", daemon.log());
}
