//! Live navigation: the causal pipeline of `rims_core::nav` ([`LivePipeline`]: `rims_pair`
//! and the forward Kalman filter of `fused`, the rotation filter retuned every sample from
//! the measured `ω_rot`) on its own thread, fed by the writer thread.
//!
//! ```text
//! writer thread ── try_send(sample) ─▶ [bounded queue] ─▶ rims-live thread (LivePipeline)
//!      ▲                                                        │
//!      └──── drain(): /nav/pose, /nav/rims_pair/pose, ◀── try_send(pose, rate) ─┘
//!                      /nav/rotation_rate, socket marks → recording
//! ```
//!
//! The writer hands every sample to the live thread in exactly the order it writes them to
//! the file, so the poses recorded here equal what `rims-cli analyze --causal` computes from
//! the same recording (both run [`LivePipeline`] with [`nav_config`] on the recording's
//! setup). The raw recording never waits: when the queue is full the sample is skipped
//! for the live pipeline only, counted ([`LiveShared`], `rims-cli status`), and an event
//! says so in `/status` (the poses after a skip no longer match the offline recomputation).
//!
//! Recorded topics (log time = the epoch's sample time):
//! * `/nav/pose` — `geometry_msgs/msg/PoseStamped`, frame `map` (local level, x east,
//!   y north, see `rims_core::frames`), the `fused` method, at [`LiveConfig::pose_rate_hz`];
//! * `/nav/rims_pair/pose` — the same for `rims_pair`;
//! * `/nav/rotation_rate` — `rims_msgs/msg/RotationRate` ([`msg::RotationRate`]): `ω_rot`, its smoothed value that
//!   drives the filter, and the filter's tuning `f_rot`.

use crate::control::{MarkRequest, RecordingInfo};
use crate::push::{record_line, Push, Topic};
use crate::recorder::Recording;
use crate::status::Health;
use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};
use rims_core::nav::{AlignmentProgress, LivePipeline, Method, NavConfig, Pose};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::setup::Setup;
use rims_core::time::TimestampNs;
use rims_record::{msg, schema, RecordError};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use std::cell::RefCell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The live thread's cadence: it wakes once per tick and runs the pipeline over the samples
/// queued meanwhile (50 wake-ups per second; the poses are published at 20 Hz).
pub const TICK: Duration = Duration::from_millis(20);
/// Capacity of the queue of results from the live thread to the writer.
const OUT_QUEUE_CAPACITY: usize = 1024;

/// `[live]` in the daemon configuration.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveConfig {
    /// Run the live pipeline (default true).
    pub enabled: bool,
    /// Rate of `/nav/pose`, `/nav/rims_pair/pose` and `/nav/rotation_rate`, Hz (≥ 10; the
    /// epoch rate when lower).
    pub pose_rate_hz: f64,
    /// Samples that may wait for the live thread; beyond, samples are skipped (live only).
    pub queue_capacity: usize,
    /// Settled static time the initial alignment is given before `status` says OK to move,
    /// s (counted from the first epoch the pipeline's settle criterion accepts).
    pub align_hold_s: f64,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            pose_rate_hz: 20.0,
            queue_capacity: 16_384,
            align_hold_s: 10.0,
        }
    }
}

impl LiveConfig {
    /// Check the values: `(dotted key, reason)` of the first problem.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if !(self.pose_rate_hz.is_finite() && self.pose_rate_hz >= 10.0) {
            return Err(("live.pose_rate_hz", "must be at least 10".into()));
        }
        if self.queue_capacity == 0 {
            return Err(("live.queue_capacity", "must be at least 1".into()));
        }
        if !(self.align_hold_s.is_finite() && self.align_hold_s >= 0.0) {
            return Err(("live.align_hold_s", "must be zero or positive".into()));
        }
        Ok(())
    }
}

/// The pipeline configuration of the live navigation ([`NavConfig::live`], shared with
/// `rims-cli analyze --causal`).
pub fn nav_config() -> NavConfig {
    NavConfig::live()
}

/// Where the initial alignment stands, as the live pipeline judges it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AlignPhase {
    /// No estimate yet.
    #[default]
    Waiting,
    /// Standing, the alignment is collecting: keep still.
    Static,
    /// The trolley moved before the alignment had its settled time: stop and keep still
    /// (the pipeline aligns at the next stop with a settled rate).
    MovedEarly,
    /// The alignment has its settled time: OK to move.
    Done,
}

impl AlignPhase {
    /// The name in `status`.
    pub fn name(self) -> &'static str {
        match self {
            AlignPhase::Waiting => "waiting",
            AlignPhase::Static => "static",
            AlignPhase::MovedEarly => "moved_early",
            AlignPhase::Done => "done",
        }
    }
}

/// The initial alignment's progress, from the live pipeline's own criterion
/// ([`LivePipeline::alignment`]: samples count for static alignment once the platform rate has
/// been steady for `max(settle_s, settle_periods / f_rot)`); `ok_to_move` once the pipeline has
/// counted [`LiveConfig::align_hold_s`] of them in one stop.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Alignment {
    /// The phase.
    pub phase: AlignPhase,
    /// How long the platform rate has been steady, s.
    pub rate_steady_s: f64,
    /// Steady time the settle criterion asks for at the current rate, s.
    pub settle_required_s: f64,
    /// Settled static time collected in the current stop, s.
    pub settled_s: f64,
    /// Settled time asked for before moving, s.
    pub hold_s: f64,
}

impl Alignment {
    /// Whether the trolley may move.
    pub fn ok_to_move(&self) -> bool {
        self.phase == AlignPhase::Done
    }

    /// Seconds done and seconds asked for in all (settling, then holding).
    pub fn progress_s(&self) -> (f64, f64) {
        (
            self.rate_steady_s.min(self.settle_required_s) + self.settled_s.min(self.hold_s),
            self.settle_required_s + self.hold_s,
        )
    }

    /// One line for the operator.
    pub fn message(&self) -> String {
        let (done, total) = self.progress_s();
        match self.phase {
            AlignPhase::Waiting => "waiting for the first estimate".into(),
            AlignPhase::Static => {
                format!("initial static: {done:.0} s of {total:.0} s — keep still")
            }
            AlignPhase::MovedEarly => format!(
                "moved before the initial alignment was done: stop and keep still \
                 ({done:.0} s of {total:.0} s)"
            ),
            AlignPhase::Done => "OK to move".into(),
        }
    }

    /// The `alignment` object of `status`.
    pub fn to_json(&self) -> Value {
        serde_json::to_value(self.out()).unwrap_or(Value::Null)
    }

    /// The `alignment` object's fields, serialized straight into a line.
    fn out(&self) -> AlignmentOut {
        let (done, total) = self.progress_s();
        AlignmentOut {
            phase: self.phase.name(),
            ok_to_move: self.ok_to_move(),
            message: self.message(),
            progress_s: done,
            required_s: total,
            rate_steady_s: self.rate_steady_s,
            settle_required_s: self.settle_required_s,
            settled_s: self.settled_s,
            hold_s: self.hold_s,
        }
    }
}

/// The `alignment` object (`status`, `pose` lines).
#[derive(Serialize)]
struct AlignmentOut {
    phase: &'static str,
    ok_to_move: bool,
    message: String,
    progress_s: f64,
    required_s: f64,
    rate_steady_s: f64,
    settle_required_s: f64,
    settled_s: f64,
    hold_s: f64,
}

/// Follows [`Alignment`] epoch by epoch.
#[derive(Clone, Copy, Debug)]
pub struct AlignmentTracker {
    state: Alignment,
}

impl AlignmentTracker {
    /// A tracker asking for `hold_s` of counted static samples (`[live] align_hold_s`).
    pub fn new(hold_s: f64) -> Self {
        Self {
            state: Alignment {
                hold_s,
                ..Alignment::default()
            },
        }
    }

    /// One epoch's alignment progress as the live pipeline judges it.
    pub fn update(&mut self, p: &AlignmentProgress) -> Alignment {
        let a = &mut self.state;
        if a.phase == AlignPhase::Done {
            return *a;
        }
        a.rate_steady_s = p.rate_steady_s;
        a.settle_required_s = p.required_s;
        if !p.stationary {
            if a.phase != AlignPhase::Waiting || a.settled_s > 0.0 {
                a.phase = AlignPhase::MovedEarly;
            }
            a.settled_s = 0.0;
            return *a;
        }
        if a.phase != AlignPhase::MovedEarly {
            a.phase = AlignPhase::Static;
        }
        a.settled_s = p.static_s;
        if p.static_s > 0.0 && a.settled_s >= a.hold_s {
            a.phase = AlignPhase::Done;
        }
        *a
    }
}

/// A sample for the live thread.
#[derive(Clone, Copy, Debug)]
enum LiveIn {
    Imu(ImuId, ImuSample),
    Encoder(EncoderSample),
    Platforms(PlatformSample),
    Mark(ControlPointMark),
}

/// A result for the writer.
#[derive(Clone, Copy, Debug)]
enum LiveOut {
    Pose {
        t: TimestampNs,
        topic: &'static str,
        pose: Pose,
    },
    Rate(msg::RotationRate),
}

/// The latest live estimate (for `status`).
#[derive(Clone, Copy, Debug, Default)]
struct Snapshot {
    t: TimestampNs,
    stationary: bool,
    fused: Option<Pose>,
    pair: Option<Pose>,
    omega_rot_rad_s: f64,
    f_rot_hz: f64,
    alignment: Alignment,
}

/// Counters and the latest estimate of the live pipeline, shared with the control socket.
#[derive(Default)]
pub struct LiveShared {
    /// The live thread is running.
    pub running: AtomicBool,
    /// Samples handed to the live thread.
    pub samples_in: AtomicU64,
    /// Samples skipped because the live thread was behind (the recording has them all).
    pub samples_skipped: AtomicU64,
    /// The live thread is currently behind (skipping).
    pub behind: AtomicBool,
    /// Epoch estimates produced.
    pub estimates: AtomicU64,
    /// Poses recorded on `/nav/pose` and `/nav/rims_pair/pose`.
    pub poses_published: AtomicU64,
    /// Results dropped because the writer's result queue was full.
    pub results_dropped: AtomicU64,
    error: Mutex<Option<String>>,
    last: Mutex<Option<Snapshot>>,
}

fn pose_json(p: Option<Pose>) -> Value {
    p.map_or(Value::Null, |p| {
        serde_json::to_value(PoseOut::from(p)).unwrap_or(Value::Null)
    })
}

/// A pose in `live.last`'s schema (non-finite numbers become `null`, as in a JSON tree).
#[derive(Serialize)]
struct PoseOut {
    x_m: f64,
    y_m: f64,
    heading_deg: f64,
    speed_m_s: f64,
}

impl From<Pose> for PoseOut {
    fn from(p: Pose) -> Self {
        PoseOut {
            x_m: p.x_m,
            y_m: p.y_m,
            heading_deg: p.heading_rad.to_degrees(),
            speed_m_s: p.vx_m_s.hypot(p.vy_m_s),
        }
    }
}

/// Every method's pose by name (`null` for a method without one).
struct PosesOut<'a>(&'a [Option<Pose>]);

impl Serialize for PosesOut<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_map(Method::ALL.iter().map(|&m| {
            (
                m.name(),
                self.0.get(m as usize).copied().flatten().map(PoseOut::from),
            )
        }))
    }
}

/// A `pose` line of the push stream.
#[derive(Serialize)]
struct PoseLine<'a> {
    topic: &'static str,
    t_ns: u64,
    stationary: bool,
    poses: PosesOut<'a>,
    alignment: AlignmentOut,
}

/// A `rate` line of the push stream.
#[derive(Serialize)]
struct RateLine {
    topic: &'static str,
    t_ns: u64,
    omega_rot_rad_s: f64,
    omega_rot_smoothed_rad_s: f64,
    f_rot_hz: f64,
}

/// `line` as JSON, serialized straight into one buffer of `capacity` bytes (no JSON tree).
fn line_json(line: &impl Serialize, capacity: usize) -> String {
    let mut buf = Vec::with_capacity(capacity);
    match serde_json::to_writer(&mut buf, line) {
        // serde_json writes UTF-8 only
        Ok(()) => String::from_utf8(buf).unwrap_or_default(),
        Err(e) => json!({"topic": "error", "error": e.to_string()}).to_string(),
    }
}

impl LiveShared {
    /// The `live` part of the `status` reply.
    pub fn status_json(&self) -> Value {
        let error = self.error.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let last = *self.last.lock().unwrap_or_else(|e| e.into_inner());
        json!({
            "running": self.running.load(Ordering::Relaxed),
            "error": error,
            "samples_in": self.samples_in.load(Ordering::Relaxed),
            "samples_skipped": self.samples_skipped.load(Ordering::Relaxed),
            "behind": self.behind.load(Ordering::Relaxed),
            "estimates": self.estimates.load(Ordering::Relaxed),
            "poses_published": self.poses_published.load(Ordering::Relaxed),
            "results_dropped": self.results_dropped.load(Ordering::Relaxed),
            "last": last.map(|s| json!({
                "t_ns": s.t.0,
                "stationary": s.stationary,
                "fused": pose_json(s.fused),
                "rims_pair": pose_json(s.pair),
                "omega_rot_rad_s": s.omega_rot_rad_s,
                "f_rot_hz": s.f_rot_hz,
            })),
            "alignment": last.map_or_else(
                || Alignment::default().to_json(),
                |s| s.alignment.to_json()
            ),
        })
    }

    /// Whether the trolley stood at the latest estimate (`None` before the first).
    pub fn stationary(&self) -> Option<bool> {
        self.last
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .map(|s| s.stationary)
    }
}

/// The writer thread's end of the live pipeline and of the control socket's mark queue.
pub struct Hub {
    tx: Option<Sender<LiveIn>>,
    out: Receiver<LiveOut>,
    marks: Receiver<MarkRequest>,
    shared: Arc<LiveShared>,
    recording: Arc<RecordingInfo>,
    health: Arc<Health>,
    push: Arc<Push>,
    buf: RefCell<Vec<u8>>,
}

/// Start the live thread (unless disabled or the setup cannot drive the pipeline, which is
/// logged and shown in `status`). The returned [`Hub`] goes to the writer; the thread ends
/// when the hub is dropped.
pub fn start(
    cfg: &LiveConfig,
    setup_toml: &str,
    health: Arc<Health>,
    recording: Arc<RecordingInfo>,
    marks: Receiver<MarkRequest>,
    push: Arc<Push>,
) -> (Hub, Option<JoinHandle<()>>) {
    let shared = Arc::new(LiveShared::default());
    let (out_tx, out_rx) = crossbeam_channel::bounded(OUT_QUEUE_CAPACITY);
    let mut hub = Hub {
        tx: None,
        out: out_rx,
        marks,
        shared: Arc::clone(&shared),
        recording,
        health,
        push: Arc::clone(&push),
        buf: RefCell::new(Vec::with_capacity(256)),
    };
    let set_error = |m: String| {
        tracing::warn!("live navigation off: {m}");
        *shared.error.lock().unwrap_or_else(|e| e.into_inner()) = Some(m);
    };
    if !cfg.enabled {
        set_error("disabled in the configuration (live.enabled = false)".into());
        return (hub, None);
    }
    // The setup exactly as the recording carries it, as `rims-cli analyze` reads it back.
    let setup = match Setup::from_toml_str(setup_toml) {
        Ok(p) => p.setup,
        Err(e) => {
            set_error(format!("setup: {e}"));
            return (hub, None);
        }
    };
    let nav = match LivePipeline::new(&setup, &nav_config()) {
        Ok(n) => n,
        Err(e) => {
            set_error(format!("navigation pipeline: {e}"));
            return (hub, None);
        }
    };
    let (tx, rx) = crossbeam_channel::bounded(cfg.queue_capacity);
    let period_ns = (1e9 / cfg.pose_rate_hz) as u64;
    let thread_shared = Arc::clone(&shared);
    let align = AlignmentTracker::new(cfg.align_hold_s);
    let spawned = std::thread::Builder::new()
        .name("rims-live".into())
        .spawn(move || run(nav, rx, out_tx, &thread_shared, period_ns, align, &push));
    match spawned {
        Ok(t) => {
            shared.running.store(true, Ordering::Relaxed);
            hub.tx = Some(tx);
            (hub, Some(t))
        }
        Err(e) => {
            set_error(format!("cannot start the live thread: {e}"));
            (hub, None)
        }
    }
}

fn run(
    mut nav: LivePipeline,
    rx: Receiver<LiveIn>,
    out: Sender<LiveOut>,
    shared: &LiveShared,
    period_ns: u64,
    mut align: AlignmentTracker,
    push: &Push,
) {
    let mut next_pub: Option<u64> = None;
    let send = |o: LiveOut| {
        if out.try_send(o).is_err() {
            shared.results_dropped.fetch_add(1, Ordering::Relaxed);
        }
    };
    // Wake once per tick and take every sample queued meanwhile (the writer's `try_send`
    // then never has to wake this thread: no futex call and no context switch per sample).
    let mut next_tick = Instant::now();
    'run: loop {
        loop {
            let msg = match rx.try_recv() {
                Ok(m) => m,
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => break 'run,
            };
            match msg {
                LiveIn::Imu(imu, s) => nav.push_imu(imu, &s),
                LiveIn::Encoder(s) => nav.push_encoder(&s),
                LiveIn::Platforms(s) => nav.push_platforms(&s),
                LiveIn::Mark(m) => nav.push_control_point(&m),
            }
            // the pipeline's alignment as of the epochs drained so far (`poll_ref` borrows it)
            let progress = nav.alignment();
            while let Some(e) = nav.poll_ref() {
                shared.estimates.fetch_add(1, Ordering::Relaxed);
                let alignment = align.update(&progress);
                if next_pub.is_some_and(|n| e.t.0 < n) {
                    continue;
                }
                next_pub = Some(e.t.0 + period_ns);
                let fused = e.poses[Method::Fused as usize];
                let pair = e.poses[Method::RimsPair as usize];
                for (topic, p) in [
                    (schema::TOPIC_NAV_POSE, fused),
                    (schema::TOPIC_NAV_PAIR_POSE, pair),
                ] {
                    if let Some(pose) = p {
                        send(LiveOut::Pose {
                            t: e.t,
                            topic,
                            pose,
                        });
                    }
                }
                send(LiveOut::Rate(msg::RotationRate {
                    t: e.t,
                    omega_rot_rad_s: e.input.front.omega_rot_rad_s,
                    omega_rot_smoothed_rad_s: e.input.front.omega_rot_smoothed_rad_s,
                    f_rot_hz: e.input.f_rot_hz,
                }));
                *shared.last.lock().unwrap_or_else(|p| p.into_inner()) = Some(Snapshot {
                    t: e.t,
                    stationary: e.stationary,
                    fused,
                    pair,
                    omega_rot_rad_s: e.input.front.omega_rot_smoothed_rad_s,
                    f_rot_hz: e.input.f_rot_hz,
                    alignment,
                });
                push.publish(Topic::Pose, || {
                    let line = PoseLine {
                        topic: "pose",
                        t_ns: e.t.0,
                        stationary: e.stationary,
                        poses: PosesOut(&e.poses),
                        alignment: alignment.out(),
                    };
                    line_json(&line, 1024)
                });
                push.publish(Topic::Rate, || {
                    let line = RateLine {
                        topic: "rate",
                        t_ns: e.t.0,
                        omega_rot_rad_s: e.input.front.omega_rot_rad_s,
                        omega_rot_smoothed_rad_s: e.input.front.omega_rot_smoothed_rad_s,
                        f_rot_hz: e.input.f_rot_hz,
                    };
                    line_json(&line, 160)
                });
            }
        }
        next_tick += TICK;
        let now = Instant::now();
        if next_tick > now {
            std::thread::sleep(next_tick - now);
        } else {
            next_tick = now;
        }
    }
    shared.running.store(false, Ordering::Relaxed);
}

impl Hub {
    /// Counters and latest estimate, for the control socket.
    pub fn shared(&self) -> Arc<LiveShared> {
        Arc::clone(&self.shared)
    }

    #[inline]
    fn send(&self, x: LiveIn) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(x) {
            Ok(()) => {
                self.shared.samples_in.fetch_add(1, Ordering::Relaxed);
                if self.shared.behind.swap(false, Ordering::Relaxed) {
                    let n = self.shared.samples_skipped.load(Ordering::Relaxed);
                    tracing::info!("live navigation caught up ({n} samples skipped so far)");
                    self.health.event(format!(
                        "live navigation caught up ({n} samples skipped so far; live poses \
                         differ from the offline recomputation from here)"
                    ));
                }
            }
            Err(TrySendError::Full(_)) => {
                self.shared.samples_skipped.fetch_add(1, Ordering::Relaxed);
                if !self.shared.behind.swap(true, Ordering::Relaxed) {
                    tracing::warn!("live navigation fell behind: skipping samples");
                    self.health.event(
                        "live navigation fell behind: skipping samples (the recording keeps \
                         every sample)"
                            .into(),
                    );
                }
            }
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    /// An IMU sample, just written to the recording.
    #[inline]
    pub fn imu(&self, imu: ImuId, s: &ImuSample) {
        self.send(LiveIn::Imu(imu, *s));
    }

    /// An encoder sample, just written.
    #[inline]
    pub fn encoder(&self, s: &EncoderSample) {
        self.send(LiveIn::Encoder(*s));
    }

    /// A platform sample, just written.
    #[inline]
    pub fn platforms(&self, s: &PlatformSample) {
        self.send(LiveIn::Platforms(*s));
    }

    /// A control point marked with the MCU's button, just written.
    pub fn button_mark(&self, m: &ControlPointMark) {
        self.recording.note_mark(m.id, m.t, "button");
        self.send(LiveIn::Mark(*m));
        if self.push.wants(Topic::Records) {
            let mut buf = self.buf.borrow_mut();
            msg::encode_control_point(&mut buf, m);
            self.push.publish(Topic::Records, || {
                record_line(
                    schema::TOPIC_CONTROL_POINT,
                    schema::CONTROL_POINT_SCHEMA_NAME,
                    m.t.0,
                    &buf,
                )
            });
        }
        self.push.publish(Topic::Marks, || {
            json!({"topic": "mark", "id": m.id, "t_ns": m.t.0, "source": "button"}).to_string()
        });
    }

    /// Writer-thread housekeeping: record the marks requested over the control socket (and
    /// acknowledge them; the next button press takes the id after), record the live
    /// results, and publish the current file and size.
    pub fn drain(
        &self,
        mut rec: Option<&mut Recording>,
        next_mark_id: &mut u32,
    ) -> Result<(), RecordError> {
        while let Ok(req) = self.marks.try_recv() {
            let m = req.mark;
            let Some(r) = rec.as_deref_mut() else {
                let _ = req.reply.send(Err(
                    "not recording: start a run first (rims-cli run start)".into(),
                ));
                continue;
            };
            let written = r.writer().and_then(|w| w.write_control_point(&m, m.t));
            match written {
                Ok(()) => {
                    let _ = req.reply.send(Ok(()));
                    if self.push.wants(Topic::Records) {
                        let mut buf = self.buf.borrow_mut();
                        msg::encode_control_point(&mut buf, &m);
                        self.push.publish(Topic::Records, || {
                            record_line(
                                schema::TOPIC_CONTROL_POINT,
                                schema::CONTROL_POINT_SCHEMA_NAME,
                                m.t.0,
                                &buf,
                            )
                        });
                    }
                    self.push.publish(Topic::Marks, || {
                        json!({"topic": "mark", "id": m.id, "t_ns": m.t.0, "source": "socket"})
                            .to_string()
                    });
                    *next_mark_id = m.id.wrapping_add(1);
                    self.recording.note_mark(m.id, m.t, "socket");
                    self.health
                        .event(format!("control point {} marked (socket)", m.id));
                    tracing::info!("control point {} marked (socket) at {}", m.id, m.t.0);
                    self.send(LiveIn::Mark(m));
                }
                Err(e) => {
                    let _ = req.reply.send(Err(e.to_string()));
                    return Err(e);
                }
            }
        }
        let mut buf = self.buf.borrow_mut();
        while let Ok(o) = self.out.try_recv() {
            match o {
                LiveOut::Pose { t, topic, pose } => {
                    let p = msg::Pose::planar(pose.x_m, pose.y_m, pose.heading_rad);
                    msg::encode_pose_stamped(&mut buf, t, schema::NAV_FRAME_ID, &p);
                    if let Some(r) = rec.as_deref_mut() {
                        r.writer()?.write_message(
                            topic,
                            schema::POSE_STAMPED_SCHEMA_NAME,
                            schema::POSE_STAMPED_SCHEMA,
                            &buf,
                            t,
                        )?;
                        self.shared.poses_published.fetch_add(1, Ordering::Relaxed);
                    }
                    self.push.publish(Topic::Records, || {
                        record_line(topic, schema::POSE_STAMPED_SCHEMA_NAME, t.0, &buf)
                    });
                }
                LiveOut::Rate(r) => {
                    msg::encode_rotation_rate(&mut buf, &r);
                    if let Some(rec) = rec.as_deref_mut() {
                        rec.writer()?.write_message(
                            schema::TOPIC_NAV_ROTATION_RATE,
                            schema::ROTATION_RATE_SCHEMA_NAME,
                            schema::ROTATION_RATE_SCHEMA,
                            &buf,
                            r.t,
                        )?;
                    }
                    self.push.publish(Topic::Records, || {
                        record_line(
                            schema::TOPIC_NAV_ROTATION_RATE,
                            schema::ROTATION_RATE_SCHEMA_NAME,
                            r.t.0,
                            &buf,
                        )
                    });
                }
            }
        }
        match rec {
            Some(r) => self.recording.set_file(r.path(), r.bytes()),
            None => self.recording.set_file(std::path::Path::new(""), 0),
        }
        self.recording
            .next_button_id
            .store(*next_mark_id, Ordering::Relaxed);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn pose_lines_have_the_status_schema() {
        let pose = Pose::new([1.5, -2.25], [3.0, 4.0], std::f64::consts::FRAC_PI_2);
        let poses = [
            Some(pose),
            None,
            Some(Pose {
                x_m: f64::NAN,
                ..pose
            }),
            None,
            Some(pose),
        ];
        let alignment = Alignment {
            phase: AlignPhase::Static,
            rate_steady_s: 4.0,
            settle_required_s: 5.0,
            settled_s: 2.0,
            hold_s: 10.0,
        };
        let line = line_json(
            &PoseLine {
                topic: "pose",
                t_ns: 1_765_700_000_123_456_789,
                stationary: true,
                poses: PosesOut(&poses),
                alignment: alignment.out(),
            },
            16,
        );
        let v: Value = serde_json::from_str(&line).unwrap();
        let mut by_method = serde_json::Map::new();
        for m in Method::ALL {
            by_method.insert(m.name().into(), pose_json(poses[m as usize]));
        }
        let expected = json!({
            "topic": "pose",
            "t_ns": 1_765_700_000_123_456_789_u64,
            "stationary": true,
            "poses": by_method,
            "alignment": {
                "phase": "static", "ok_to_move": false,
                "message": "initial static: 6 s of 15 s — keep still",
                "progress_s": 6.0, "required_s": 15.0, "rate_steady_s": 4.0,
                "settle_required_s": 5.0, "settled_s": 2.0, "hold_s": 10.0,
            },
        });
        assert_eq!(v, expected, "{line}");
        let fused = &v["poses"]["fused"];
        assert_eq!(fused["heading_deg"], 90.0);
        assert_eq!(fused["speed_m_s"], 5.0);
        assert_eq!(v["poses"]["rims_single"], Value::Null);
        // a non-finite number is null, as in a JSON tree
        assert_eq!(v["poses"][Method::ALL[2].name()]["x_m"], Value::Null);
        assert!(line.starts_with("{\"topic\":\"pose\",\"t_ns\":"), "{line}");
    }

    fn sample(k: u64) -> ImuSample {
        ImuSample {
            t: TimestampNs(1_000_000_000 + k * 5_000_000),
            gyro_body_rad_s: Vector3::new(0.0, 0.0, 1.0),
            accel_body_m_s2: Vector3::new(0.0, 0.0, 9.81),
        }
    }

    #[test]
    fn a_full_queue_skips_counts_and_says_so_without_blocking() {
        let health = Arc::new(Health::default());
        let (tx, rx) = crossbeam_channel::bounded(2);
        let (_out_tx, out_rx) = crossbeam_channel::bounded(1);
        let (_marks_tx, marks_rx) = crate::control::mark_queue();
        let hub = Hub {
            tx: Some(tx),
            out: out_rx,
            marks: marks_rx,
            shared: Arc::new(LiveShared::default()),
            recording: Arc::new(RecordingInfo::default()),
            health: Arc::clone(&health),
            push: Arc::new(Push::default()),
            buf: RefCell::new(Vec::new()),
        };
        for k in 0..5 {
            hub.imu(ImuId::Imu1, &sample(k));
        }
        let s = hub.shared();
        assert_eq!(s.samples_in.load(Ordering::Relaxed), 2);
        assert_eq!(s.samples_skipped.load(Ordering::Relaxed), 3);
        assert!(s.behind.load(Ordering::Relaxed));
        let events = health.take_events();
        assert_eq!(events.len(), 1, "{events:?}");
        assert!(events[0].contains("fell behind"));
        // The live thread catches up: the next sample goes through and that is said too.
        while rx.try_recv().is_ok() {}
        hub.imu(ImuId::Imu1, &sample(5));
        assert!(!s.behind.load(Ordering::Relaxed));
        assert_eq!(s.samples_in.load(Ordering::Relaxed), 3);
        let events = health.take_events();
        assert!(
            events[0].contains("caught up (3 samples skipped"),
            "{events:?}"
        );
        let v = s.status_json();
        assert_eq!(v["samples_skipped"], 3);
    }

    #[test]
    fn config_checks_name_the_key() {
        assert!(LiveConfig::default().validate().is_ok());
        let slow = LiveConfig {
            pose_rate_hz: 5.0,
            ..LiveConfig::default()
        };
        assert_eq!(slow.validate().unwrap_err().0, "live.pose_rate_hz");
    }
}
