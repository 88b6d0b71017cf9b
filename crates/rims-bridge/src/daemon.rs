//! The daemon's end: one `watch` connection on the control socket, re-opened after a
//! daemon restart, and one short connection per control command.

use crate::foxglove_out::Foxglove;
use crate::page::Hub;
use base64::Engine as _;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::path::Path;
use std::time::Duration;

/// Longest line taken from the daemon (a `status` line is a few kB).
const MAX_LINE_BYTES: usize = 1 << 20;
/// A watch that stays silent this long is taken for dead (the daemon sends a `status` line
/// every second).
const SILENCE: Duration = Duration::from_secs(10);

/// Follow the daemon forever: connect, `hello`, `watch`, dispatch every line; on any failure
/// tell the pages and try again a second later.
pub fn watch_forever(socket: &Path, hub: &Hub, fox: &Foxglove) {
    let mut told_down = false;
    loop {
        match watch_once(socket, hub, fox) {
            Ok(()) => tracing::info!("the daemon closed the watch; reconnecting"),
            Err(e) if !told_down => tracing::warn!("daemon link: {e}; retrying every second"),
            Err(_) => {}
        }
        if !told_down {
            hub.set_link(false);
            told_down = true;
        }
        std::thread::sleep(Duration::from_secs(1));
        if UnixStream::connect(socket).is_ok() {
            told_down = false;
        }
    }
}

fn watch_once(socket: &Path, hub: &Hub, fox: &Foxglove) -> std::io::Result<()> {
    let s = UnixStream::connect(socket)?;
    s.set_read_timeout(Some(SILENCE))?;
    s.set_write_timeout(Some(Duration::from_secs(5)))?;
    let mut reader = BufReader::new(s.try_clone()?);
    let mut w = s;
    let mut line = String::new();
    w.write_all(b"{\"cmd\":\"hello\"}\n")?;
    read_line(&mut reader, &mut line)?;
    let hello: Value = serde_json::from_str(&line).unwrap_or(Value::Null);
    if hello["ok"] != true {
        return Err(std::io::Error::other(format!(
            "hello refused: {}",
            line.trim()
        )));
    }
    hub.set_hello(&hello["hello"]);
    w.write_all(b"{\"cmd\":\"watch\"}\n")?;
    read_line(&mut reader, &mut line)?;
    if !line.contains("\"ok\":true") {
        return Err(std::io::Error::other(format!(
            "watch refused: {}",
            line.trim()
        )));
    }
    hub.set_link(true);
    tracing::info!("following the daemon at {}", socket.display());
    loop {
        if read_line(&mut reader, &mut line)? == 0 {
            return Ok(());
        }
        dispatch(line.trim_end(), hub, fox);
    }
}

fn read_line(r: &mut BufReader<UnixStream>, line: &mut String) -> std::io::Result<usize> {
    line.clear();
    let n = r.by_ref().take(MAX_LINE_BYTES as u64).read_line(line)?;
    if n > 0 && !line.ends_with('\n') {
        return Err(std::io::Error::other("over-long line from the daemon"));
    }
    Ok(n)
}

/// `record` lines go to Foxglove, the others to the pages.
fn dispatch(line: &str, hub: &Hub, fox: &Foxglove) {
    if line.starts_with("{\"topic\":\"record\"") {
        let Ok(v) = serde_json::from_str::<Value>(line) else {
            return;
        };
        let (Some(channel), Some(schema), Some(t), Some(cdr)) = (
            v["channel"].as_str(),
            v["schema"].as_str(),
            v["log_time_ns"].as_u64(),
            v["cdr"].as_str(),
        ) else {
            return;
        };
        if let Ok(bytes) = base64::engine::general_purpose::STANDARD.decode(cdr) {
            fox.log(channel, schema, t, &bytes);
        }
        return;
    }
    let Ok(v) = serde_json::from_str::<Value>(line) else {
        return;
    };
    if let Some(topic) = v["topic"].as_str() {
        hub.publish(topic, line);
    }
}

/// Send one command to the daemon on its own connection and return its reply.
pub fn command(socket: &Path, request: &Value) -> Value {
    let run = || -> std::io::Result<Value> {
        let mut s = UnixStream::connect(socket)?;
        s.set_write_timeout(Some(Duration::from_secs(5)))?;
        // run commands close and open files: the daemon allows them 10 s
        s.set_read_timeout(Some(Duration::from_secs(12)))?;
        let mut req = request.to_string();
        req.push('\n');
        s.write_all(req.as_bytes())?;
        let mut reader = BufReader::new(s);
        let mut line = String::new();
        read_line(&mut reader, &mut line)?;
        serde_json::from_str(&line).map_err(std::io::Error::other)
    };
    run().unwrap_or_else(|e| json!({"ok": false, "error": format!("daemon unreachable: {e}")}))
}
