//! The control socket: a Unix stream socket (`/run/rims/control.sock` by default, mode 0660,
//! group configurable; there is no network listener) speaking line-delimited JSON, one
//! request per line, one reply per line. The protocol is documented in
//! `docs/control-protocol.md`; `rims-cli status` and `rims-cli mark` are its clients.
//!
//! ```text
//! → {"cmd":"status"}
//! ← {"ok":true,"status":{"state":"ok","streams":[…],"platforms":{…},"recording":{…},"live":{…},…}}
//! → {"cmd":"mark","id":12}
//! ← {"ok":true,"mark":{"id":12,"t_ns":1765700000123456789,"time":"2026-12-14T02:40:00.123456789Z"}}
//! → {"cmd":"run","action":"split"}
//! ← {"ok":true,"run":{"action":"split","run_id":"rims-20261214-023000","part":1,"file":…}}
//! → {"cmd":"watch","topics":["pose","status"]}
//! ← {"ok":true,"watch":{"protocol":1,"topics":["pose","status"]}}
//! ← {"topic":"pose","t_ns":…,"stationary":true,"poses":{"fused":{…},…},"alignment":{…}}
//! ← …  (JSON lines until the client leaves)
//! ```
//!
//! Each command is one arm of [`handle_line`]'s match with its own function; commands that
//! act on the recording go to the writer thread through a bounded queue ([`MarkRequest`],
//! [`RunRequest`]) and wait for its answer.
//!
//! Acquisition never waits for a client: the socket is served by its own threads (an accept
//! loop and one thread per client, at most [`ControlConfig::max_clients`]), every read and
//! write has a deadline ([`ControlConfig::client_timeout_s`]), lines are bounded
//! ([`MAX_LINE_BYTES`]), and marks reach the writer thread through a bounded queue with
//! `try_send`. A client that stalls is dropped when its deadline passes.

use crate::hostclock;
use crate::live::LiveShared;
use crate::push::{Push, Topic, Topics, WATCH_QUEUE_CAPACITY};
use crate::status::{Health, PortId};
use crossbeam_channel::{Receiver, Sender, TrySendError};
use rims_core::sample::ControlPointMark;
use rims_core::time::TimestampNs;
use serde::Deserialize;
use serde_json::{json, Value};
use std::io::{self, Read, Write};
use std::os::unix::fs::PermissionsExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Default path of the control socket.
pub const DEFAULT_SOCKET_PATH: &str = "/run/rims/control.sock";
/// Longest request line accepted, bytes (newline excluded). Longer lines get an error reply
/// and the connection is closed.
pub const MAX_LINE_BYTES: usize = 4096;
/// Capacity of the queue of marks waiting for the writer thread.
pub const MARK_QUEUE_CAPACITY: usize = 16;
/// How long a `mark` request waits for the writer to confirm the mark is recorded.
const MARK_REPLY_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest wait of the accept loop for a connection (also its stop latency); a client is
/// accepted as soon as it connects.
const ACCEPT_POLL: Duration = Duration::from_millis(200);
/// How long a connection over `max_clients` waits for a slot before it is refused.
const BUSY_GRACE: Duration = Duration::from_millis(100);
/// Minimum window of the stream-rate estimate.
const RATE_WINDOW: Duration = Duration::from_secs(1);
/// Version of the protocol (`hello`); bumped when a reply or line changes incompatibly.
pub const PROTOCOL_VERSION: u32 = 1;
/// The commands, as listed in error replies and `hello`.
pub const COMMANDS: [&str; 8] = [
    "hello",
    "ping",
    "status",
    "mark",
    "run",
    "note",
    "watch",
    "calibration",
];
/// Longest operator note, bytes.
pub const MAX_NOTE_BYTES: usize = 1000;
/// Capacity of the queue of run commands waiting for the writer thread.
pub const RUN_QUEUE_CAPACITY: usize = 8;
/// How long a run command waits for the writer (closing and opening a file included).
const RUN_REPLY_TIMEOUT: Duration = Duration::from_secs(10);
/// Period of the `status` lines of a watch.
const WATCH_STATUS_PERIOD: Duration = Duration::from_secs(1);
/// A watcher's lines are written in one batch this often (the push stream's added latency).
pub const WATCH_FLUSH_PERIOD: Duration = Duration::from_millis(50);

/// `[control]` in the daemon configuration.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Serve the control socket (default true).
    pub enabled: bool,
    /// Socket path (default `/run/rims/control.sock`).
    pub socket: PathBuf,
    /// Group owning the socket (name or numeric id); members may connect (mode 0660).
    /// Default: the daemon's own group.
    pub group: Option<String>,
    /// A client is dropped when it has not completed a request line for this long, s.
    pub client_timeout_s: f64,
    /// Clients served at once; more are refused with an error reply.
    pub max_clients: usize,
    /// Id of the first control point marked with the MCU's button; each press takes the
    /// next id, and a mark requested over the socket with id `N` makes the next press `N+1`.
    pub first_button_mark_id: u32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            socket: PathBuf::from(DEFAULT_SOCKET_PATH),
            group: None,
            client_timeout_s: 5.0,
            max_clients: 8,
            first_button_mark_id: 1,
        }
    }
}

impl ControlConfig {
    /// Check the values: `(dotted key, reason)` of the first problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.client_timeout_s.is_finite() && self.client_timeout_s > 0.0) {
            return Err(("control.client_timeout_s", "must be positive".into()));
        }
        if self.max_clients == 0 {
            return Err(("control.max_clients", "must be at least 1".into()));
        }
        if self.socket.as_os_str().is_empty() {
            return Err(("control.socket", "must not be empty".into()));
        }
        Ok(())
    }
}

/// A mark requested over the socket, on its way to the writer thread.
pub struct MarkRequest {
    /// The mark (its time is when the request arrived).
    pub mark: ControlPointMark,
    /// The writer's answer: `Ok` once written to the recording.
    pub reply: Sender<Result<(), String>>,
}

/// A run command for the writer thread.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RunCommand {
    /// Open a new run (refused while recording).
    Start,
    /// Close the file (refused while stopped).
    Stop,
    /// Close the file and continue the run in the next part.
    Split,
    /// Record an operator note (on `/note` and in `rims.run`).
    Note(String),
    /// Begin a guided calibration (refused while one is going on).
    CalibrationStart,
    /// Abort the guided calibration (its file is kept, nothing is computed).
    CalibrationAbort,
}

impl RunCommand {
    /// The action's name in replies and `run` lines.
    pub fn name(&self) -> &'static str {
        match self {
            RunCommand::Start => "start",
            RunCommand::Stop => "stop",
            RunCommand::Split => "split",
            RunCommand::Note(_) => "note",
            RunCommand::CalibrationStart => "start",
            RunCommand::CalibrationAbort => "abort",
        }
    }
}

/// A run command on its way to the writer thread.
pub struct RunRequest {
    /// What to do.
    pub cmd: RunCommand,
    /// The writer's answer: the reply body, or why it was refused.
    pub reply: Sender<Result<Value, String>>,
}

/// What the writer thread publishes about the current file (read by `status`).
#[derive(Default)]
pub struct RecordingInfo {
    path: Mutex<PathBuf>,
    bytes: AtomicU64,
    /// A file is open (a run is going on); shared with the platform controller.
    pub active: Arc<AtomicBool>,
    run: Mutex<Option<(String, u32, usize)>>,
    /// Id the next button press will take.
    pub next_button_id: AtomicU32,
    last_mark: Mutex<Option<(u32, TimestampNs, &'static str)>>,
}

impl RecordingInfo {
    /// Update the current file and its size (allocates only when the file changes).
    pub fn set_file(&self, path: &Path, bytes: u64) {
        self.bytes.store(bytes, Ordering::Relaxed);
        let mut p = self.path.lock().unwrap_or_else(|e| e.into_inner());
        if p.as_path() != path {
            *p = path.to_path_buf();
        }
    }

    /// Note a recorded mark (`source`: `"socket"` or `"button"`).
    pub fn note_mark(&self, id: u32, t: TimestampNs, source: &'static str) {
        *self.last_mark.lock().unwrap_or_else(|e| e.into_inner()) = Some((id, t, source));
    }

    /// Set the current run: `(run id, part, notes so far)`, `None` when stopped.
    pub fn set_run(&self, run: Option<(String, u32, usize)>) {
        self.active.store(run.is_some(), Ordering::Relaxed);
        *self.run.lock().unwrap_or_else(|e| e.into_inner()) = run;
    }

    fn run_json(&self) -> Value {
        match &*self.run.lock().unwrap_or_else(|e| e.into_inner()) {
            None => Value::Null,
            Some((id, part, notes)) => json!({"run_id": id, "part": part, "notes": notes}),
        }
    }

    fn snapshot(&self) -> (PathBuf, u64, Option<(u32, TimestampNs, &'static str)>) {
        (
            self.path.lock().unwrap_or_else(|e| e.into_inner()).clone(),
            self.bytes.load(Ordering::Relaxed),
            *self.last_mark.lock().unwrap_or_else(|e| e.into_inner()),
        )
    }
}

/// Everything a client thread may look at.
pub struct Context {
    /// Shared health counters.
    pub health: Arc<Health>,
    /// Queue of marks to the writer.
    pub marks: Sender<MarkRequest>,
    /// Current file, bytes, marks.
    pub recording: Arc<RecordingInfo>,
    /// Live navigation state.
    pub live: Arc<LiveShared>,
    /// Output folder (for the free-disk figure).
    pub output_dir: PathBuf,
    /// Configured platform rate, rad/s.
    pub configured_rate_rad_s: f64,
    /// The push stream.
    pub push: Arc<Push>,
    /// Queue of run commands to the writer.
    pub run: Sender<RunRequest>,
    /// The surveyed course (`hello`): `{"initial_heading_deg", "control_points": […]}`.
    pub course: Value,
    /// The guided calibration's state (`status`).
    pub calibration: Arc<crate::calibration::CalibrationShared>,
    started: Instant,
    rates: Mutex<RateMeter>,
}

impl Context {
    /// A context for a server.
    #[allow(clippy::too_many_arguments)] // each is one shared handle; a builder adds nothing
    pub fn new(
        health: Arc<Health>,
        marks: Sender<MarkRequest>,
        recording: Arc<RecordingInfo>,
        live: Arc<LiveShared>,
        output_dir: PathBuf,
        configured_rate_rad_s: f64,
        push: Arc<Push>,
        run: Sender<RunRequest>,
    ) -> Self {
        Self {
            health,
            marks,
            recording,
            live,
            output_dir,
            configured_rate_rad_s,
            push,
            run,
            course: Value::Null,
            calibration: Arc::default(),
            started: Instant::now(),
            rates: Mutex::new(RateMeter::default()),
        }
    }
}

/// Frame rates from two snapshots of the frame counters at least [`RATE_WINDOW`] apart.
#[derive(Default)]
struct RateMeter {
    last: Option<(Instant, [u64; 3])>,
    rates_hz: [f64; 3],
}

impl RateMeter {
    fn update(&mut self, health: &Health) {
        let now = Instant::now();
        let frames = PortId::ALL.map(|p| health.port(p).frames.load(Ordering::Relaxed));
        match self.last {
            None => self.last = Some((now, frames)),
            Some((t0, f0)) => {
                let dt = now.duration_since(t0);
                if dt >= RATE_WINDOW {
                    let s = dt.as_secs_f64();
                    for i in 0..3 {
                        self.rates_hz[i] = frames[i].saturating_sub(f0[i]) as f64 / s;
                    }
                    self.last = Some((now, frames));
                }
            }
        }
    }
}

/// The running control socket.
pub struct Server {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Server {
    /// Bind the socket (replacing a stale one; refusing when another daemon answers on it),
    /// set its mode and group, and start serving.
    pub fn start(cfg: &ControlConfig, ctx: Context) -> io::Result<Server> {
        cfg.validate()
            .map_err(|(k, r)| io::Error::new(io::ErrorKind::InvalidInput, format!("{k}: {r}")))?;
        let path = cfg.socket.clone();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)?;
        }
        if path.exists() {
            if UnixStream::connect(&path).is_ok() {
                return Err(io::Error::new(
                    io::ErrorKind::AddrInUse,
                    format!("{} is served by another process", path.display()),
                ));
            }
            std::fs::remove_file(&path)?;
        }
        let listener = UnixListener::bind(&path)?;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o660))?;
        if let Some(group) = &cfg.group {
            let gid = resolve_group(group)?;
            chown_group(&path, gid)?;
        }
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let timeout = Duration::from_secs_f64(cfg.client_timeout_s);
        let max_clients = cfg.max_clients;
        let stop2 = Arc::clone(&stop);
        let ctx = Arc::new(ctx);
        let thread = std::thread::Builder::new()
            .name("rims-control".into())
            .spawn(move || accept_loop(listener, ctx, stop2, timeout, max_clients))?;
        Ok(Server {
            path,
            stop,
            thread: Some(thread),
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Stop accepting and remove the socket file (clients still connected finish on their
    /// own deadline).
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The gid of `group`: a number as it is, otherwise its name looked up through NSS.
fn resolve_group(group: &str) -> io::Result<u32> {
    if let Ok(gid) = group.parse::<u32>() {
        return Ok(gid);
    }
    match nix::unistd::Group::from_name(group) {
        Ok(Some(g)) => Ok(g.gid.as_raw()),
        Ok(None) => Err(io::Error::new(
            io::ErrorKind::NotFound,
            format!("control.group: no group named {group:?}"),
        )),
        Err(e) => Err(io::Error::other(format!(
            "control.group: looking up {group:?}: {e}"
        ))),
    }
}

fn chown_group(path: &Path, gid: u32) -> io::Result<()> {
    std::os::unix::fs::chown(path, None, Some(gid))
}

/// Wait until `listener` has a connection to accept or `timeout` passed (`poll(2)`, so an
/// idle socket costs a few wake-ups per second, not one per poll interval of a sleep loop).
fn wait_readable(listener: &UnixListener, timeout: Duration) {
    use rustix::event::{poll, PollFd, PollFlags, Timespec};
    let mut fds = [PollFd::new(listener, PollFlags::IN)];
    let timeout = Timespec {
        tv_sec: timeout.as_secs().min(i64::MAX as u64) as i64,
        tv_nsec: i64::from(timeout.subsec_nanos()),
    };
    if poll(&mut fds, Some(&timeout)).is_err() {
        // EINTR or a broken fd: do not spin.
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn accept_loop(
    listener: UnixListener,
    ctx: Arc<Context>,
    stop: Arc<AtomicBool>,
    timeout: Duration,
    max_clients: usize,
) {
    let clients = Arc::new(AtomicUsize::new(0));
    let mut next_client: u64 = 0;
    while !stop.load(Ordering::Relaxed) {
        ctx.rates
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .update(&ctx.health);
        match listener.accept() {
            Ok((stream, _)) => {
                next_client += 1;
                // a client that just hung up may still hold its slot for a moment (its
                // thread has yet to see the end of the stream): give it a short grace
                // before refusing, so that clients connecting one after another are served
                let grace = std::time::Instant::now() + BUSY_GRACE;
                while clients.load(Ordering::Relaxed) >= max_clients
                    && std::time::Instant::now() < grace
                {
                    std::thread::sleep(Duration::from_millis(5));
                }
                if clients.load(Ordering::Relaxed) >= max_clients {
                    let _ = stream.set_nonblocking(true);
                    let _ = (&stream).write_all(
                        error_reply(&format!("busy: {max_clients} clients already connected"))
                            .as_bytes(),
                    );
                    continue;
                }
                clients.fetch_add(1, Ordering::Relaxed);
                let ctx = Arc::clone(&ctx);
                let counter = Arc::clone(&clients);
                let spawned = std::thread::Builder::new()
                    .name(format!("rims-control-{next_client}"))
                    .spawn(move || {
                        if let Err(e) = serve_client(stream, &ctx, timeout) {
                            tracing::debug!("control client {next_client}: {e}");
                        }
                        counter.fetch_sub(1, Ordering::Relaxed);
                    });
                if spawned.is_err() {
                    clients.fetch_sub(1, Ordering::Relaxed);
                    tracing::warn!("control: cannot start a client thread");
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                wait_readable(&listener, ACCEPT_POLL)
            }
            Err(e) => {
                tracing::warn!("control: accept failed: {e}");
                std::thread::sleep(ACCEPT_POLL);
            }
        }
    }
}

/// Outcome of reading one line.
enum Line {
    /// A complete line (without the newline).
    Complete(Vec<u8>),
    /// The client closed the connection.
    Closed,
    /// Longer than [`MAX_LINE_BYTES`].
    TooLong,
    /// No complete line before the deadline.
    TimedOut,
}

/// Reads lines with a deadline per line and a bounded buffer.
struct LineReader {
    buf: Vec<u8>,
    start: usize,
}

impl LineReader {
    fn next(&mut self, s: &mut UnixStream, timeout: Duration) -> io::Result<Line> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(i) = self.buf[self.start..].iter().position(|&b| b == b'\n') {
                let line = self.buf[self.start..self.start + i].to_vec();
                self.start += i + 1;
                if self.start == self.buf.len() {
                    self.buf.clear();
                    self.start = 0;
                }
                return Ok(if line.len() > MAX_LINE_BYTES {
                    Line::TooLong
                } else {
                    Line::Complete(line)
                });
            }
            if self.buf.len() - self.start > MAX_LINE_BYTES {
                return Ok(Line::TooLong);
            }
            if self.start > 0 {
                self.buf.drain(..self.start);
                self.start = 0;
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(Line::TimedOut);
            }
            s.set_read_timeout(Some(deadline - now))?;
            let mut chunk = [0u8; 1024];
            match s.read(&mut chunk) {
                Ok(0) => return Ok(Line::Closed),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(Line::TimedOut)
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
    }
}

fn serve_client(mut s: UnixStream, ctx: &Context, timeout: Duration) -> io::Result<()> {
    s.set_nonblocking(false)?;
    s.set_write_timeout(Some(timeout))?;
    let mut reader = LineReader {
        buf: Vec::with_capacity(256),
        start: 0,
    };
    loop {
        match reader.next(&mut s, timeout)? {
            Line::Complete(line) => match watch_request(&line) {
                Some(Ok(topics)) => return watch(s, ctx, topics),
                Some(Err(e)) => s.write_all(error_reply(&e).as_bytes())?,
                None => {
                    let reply = handle_line(&line, ctx);
                    s.write_all(reply.as_bytes())?;
                }
            },
            Line::Closed => return Ok(()),
            Line::TooLong => {
                let _ = s.write_all(
                    error_reply(&format!(
                        "request line longer than {MAX_LINE_BYTES} bytes; closing"
                    ))
                    .as_bytes(),
                );
                return Ok(());
            }
            Line::TimedOut => {
                let _ = s.write_all(
                    error_reply(&format!(
                        "no complete request within {:.1} s; closing",
                        timeout.as_secs_f64()
                    ))
                    .as_bytes(),
                );
                return Ok(());
            }
        }
    }
}

fn error_reply(message: &str) -> String {
    let mut s = json!({"ok": false, "error": message}).to_string();
    s.push('\n');
    s
}

fn ok_reply(key: &str, value: Value) -> String {
    let mut m = serde_json::Map::new();
    m.insert("ok".into(), Value::Bool(true));
    m.insert(key.into(), value);
    let mut s = Value::Object(m).to_string();
    s.push('\n');
    s
}

/// A request line parsed into its JSON object, or the error reply's message.
fn parse_request(line: &[u8]) -> Result<serde_json::Map<String, Value>, String> {
    let text = std::str::from_utf8(line)
        .map_err(|_| "request is not UTF-8".to_string())?
        .trim();
    if text.is_empty() {
        return Err("empty request; send e.g. {\"cmd\":\"status\"}".into());
    }
    let v: Value = serde_json::from_str(text).map_err(|e| format!("request is not JSON: {e}"))?;
    let Value::Object(obj) = v else {
        return Err("request must be a JSON object like {\"cmd\":\"status\"}".into());
    };
    if !obj.get("cmd").is_some_and(Value::is_string) {
        return Err("request lacks a string \"cmd\"".into());
    }
    Ok(obj)
}

/// `Some` when the line is a `watch` request: its topics, or why they are wrong.
fn watch_request(line: &[u8]) -> Option<Result<Topics, String>> {
    let obj = parse_request(line).ok()?;
    if obj.get("cmd").and_then(Value::as_str) != Some("watch") {
        return None;
    }
    let known = || {
        Topic::ALL
            .iter()
            .map(|t| t.name())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let mut topics = Topics::default();
    match obj.get("topics") {
        None => topics = Topics::all(),
        Some(Value::Array(list)) if !list.is_empty() => {
            for t in list {
                match t.as_str().and_then(Topic::from_name) {
                    Some(t) => topics.insert(t),
                    None => {
                        return Some(Err(format!("unknown watch topic {t} (known: {})", known())))
                    }
                }
            }
        }
        Some(other) => {
            return Some(Err(format!(
                "watch \"topics\" must be a non-empty list of names ({}), not {other}",
                known()
            )))
        }
    }
    Some(Ok(topics))
}

/// Stream the push topics to `s` until the client leaves, a write times out (the socket's
/// write timeout, `client_timeout_s`), or the publishers drop this watcher for falling behind.
///
/// The thread wakes every [`WATCH_FLUSH_PERIOD`], takes every line queued meanwhile with
/// `try_recv` and writes them with one `write`: it never blocks on the queue, so a
/// publisher's `try_send` never has to wake it (no futex call per line on the writer and
/// live threads), and the socket costs one system call per period instead of one per line.
fn watch(mut s: UnixStream, ctx: &Context, topics: Topics) -> io::Result<()> {
    let sub = ctx.push.subscribe(topics, WATCH_QUEUE_CAPACITY);
    let result = (|| {
        s.write_all(
            ok_reply(
                "watch",
                json!({"protocol": PROTOCOL_VERSION, "topics": topics.names()}),
            )
            .as_bytes(),
        )?;
        let wants_status = topics.contains(Topic::Status);
        // at most the queue's capacity of lines between two writes: bounded
        let mut batch: Vec<u8> = Vec::with_capacity(16 * 1024);
        let mut next_status = Instant::now();
        let mut last_write = Instant::now();
        let mut next_tick = Instant::now();
        loop {
            let mut left = false;
            loop {
                match sub.rx.try_recv() {
                    Ok(line) => batch.extend_from_slice(line.as_bytes()),
                    Err(crossbeam_channel::TryRecvError::Empty) => break,
                    Err(crossbeam_channel::TryRecvError::Disconnected) => {
                        left = true;
                        break;
                    }
                }
            }
            if sub.dropped.load(Ordering::Relaxed) {
                // the lines queued before the drop go out first, then the reason
                batch.extend_from_slice(
                    b"{\"topic\":\"dropped\",\"reason\":\"the watcher fell behind (its queue was full); reconnect\"}\n",
                );
                let _ = s.write_all(&batch);
                return Ok(());
            }
            let now = Instant::now();
            if wants_status && now >= next_status {
                next_status = now + WATCH_STATUS_PERIOD;
                serde_json::to_writer(
                    &mut batch,
                    &json!({"topic": "status", "status": status_json(ctx)}),
                )
                .map_err(io::Error::other)?;
                batch.push(b'\n');
            }
            if batch.is_empty() && !wants_status && now - last_write >= WATCH_STATUS_PERIOD {
                // a keep-alive that also finds a client that has left
                batch.extend_from_slice(b"{\"topic\":\"idle\"}\n");
            }
            if !batch.is_empty() {
                s.write_all(&batch)?;
                batch.clear();
                last_write = Instant::now();
            }
            if left {
                // the publishers are gone (the daemon is stopping)
                return Ok(());
            }
            next_tick += WATCH_FLUSH_PERIOD;
            let now = Instant::now();
            if next_tick > now {
                std::thread::sleep(next_tick - now);
            } else {
                // a write that blocked for a while: no burst of catch-up ticks
                next_tick = now;
            }
        }
    })();
    // tell the publishers this watcher left (they also notice a closed queue)
    sub.dropped.store(true, Ordering::Relaxed);
    drop(sub);
    ctx.push.prune();
    result
}

/// Answer one request line (without its newline).
pub fn handle_line(line: &[u8], ctx: &Context) -> String {
    let obj = match parse_request(line) {
        Ok(o) => o,
        Err(e) => return error_reply(&e),
    };
    let cmd = obj.get("cmd").and_then(Value::as_str).unwrap_or_default();
    match cmd {
        "hello" => ok_reply(
            "hello",
            json!({
                "protocol": PROTOCOL_VERSION,
                "daemon": concat!("rims-daemon ", env!("CARGO_PKG_VERSION")),
                "commands": COMMANDS,
                "topics": Topic::ALL.map(Topic::name),
                "course": ctx.course,
            }),
        ),
        "ping" => ok_reply("pong", json!(hostclock::now().0)),
        "status" => ok_reply("status", status_json(ctx)),
        "mark" => match obj.get("id") {
            None => error_reply("mark needs an \"id\" (a control-point number 0..=4294967295)"),
            Some(id) => match id.as_u64().and_then(|i| u32::try_from(i).ok()) {
                None => error_reply(&format!(
                    "bad control-point id {id}: expected an integer 0..=4294967295"
                )),
                Some(id) => mark(ctx, id),
            },
        },
        "run" => match obj.get("action").and_then(Value::as_str) {
            Some("start") => run_command(ctx, RunCommand::Start),
            Some("stop") => run_command(ctx, RunCommand::Stop),
            Some("split") => run_command(ctx, RunCommand::Split),
            _ => error_reply("run needs an \"action\": \"start\", \"stop\" or \"split\""),
        },
        "note" => match obj.get("text").and_then(Value::as_str).map(str::trim) {
            None | Some("") => error_reply("note needs a non-empty string \"text\""),
            Some(t) if t.len() > MAX_NOTE_BYTES => error_reply(&format!(
                "note longer than {MAX_NOTE_BYTES} bytes ({} bytes)",
                t.len()
            )),
            Some(t) => run_command(ctx, RunCommand::Note(t.to_string())),
        },
        "calibration" => match obj.get("action").and_then(Value::as_str) {
            Some("start") => run_command(ctx, RunCommand::CalibrationStart),
            Some("abort") => run_command(ctx, RunCommand::CalibrationAbort),
            Some("status") => ok_reply("calibration", ctx.calibration.json()),
            _ => error_reply("calibration needs an \"action\": \"start\", \"abort\" or \"status\""),
        },
        "watch" => error_reply("watch is served on the connection itself"),
        other => error_reply(&format!(
            "unknown command {other:?} (known: {})",
            COMMANDS.join(", ")
        )),
    }
}

fn run_command(ctx: &Context, cmd: RunCommand) -> String {
    let name = cmd.name();
    let cmd_kind = match &cmd {
        RunCommand::Note(_) => RunCommand::Note(String::new()),
        other => other.clone(),
    };
    let (tx, rx) = crossbeam_channel::bounded(1);
    match ctx.run.try_send(RunRequest { cmd, reply: tx }) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            return error_reply("too many run commands waiting for the writer; try again")
        }
        Err(TrySendError::Disconnected(_)) => {
            return error_reply("the writer has stopped (the daemon is stopping)")
        }
    }
    match rx.recv_timeout(RUN_REPLY_TIMEOUT) {
        Ok(Ok(v)) => ok_reply(
            match &cmd_kind {
                RunCommand::Note(_) => "note",
                RunCommand::CalibrationStart | RunCommand::CalibrationAbort => "calibration",
                _ => "run",
            },
            v,
        ),
        Ok(Err(e)) => error_reply(&format!("{name}: {e}")),
        Err(_) => error_reply(&format!(
            "{name}: no answer from the writer within {} s",
            RUN_REPLY_TIMEOUT.as_secs()
        )),
    }
}

fn mark(ctx: &Context, id: u32) -> String {
    let t = hostclock::now();
    let (tx, rx) = crossbeam_channel::bounded(1);
    let req = MarkRequest {
        mark: ControlPointMark { t, id },
        reply: tx,
    };
    match ctx.marks.try_send(req) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            return error_reply("too many marks waiting for the writer; try again")
        }
        Err(TrySendError::Disconnected(_)) => {
            return error_reply("not recording (the daemon is stopping)")
        }
    }
    match rx.recv_timeout(MARK_REPLY_TIMEOUT) {
        Ok(Ok(())) => {
            let mut v = json!({"id": id, "t_ns": t.0, "time": format_utc(t)});
            if ctx.live.stationary() == Some(false) {
                v["warning"] = json!(
                    "the trolley is moving: the mark is recorded, but a control point is \
                     marked standing on it (stop, then mark again)"
                );
            }
            ok_reply("mark", v)
        }
        Ok(Err(e)) => error_reply(&format!("mark {id} not recorded: {e}")),
        Err(_) => error_reply(&format!(
            "mark {id}: no confirmation from the writer within {} s",
            MARK_REPLY_TIMEOUT.as_secs()
        )),
    }
}

/// `t` as RFC 3339 UTC with nanoseconds.
pub fn format_utc(t: TimestampNs) -> String {
    let secs = t.0 / 1_000_000_000;
    let nanos = t.0 % 1_000_000_000;
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{nanos:09}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

/// Free space of the output file system for an unprivileged writer (`statvfs(2)`).
fn free_disk_bytes(dir: &Path) -> Option<u64> {
    let st = rustix::fs::statvfs(dir).ok()?;
    Some(st.f_bavail.saturating_mul(st.f_frsize))
}

fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// The `clock` object of a stream in the `status` reply (`null` before the first frame).
pub fn clock_json(c: &crate::stamp::ClockSnapshot) -> Value {
    let Some(source) = c.source else {
        return Value::Null;
    };
    let q = |v: Option<f64>, scale: f64| v.map_or(Value::Null, |x| finite(x * scale));
    json!({
        "source": source.name(),
        "skew_ppm": finite(c.skew_ppm),
        "skew_estimated": c.bins >= 2,
        "bins": c.bins,
        "offset_ns": crate::status::clock_offset_ns(c),
        "device_time_us": c.device_time_us,
        "host_time_ns": hostclock::to_host(c.stamp_mono_ns).0,
        "envelope_us": q(c.quality.envelope_ns, 1e-3),
        "latency_mean_ms": q(c.quality.latency_mean_ns, 1e-6),
        "latency_max_ms": q(c.quality.latency_max_ns, 1e-6),
        "resets": c.resets,
        "clamped": c.clamped,
    })
}

/// The `status` reply body.
pub fn status_json(ctx: &Context) -> Value {
    let h = &ctx.health;
    let mono = hostclock::monotonic_ns();
    let rates = ctx.rates.lock().unwrap_or_else(|e| e.into_inner()).rates_hz;
    let streams: Vec<Value> = PortId::ALL
        .iter()
        .map(|&p| {
            let s = h.port(p);
            let last = s.last_frame_mono_ns.load(Ordering::Relaxed);
            json!({
                "name": p.name(),
                "connected": s.connected.load(Ordering::Relaxed),
                "frames": s.frames.load(Ordering::Relaxed),
                "rate_hz": rates[p.index()],
                "checksum_errors": s.checksum_errors.load(Ordering::Relaxed),
                "resyncs": s.resyncs.load(Ordering::Relaxed),
                "sequence_gaps": s.sequence_gaps.load(Ordering::Relaxed),
                "samples_lost": s.samples_lost.load(Ordering::Relaxed),
                "queue_drops": s.queue_drops.load(Ordering::Relaxed),
                "reconnects": s.reconnects.load(Ordering::Relaxed),
                "last_frame_age_s": if last == 0 { Value::Null } else {
                    json!(mono.saturating_sub(last) as f64 * 1e-9)
                },
                "latency_p99_ms": s.latency_quantile_ms(0.99),
                "clock": clock_json(&s.clock()),
            })
        })
        .collect();
    let (file, bytes, last_mark) = ctx.recording.snapshot();
    let dir = file
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map_or(ctx.output_dir.clone(), Path::to_path_buf);
    json!({
        "state": h.state().name(),
        "time_ns": hostclock::now().0,
        "host_clock": hostclock::ClockState::at_start().to_json(),
        "uptime_s": ctx.started.elapsed().as_secs_f64(),
        "streams": streams,
        "platforms": {
            "configured_rate_rad_s": ctx.configured_rate_rad_s,
            "commanded_rate_rad_s": finite(h.commanded_rate()),
            "measured_rate_rad_s": finite(h.measured_rate()),
        },
        "clock": hostclock::ClockState::at_start().trust.name(),
        "recording": {
            "active": ctx.recording.active.load(Ordering::Relaxed),
            "run": ctx.recording.run_json(),
            "file": if file.as_os_str().is_empty() { Value::Null } else {
                json!(file.display().to_string())
            },
            "bytes": bytes,
            "free_disk_bytes": free_disk_bytes(&dir),
        },
        "marks": {
            "next_button_id": ctx.recording.next_button_id.load(Ordering::Relaxed),
            "last": last_mark.map(|(id, t, source)| json!({
                "id": id, "t_ns": t.0, "time": format_utc(t), "source": source
            })),
        },
        "live": ctx.live.status_json(),
        "calibration": ctx.calibration.json(),
        "faults": h.faults(),
    })
}

/// Start the control socket of a daemon run, unless `control.enabled = false`. A socket that
/// cannot be served is logged and noted as an event, and the daemon records without it:
/// the recording matters more than the remote control.
#[allow(clippy::too_many_arguments)] // each is one shared handle; a builder adds nothing
pub fn start_logged(
    cfg: &crate::config::Config,
    health: Arc<Health>,
    marks: Sender<MarkRequest>,
    recording: Arc<RecordingInfo>,
    live: Arc<LiveShared>,
    push: Arc<Push>,
    run: Sender<RunRequest>,
    calibration: Arc<crate::calibration::CalibrationShared>,
) -> Option<Server> {
    if !cfg.control.enabled {
        tracing::info!("control socket disabled (control.enabled = false)");
        return None;
    }
    recording
        .next_button_id
        .store(cfg.control.first_button_mark_id, Ordering::Relaxed);
    let mut ctx = Context::new(
        Arc::clone(&health),
        marks,
        recording,
        live,
        cfg.recording.output_dir.clone(),
        cfg.rotation.rate_deg_s.to_radians(),
        push,
        run,
    );
    ctx.calibration = calibration;
    if let Some(course) = &cfg.setup.course {
        ctx.course = json!({
            "initial_heading_deg": course.initial_heading_deg,
            "control_points": course.control_points.iter().map(|c| json!({
                "id": c.id, "x_m": c.x, "y_m": c.y
            })).collect::<Vec<_>>(),
        });
    }
    match Server::start(&cfg.control, ctx) {
        Ok(s) => {
            tracing::info!("control socket at {}", s.path().display());
            Some(s)
        }
        Err(e) => {
            let m = format!(
                "control socket {} unavailable: {e}; recording without it",
                cfg.control.socket.display()
            );
            tracing::error!("{m}");
            health.event(m);
            None
        }
    }
}

/// A mark queue of the writer's capacity (`(sender for the socket, receiver for the writer)`).
pub fn mark_queue() -> (Sender<MarkRequest>, Receiver<MarkRequest>) {
    crossbeam_channel::bounded(MARK_QUEUE_CAPACITY)
}

/// A run-command queue of the writer's capacity.
pub fn run_queue() -> (Sender<RunRequest>, Receiver<RunRequest>) {
    crossbeam_channel::bounded(RUN_QUEUE_CAPACITY)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_format() {
        assert_eq!(format_utc(TimestampNs(0)), "1970-01-01T00:00:00.000000000Z");
        assert_eq!(
            format_utc(TimestampNs(1_765_679_400_123_456_789)),
            "2025-12-14T02:30:00.123456789Z"
        );
        assert_eq!(
            format_utc(TimestampNs(951_782_400_000_000_001)),
            "2000-02-29T00:00:00.000000001Z"
        );
    }

    fn ctx() -> (Context, Receiver<MarkRequest>) {
        let (tx, rx) = mark_queue();
        let (run_tx, run_rx) = run_queue();
        std::mem::forget(run_rx);
        (
            Context::new(
                Arc::new(Health::default()),
                tx,
                Arc::new(RecordingInfo::default()),
                Arc::new(LiveShared::default()),
                PathBuf::from("/"),
                1.0,
                Arc::new(Push::default()),
                run_tx,
            ),
            rx,
        )
    }

    fn reply(ctx: &Context, line: &str) -> Value {
        serde_json::from_str(&handle_line(line.as_bytes(), ctx)).unwrap()
    }

    #[test]
    fn bad_requests_get_errors() {
        let (c, _rx) = ctx();
        for bad in [
            "",
            "nonsense",
            "[1,2]",
            "{\"cmd\":7}",
            "{\"cmd\":\"frobnicate\"}",
            "{\"cmd\":\"mark\"}",
            "{\"cmd\":\"mark\",\"id\":-1}",
            "{\"cmd\":\"mark\",\"id\":1.5}",
            "{\"cmd\":\"mark\",\"id\":\"CP3\"}",
            "{\"cmd\":\"mark\",\"id\":4294967296}",
            "{\"cmd\":\"run\"}",
            "{\"cmd\":\"run\",\"action\":\"pause\"}",
            "{\"cmd\":\"note\"}",
            "{\"cmd\":\"note\",\"text\":\"  \"}",
            "{\"cmd\":\"calibration\"}",
            "{\"cmd\":\"calibration\",\"action\":\"go\"}",
        ] {
            let v = reply(&c, bad);
            assert_eq!(v["ok"], false, "{bad:?} → {v}");
            assert!(v["error"].as_str().is_some_and(|e| !e.is_empty()));
        }
        assert!(handle_line(&[0xff, 0xfe], &c).contains("UTF-8"));
    }

    #[test]
    fn status_and_mark_round_trip() {
        let (c, rx) = ctx();
        let v = reply(&c, "{\"cmd\":\"status\"}");
        assert_eq!(v["ok"], true);
        assert_eq!(v["status"]["state"], "starting");
        assert_eq!(v["status"]["streams"].as_array().unwrap().len(), 3);
        let writer = std::thread::spawn(move || {
            let req = rx.recv().unwrap();
            assert_eq!(req.mark.id, 42);
            req.reply.send(Ok(())).unwrap();
        });
        let v = reply(&c, "{\"cmd\":\"mark\",\"id\":42}");
        writer.join().unwrap();
        assert_eq!(v["ok"], true, "{v}");
        assert_eq!(v["mark"]["id"], 42);
        assert!(v["mark"]["t_ns"].as_u64().unwrap() > 0);
    }

    #[test]
    fn mark_without_writer_is_refused() {
        let (c, rx) = ctx();
        drop(rx);
        let v = reply(&c, "{\"cmd\":\"mark\",\"id\":1}");
        assert_eq!(v["ok"], false);
        assert!(v["error"].as_str().unwrap().contains("not recording"));
    }

    /// A watcher on a served socket: the `watch` reply read, the stream handed back.
    fn watcher(dir: &Path, timeout_s: f64) -> (Server, Arc<Push>, io::BufReader<UnixStream>) {
        use io::BufRead as _;
        let (c, rx) = ctx();
        std::mem::forget(rx);
        let push = Arc::clone(&c.push);
        let cfg = ControlConfig {
            socket: dir.join("c.sock"),
            client_timeout_s: timeout_s,
            ..ControlConfig::default()
        };
        let server = Server::start(&cfg, c).unwrap();
        let mut s = UnixStream::connect(&cfg.socket).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        s.write_all(b"{\"cmd\":\"watch\",\"topics\":[\"mark\"]}\n")
            .unwrap();
        let mut r = io::BufReader::new(s);
        let mut line = String::new();
        r.read_line(&mut line).unwrap();
        assert!(line.starts_with("{\"ok\":true,\"watch\""), "{line}");
        let t0 = Instant::now();
        while push.watchers() == 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "the watcher subscribes"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        (server, push, r)
    }

    #[test]
    fn a_watch_gets_every_line_in_order_in_batches() {
        use io::BufRead as _;
        let dir = tempfile::tempdir().unwrap();
        let (_server, push, mut r) = watcher(dir.path(), 5.0);
        // a burst well within one flush period, then lines spread over several periods
        for k in 0..200 {
            push.publish(Topic::Marks, || {
                format!("{{\"topic\":\"mark\",\"id\":{k}}}")
            });
        }
        for k in 200..210 {
            std::thread::sleep(WATCH_FLUSH_PERIOD / 2);
            push.publish(Topic::Marks, || {
                format!("{{\"topic\":\"mark\",\"id\":{k}}}")
            });
        }
        let mut line = String::new();
        for k in 0..210 {
            line.clear();
            r.read_line(&mut line).unwrap();
            let v: Value = serde_json::from_str(&line).unwrap();
            assert_eq!(v["id"], k, "{line}");
        }
        // nothing else to say: a keep-alive within about a second
        let t0 = Instant::now();
        line.clear();
        r.read_line(&mut line).unwrap();
        assert_eq!(line, "{\"topic\":\"idle\"}\n");
        assert!(t0.elapsed() < WATCH_STATUS_PERIOD * 2, "{:?}", t0.elapsed());
    }

    #[test]
    fn a_watcher_that_never_reads_is_dropped_without_slowing_the_publisher() {
        use io::Read as _;
        let dir = tempfile::tempdir().unwrap();
        let (_server, push, mut r) = watcher(dir.path(), 0.5);
        // 1 kB lines: the socket buffer fills, the watcher's write blocks, its queue fills
        let body = "x".repeat(1000);
        let t0 = Instant::now();
        let mut published = 0;
        while push.watchers() > 0 {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "the watcher is dropped ({published} lines published)"
            );
            push.publish(Topic::Marks, || {
                format!("{{\"topic\":\"mark\",\"pad\":\"{body}\"}}")
            });
            published += 1;
            if published % 64 == 0 {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        assert!(!push.wants(Topic::Marks));
        // more than the queue plus what the socket took: nothing waited without bound
        assert!(published > WATCH_QUEUE_CAPACITY, "{published}");
        // the daemon closes the connection: what was written is read, then the end
        let mut rest = Vec::new();
        r.read_to_end(&mut rest).unwrap();
        assert!(rest.len() < published * 1100, "{} bytes", rest.len());
    }

    #[test]
    fn group_lookup_by_number_and_by_name() {
        assert_eq!(resolve_group("0").unwrap(), 0);
        // Every Unix system has group 0; its name is `root` on Linux, `wheel` on BSDs.
        let name = nix::unistd::Group::from_gid(nix::unistd::Gid::from_raw(0))
            .unwrap()
            .expect("group 0 exists")
            .name;
        assert_eq!(resolve_group(&name).unwrap(), 0);
        let e = resolve_group("no-such-group-rims-test").unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        assert!(e.to_string().contains("no group named"), "{e}");
    }

    #[test]
    fn free_disk_space_and_poll_timeout() {
        let dir = tempfile::tempdir().unwrap();
        assert!(free_disk_bytes(dir.path()).is_some_and(|b| b > 0));
        assert_eq!(free_disk_bytes(&dir.path().join("missing")), None);
        let listener = UnixListener::bind(dir.path().join("s.sock")).unwrap();
        let t0 = std::time::Instant::now();
        wait_readable(&listener, Duration::from_millis(30));
        let waited = t0.elapsed();
        assert!(waited >= Duration::from_millis(25), "{waited:?}");
        let _client = std::os::unix::net::UnixStream::connect(dir.path().join("s.sock")).unwrap();
        let t0 = std::time::Instant::now();
        wait_readable(&listener, Duration::from_secs(10));
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "a pending connection wakes the poll"
        );
    }
}
