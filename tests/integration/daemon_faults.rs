//! Fault tests of `rims-daemon` against `rims-emulator` over pseudo-terminals (issue 6): each
//! starts a rig, injects one fault, and checks what the daemon did and what it recorded.
//! The tests run one at a time (they share two cores and measure reaction times).

use crate::daemon_support;

use daemon_support::*;
use rims_core::sample::ImuId;
use rims_record::Record;
use std::process::Command;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

const EMU_200HZ: [&str; 4] = ["--imu-rate-hz", "200", "--mcu-rate-hz", "200"];

fn last_status(rig: &Rig) -> Status {
    let rec = rig.recordings();
    statuses(rec.last().expect("a recording"))
        .pop()
        .expect("a /status record")
}

#[test]
fn bad_config_and_missing_port_never_enable_motors() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    // A mistyped value: key and line named, exit code 78 (EX_CONFIG), for check-config and run
    // alike.
    let good = rig.config("rims", &[]);
    let text = std::fs::read_to_string(&good).unwrap();
    let bad = rig.path("bad.toml");
    std::fs::write(&bad, text.replacen("baud = 921600", "baud = \"fast\"", 1)).unwrap();
    let line = text.lines().position(|l| l.starts_with("baud")).unwrap() + 1;
    for args in [vec!["check-config"], vec!["run", "--config"]] {
        let out = Command::new(&bins().0)
            .args(&args)
            .arg(&bad)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{args:?}: {err}");
        assert!(err.contains("ports.imu1.baud"), "{err}");
        assert!(err.contains(&format!("bad.toml:{line}")), "{err}");
    }
    let ok = Command::new(&bins().0)
        .arg("check-config")
        .arg(&good)
        .output()
        .unwrap();
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );

    // A port that does not exist: clear message, exit 69 (EX_UNAVAILABLE: a restart may find
    // it), no command ever reaches the MCU.
    let missing = rig.path("missing.toml");
    let imu2 = format!("{}/imu2", rig.dir.path().display());
    std::fs::write(&missing, text.replace(&imu2, "/nonexistent/imu2")).unwrap();
    let mut d = Daemon::start(&rig, &missing);
    let status = d.wait(Duration::from_secs(10));
    assert_eq!(status.code(), Some(69), "{}", d.log());
    let log = d.log();
    assert!(
        log.contains("cannot open imu2 port /nonexistent/imu2"),
        "{log}"
    );
    assert!(log.contains("motors not enabled"), "{log}");
    std::thread::sleep(Duration::from_millis(150));
    let st = rig.state();
    assert_eq!(st["commands"], 0, "{st}");
    assert_eq!(st["motors_enabled"], false, "{st}");
    assert!(rig.recordings().is_empty(), "no file without a start");
}

#[test]
fn unplugged_port_reconnects_within_a_second_and_the_gap_is_noted() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    std::thread::sleep(Duration::from_millis(500));
    rig.fault("unplug imu1 0.5");
    d.wait_log("imu1: reconnected", Duration::from_secs(3));
    std::thread::sleep(Duration::from_millis(800));
    assert!(d.stop().success(), "{}", d.log());

    let file = &rig.recordings()[0];
    let (records, _) = read_all(file);
    let gap1 = max_gap_s(&imu_times(&records, ImuId::Imu1));
    let gap2 = max_gap_s(&imu_times(&records, ImuId::Imu2));
    assert!(
        (0.4..1.5).contains(&gap1),
        "imu1 gap {gap1} s (0.5 s unplugged + ≤ 1 s to reconnect)"
    );
    assert!(gap2 < 0.1, "imu2 unaffected, max gap {gap2} s");
    let all = statuses(file);
    let last = all.last().unwrap();
    assert!(last.reconnects[0] >= 1, "{last:?}");
    assert_eq!(last.reconnects[1], 0, "{last:?}");
    assert!(
        all.iter()
            .flat_map(|s| &s.events)
            .any(|e| e.contains("imu1: reconnected, gap of")),
        "gap noted in /status"
    );
}

#[test]
fn garbage_and_bit_flips_are_dropped_counted_and_the_rest_recorded() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    rig.fault("garbage imu1 3000");
    rig.fault("bitflip imu2 0.003 1.0");
    rig.fault("garbage mcu 500");
    std::thread::sleep(Duration::from_millis(1500));
    rig.fault("garbage imu1 3000");
    std::thread::sleep(Duration::from_millis(300));
    assert!(d.stop().success(), "{}", d.log());

    let file = &rig.recordings()[0];
    let (records, _) = read_all(file);
    let last = statuses(file).pop().unwrap();
    assert!(
        last.checksum_errors[0] > 0,
        "imu1 garbage counted: {last:?}"
    );
    assert!(
        last.checksum_errors[1] > 0,
        "imu2 bit flips counted: {last:?}"
    );
    assert_eq!(last.queue_drops, vec![0, 0, 0]);
    // Every valid frame was recorded.
    let n1 = imu_times(&records, ImuId::Imu1).len() as u64;
    let n2 = imu_times(&records, ImuId::Imu2).len() as u64;
    let nm = records
        .iter()
        .filter(|r| matches!(r, Record::Platforms { .. }))
        .count() as u64;
    assert_eq!(
        [n1, n2, nm],
        [last.frames[0], last.frames[1], last.frames[2]]
    );
    // Garbage costs a frame or two, not the stream.
    assert!(max_gap_s(&imu_times(&records, ImuId::Imu1)) < 0.1);
    assert!(d.log().contains("checksum errors"));
}

#[test]
fn silent_imu_degrades_the_status_and_recording_goes_on() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    rig.fault("silent imu2 1.6");
    std::thread::sleep(Duration::from_millis(2600));
    assert!(d.stop().success(), "{}", d.log());

    let file = &rig.recordings()[0];
    let (records, _) = read_all(file);
    let t1 = imu_times(&records, ImuId::Imu1);
    let t2 = imu_times(&records, ImuId::Imu2);
    assert!(max_gap_s(&t1) < 0.1, "imu1 kept recording");
    assert!(max_gap_s(&t2) > 1.4, "imu2 was silent");
    assert!(
        *t2.last().unwrap() > t2[0] + 2_000_000_000,
        "imu2 came back"
    );
    let all = statuses(file);
    let degraded = all
        .iter()
        .position(|s| {
            s.state == "degraded" && s.faults.iter().any(|f| f.starts_with("imu2 silent"))
        })
        .expect("a degraded status naming imu2");
    assert!(
        all[degraded..]
            .iter()
            .any(|s| s.state == "ok" && s.faults.is_empty()),
        "the fault clears when imu2 is back"
    );
}

#[test]
fn silent_mcu_stops_the_motors() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    assert_eq!(rig.state()["motors_enabled"], true);
    let t0 = Instant::now();
    rig.fault("silent mcu 2.5");
    wait_for(Duration::from_secs(3), || {
        rig.state()["motors_enabled"] == false
    });
    let stopped_after = t0.elapsed().as_secs_f64();
    assert!(
        stopped_after < 2.0,
        "motors stopped {stopped_after} s after the MCU fell silent"
    );
    // When the MCU talks again, the daemon spins the platforms up again.
    wait_for(Duration::from_secs(4), || {
        rig.state()["motors_enabled"] == true
    });
    assert!(d.stop().success(), "{}", d.log());
    let all = statuses(&rig.recordings()[0]);
    assert!(all
        .iter()
        .any(|s| s.faults.iter().any(|f| f.starts_with("mcu silent"))));
}

#[test]
fn sigterm_ramps_down_disables_and_completes_the_file() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    std::thread::sleep(Duration::from_millis(700));
    let status = d.stop();
    assert!(status.success(), "{}", d.log());
    let log = d.log();
    assert!(
        log.contains("ramping down") && log.contains("motors disabled"),
        "{log}"
    );
    std::thread::sleep(Duration::from_millis(150));
    assert_eq!(rig.state()["motors_enabled"], false);

    let file = &rig.recordings()[0];
    assert!(has_summary(file), "summary and index written");
    let (records, warnings) = read_all(file);
    assert!(warnings.is_empty(), "{warnings:?}");
    let cmd: Vec<f64> = records
        .iter()
        .filter_map(|r| match r {
            Record::Platforms { sample, .. } => Some(sample.commanded_rate_rad_s[0]),
            _ => None,
        })
        .collect();
    let peak = cmd.iter().cloned().fold(0.0, f64::max);
    assert!((peak - std::f64::consts::PI).abs() < 1e-6, "peak {peak}");
    let at_peak = cmd.iter().rposition(|&r| r == peak).unwrap();
    let down = &cmd[at_peak..];
    assert!(
        down.windows(2).all(|w| w[1] <= w[0] + 1e-12),
        "monotone ramp down"
    );
    assert!(
        down.len() > 20,
        "the ramp down is recorded ({} samples)",
        down.len()
    );
    assert!(
        *down.last().unwrap() < 0.05,
        "ends near standstill: {down:?}"
    );
}

#[test]
fn sigkill_loses_at_most_about_a_second() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    let nanos = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    let wait_ms = 300 + u64::from(nanos % 1200);
    eprintln!("SIGKILL after {wait_ms} ms");
    std::thread::sleep(Duration::from_millis(wait_ms));
    let killed_at = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64;
    d.signal("KILL");
    d.wait(Duration::from_secs(5));

    let file = &rig.recordings()[0];
    let (records, warnings) = read_all(file);
    eprintln!("reader warnings: {warnings:?}");
    let last = *imu_times(&records, ImuId::Imu1)
        .last()
        .expect("samples survive");
    let lost_s = killed_at.saturating_sub(last) as f64 * 1e-9;
    assert!(lost_s < 1.0, "lost the last {lost_s} s before the kill");
    // Without heartbeats the MCU stops the motors by itself.
    wait_for(Duration::from_secs(2), || {
        rig.state()["motors_enabled"] == false
    });
}

#[test]
fn disk_full_is_a_clear_error_and_what_was_written_stays_readable() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let cfg = rig.config(
        "rims",
        &[("recording", "fault_disk_full_after_bytes = 120000")],
    );
    let mut d = Daemon::start(&rig, &cfg);
    let status = d.wait(Duration::from_secs(20));
    let log = d.log();
    assert_eq!(status.code(), Some(1), "{log}");
    assert!(log.contains("No space left on device"), "{log}");
    assert!(log.contains("stays readable"), "{log}");
    std::thread::sleep(Duration::from_millis(150));
    assert_eq!(rig.state()["motors_enabled"], false, "motors stopped");
    let file = &rig.recordings()[0];
    let (records, _) = read_all(file);
    assert!(
        imu_times(&records, ImuId::Imu1).len() > 100,
        "the flushed part reads back"
    );
}

/// The same with a real, kernel-enforced limit instead of the test hook: the daemon runs
/// under `prlimit --fsize` (RLIMIT_FSIZE, unprivileged; util-linux), so the recording's
/// writes fail with EFBIG once the file reaches the limit. The daemon must not die of
/// SIGXFSZ: a clear error, exit status 1, motors stopped, the file readable up to the limit.
#[test]
fn file_size_limit_is_a_clear_error_and_what_was_written_stays_readable() {
    const LIMIT: u64 = 150_000;
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let cfg = rig.config("rims", &[]);
    let fsize = format!("--fsize={LIMIT}");
    let mut d = Daemon::start_wrapped(&rig, &cfg, &[], &["prlimit", &fsize, "--"]);
    let status = d.wait(Duration::from_secs(20));
    let log = d.log();
    assert_eq!(
        status.code(),
        Some(1),
        "killed or wrong exit status: {status:?}\n{log}"
    );
    assert!(log.contains("File too large"), "{log}");
    assert!(log.contains("stays readable"), "{log}");
    std::thread::sleep(Duration::from_millis(150));
    assert_eq!(rig.state()["motors_enabled"], false, "motors stopped");
    let file = &rig.recordings()[0];
    let size = std::fs::metadata(file).unwrap().len();
    assert!(size <= LIMIT, "{size} bytes written past the limit");
    let (records, _) = read_all(file);
    let n = imu_times(&records, ImuId::Imu1).len();
    assert!(n > 100, "the flushed part reads back ({n} IMU1 samples)");
}

#[test]
fn mcu_ignoring_commands_is_flagged_and_recording_goes_on() {
    let _g = serial();
    let mut args = EMU_200HZ.to_vec();
    args.extend(["--fault", "0 ignore-commands 1000"]);
    let rig = Rig::start(&args);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    std::thread::sleep(Duration::from_millis(300));
    assert!(d.stop().success(), "{}", d.log());
    let st = rig.state();
    assert_eq!(st["motors_enabled"], false, "{st}");
    let all = statuses(&rig.recordings()[0]);
    let faults: Vec<&String> = all.iter().flat_map(|s| &s.faults).collect();
    assert!(faults.iter().any(|f| f.starts_with("homing")), "{faults:?}");
    assert!(
        faults.iter().any(|f| f.contains("not following commands")),
        "{faults:?}"
    );
    let (records, _) = read_all(&rig.recordings()[0]);
    assert!(imu_times(&records, ImuId::Imu1).len() > 500);
}

/// A platform that stalls (the emulator's MCU reports the commanded steps, the platform does
/// not turn) and one that misses part of its steps: the daemon flags "stall or missed steps"
/// in `status` and in the recording's `/status` channel, clears it when the platform turns
/// again, and records every stream throughout.
#[test]
fn stall_and_missed_steps_are_flagged_and_recording_goes_on() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[]));
    d.wait_ready();
    d.wait_log("control socket at", Duration::from_secs(5));
    assert_eq!(control_status(&rig)["state"], "ok");
    let platform_fault = |s: &serde_json::Value| -> Option<String> {
        s["faults"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|f| f.as_str())
            .find(|f| f.starts_with("platforms"))
            .map(str::to_string)
    };
    let wait_fault = |present: bool, what: &str| {
        let start = Instant::now();
        loop {
            let s = control_status(&rig);
            if platform_fault(&s).is_some() == present {
                return s;
            }
            assert!(
                start.elapsed() < Duration::from_secs(8),
                "{what}: status {s}\nemulator {}",
                rig.state()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    // Platform 1 stalls: the gyros see ω_rot ≈ half the command, the steps the full one.
    rig.fault("stall 1 1.0 3");
    let s = wait_fault(true, "stall not flagged");
    assert_eq!(s["state"], "degraded", "{s}");
    let f = platform_fault(&s).unwrap();
    assert!(f.contains("stall or missed steps"), "{f}");
    assert!(rig.state()["phantom_steps"][0].as_i64().unwrap() > 0);
    let s = wait_fault(false, "stall fault not cleared");
    assert_eq!(s["state"], "ok", "{s}");
    // Platform 2 misses 40 % of its steps: ω_rot 20 % low.
    rig.fault("stall 2 0.4 3");
    let s = wait_fault(true, "missed steps not flagged");
    assert!(
        platform_fault(&s)
            .unwrap()
            .contains("stall or missed steps"),
        "{s}"
    );
    wait_fault(false, "missed-steps fault not cleared");
    assert!(d.stop().success(), "{}", d.log());

    let file = &rig.recordings()[0];
    let all = statuses(file);
    let flagged: Vec<&Status> = all
        .iter()
        .filter(|s| {
            s.faults
                .iter()
                .any(|f| f.starts_with("platforms: stall or missed steps"))
        })
        .collect();
    assert!(!flagged.is_empty(), "no /status with the stall fault");
    assert!(flagged.iter().all(|s| s.state == "degraded"));
    let events: Vec<&String> = all.iter().flat_map(|s| &s.events).collect();
    assert!(
        events
            .iter()
            .filter(|e| e.starts_with("fault: platforms: stall or missed steps"))
            .count()
            >= 2,
        "both faults raised: {events:?}"
    );
    assert!(
        events
            .iter()
            .filter(|e| e.starts_with("cleared: platforms"))
            .count()
            >= 2,
        "both cleared: {events:?}"
    );
    // Recording went on: no gap, no drop, every decoded frame written.
    let (records, _) = read_all(file);
    let last = all.last().unwrap();
    assert_eq!(last.queue_drops, vec![0, 0, 0], "{last:?}");
    for imu in [ImuId::Imu1, ImuId::Imu2] {
        let t = imu_times(&records, imu);
        assert_eq!(t.len() as u64, last.frames[imu.index()], "{imu:?}");
        assert!(max_gap_s(&t) < 0.1, "{imu:?} gap {} s", max_gap_s(&t));
    }
}

#[test]
fn jitter_and_clock_skew_stamps_stay_within_half_a_millisecond() {
    let _g = serial();
    let rig = Rig::start(&[
        "--imu-rate-hz",
        "100",
        "--mcu-rate-hz",
        "100",
        "--fault",
        "0 jitter all 5",
        "--fault",
        "0 skew imu1 50",
        "--fault",
        "0 skew imu2 -50",
    ]);
    let mut d = Daemon::start(&rig, &rig.config("rims", &[("rate", "100.0")]));
    d.wait_ready();
    std::thread::sleep(Duration::from_millis(3500));
    assert!(d.stop().success(), "{}", d.log());
    let start_ns = rig.state()["start_unix_ns"].as_u64().unwrap() as i64;
    let offset2_ns =
        (rims_sim::Scenario::default().sampling.imu2_time_offset_s * 1e9).round() as i64;
    let (records, _) = read_all(&rig.recordings()[0]);
    for (imu, offset) in [(ImuId::Imu1, 0), (ImuId::Imu2, offset2_ns)] {
        let t = imu_times(&records, imu);
        let first = t[0];
        let mut errs: Vec<i64> = Vec::new();
        for &ti in t.iter().filter(|&&ti| ti > first + 2_000_000_000) {
            // True sample instants lie on the emulator's 10 ms grid.
            let rel = ti as i64 - start_ns - offset;
            errs.push((rel + 5_000_000).rem_euclid(10_000_000) - 5_000_000);
        }

        let n = errs.len();
        assert!(n > 200, "{n} samples checked");
        let mut abs: Vec<i64> = errs.iter().map(|e| e.abs()).collect();
        abs.sort_unstable();
        let worst = abs[n - 1];
        let mean = errs.iter().sum::<i64>() / n as i64;
        eprintln!(
            "{imu:?}: stamp error mean {mean} ns, p50 {} ns, p99 {} ns, max {worst} ns over {n} samples",
            abs[n / 2],
            abs[n * 99 / 100]
        );
        assert!(worst < 500_000, "{imu:?}: worst stamp error {worst} ns");
    }
}

#[test]
fn witmotion_imus_are_recorded() {
    let _g = serial();
    let mut args = EMU_200HZ.to_vec();
    args.extend(["--imu-protocol", "witmotion"]);
    let rig = Rig::start(&args);
    let mut d = Daemon::start(&rig, &rig.config("witmotion", &[]));
    d.wait_ready();
    std::thread::sleep(Duration::from_millis(2000));
    assert!(d.stop().success(), "{}", d.log());
    let file = &rig.recordings()[0];
    let (records, _) = read_all(file);
    let last = statuses(file).pop().unwrap();
    assert_eq!(last.checksum_errors, vec![0, 0, 0], "{last:?}");
    let mut n = 0;
    for r in &records {
        if let Record::Imu { sample, .. } = r {
            let a = sample.accel_body_m_s2.norm();
            assert!((9.0..10.6).contains(&a), "|f| = {a}");
            n += 1;
        }
    }
    // the rate over the stream after its first 0.25 s (the emulator's start may come in a burst)
    let t_all = imu_times(&records, ImuId::Imu1);
    let t: Vec<_> = t_all
        .iter()
        .copied()
        .filter(|&x| x >= t_all[0] + 250_000_000)
        .collect();
    let rate = (t.len() - 1) as f64 / ((t[t.len() - 1] - t[0]) as f64 * 1e-9);
    assert!((rate - 200.0).abs() < 5.0, "imu1 at {rate} Hz");
    assert!(n > 600);
    let _ = last_status(&rig);
}

#[test]
fn systemd_notify_ready_watchdog_and_stopping() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let sock_path = rig.path("notify.sock");
    let sock = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut d = Daemon::start_with_env(
        &rig,
        &rig.config("rims", &[]),
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let mut recv_until = |got: &mut Vec<String>, needle: &str, timeout: Duration| {
        let start = Instant::now();
        while !got.iter().any(|m: &String| m.contains(needle)) {
            assert!(start.elapsed() < timeout, "no {needle:?} in {got:?}");
            if let Ok(n) = sock.recv(&mut buf) {
                got.push(String::from_utf8_lossy(&buf[..n]).to_string());
            }
        }
    };
    recv_until(&mut got, "READY=1", Duration::from_secs(10));
    // READY comes once the platforms are at rate.
    assert!(
        d.log().contains("platforms at rate"),
        "READY before the platforms were at rate:\n{}\n{got:?}",
        d.log()
    );
    let pings_before = got.iter().filter(|m| m.contains("WATCHDOG=1")).count();
    std::thread::sleep(Duration::from_millis(500));
    recv_until(&mut got, "WATCHDOG=1", Duration::from_secs(2));
    d.signal("TERM");
    recv_until(&mut got, "STOPPING=1", Duration::from_secs(5));
    assert!(d.wait(Duration::from_secs(10)).success());
    let pings = got.iter().filter(|m| m.contains("WATCHDOG=1")).count();
    assert!(pings > pings_before, "watchdog pinged: {got:?}");
}
