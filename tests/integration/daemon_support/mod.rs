//! Shared helpers of the daemon's process-level tests: build the binaries, start the
//! emulator and the daemon on pseudo-terminals in a temporary folder, read what was recorded.
#![allow(dead_code)]

pub use crate::common;

use rims_record::cdr::Decoder;
use rims_record::{Record, RecordingReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// The binaries of this build: (rims-daemon, rims-emulator, rims-cli), built once.
pub fn bins() -> &'static (PathBuf, PathBuf, PathBuf) {
    static BINS: OnceLock<(PathBuf, PathBuf, PathBuf)> = OnceLock::new();
    BINS.get_or_init(|| {
        (
            common::bin("rims-daemon"),
            common::bin("rims-emulator"),
            common::bin("rims-cli"),
        )
    })
}

/// One rig at a time per test binary: the tests measure timings on a 2-core machine.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running emulator in its own temporary folder.
pub struct Rig {
    /// The folder (links, control socket, state, recordings under `out/`).
    pub dir: tempfile::TempDir,
    emu: Child,
}

impl Rig {
    /// Start `rims-emulator --dir <tmp> ARGS...` and wait until its devices exist.
    pub fn start(args: &[&str]) -> Rig {
        let dir = tempfile::tempdir().expect("tempdir");
        let emu = Command::new(&bins().1)
            .arg("--dir")
            .arg(dir.path())
            .args(args)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.path().join("emulator.log")).expect("log"))
            .spawn()
            .expect("start rims-emulator");
        let rig = Rig { dir, emu };
        wait_for(Duration::from_secs(10), || {
            ["imu1", "imu2", "mcu", "setup.toml", "state.json"]
                .iter()
                .all(|f| rig.path(f).exists())
        });
        rig
    }

    /// A path in the rig's folder.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// The recordings folder.
    pub fn out(&self) -> PathBuf {
        self.path("out")
    }

    /// Write a daemon configuration for this rig (`extra` is appended to the sections it
    /// names by key path, e.g. `("recording", "fault_disk_full_after_bytes = 1000")`) and
    /// return its path.
    pub fn config(&self, imu_protocol: &str, extra: &[(&str, &str)]) -> PathBuf {
        let section = |name: &str| -> String {
            extra
                .iter()
                .filter(|(s, _)| *s == name)
                .map(|(_, l)| format!("{l}\n"))
                .collect()
        };
        let text = format!(
            r#"setup_file = "setup.toml"
[ports.imu1]
path = "{d}/imu1"
baud = 921600
protocol = "{p}"
rate_hz = {rate}
{imu1}
[ports.imu2]
path = "{d}/imu2"
baud = 921600
protocol = "{p}"
rate_hz = {rate}
{imu2}
[ports.mcu]
path = "{d}/mcu"
baud = 921600
protocol = "mcu"
rate_hz = {rate}
{mcu}
[rotation]
rate_deg_s = 180.0
ramp_s = 0.5
home_timeout_s = 4.0
{rotation}
[recording]
output_dir = "{d}/out"
flush_interval_s = 0.25
{recording}
[health]
silent_after_s = 1.0
status_interval_s = 0.25
{health}
[control]
socket = "{d}/rims-daemon.sock"
{control}
[live]
{live}
[bridge]
listen = "127.0.0.1:0"
foxglove_listen = "127.0.0.1:0"
token_file = "{d}/bridge.token"
{bridge}
"#,
            d = self.dir.path().display(),
            p = imu_protocol,
            rate = extra
                .iter()
                .find(|(s, _)| *s == "rate")
                .map_or("200.0", |(_, v)| v),
            imu1 = section("ports.imu1"),
            imu2 = section("ports.imu2"),
            mcu = section("ports.mcu"),
            rotation = section("rotation"),
            recording = section("recording"),
            health = section("health"),
            control = section("control"),
            live = section("live"),
            bridge = section("bridge"),
        );
        let path = self.path("rims.toml");
        std::fs::write(&path, text).expect("write config");
        path
    }

    /// Send a fault command to the control socket.
    pub fn fault(&self, cmd: &str) {
        use std::io::{BufRead, BufReader, Write};
        let mut s = std::os::unix::net::UnixStream::connect(self.path("control.sock"))
            .expect("connect to the emulator's control socket");
        s.write_all(format!("{cmd}\n").as_bytes()).expect("send");
        let mut line = String::new();
        BufReader::new(&s).read_line(&mut line).expect("reply");
        assert_eq!(line.trim(), "ok", "emulator refused {cmd:?}");
    }

    /// The emulator's state file.
    pub fn state(&self) -> serde_json::Value {
        for _ in 0..20 {
            if let Ok(text) = std::fs::read_to_string(self.path("state.json")) {
                if let Ok(v) = serde_json::from_str(&text) {
                    return v;
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("cannot read the emulator state");
    }

    /// The recordings written so far, sorted by name.
    pub fn recordings(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = std::fs::read_dir(self.out())
            .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
            .unwrap_or_default();
        v.retain(|p| p.extension().is_some_and(|e| e == "mcap"));
        v.sort();
        v
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.emu.kill();
        let _ = self.emu.wait();
    }
}

/// Ask the daemon on `rig` (its control socket is `rims-daemon.sock` in the rig's folder, see
/// [`Rig::config`]) for its `status` reply body.
pub fn control_status(rig: &Rig) -> serde_json::Value {
    use std::io::{BufRead, BufReader, Write};
    let mut s = std::os::unix::net::UnixStream::connect(rig.path("rims-daemon.sock"))
        .expect("connect to the daemon's control socket");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    s.write_all(b"{\"cmd\":\"status\"}\n").expect("send");
    let mut line = String::new();
    BufReader::new(&s).read_line(&mut line).expect("reply");
    let v: serde_json::Value = serde_json::from_str(line.trim()).expect("JSON reply");
    assert_eq!(v["ok"], true, "{v}");
    v["status"].clone()
}

/// A running daemon with its log in the rig's folder.
pub struct Daemon {
    child: Option<Child>,
    log: PathBuf,
}

impl Daemon {
    /// Start `rims-daemon run --config CONFIG` for `rig`.
    pub fn start(rig: &Rig, config: &Path) -> Daemon {
        Self::start_with_env(rig, config, &[])
    }

    /// Start with extra environment variables.
    pub fn start_with_env(rig: &Rig, config: &Path, env: &[(&str, &str)]) -> Daemon {
        Self::start_wrapped(rig, config, env, &[])
    }

    /// Start through a wrapper command (e.g. `["prlimit", "--fsize=100000", "--"]`), which
    /// must `exec` the daemon (so that signals and the exit status are the daemon's).
    pub fn start_wrapped(
        rig: &Rig,
        config: &Path,
        env: &[(&str, &str)],
        wrapper: &[&str],
    ) -> Daemon {
        let log = rig.path("daemon.log");
        let mut cmd = match wrapper.split_first() {
            Some((w, args)) => {
                let mut c = Command::new(w);
                c.args(args).arg(&bins().0);
                c
            }
            None => Command::new(&bins().0),
        };
        let child = cmd
            .args(["run", "--config"])
            .arg(config)
            .envs(env.iter().copied())
            .env("RIMS_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log"))
            .spawn()
            .expect("start rims-daemon");
        Daemon {
            child: Some(child),
            log,
        }
    }

    /// The daemon's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Wait until the log contains `needle` (panics with the log after `timeout`).
    pub fn wait_log(&self, needle: &str, timeout: Duration) {
        let start = Instant::now();
        while !self.log().contains(needle) {
            if start.elapsed() > timeout {
                panic!(
                    "daemon log lacks {needle:?} after {timeout:?}:\n{}",
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Wait for READY.
    pub fn wait_ready(&self) {
        self.wait_log("ready (", Duration::from_secs(10));
    }

    /// Send a signal (`"TERM"`, `"KILL"`).
    pub fn signal(&self, sig: &str) {
        let pid = self.child.as_ref().expect("running").id().to_string();
        let status = Command::new("kill")
            .args([&format!("-{sig}"), &pid])
            .status()
            .expect("run kill");
        assert!(status.success());
    }

    /// Wait for the process to end (panics after `timeout`).
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let child = self.child.as_mut().expect("running");
        let start = Instant::now();
        loop {
            if let Some(s) = child.try_wait().expect("try_wait") {
                self.child = None;
                return s;
            }
            if start.elapsed() > timeout {
                let _ = child.kill();
                panic!("daemon did not exit within {timeout:?}:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGTERM and wait.
    pub fn stop(&mut self) -> ExitStatus {
        self.signal("TERM");
        self.wait(Duration::from_secs(10))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Some(c) = self.child.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Poll `f` until true (panics after `timeout`).
pub fn wait_for(timeout: Duration, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(
            start.elapsed() < timeout,
            "condition not met within {timeout:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Everything the tolerant reader returns from a recording, and its warnings.
pub fn read_all(path: &Path) -> (Vec<Record>, Vec<String>) {
    let mut r = RecordingReader::open(path).expect("open recording");
    let mut out = Vec::new();
    for rec in r.by_ref() {
        match rec {
            Ok(x) => out.push(x),
            Err(_) => break,
        }
    }
    let w = r.warnings();
    (out, w)
}

/// Sample times (ns) of one IMU.
pub fn imu_times(records: &[Record], imu: rims_core::sample::ImuId) -> Vec<u64> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Imu { imu: i, sample, .. } if *i == imu => Some(sample.t.0),
            _ => None,
        })
        .collect()
}

/// Largest gap between consecutive times, seconds.
pub fn max_gap_s(times: &[u64]) -> f64 {
    times
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]) as f64 * 1e-9)
        .fold(0.0, f64::max)
}

/// One decoded `/status` record (`rims_msgs/msg/DaemonStatus`).
#[derive(Debug, Clone)]
pub struct Status {
    pub t_ns: u64,
    pub state: String,
    pub connected: Vec<bool>,
    pub frames: Vec<u64>,
    pub checksum_errors: Vec<u64>,
    pub resyncs: Vec<u64>,
    pub sequence_gaps: Vec<u64>,
    pub samples_lost: Vec<u64>,
    pub queue_drops: Vec<u64>,
    pub reconnects: Vec<u64>,
    pub last_frame_age_s: Vec<f64>,
    pub latency_p99_ms: Vec<f64>,
    pub commanded_rate_rad_s: f64,
    pub measured_rate_rad_s: f64,
    pub faults: Vec<String>,
    pub events: Vec<String>,
    pub clock_source: Vec<String>,
    pub clock_skew_ppm: Vec<f64>,
    pub clock_offset_ns: Vec<i64>,
    pub clock_envelope_us: Vec<f64>,
    pub clock_latency_mean_ms: Vec<f64>,
    pub clock_latency_max_ms: Vec<f64>,
}

/// Every `/status` record that can be read from `path` (a truncated file yields those
/// before the damage).
pub fn statuses(path: &Path) -> Vec<Status> {
    let bytes = std::fs::read(path).expect("read recording");
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap stream") {
        let Ok(m) = m else { break };
        if m.channel.topic != "/status" {
            continue;
        }
        out.push(decode_status(&m.data).expect("decode /status"));
    }
    out
}

fn decode_status(data: &[u8]) -> Result<Status, rims_record::cdr::CdrError> {
    let mut d = Decoder::new(data)?;
    let t = d.time()?;
    let state = d.string()?.to_string();
    let n = d.u32()?;
    for _ in 0..n {
        d.string()?;
    }
    let n = d.u32()?;
    let connected = (0..n).map(|_| d.bool()).collect::<Result<Vec<_>, _>>()?;
    let mut u64s = || -> Result<Vec<u64>, rims_record::cdr::CdrError> {
        let n = d.u32()?;
        (0..n).map(|_| d.u64()).collect()
    };
    let frames = u64s()?;
    let checksum_errors = u64s()?;
    let resyncs = u64s()?;
    let sequence_gaps = u64s()?;
    let samples_lost = u64s()?;
    let queue_drops = u64s()?;
    let reconnects = u64s()?;
    let f64s = |d: &mut Decoder| -> Result<Vec<f64>, rims_record::cdr::CdrError> {
        let n = d.u32()?;
        (0..n).map(|_| d.f64()).collect()
    };
    let last_frame_age_s = f64s(&mut d)?;
    let latency_p99_ms = f64s(&mut d)?;
    let commanded_rate_rad_s = d.f64()?;
    let measured_rate_rad_s = d.f64()?;
    let strings = |d: &mut Decoder| -> Result<Vec<String>, rims_record::cdr::CdrError> {
        let n = d.u32()?;
        (0..n).map(|_| d.string().map(str::to_string)).collect()
    };
    let faults = strings(&mut d)?;
    let events = strings(&mut d)?;
    let clock_source = strings(&mut d)?;
    let clock_skew_ppm = f64s(&mut d)?;
    let n = d.u32()?;
    let clock_offset_ns = (0..n).map(|_| d.i64()).collect::<Result<Vec<_>, _>>()?;
    let clock_envelope_us = f64s(&mut d)?;
    let clock_latency_mean_ms = f64s(&mut d)?;
    let clock_latency_max_ms = f64s(&mut d)?;
    Ok(Status {
        t_ns: t.0,
        state,
        connected,
        frames,
        checksum_errors,
        resyncs,
        sequence_gaps,
        samples_lost,
        queue_drops,
        reconnects,
        last_frame_age_s,
        latency_p99_ms,
        commanded_rate_rad_s,
        measured_rate_rad_s,
        faults,
        events,
        clock_source,
        clock_skew_ppm,
        clock_offset_ns,
        clock_envelope_us,
        clock_latency_mean_ms,
        clock_latency_max_ms,
    })
}

/// Whether the file has its summary section (closed cleanly).
pub fn has_summary(path: &Path) -> bool {
    let bytes = std::fs::read(path).expect("read recording");
    matches!(mcap::Summary::read(&bytes), Ok(Some(_)))
}
