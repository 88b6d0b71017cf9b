//! `rims-cli status`: ask the running daemon over its control socket (see
//! `docs/control-protocol.md`) for its health, and print it as a table or JSON; `--watch`
//! refreshes it.

use crate::exit::{fail, Failure};
use anyhow::Result;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The daemon's default control socket.
pub const DEFAULT_SOCKET: &str = "/run/rims/control.sock";
/// How long a reply may take.
const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// Arguments of `rims-cli status`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The daemon's control socket.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Print the daemon's status reply as JSON.
    #[arg(long)]
    pub json: bool,
    /// Refresh until interrupted (with --json: one JSON object per line).
    #[arg(long)]
    pub watch: bool,
    /// Seconds between refreshes with --watch.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub interval: f64,
    /// With --watch: stop after this many refreshes.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
}

/// A connection to the daemon's control socket.
pub struct Client {
    path: PathBuf,
    reader: BufReader<UnixStream>,
}

impl Client {
    /// Connect; an unreachable daemon is a [`Failure::Daemon`].
    pub fn connect(path: &Path) -> Result<Client> {
        let s = UnixStream::connect(path).map_err(|e| {
            fail(
                Failure::Daemon,
                format!(
                    "cannot reach the daemon at {}: {e} (is rims-daemon running? \
                     choose the socket with --socket)",
                    path.display()
                ),
            )
        })?;
        let lost = |e: std::io::Error| fail(Failure::Daemon, format!("{}: {e}", path.display()));
        s.set_read_timeout(Some(REPLY_TIMEOUT)).map_err(lost)?;
        s.set_write_timeout(Some(REPLY_TIMEOUT)).map_err(lost)?;
        Ok(Client {
            path: path.to_path_buf(),
            reader: BufReader::new(s),
        })
    }

    /// Send one request and return the reply's payload under `key`; an error reply is a
    /// [`Failure::Daemon`] carrying the daemon's message.
    pub fn request(&mut self, request: &Value, key: &str) -> Result<Value> {
        let p = self.path.display().to_string();
        let lost = |e: std::io::Error| {
            fail(
                Failure::Daemon,
                format!("{p}: connection to the daemon lost: {e}"),
            )
        };
        let mut line = request.to_string();
        line.push('\n');
        // A daemon that refuses the connection (too many clients) replies at once and
        // closes, so the write can fail with a broken pipe while its reply waits to be
        // read: read first, and report the write error only when there is no reply.
        let written = self.reader.get_mut().write_all(line.as_bytes());
        let mut reply = String::new();
        let read = self.reader.read_line(&mut reply);
        match (written, read) {
            (_, Ok(n)) if n > 0 => {}
            (Err(e), _) => return Err(lost(e)),
            (Ok(()), Err(e)) => return Err(lost(e)),
            (Ok(()), Ok(_)) => {
                return Err(fail(
                    Failure::Daemon,
                    format!("{p}: the daemon closed the connection without a reply"),
                ))
            }
        }
        let v: Value = serde_json::from_str(reply.trim()).map_err(|e| {
            fail(
                Failure::Daemon,
                format!("{p}: the daemon's reply is not JSON: {e}"),
            )
        })?;
        if v.get("ok") != Some(&Value::Bool(true)) {
            let msg = v
                .get("error")
                .and_then(Value::as_str)
                .unwrap_or("no reason given");
            return Err(fail(Failure::Daemon, format!("the daemon refused: {msg}")));
        }
        Ok(v.get(key).cloned().unwrap_or(Value::Null))
    }
}

/// Run `rims-cli status`.
pub fn run(args: Args) -> Result<()> {
    if !(args.interval.is_finite() && args.interval > 0.0) {
        return Err(fail(
            Failure::Usage,
            format!("--interval must be positive (got {})", args.interval),
        ));
    }
    let mut client = Client::connect(&args.socket)?;
    let tty = std::io::stdout().is_terminal();
    let mut shown: u64 = 0;
    loop {
        let status = client.request(&json!({"cmd": "status"}), "status")?;
        let text = if args.json {
            if args.watch {
                status.to_string()
            } else {
                serde_json::to_string_pretty(&status)?
            }
        } else {
            render(&status)
        };
        let mut out = std::io::stdout().lock();
        if args.watch && tty && !args.json {
            write!(out, "\x1b[H\x1b[2J")?;
        }
        writeln!(out, "{text}")?;
        out.flush()?;
        shown += 1;
        if !args.watch || args.count.is_some_and(|n| shown >= n) {
            return Ok(());
        }
        std::thread::sleep(Duration::from_secs_f64(args.interval));
    }
}

fn num(v: &Value) -> Option<f64> {
    v.as_f64()
}

fn fmt_bytes(b: f64) -> String {
    const UNITS: [&str; 5] = ["B", "kB", "MB", "GB", "TB"];
    let mut x = b;
    let mut i = 0;
    while x >= 1000.0 && i + 1 < UNITS.len() {
        x /= 1000.0;
        i += 1;
    }
    if i == 0 {
        format!("{x:.0} {}", UNITS[i])
    } else {
        format!("{x:.1} {}", UNITS[i])
    }
}

fn rate_deg_s(v: &Value) -> String {
    num(v).map_or("–".into(), |r| format!("{:.1} °/s", r.to_degrees()))
}

fn pose_text(v: &Value) -> Option<String> {
    Some(format!(
        "x {:.3} m, y {:.3} m, heading {:.2}°",
        num(&v["x_m"])?,
        num(&v["y_m"])?,
        num(&v["heading_deg"])?
    ))
}

/// The streams' clock mappings (device clock → host clock), one line per stream.
fn clocks_text(s: &Value) -> String {
    let mut o = String::from("clocks (device → host):\n");
    for st in s["streams"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
        let name = st["name"].as_str().unwrap_or("?");
        let c = &st["clock"];
        let Some(source) = c["source"].as_str() else {
            o.push_str(&format!("  {name:<6} no frames yet\n"));
            continue;
        };
        let mut line = format!("  {name:<6} {:<12}", source.replace('_', " "));
        if c["skew_estimated"].as_bool() == Some(true) {
            let skew = num(&c["skew_ppm"]).unwrap_or(f64::NAN);
            line.push_str(&format!(" skew {skew:+8.2} ppm"));
        } else {
            line.push_str(" skew estimating");
        }
        if let Some(off) = c["offset_ns"].as_i64() {
            let sign = if off < 0 { '-' } else { '+' };
            let a = off.unsigned_abs();
            line.push_str(&format!(
                ", offset {sign}{}.{:09} s",
                a / 1_000_000_000,
                a % 1_000_000_000
            ));
        }
        if let Some(env) = num(&c["envelope_us"]) {
            line.push_str(&format!(", envelope {env:.1} µs"));
        }
        if let (Some(mean), Some(max)) = (num(&c["latency_mean_ms"]), num(&c["latency_max_ms"])) {
            line.push_str(&format!(", latency mean {mean:.2} ms, max {max:.2} ms"));
        }
        line.push_str(&format!(" ({} bins)", c["bins"].as_u64().unwrap_or(0)));
        o.push_str(&line);
        o.push('\n');
    }
    o
}

/// The human-readable status.
pub fn render(s: &Value) -> String {
    let mut o = String::new();
    let state = s["state"].as_str().unwrap_or("?");
    o.push_str(&format!(
        "rims-daemon: {state} (up {:.1} s)\n",
        num(&s["uptime_s"]).unwrap_or(0.0)
    ));
    if let Some(trust) = s["host_clock"]["trust"].as_str() {
        let offset = num(&s["host_clock"]["wall_offset_ns"]).unwrap_or(0.0) * 1e-9;
        o.push_str(&match trust {
            "synchronized" => "host clock: synchronized".to_string(),
            "unsynchronized" => "host clock: NOT synchronized at start (no time service): dates may be wrong, files named by run number".to_string(),
            "before_build" => "host clock: before the build date at start: dates are wrong, files named by run number".to_string(),
            other => format!("host clock: {other} (unverified): files named by run number"),
        });
        if offset.abs() >= 0.5 {
            o.push_str(&format!(
                "; wall clock stepped {offset:+.1} s since start (stamps keep the start mapping)"
            ));
        }
        o.push('\n');
    }
    o.push_str(&format!(
        "{:<6} {:>4} {:>8} {:>10} {:>6} {:>6} {:>5} {:>6} {:>6} {:>6} {:>7} {:>7}\n",
        "stream",
        "conn",
        "rate Hz",
        "frames",
        "cksum",
        "resync",
        "gaps",
        "lost",
        "drops",
        "reconn",
        "age s",
        "p99 ms"
    ));
    for st in s["streams"].as_array().map(Vec::as_slice).unwrap_or(&[]) {
        let u = |k: &str| st[k].as_u64().unwrap_or(0);
        o.push_str(&format!(
            "{:<6} {:>4} {:>8.1} {:>10} {:>6} {:>6} {:>5} {:>6} {:>6} {:>6} {:>7} {:>7.2}\n",
            st["name"].as_str().unwrap_or("?"),
            if st["connected"].as_bool() == Some(true) {
                "yes"
            } else {
                "no"
            },
            num(&st["rate_hz"]).unwrap_or(0.0),
            u("frames"),
            u("checksum_errors"),
            u("resyncs"),
            u("sequence_gaps"),
            u("samples_lost"),
            u("queue_drops"),
            u("reconnects"),
            num(&st["last_frame_age_s"]).map_or("never".into(), |a| format!("{a:.3}")),
            num(&st["latency_p99_ms"]).unwrap_or(0.0),
        ));
    }
    o.push_str(&clocks_text(s));
    let p = &s["platforms"];
    o.push_str(&format!(
        "platforms: commanded {}, measured ω_rot {} (configured {})\n",
        rate_deg_s(&p["commanded_rate_rad_s"]),
        rate_deg_s(&p["measured_rate_rad_s"]),
        rate_deg_s(&p["configured_rate_rad_s"]),
    ));
    let r = &s["recording"];
    let run = &r["run"];
    o.push_str(&format!(
        "recording: {}{}, {}; free disk {}\n",
        if r["active"] == false {
            "stopped".to_string()
        } else {
            r["file"].as_str().unwrap_or("(no file yet)").to_string()
        },
        run["run_id"].as_str().map_or(String::new(), |id| format!(
            " (run {id}, part {}, {} notes)",
            run["part"], run["notes"]
        )),
        fmt_bytes(num(&r["bytes"]).unwrap_or(0.0)),
        num(&r["free_disk_bytes"]).map_or("unknown".into(), fmt_bytes),
    ));
    let l = &s["live"];
    if let Some(m) = l["alignment"]["message"].as_str() {
        o.push_str(&format!("alignment: {m}\n"));
    }
    if let Some(e) = l["error"].as_str() {
        o.push_str(&format!("live: off ({e})\n"));
    } else {
        let last = &l["last"];
        let pos = pose_text(&last["fused"])
            .map(|t| format!("fused {t}"))
            .or_else(|| pose_text(&last["rims_pair"]).map(|t| format!("rims_pair {t}")))
            .unwrap_or_else(|| "no estimate yet".into());
        o.push_str(&format!("live: {pos}"));
        if let Some(f) = num(&last["f_rot_hz"]) {
            o.push_str(&format!(
                "; ω_rot {}, filter at {f:.3} Hz",
                rate_deg_s(&last["omega_rot_rad_s"])
            ));
        }
        if last["stationary"].as_bool() == Some(true) {
            o.push_str("; standing");
        }
        let skipped = l["samples_skipped"].as_u64().unwrap_or(0);
        if skipped > 0 {
            o.push_str(&format!(
                "; {skipped} samples skipped (fell behind{})",
                if l["behind"].as_bool() == Some(true) {
                    ", still behind"
                } else {
                    ""
                }
            ));
        }
        o.push('\n');
    }
    let m = &s["marks"];
    match m["last"].as_object() {
        Some(last) => o.push_str(&format!(
            "marks: last {} ({}) at {}; next button id {}\n",
            last.get("id").and_then(Value::as_u64).unwrap_or(0),
            last.get("source").and_then(Value::as_str).unwrap_or("?"),
            last.get("time").and_then(Value::as_str).unwrap_or("?"),
            m["next_button_id"].as_u64().unwrap_or(0),
        )),
        None => o.push_str(&format!(
            "marks: none yet; next button id {}\n",
            m["next_button_id"].as_u64().unwrap_or(0)
        )),
    }
    if let Some(line) = super::guided::status_line(&s["calibration"]) {
        o.push_str(&line);
        o.push('\n');
    }
    let faults: Vec<&str> = s["faults"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    if faults.is_empty() {
        o.push_str("faults: none");
    } else {
        o.push_str("faults:");
        for f in faults {
            o.push_str(&format!("\n  {f}"));
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_a_sparse_status() {
        let t = render(&json!({"state": "starting", "streams": [], "live": {"last": null}}));
        assert!(t.starts_with("rims-daemon: starting"));
        assert!(t.contains("no estimate yet"));
        assert!(t.contains("faults: none"));
    }

    #[test]
    fn renders_the_host_clock_state() {
        let t = render(&json!({"state": "ok", "streams": [],
            "host_clock": {"trust": "unsynchronized", "wall_offset_ns": 3_600_000_000_000i64}}));
        assert!(t.contains("host clock: NOT synchronized"), "{t}");
        assert!(t.contains("files named by run number"), "{t}");
        assert!(
            t.contains("wall clock stepped +3600.0 s since start"),
            "{t}"
        );
        let t = render(&json!({"state": "ok", "streams": [],
            "host_clock": {"trust": "synchronized", "wall_offset_ns": 1000}}));
        assert!(t.contains("host clock: synchronized\n"), "{t}");
    }

    #[test]
    fn renders_clock_mappings() {
        let t = render(&json!({"state": "ok", "streams": [
            {"name": "imu1", "clock": {"source": "device", "skew_ppm": -50.04,
                "skew_estimated": true, "bins": 64, "offset_ns": 1_797_212_350_123_456_789i64,
                "envelope_us": 3.12, "latency_mean_ms": 2.5, "latency_max_ms": 4.99}},
            {"name": "imu2", "clock": {"source": "receive_time", "skew_ppm": 0.0,
                "skew_estimated": false, "bins": 1, "offset_ns": null}},
            {"name": "mcu", "clock": null},
        ]}));
        assert!(
            t.contains(
                "imu1   device       skew   -50.04 ppm, offset +1797212350.123456789 s, \
                 envelope 3.1 µs, latency mean 2.50 ms, max 4.99 ms (64 bins)"
            ),
            "{t}"
        );
        assert!(
            t.contains("imu2   receive time skew estimating (1 bins)"),
            "{t}"
        );
        assert!(t.contains("mcu    no frames yet"), "{t}");
    }

    #[test]
    fn unreachable_daemon_is_a_daemon_failure() {
        let err = match Client::connect(Path::new("/nonexistent/rims/control.sock")) {
            Err(e) => e,
            Ok(_) => panic!("connected to a socket that does not exist"),
        };
        let tagged = err.downcast_ref::<crate::exit::Tagged>().unwrap();
        assert_eq!(tagged.failure, Failure::Daemon);
    }
}
