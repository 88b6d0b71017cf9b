//! The daemon's control socket (issue 7) against a daemon on the emulator: `rims-cli status`
//! and `rims-cli mark`, MCU button marks, exit codes, and clients that misbehave (unknown
//! command, bad id, oversized line, stalling, too many) without ever holding up acquisition.

use crate::daemon_support;

use daemon_support::*;
use rims_record::Record;
use serde_json::Value;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

const EMU_200HZ: [&str; 4] = ["--imu-rate-hz", "200", "--mcu-rate-hz", "200"];

/// A config for `rig` (its control socket is in the rig's folder) with extra `[control]` lines.
fn config_with_socket(rig: &Rig, control: &str) -> (PathBuf, PathBuf) {
    let path = rig.config("rims", &[("control", control)]);
    (path, rig.path("rims-daemon.sock"))
}

fn cli(args: &[&str], sock: &Path) -> Output {
    Command::new(&bins().2)
        .args(args)
        .arg("--socket")
        .arg(sock)
        .output()
        .expect("run rims-cli")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn status_json(sock: &Path) -> Value {
    let o = cli(&["status", "--json"], sock);
    assert!(o.status.success(), "status failed: {}", stderr(&o));
    serde_json::from_str(&stdout(&o)).expect("status --json is JSON")
}

fn marks(path: &Path) -> Vec<(u32, u64)> {
    read_all(path)
        .0
        .iter()
        .filter_map(|r| match r {
            Record::ControlPoint { sample, .. } => Some((sample.id, sample.t.0)),
            _ => None,
        })
        .collect()
}

#[test]
fn status_and_mark_against_the_emulator() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let (cfg, sock) = config_with_socket(&rig, "first_button_mark_id = 100");
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    d.wait_log("control socket at", Duration::from_secs(5));
    let mode = std::fs::metadata(&sock).unwrap().permissions().mode() & 0o777;
    assert_eq!(mode, 0o660, "socket mode {mode:o}");
    std::thread::sleep(Duration::from_millis(1200));

    // status: JSON with every section, and the table.
    let s = status_json(&sock);
    assert_eq!(s["state"], "ok", "{s}");
    let streams = s["streams"].as_array().unwrap();
    assert_eq!(streams.len(), 3);
    for st in streams {
        assert_eq!(st["connected"], true, "{st}");
        assert!(st["frames"].as_u64().unwrap() > 100, "{st}");
        let rate = st["rate_hz"].as_f64().unwrap();
        assert!(
            (150.0..250.0).contains(&rate),
            "200 Hz stream at {rate} Hz: {st}"
        );
        assert!(st["last_frame_age_s"].as_f64().unwrap() < 0.5, "{st}");
    }
    let file = s["recording"]["file"].as_str().unwrap().to_string();
    assert_eq!(Path::new(&file), rig.recordings()[0].as_path());
    assert!(s["recording"]["bytes"].as_u64().unwrap() > 0);
    assert!(s["recording"]["free_disk_bytes"].as_u64().unwrap() > 0);
    let measured = s["platforms"]["measured_rate_rad_s"].as_f64().unwrap();
    assert!((measured.to_degrees() - 180.0).abs() < 10.0, "{s}");
    assert_eq!(s["marks"]["next_button_id"], 100);
    let table = cli(&["status"], &sock);
    assert!(table.status.success(), "{}", stderr(&table));
    let t = stdout(&table);
    for needle in [
        "rims-daemon: ok",
        "imu1",
        "imu2",
        "mcu",
        "platforms:",
        "recording:",
        "free disk",
        "live:",
    ] {
        assert!(t.contains(needle), "status table lacks {needle:?}:\n{t}");
    }

    // A mark: acknowledged with its timestamp; the button then continues after it.
    let before = s["time_ns"].as_u64().unwrap();
    let m = cli(&["mark", "7", "--json"], &sock);
    assert!(m.status.success(), "{}", stderr(&m));
    let ack: Value = serde_json::from_str(&stdout(&m)).unwrap();
    assert_eq!(ack["id"], 7);
    let t7 = ack["t_ns"].as_u64().unwrap();
    assert!(t7 > before, "mark time {t7} after status time {before}");
    let m = cli(&["mark", "9"], &sock);
    assert!(
        stdout(&m).starts_with("control point 9 marked at 20"),
        "{}",
        stdout(&m)
    );
    rig.fault("press");
    wait_for(Duration::from_secs(3), || {
        status_json(&sock)["marks"]["next_button_id"] == 11
    });
    let s = status_json(&sock);
    assert_eq!(s["marks"]["last"]["id"], 10, "{s}");
    assert_eq!(s["marks"]["last"]["source"], "button", "{s}");

    // --watch refreshes (bounded here by --count).
    let w = cli(
        &[
            "status",
            "--watch",
            "--json",
            "--count",
            "3",
            "--interval",
            "0.1",
        ],
        &sock,
    );
    assert!(w.status.success(), "{}", stderr(&w));
    let lines: Vec<Value> = stdout(&w)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    assert!(lines[2]["streams"][0]["frames"].as_u64() > lines[0]["streams"][0]["frames"].as_u64());

    // Usage errors exit 2; an unreachable daemon exits 6.
    let bad = cli(&["mark", "CP3"], &sock);
    assert_eq!(bad.status.code(), Some(2), "{}", stderr(&bad));
    let nowhere = rig.path("nobody.sock");
    for args in [&["status"][..], &["mark", "1"][..]] {
        let o = cli(args, &nowhere);
        assert_eq!(o.status.code(), Some(6), "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("cannot reach the daemon"),
            "{}",
            stderr(&o)
        );
    }

    assert!(d.stop().success(), "{}", d.log());
    assert!(!sock.exists(), "the socket is removed on stop");
    let got = marks(&rig.recordings()[0]);
    assert_eq!(
        got.iter().map(|m| m.0).collect::<Vec<_>>(),
        vec![7, 9, 10],
        "{got:?}"
    );
    assert_eq!(
        got[0].1, t7,
        "the recorded mark carries the acknowledged time"
    );
    // Marked via the CLI after the daemon stopped: exit 6.
    let late = cli(&["mark", "11"], &sock);
    assert_eq!(late.status.code(), Some(6));
}

/// How close the reported skew must come to the injected one after [`SKEW_BINS`] s of fit.
/// Under a load of 4 on 2 cores we measured errors of 0.0–9 ppm after 10 bins, and 15 ppm
/// once in CI's parallel test run (the envelope's floor then wanders by tens of µs between
/// 1 s bins, and the error is that over the fit's span). 20 ppm still tells +50, −30 and 0
/// apart; after the full 64 s window the soak shows |error| < 1 ppm.
const SKEW_TOLERANCE_PPM: f64 = 20.0;

/// Complete 1 s bins in every stream's clock fit before the skews are checked.
const SKEW_BINS: u64 = 15;

/// Issue 7: `status` reports each stream's clock mapping. With the emulator's device clocks
/// running 50 ppm fast (imu1) and 30 ppm slow (imu2), and the MCU's true, the reported skews
/// are within [`SKEW_TOLERANCE_PPM`] of the injected ones (sign: positive = device clock slow), the
/// offset maps the device's reading to the host clock, and the same figures are recorded
/// in `/status`.
#[test]
fn status_reports_clock_offsets_and_skews() {
    let _g = serial();
    // 1 kHz: a thousand frames per 1 s bin, so each bin's fastest delivery is close to the
    // latency floor even on a loaded machine.
    let rig = Rig::start(&[
        "--imu-rate-hz",
        "1000",
        "--mcu-rate-hz",
        "1000",
        "--fault",
        "0 skew imu1 50",
        "--fault",
        "0 skew imu2 -30",
    ]);
    let cfg = rig.config("rims", &[("rate", "1000.0")]);
    let sock = rig.path("rims-daemon.sock");
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    d.wait_log("control socket at", Duration::from_secs(5));
    // Enough complete 1 s bins for the skew to settle: the fit's error is the envelope's
    // noise (tens of µs under load) over the span of the bins.
    let mut s = status_json(&sock);
    let start = Instant::now();
    while !s["streams"]
        .as_array()
        .unwrap()
        .iter()
        .all(|st| st["clock"]["bins"].as_u64().unwrap_or(0) >= SKEW_BINS)
    {
        assert!(
            start.elapsed() < Duration::from_secs(45),
            "clock fits not settled: {s}"
        );
        std::thread::sleep(Duration::from_millis(250));
        s = status_json(&sock);
    }
    let now_ns = s["time_ns"].as_u64().unwrap() as i64;
    for (st, injected_fast_ppm) in s["streams"]
        .as_array()
        .unwrap()
        .iter()
        .zip([50.0, -30.0, 0.0])
    {
        let c = &st["clock"];
        assert_eq!(c["source"], "device", "{st}");
        assert_eq!(c["skew_estimated"], true, "{st}");
        let skew = c["skew_ppm"].as_f64().unwrap();
        eprintln!("{}: {c}", st["name"]);
        assert!(
            (skew + injected_fast_ppm).abs() < SKEW_TOLERANCE_PPM,
            "{}: skew {skew} ppm, device clock {injected_fast_ppm} ppm fast: {c}",
            st["name"]
        );
        // offset + device reading = the last frame's host time, a moment ago.
        let host = c["offset_ns"].as_i64().unwrap() + c["device_time_us"].as_i64().unwrap() * 1000;
        assert_eq!(host, c["host_time_ns"].as_i64().unwrap(), "{c}");
        assert!((now_ns - host).abs() < 1_000_000_000, "{c} at {now_ns}");
        let mean = c["latency_mean_ms"].as_f64().unwrap();
        let max = c["latency_max_ms"].as_f64().unwrap();
        assert!((0.0..=max).contains(&mean), "{c}");
        assert!(c["envelope_us"].as_f64().unwrap() >= 0.0, "{c}");
    }
    let table = stdout(&cli(&["status"], &sock));
    assert!(table.contains("clocks (device → host):"), "{table}");
    assert!(table.contains("ppm, offset +"), "{table}");

    assert!(d.stop().success(), "{}", d.log());
    let last = statuses(&rig.recordings()[0]).pop().unwrap();
    assert_eq!(last.clock_source, vec!["device"; 3], "{last:?}");
    for (skew, fast) in last.clock_skew_ppm.iter().zip([50.0, -30.0, 0.0]) {
        assert!(
            (skew + fast).abs() < SKEW_TOLERANCE_PPM,
            "/status skews {last:?}"
        );
    }
    assert!(last.clock_offset_ns.iter().all(|&o| o > 0), "{last:?}");
    assert!(
        last.clock_latency_mean_ms.iter().all(|m| m.is_finite()),
        "{last:?}"
    );
}

fn connect(sock: &Path) -> UnixStream {
    let s = UnixStream::connect(sock).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s
}

fn ask(sock: &Path, line: &[u8]) -> Value {
    let mut s = connect(sock);
    // A refused connection gets its reply at once and is closed, so the write may meet a
    // broken pipe; the reply is still there to read.
    let _ = s.write_all(line);
    let mut reply = String::new();
    BufReader::new(&s).read_line(&mut reply).unwrap();
    serde_json::from_str(reply.trim()).unwrap_or_else(|e| panic!("{reply:?}: {e}"))
}

/// Send `req` on a new connection and read one reply line; a `busy` refusal is asked again
/// (the previous connection's slot is freed once its daemon thread sees it closed, which on
/// a loaded machine can take longer than the daemon's grace).
fn ask_line_when_served(sock: &Path, req: &[u8]) -> (UnixStream, String) {
    for _ in 0..50 {
        let mut s = connect(sock);
        let _ = s.write_all(req);
        let mut reply = String::new();
        BufReader::new(&s).read_line(&mut reply).unwrap();
        if !reply.contains("busy:") {
            return (s, reply);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("the daemon stayed busy for 5 s");
}

#[test]
fn misbehaving_clients_never_block_acquisition() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let (cfg, sock) = config_with_socket(&rig, "client_timeout_s = 2.0\nmax_clients = 4");
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    d.wait_log("control socket at", Duration::from_secs(5));

    // Clients that connect and stall, one of them mid-line, fill every slot.
    let mut stalled: Vec<UnixStream> = (0..3).map(|_| connect(&sock)).collect();
    let mut partial = connect(&sock);
    partial.write_all(b"{\"cmd\":\"sta").unwrap();
    std::thread::sleep(Duration::from_millis(100));
    // A fifth is refused, not queued.
    let busy = ask(&sock, b"{\"cmd\":\"status\"}\n");
    assert_eq!(busy["ok"], false);
    assert!(busy["error"].as_str().unwrap().contains("busy"), "{busy}");
    // `rims-cli status` shows the daemon's reason, whether or not its write met the
    // closed connection.
    for _ in 0..2 {
        let o = cli(&["status"], &sock);
        assert!(!o.status.success());
        assert!(
            stderr(&o).contains("busy: 4 clients already connected"),
            "{}",
            stderr(&o)
        );
    }
    // The stalled clients are told and dropped after the timeout.
    let t0 = Instant::now();
    let mut reply = String::new();
    BufReader::new(&partial).read_line(&mut reply).unwrap();
    assert!(reply.contains("no complete request within"), "{reply}");
    assert!(t0.elapsed() < Duration::from_secs(3));
    let mut rest = Vec::new();
    assert_eq!(
        partial.read_to_end(&mut rest).unwrap_or(0),
        0,
        "closed after the reply"
    );
    for s in &mut stalled {
        let mut reply = String::new();
        BufReader::new(&*s).read_line(&mut reply).unwrap();
        assert!(reply.contains("\"ok\":false"), "{reply}");
    }
    std::thread::sleep(Duration::from_millis(100));

    // Bad requests get error replies naming the problem.
    for (req, says) in [
        (&b"{\"cmd\":\"frobnicate\"}\n"[..], "unknown command"),
        (b"{\"cmd\":\"mark\",\"id\":-3}\n", "bad control-point id"),
        (
            b"{\"cmd\":\"mark\",\"id\":\"CP3\"}\n",
            "bad control-point id",
        ),
        (b"{\"cmd\":\"mark\"}\n", "needs an \\\"id\\\""),
        (b"this is not json\n", "not JSON"),
        (b"\xff\xfe\n", "not UTF-8"),
    ] {
        let reply = ask_line_when_served(&sock, req).1;
        assert!(
            reply.contains("\"ok\":false") && reply.contains(says),
            "{req:?} → {reply}"
        );
    }
    // An oversized line: an error reply, then the connection is closed.
    let reply = ask_line_when_served(&sock, &vec![b'x'; 64 * 1024]).1;
    assert!(reply.contains("longer than 4096 bytes"), "{reply}");

    // Several requests on one connection still work, and the daemon is healthy.
    let (mut s, first) = ask_line_when_served(&sock, b"{\"cmd\":\"ping\"}\n");
    assert!(first.contains("\"ok\":true"), "{first}");
    let mut r = BufReader::new(s.try_clone().unwrap());
    for _ in 0..3 {
        s.write_all(b"{\"cmd\":\"ping\"}\n").unwrap();
        let mut reply = String::new();
        r.read_line(&mut reply).unwrap();
        assert!(reply.contains("\"ok\":true"), "{reply}");
    }
    let st = status_json(&sock);
    assert_eq!(st["state"], "ok", "{st}");

    assert!(d.stop().success(), "{}", d.log());
    let rec = &rig.recordings()[0];
    let (records, _) = read_all(rec);
    let gap = max_gap_s(&imu_times(&records, rims_core::sample::ImuId::Imu1));
    assert!(gap < 0.1, "IMU1 gap of {gap} s while clients misbehaved");
    let last = statuses(rec).pop().unwrap();
    assert_eq!(last.queue_drops, vec![0, 0, 0], "{last:?}");
}
