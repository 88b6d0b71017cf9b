//! The operator's view (issue 16), with real clients against the emulated rig:
//!
//! * the control socket's push stream and run control (`rims-cli run start|stop|split`,
//!   `rims-cli note`), the `rims.run` record and `/note` in every file;
//! * `rims-bridge`: a Foxglove WebSocket client written from the protocol specification
//!   receives `/nav/pose` at the configured rate, byte-identical to the recording; the
//!   operator page's socket refuses control frames without the token and forwards them with
//!   it; bad clients (100 idle connections, an oversized frame, malformed JSON, a page that
//!   never reads) leave the recording without gaps;
//! * the page in headless Chromium (driven over the DevTools protocol): the position moves
//!   with the emulated trolley at ≥ 10 updates a second, Mark with the token puts a
//!   `/control_point` into the recording, a raw frame without the token is refused; the
//!   screenshot in `docs/operator.md` is taken here.
//!
//! Under `CI=true` a missing Chromium fails the test instead of skipping it.

use crate::daemon_support;

use base64::Engine as _;
use daemon_support::*;
use rims_record::run::{decode_note, RunRecord, RUN_METADATA_NAME};
use rims_record::{ReadOptions, RecordingReader};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tungstenite::{Message, WebSocket};

const EMU_200HZ: [&str; 4] = ["--imu-rate-hz", "200", "--mcu-rate-hz", "200"];

/// The `rims.run` records of a file, in file order.
fn run_records(path: &Path) -> Vec<RunRecord> {
    let bytes = std::fs::read(path).expect("read recording");
    mcap::read::LinearReader::new(&bytes)
        .expect("mcap")
        .filter_map(|r| match r.expect("record") {
            mcap::records::Record::Metadata(m) if m.name == RUN_METADATA_NAME => {
                Some(RunRecord::from_metadata(&m.metadata).expect("rims.run"))
            }
            _ => None,
        })
        .collect()
}

/// `(topic, log_time_ns, payload)` of every message on `topics`.
fn messages(path: &Path, topics: &[&str]) -> Vec<(String, u64, Vec<u8>)> {
    let mut r = RecordingReader::open_with(path, ReadOptions::default()).expect("open");
    let mut v = Vec::new();
    while let Some(m) = r.next_raw() {
        let m = m.expect("message");
        if topics.contains(&m.channel.topic.as_str()) {
            v.push((m.channel.topic.clone(), m.log_time.0, m.data.to_vec()));
        }
    }
    v
}

fn cli(rig: &Rig, args: &[&str]) -> std::process::Output {
    Command::new(&bins().2)
        .args(args)
        .arg("--socket")
        .arg(rig.path("rims-daemon.sock"))
        .output()
        .expect("run rims-cli")
}

fn request(rig: &Rig, req: &Value) -> Value {
    let mut s = UnixStream::connect(rig.path("rims-daemon.sock")).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    s.write_all(format!("{req}\n").as_bytes()).unwrap();
    let mut line = String::new();
    BufReader::new(&s).read_line(&mut line).expect("reply");
    serde_json::from_str(&line).expect("JSON reply")
}

/// A watcher on the control socket, collecting its lines on a thread.
struct Watcher {
    lines: std::sync::Arc<std::sync::Mutex<Vec<(Instant, Value)>>>,
}

impl Watcher {
    fn start(rig: &Rig, topics: &[&str]) -> (Watcher, Value) {
        let s = UnixStream::connect(rig.path("rims-daemon.sock")).expect("connect");
        let mut w = s.try_clone().unwrap();
        w.write_all(format!("{}\n", json!({"cmd": "watch", "topics": topics})).as_bytes())
            .unwrap();
        let mut reader = BufReader::new(s);
        let mut first = String::new();
        reader.read_line(&mut first).unwrap();
        let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let l2 = std::sync::Arc::clone(&lines);
        std::thread::spawn(move || {
            let _keep = w;
            for line in reader.lines() {
                let Ok(line) = line else { break };
                let v: Value = serde_json::from_str(&line).expect("JSON line");
                l2.lock().unwrap().push((Instant::now(), v));
            }
        });
        (Watcher { lines }, serde_json::from_str(&first).unwrap())
    }

    fn of(&self, topic: &str) -> Vec<(Instant, Value)> {
        self.lines
            .lock()
            .unwrap()
            .iter()
            .filter(|(_, v)| v["topic"] == topic)
            .cloned()
            .collect()
    }
}

#[test]
fn push_stream_and_run_control_with_the_run_record() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let cfg = rig.config(
        "rims",
        &[
            ("recording", "autostart = false"),
            ("rotation", "stop_with_recording = true"),
        ],
    );
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    let commanded = |rig: &Rig| {
        control_status(rig)["platforms"]["commanded_rate_rad_s"]
            .as_f64()
            .unwrap()
    };
    let full = 180f64.to_radians();
    // rotation.stop_with_recording: the platforms stand until the run starts
    assert_eq!(commanded(&rig), 0.0);

    let hello = request(&rig, &json!({"cmd": "hello"}));
    assert_eq!(hello["ok"], true, "{hello}");
    assert_eq!(hello["hello"]["protocol"], 1);
    assert!(hello["hello"]["course"]["control_points"]
        .as_array()
        .is_some_and(|c| !c.is_empty()));
    let bad = request(&rig, &json!({"cmd": "watch", "topics": ["nonsense"]}));
    assert_eq!(bad["ok"], false);
    assert!(bad["error"]
        .as_str()
        .unwrap()
        .contains("unknown watch topic"));

    let (watch, ok) = Watcher::start(&rig, &["pose", "status", "mark", "run", "record"]);
    assert_eq!(ok["ok"], true, "{ok}");
    // Not recording: no file, marks and notes refused, with the reason.
    let st = control_status(&rig);
    assert_eq!(st["recording"]["active"], false, "{st}");
    assert!(rig.recordings().is_empty());
    let m = request(&rig, &json!({"cmd": "mark", "id": 3}));
    assert!(
        m["error"].as_str().unwrap().contains("not recording"),
        "{m}"
    );
    let o = cli(&rig, &["note", "too", "early"]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("not recording"));

    std::thread::sleep(Duration::from_secs(3));
    let o = cli(&rig, &["run", "start"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    wait_for(Duration::from_secs(5), || {
        (commanded(&rig) - full).abs() < 1e-9
    });
    let o = cli(&rig, &["run", "start"]);
    assert!(
        !o.status.success(),
        "a second start while recording is refused"
    );
    std::thread::sleep(Duration::from_millis(800));
    let o = cli(&rig, &["note", "rail", "joint", "at", "CP2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let m = request(&rig, &json!({"cmd": "mark", "id": 5}));
    assert_eq!(m["ok"], true, "{m}");
    std::thread::sleep(Duration::from_millis(800));
    let o = cli(&rig, &["run", "split"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let st = control_status(&rig);
    assert_eq!(st["recording"]["run"]["part"], 1, "{st}");
    assert_eq!(st["recording"]["run"]["notes"], 1, "{st}");
    assert!(st["clock"].is_string());
    let a = &st["live"]["alignment"];
    assert!(
        a["phase"].is_string() && a["ok_to_move"].is_boolean(),
        "{a}"
    );
    let n = request(&rig, &json!({"cmd": "note", "text": "second part"}));
    assert_eq!(n["ok"], true, "{n}");
    std::thread::sleep(Duration::from_millis(800));
    let o = cli(&rig, &["run", "stop"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = cli(&rig, &["run", "stop"]);
    assert!(!o.status.success(), "stop while stopped is refused");
    assert_eq!(control_status(&rig)["recording"]["active"], false);
    wait_for(Duration::from_secs(5), || commanded(&rig) == 0.0);
    std::thread::sleep(Duration::from_millis(500));
    assert!(cli(&rig, &["run", "start"]).status.success());
    std::thread::sleep(Duration::from_millis(800));
    assert!(d.stop().success(), "{}", d.log());

    // The push stream: poses at the live rate, decimated records, the run's changes.
    let poses = watch.of("pose");
    let span = poses
        .last()
        .unwrap()
        .0
        .duration_since(poses[0].0)
        .as_secs_f64();
    let rate = (poses.len() - 1) as f64 / span;
    eprintln!("watch: pose lines at {rate:.2} Hz");
    assert!((15.0..=26.0).contains(&rate), "pose lines at {rate:.1} Hz");
    let p = &poses.last().unwrap().1;
    for m in ["zupt", "rims_single", "rims_pair", "encoder", "fused"] {
        assert!(p["poses"].get(m).is_some(), "{p}");
    }
    let records = watch.of("record");
    let imu1: Vec<u64> = records
        .iter()
        .filter(|(_, v)| v["channel"] == "/imu1/data_raw")
        .map(|(_, v)| v["log_time_ns"].as_u64().unwrap())
        .collect();
    let imu_span = (imu1.last().unwrap() - imu1[0]) as f64 * 1e-9;
    let imu_rate = (imu1.len() - 1) as f64 / imu_span;
    eprintln!("watch: /imu1 records at {imu_rate:.2} Hz");
    assert!(
        imu_rate <= 50.5 && imu_rate > 35.0,
        "/imu1 records at {imu_rate:.1} Hz"
    );
    let runs: Vec<String> = watch
        .of("run")
        .iter()
        .map(|(_, v)| v["action"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        runs,
        ["start", "note", "split", "note", "stop", "start"],
        "{runs:?}"
    );
    assert!(watch.of("mark").iter().any(|(_, v)| v["id"] == 5));
    assert!(!watch.of("status").is_empty());

    // The files: run 1 in two parts, run 2 in one; rims.run at the start and end of each.
    let files = rig.recordings();
    assert_eq!(files.len(), 3, "{files:?}");
    let runs: Vec<Vec<RunRecord>> = files.iter().map(|f| run_records(f)).collect();
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(r.len(), 2, "file {i}: {r:?}");
        assert!(!r[0].complete && r[1].complete);
        assert!(
            ["synchronized", "unsynchronized", "before_build", "unknown"]
                .contains(&r[1].clock.as_str())
        );
    }
    let (first, second, third) = (&runs[0][1], &runs[1][1], &runs[2][1]);
    assert_eq!(first.run_id, second.run_id);
    assert_ne!(first.run_id, third.run_id);
    assert_eq!((first.part, second.part, third.part), (0, 1, 0));
    let texts = |r: &RunRecord| r.notes.iter().map(|n| n.text.clone()).collect::<Vec<_>>();
    assert_eq!(texts(first), ["rail joint at CP2"]);
    assert_eq!(texts(second), ["rail joint at CP2", "second part"]);
    assert!(texts(third).is_empty());
    let notes = messages(&files[0], &["/note"]);
    assert_eq!(notes.len(), 1);
    let n = decode_note(&notes[0].2).unwrap();
    assert_eq!((n.t.0, n.text.as_str()), (notes[0].1, "rail joint at CP2"));
    assert_eq!(n, first.notes[0]);
    let marks = messages(&files[0], &["/control_point"]);
    assert_eq!(marks.len(), 1);
    assert!(has_summary(&files[1]) && has_summary(&files[2]));
}

/// `rims-bridge run` on the rig's configuration, with the addresses it bound.
struct Bridge {
    child: Child,
    log: PathBuf,
    page: String,
    foxglove: String,
}

impl Bridge {
    fn start(rig: &Rig, cfg: &Path) -> Bridge {
        let log = rig.path("bridge.log");
        let child = Command::new(common::bin("rims-bridge"))
            .args(["run", "--config"])
            .arg(cfg)
            .env("RIMS_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .expect("start rims-bridge");
        let mut b = Bridge {
            child,
            log,
            page: String::new(),
            foxglove: String::new(),
        };
        wait_for(Duration::from_secs(20), || {
            b.text().contains("operator page at")
        });
        let text = b.text();
        let line = text
            .lines()
            .find(|l| l.contains("operator page at"))
            .unwrap();
        let after = |key: &str| {
            let i = line.find(key).unwrap() + key.len();
            line[i..]
                .split(|c: char| c == '/' || c == ',' || c.is_whitespace())
                .next()
                .unwrap()
                .to_string()
        };
        b.page = after("http://");
        b.foxglove = after("ws://");
        // the daemon link is up once the first status arrives
        wait_for(Duration::from_secs(10), || {
            b.text().contains("following the daemon")
        });
        b
    }

    fn text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    fn stop(&mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn ws_connect(addr: &str, path: &str, subprotocol: Option<&str>) -> WebSocket<TcpStream> {
    use tungstenite::client::IntoClientRequest;
    let mut req = format!("ws://{addr}{path}").into_client_request().unwrap();
    if let Some(p) = subprotocol {
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", p.parse().unwrap());
    }
    let stream = TcpStream::connect(addr).expect("connect");
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let (ws, _) = tungstenite::client::client(req, stream).expect("WebSocket handshake");
    ws
}

fn read_json(ws: &mut WebSocket<TcpStream>) -> Value {
    loop {
        match ws.read().expect("read") {
            Message::Text(t) => return serde_json::from_str(t.as_str()).expect("JSON"),
            Message::Ping(_) | Message::Pong(_) => {}
            other => panic!("unexpected {other:?}"),
        }
    }
}

/// Read page messages until a `reply`.
fn page_reply(ws: &mut WebSocket<TcpStream>) -> Value {
    loop {
        let v = read_json(ws);
        if v["topic"] == "reply" {
            return v;
        }
    }
}

fn http_get(addr: &str, path: &str) -> (String, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    let (head, body) = out.split_once("\r\n\r\n").unwrap();
    (head.to_string(), body.to_string())
}

#[test]
fn bridge_serves_foxglove_and_the_page_and_contains_bad_clients() {
    let _g = serial();
    let rig = Rig::start(&EMU_200HZ);
    let cfg = rig.config("rims", &[("live", "pose_rate_hz = 20.0")]);
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    let mut bridge = Bridge::start(&rig, &cfg);
    let token = std::fs::read_to_string(rig.path("bridge.token")).unwrap();
    let token = token.trim();
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(rig.path("bridge.token"))
        .unwrap()
        .permissions()
        .mode();
    assert_eq!(mode & 0o777, 0o640, "token file mode {mode:o}");

    // The page: one self-contained document.
    let (head, body) = http_get(&bridge.page, "/");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(body.contains("<canvas") && body.contains("new WebSocket"));
    for external in ["src=", "href=", "@import", "url("] {
        assert!(!body.contains(external), "the page loads {external}…");
    }
    assert!(http_get(&bridge.page, "/nothing")
        .0
        .starts_with("HTTP/1.1 404"));

    // Bad clients first, kept open for the rest of the test.
    let idle: Vec<TcpStream> = (0..100)
        .map(|_| TcpStream::connect(&bridge.page).expect("idle connection"))
        .collect();
    let mut never_reads = ws_connect(&bridge.page, "/ws", None);
    never_reads.get_mut().set_read_timeout(None).unwrap();
    let mut oversized = ws_connect(&bridge.page, "/ws", None);
    let _ = oversized.send(Message::text("x".repeat(64 * 1024)));
    let closed = (0..50).any(|_| match oversized.read() {
        Err(_) | Ok(Message::Close(_)) => true,
        Ok(_) => false,
    });
    assert!(closed, "an oversized frame closes the connection");

    // A Foxglove WebSocket client, from the protocol specification.
    let mut fox = ws_connect(&bridge.foxglove, "/", Some("foxglove.sdk.v1"));
    let info = read_json(&mut fox);
    assert_eq!(info["op"], "serverInfo", "{info}");
    let mut channels: Vec<Value> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while !channels.iter().any(|c| c["topic"] == "/nav/pose") {
        assert!(
            Instant::now() < deadline,
            "no /nav/pose advertised: {channels:?}"
        );
        let v = read_json(&mut fox);
        if v["op"] == "advertise" {
            channels.extend(v["channels"].as_array().unwrap().iter().cloned());
        }
    }
    let pose = channels.iter().find(|c| c["topic"] == "/nav/pose").unwrap();
    assert_eq!(pose["encoding"], "cdr");
    assert_eq!(pose["schemaName"], "geometry_msgs/msg/PoseStamped");
    assert_eq!(pose["schemaEncoding"], "ros2msg");
    assert_eq!(
        pose["schema"].as_str().unwrap(),
        rims_record::schema::POSE_STAMPED_SCHEMA
    );
    fox.send(Message::text(
        json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": pose["id"]}]})
            .to_string(),
    ))
    .unwrap();

    // A page viewer alongside, and the control frames.
    let mut page = ws_connect(&bridge.page, "/ws", None);
    page.send(Message::text("{not json")).unwrap();
    let r = page_reply(&mut page);
    assert_eq!(r["ok"], false);
    assert!(r["error"].as_str().unwrap().contains("not JSON"), "{r}");
    page.send(Message::text(
        json!({"cmd": "mark", "id": 76, "req": 1}).to_string(),
    ))
    .unwrap();
    let r = page_reply(&mut page);
    assert_eq!(
        (r["ok"].clone(), r["req"].clone()),
        (json!(false), json!(1)),
        "{r}"
    );
    assert!(r["error"].as_str().unwrap().contains("token"), "{r}");
    let wrong = format!("{}x", &token[..token.len() - 1]);
    page.send(Message::text(
        json!({"cmd": "mark", "id": 76, "token": wrong, "req": 2}).to_string(),
    ))
    .unwrap();
    assert_eq!(page_reply(&mut page)["ok"], false);
    page.send(Message::text(
        json!({"cmd": "mark", "id": 77, "token": token, "req": 3}).to_string(),
    ))
    .unwrap();
    let r = page_reply(&mut page);
    assert_eq!(r["ok"], true, "{r}");
    assert_eq!(r["daemon"]["mark"]["id"], 77, "{r}");
    page.send(Message::text(
        json!({"cmd": "note", "text": "from the page", "token": token, "req": 4}).to_string(),
    ))
    .unwrap();
    assert_eq!(page_reply(&mut page)["ok"], true);

    // /nav/pose over Foxglove for 4 s, and the page's pose lines meanwhile.
    let mut received: Vec<(u64, Vec<u8>)> = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(4) {
        if let Message::Binary(b) = fox.read().expect("foxglove read") {
            assert_eq!(b[0], 0x01, "messageData");
            assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
            let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
            received.push((t, b[13..].to_vec()));
        }
    }
    let span = (received.last().unwrap().0 - received[0].0) as f64 * 1e-9;
    let fox_rate = (received.len() - 1) as f64 / span;
    eprintln!(
        "/nav/pose over Foxglove: {} messages at {fox_rate:.2} Hz",
        received.len()
    );
    assert!(
        (15.5..=26.0).contains(&fox_rate),
        "/nav/pose over Foxglove at {fox_rate:.1} Hz"
    );
    for (t, payload) in &received {
        let (stamp, frame, _) = rims_record::msg::decode_pose_stamped(payload).expect("decode");
        assert_eq!((stamp.0, frame), (*t, "map"));
    }
    let mut page_poses = 0;
    let t1 = Instant::now();
    page.get_mut()
        .set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    while t1.elapsed() < Duration::from_secs(2) {
        if let Ok(Message::Text(t)) = page.read() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap();
            if v["topic"] == "pose" {
                page_poses += 1;
            }
        }
    }
    eprintln!("{page_poses} pose lines in 2 s on the page socket");
    assert!(
        page_poses >= 30,
        "{page_poses} pose lines in 2 s on the page socket"
    );
    // The page that never read has been dropped by now or is still within its budget;
    // either way the others were served. Close everything.
    drop(idle);
    drop(never_reads);
    bridge.stop();
    assert!(d.stop().success(), "{}", d.log());

    // The recording: the mark and note, Foxglove's payloads byte for byte, no gap.
    let files = rig.recordings();
    assert_eq!(files.len(), 1);
    let recorded = messages(&files[0], &["/nav/pose", "/control_point", "/note"]);
    let cps: Vec<u32> = recorded
        .iter()
        .filter(|m| m.0 == "/control_point")
        .map(|m| rims_record::msg::decode_control_point(&m.2).unwrap().id)
        .filter(|&id| id == 76 || id == 77)
        .collect();
    assert_eq!(cps, [77], "only the mark with the token is recorded");
    assert!(recorded.iter().any(|m| m.0 == "/note"));
    let poses: std::collections::HashMap<u64, &Vec<u8>> = recorded
        .iter()
        .filter(|m| m.0 == "/nav/pose")
        .map(|m| (m.1, &m.2))
        .collect();
    for (t, payload) in &received {
        assert_eq!(
            poses.get(t),
            Some(&payload),
            "live /nav/pose at {t} differs from the file"
        );
    }
    let (records, _) = read_all(&files[0]);
    for imu in [
        rims_core::sample::ImuId::Imu1,
        rims_core::sample::ImuId::Imu2,
    ] {
        let gap = max_gap_s(&imu_times(&records, imu));
        assert!(gap < 0.1, "{imu:?}: gap of {gap:.3} s");
    }
    let last = statuses(&files[0]).pop().unwrap();
    assert_eq!(last.queue_drops, [0, 0, 0], "queue drops");
}

/// Chromium's executable, or `None` (outside CI) when it is not installed.
fn chromium() -> Option<PathBuf> {
    let p = PathBuf::from(std::env::var("RIMS_CHROMIUM").unwrap_or("/usr/bin/chromium".into()));
    if p.exists() {
        return Some(p);
    }
    assert!(
        std::env::var("CI").as_deref() != Ok("true"),
        "{} missing: .ci/run installs Debian's chromium",
        p.display()
    );
    eprintln!(
        "skipped: {} missing (apt-get install chromium)",
        p.display()
    );
    None
}

/// A page in headless Chromium, driven over the DevTools protocol.
struct Browser {
    child: Child,
    page: WebSocket<TcpStream>,
    next_id: u64,
    _profile: tempfile::TempDir,
}

impl Browser {
    fn open(exe: &Path, url: &str) -> Browser {
        let profile = tempfile::tempdir().unwrap();
        let child = Command::new(exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--hide-scrollbars",
                "--remote-debugging-port=0",
                "--window-size=430,1200",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start chromium");
        let port_file = profile.path().join("DevToolsActivePort");
        wait_for(Duration::from_secs(30), || {
            std::fs::read_to_string(&port_file).is_ok_and(|t| t.lines().count() >= 2)
        });
        let text = std::fs::read_to_string(&port_file).unwrap();
        let mut lines = text.lines();
        let port = lines.next().unwrap().to_string();
        let browser_path = lines.next().unwrap().to_string();
        let addr = format!("127.0.0.1:{port}");
        let mut browser = ws_connect(&addr, &browser_path, None);
        browser
            .send(Message::text(
                json!({"id": 1, "method": "Target.createTarget", "params": {"url": url}})
                    .to_string(),
            ))
            .unwrap();
        let target = loop {
            let v = read_json(&mut browser);
            if v["id"] == 1 {
                break v["result"]["targetId"].as_str().unwrap().to_string();
            }
        };
        let page = ws_connect(&addr, &format!("/devtools/page/{target}"), None);
        Browser {
            child,
            page,
            next_id: 1,
            _profile: profile,
        }
    }

    fn call(&mut self, method: &str, params: Value) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        self.page
            .send(Message::text(
                json!({"id": id, "method": method, "params": params}).to_string(),
            ))
            .unwrap();
        loop {
            let v = read_json(&mut self.page);
            if v["id"] == id {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
        }
    }

    /// Evaluate `expr` in the page (promises awaited) and return its JSON value.
    fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
        );
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn operator_page_in_chromium_follows_the_trolley_and_marks_with_the_token() {
    let Some(exe) = chromium() else { return };
    let _g = serial();
    // A short initial static period, so that the trolley moves within the test.
    let dir = tempfile::tempdir().unwrap();
    let scenario = dir.path().join("short.toml");
    std::fs::write(
        &scenario,
        "name = \"short-static\"\n[course]\ninitial_static_s = 75.0\n",
    )
    .unwrap();
    let mut args = EMU_200HZ.to_vec();
    let scenario_arg = scenario.display().to_string();
    args.extend(["--scenario", &scenario_arg]);
    let rig = Rig::start(&args);
    let cfg = rig.config(
        "rims",
        &[("live", "pose_rate_hz = 20.0\nalign_hold_s = 3.0")],
    );
    let mut d = Daemon::start(&rig, &cfg);
    d.wait_ready();
    let mut bridge = Bridge::start(&rig, &cfg);
    let token = std::fs::read_to_string(rig.path("bridge.token")).unwrap();
    let token = token.trim().to_string();

    let mut b = Browser::open(&exe, &format!("http://{}/#token={token}", bridge.page));
    wait_for(Duration::from_secs(20), || {
        b.eval("window.rimsStats ? window.rimsStats.poses : 0")
            .as_u64()
            .unwrap_or(0)
            > 0
    });
    // Updates pushed at the live rate: count them in the browser.
    let n0 = b.eval("window.rimsStats.poses").as_u64().unwrap();
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(3));
    let n1 = b.eval("window.rimsStats.poses").as_u64().unwrap();
    let rate = (n1 - n0) as f64 / t0.elapsed().as_secs_f64();
    eprintln!("the page showed {rate:.1} pose updates a second");
    assert!(
        rate >= 15.0,
        "the page shows {rate:.1} pose updates a second"
    );
    // The position on the page follows the trolley once it leaves CP1.
    let pos = |b: &mut Browser| {
        let v = b.eval("[window.rimsStats.last.x_m, window.rimsStats.last.y_m]");
        (v[0].as_f64().unwrap(), v[1].as_f64().unwrap())
    };
    let start = pos(&mut b);
    wait_for(Duration::from_secs(100), || {
        let p = pos(&mut b);
        (p.0 - start.0).hypot(p.1 - start.1) > 1.0
    });
    // The alignment was done before the trolley left: 75 s standing (from the emulator's
    // start, before the daemon's) cover the daemon's start on a loaded machine, the spin-up,
    // the settle criterion (3 rotation periods at 0.5 Hz = 6 s) and the 3 s hold, with the
    // suite's other tests running beside it (45 s were not always enough at a load of 12).
    let banner = b.eval("document.getElementById('align').textContent");
    assert_eq!(
        banner,
        "OK to move",
        "the daemon's live navigation: {}",
        control_status(&rig)["live"]
    );

    // Mark with the token (the page's own button).
    b.eval(
        "document.getElementById('markid').value = 42; document.getElementById('mark').click(); 0",
    );
    wait_for(Duration::from_secs(10), || {
        b.eval("window.rimsStats.replies.filter(r => r.cmd === 'mark' && r.ok).length")
            .as_u64()
            .unwrap_or(0)
            >= 1
    });
    // A raw control frame without the token, from the page's origin, is refused by the bridge.
    let refused = b.eval(
        "new Promise((ok) => { const s = new WebSocket('ws://' + location.host + '/ws'); \
         s.onopen = () => s.send(JSON.stringify({cmd: 'mark', id: 43, req: 9})); \
         s.onmessage = (e) => { const m = JSON.parse(e.data); \
           if (m.topic === 'reply') { s.close(); ok(m); } }; })",
    );
    assert_eq!(refused["ok"], false, "{refused}");
    assert!(
        refused["error"].as_str().unwrap().contains("token"),
        "{refused}"
    );

    // The screenshot of docs/operator.md.
    std::thread::sleep(Duration::from_secs(2));
    let shot = b.call("Page.captureScreenshot", json!({"format": "png"}));
    let png = base64::engine::general_purpose::STANDARD
        .decode(shot["data"].as_str().unwrap())
        .unwrap();
    assert!(png.starts_with(b"\x89PNG"));
    let target = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/operator-page.png");
    std::fs::write(&target, &png).unwrap();
    if std::env::var("RIMS_UPDATE_DOCS").as_deref() == Ok("1") {
        std::fs::write(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/img/operator-page.png"),
            &png,
        )
        .unwrap();
    }
    drop(b);
    bridge.stop();
    assert!(d.stop().success(), "{}", d.log());
    let files = rig.recordings();
    let cps: Vec<u32> = messages(&files[0], &["/control_point"])
        .iter()
        .map(|m| rims_record::msg::decode_control_point(&m.2).unwrap().id)
        .filter(|&id| id == 42 || id == 43)
        .collect();
    assert_eq!(
        cps,
        [42],
        "the page's mark is recorded, the raw frame is not"
    );
}
