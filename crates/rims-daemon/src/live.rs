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
use crate::recorder::Recording;
use crate::status::Health;
use crossbeam_channel::{Receiver, Sender, TryRecvError, TrySendError};
use rims_core::nav::{LivePipeline, Method, NavConfig, Pose};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::setup::Setup;
use rims_core::time::TimestampNs;
use rims_record::{msg, schema, RecordError};
use serde::Deserialize;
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
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            pose_rate_hz: 20.0,
            queue_capacity: 16_384,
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
        Ok(())
    }
}

/// The pipeline configuration of the live navigation ([`NavConfig::live`], shared with
/// `rims-cli analyze --causal`).
pub fn nav_config() -> NavConfig {
    NavConfig::live()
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
        json!({
            "x_m": p.x_m,
            "y_m": p.y_m,
            "heading_deg": p.heading_rad.to_degrees(),
            "speed_m_s": p.vx_m_s.hypot(p.vy_m_s),
        })
    })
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
        })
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
    let spawned = std::thread::Builder::new()
        .name("rims-live".into())
        .spawn(move || run(nav, rx, out_tx, &thread_shared, period_ns));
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
            while let Some(e) = nav.poll_ref() {
                shared.estimates.fetch_add(1, Ordering::Relaxed);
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
    }

    /// Writer-thread housekeeping: record the marks requested over the control socket (and
    /// acknowledge them; the next button press takes the id after), record the live
    /// results, and publish the current file and size.
    pub fn drain(&self, rec: &mut Recording, next_mark_id: &mut u32) -> Result<(), RecordError> {
        while let Ok(req) = self.marks.try_recv() {
            let m = req.mark;
            let written = rec.writer().and_then(|w| w.write_control_point(&m, m.t));
            match written {
                Ok(()) => {
                    let _ = req.reply.send(Ok(()));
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
            let w = rec.writer()?;
            match o {
                LiveOut::Pose { t, topic, pose } => {
                    let p = msg::Pose::planar(pose.x_m, pose.y_m, pose.heading_rad);
                    msg::encode_pose_stamped(&mut buf, t, schema::NAV_FRAME_ID, &p);
                    w.write_message(
                        topic,
                        schema::POSE_STAMPED_SCHEMA_NAME,
                        schema::POSE_STAMPED_SCHEMA,
                        &buf,
                        t,
                    )?;
                    self.shared.poses_published.fetch_add(1, Ordering::Relaxed);
                }
                LiveOut::Rate(r) => {
                    msg::encode_rotation_rate(&mut buf, &r);
                    w.write_message(
                        schema::TOPIC_NAV_ROTATION_RATE,
                        schema::ROTATION_RATE_SCHEMA_NAME,
                        schema::ROTATION_RATE_SCHEMA,
                        &buf,
                        r.t,
                    )?;
                }
            }
        }
        self.recording.set_file(rec.path(), rec.bytes());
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
