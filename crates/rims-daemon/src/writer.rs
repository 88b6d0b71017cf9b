//! The writer thread: the only consumer of the readers' queue and the only owner of the
//! recording file. It writes every sample, publishes the measured rotation for the platform
//! controller, watches for silent streams, writes the `/status` record, flushes and `fsync`s
//! on schedule, splits files, and pings the systemd watchdog from its loop.
//!
//! It also runs the run commands of the control socket (start, stop, split, note): between
//! a `stop` and the next `start` no file is open, the samples still go to the live pipeline,
//! the platform controller and the push stream. Every file carries a `rims.run` record
//! (written when it opens and again when it closes, see `docs/recording-format.md`).

use crate::acquisition::Msg;
use crate::calibration::{CalibrationShared, Session, CALIBRATION_DIR};
use crate::config::Config;
use crate::control::{RecordingInfo, RunCommand, RunRequest};
use crate::framing::McuTelemetry;
use crate::guided::{Guide, Progress};
use crate::hostclock;
use crate::platform::Measured;
use crate::push::{record_line, Decimator, Push, Topic, RECORD_DECIMATION_NS};
use crate::recorder::Recording;
use crate::status::{Health, PortId, STATUS_SCHEMA_NAME, STATUS_SCHEMA_TEXT, STATUS_TOPIC};
use crate::systemd::Watchdog;
use crossbeam_channel::{Receiver, TryRecvError};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, PlatformSample};
use rims_core::setup::ErrorModel;
use rims_core::time::TimestampNs;
use rims_record::run::{
    Note, RunRecord, NOTE_SCHEMA, NOTE_SCHEMA_NAME, RUN_METADATA_NAME, TOPIC_NOTE,
};
use rims_record::{msg, schema, RecordError};
use serde_json::json;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The writer's cadence: it wakes once per tick, writes what the readers queued meanwhile
/// and does its housekeeping (100 wake-ups per second whatever the sample rates).
pub const TICK: Duration = Duration::from_millis(10);
/// Messages written per tick at most before the housekeeping runs (the queue's capacity).
const MAX_PER_TICK: usize = crate::acquisition::QUEUE_CAPACITY;

/// Smoothing time constant of the measured rotation rate, seconds.
const RATE_TAU_S: f64 = 0.2;

/// What the writer leaves behind.
#[derive(Debug, Default)]
pub struct WriterSummary {
    /// Files closed completely (summary and index written).
    pub files: Vec<(PathBuf, u64)>,
    /// Samples written per stream (`imu1`, `imu2`, `mcu`).
    pub samples: [u64; 3],
}

/// The writer thread's state.
pub struct Writer {
    /// Configuration.
    pub cfg: Config,
    /// `rims.setup` text.
    pub setup_toml: String,
    /// Queue from the readers.
    pub rx: Receiver<Msg>,
    /// Shared health.
    pub health: Arc<Health>,
    /// Measured rates for the controller.
    pub measured: Arc<Measured>,
    /// Set once the platforms are stopped: drain the queue and close the file.
    pub finish: Arc<AtomicBool>,
    /// Live navigation and the control socket's marks.
    pub live: crate::live::Hub,
    /// Run commands from the control socket.
    pub run_rx: Receiver<RunRequest>,
    /// The push stream.
    pub push: Arc<Push>,
    /// What `status` shows of the run.
    pub recording: Arc<RecordingInfo>,
    /// The guided calibration's shared state.
    pub calibration: Arc<CalibrationShared>,
}

/// The open file and its run.
pub struct Current {
    /// The file.
    pub rec: Recording,
    /// Its `rims.run` record as it stands.
    pub run: RunRecord,
}

impl Current {
    /// Open the first part of a new run.
    pub fn start(cfg: &Config, setup_toml: &str) -> Result<Current, RecordError> {
        Self::start_in(&cfg.recording, setup_toml)
    }

    /// Open the first part of a new run with these recording settings.
    pub fn start_in(
        cfg: &crate::config::RecordingConfig,
        setup_toml: &str,
    ) -> Result<Current, RecordError> {
        let rec = Recording::create(cfg, setup_toml)?;
        let run_id = rec
            .path()
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Self::open(
            rec,
            RunRecord {
                run_id,
                part: 0,
                run_started_ns: hostclock::now().0,
                clock: hostclock::ClockState::at_start().trust.name().into(),
                notes: Vec::new(),
                complete: false,
            },
        )
    }

    fn open(mut rec: Recording, run: RunRecord) -> Result<Current, RecordError> {
        rec.writer()?
            .write_metadata(RUN_METADATA_NAME, run.to_metadata())?;
        Ok(Current { rec, run })
    }

    /// Close this part (its final `rims.run` record, summary and index) and open the next.
    fn split(
        self,
        cfg: &Config,
        setup_toml: &str,
    ) -> Result<(Current, (PathBuf, u64)), RecordError> {
        let next = Recording::create(&cfg.recording, setup_toml)?;
        let mut run = self.run.clone();
        let closed = self.finish()?;
        run.part += 1;
        run.clock = hostclock::ClockState::at_start().trust.name().into();
        run.complete = false;
        Ok((Self::open(next, run)?, closed))
    }

    /// Close the file: the final `rims.run` record, summary and index.
    pub fn finish(mut self) -> Result<(PathBuf, u64), RecordError> {
        self.run.complete = true;
        self.rec
            .writer()?
            .write_metadata(RUN_METADATA_NAME, self.run.to_metadata())?;
        self.rec.finish()
    }

    /// Show this run in `status` (and to the platform controller).
    pub fn publish_state(&self, info: &RecordingInfo) {
        info.set_run(Some((
            self.run.run_id.clone(),
            self.run.part,
            self.run.notes.len(),
        )));
    }
}

/// What the push stream taps of the recorded streams.
struct Tap {
    imu: [Decimator; 2],
    platforms: Decimator,
    encoder: Decimator,
    buf: Vec<u8>,
}

impl Tap {
    fn new() -> Self {
        Self {
            imu: [Decimator::new(RECORD_DECIMATION_NS); 2],
            platforms: Decimator::new(RECORD_DECIMATION_NS),
            encoder: Decimator::new(RECORD_DECIMATION_NS),
            buf: Vec::with_capacity(256),
        }
    }
}

struct RateState {
    gyro_model: [ErrorModel; 2],
    last_gz: [Option<(TimestampNs, f64)>; 2],
    gyro_rate: Option<f64>,
    last_steps: Option<(TimestampNs, [i64; 2])>,
    steps_rate: f64,
    steps_per_rev: f64,
}

impl RateState {
    fn on_gyro(&mut self, imu: ImuId, t: TimestampNs, gz: f64) -> Option<f64> {
        let i = imu.index();
        let prev = self.last_gz[i].map(|(tp, _)| tp);
        self.last_gz[i] = Some((t, gz));
        let (Some((t1, g1)), Some((t2, g2))) = (self.last_gz[0], self.last_gz[1]) else {
            return None;
        };
        if t1.ns_since(t2).abs() > 50_000_000 {
            return self.gyro_rate;
        }
        let (rot, _) = rims_core::frames::split_counter_rotation(g1, g2);
        let dt = prev.map_or(0.0, |p| t.seconds_since(p).clamp(0.0, 0.1));
        let a = (dt / RATE_TAU_S).min(1.0);
        let next = match self.gyro_rate {
            Some(r) if dt > 0.0 => r + a * (rot - r),
            _ => rot,
        };
        self.gyro_rate = Some(next);
        Some(next)
    }

    fn on_steps(&mut self, t: TimestampNs, steps: [i64; 2]) -> f64 {
        if let Some((tp, sp)) = self.last_steps {
            let dt = t.seconds_since(tp);
            if dt >= 0.05 {
                let d1 = (steps[0] - sp[0]) as f64;
                let d2 = (steps[1] - sp[1]) as f64;
                let rot = 0.5 * (d1 - d2) / self.steps_per_rev * std::f64::consts::TAU / dt;
                self.steps_rate = rot;
                self.last_steps = Some((t, steps));
            }
        } else {
            self.last_steps = Some((t, steps));
        }
        self.steps_rate
    }
}

impl Writer {
    /// Run (on the freshly opened `current`, or stopped when `None`) until `finish` is set
    /// and the queue is drained (or the recording fails).
    pub fn run(self, mut current: Option<Current>) -> Result<WriterSummary, RecordError> {
        let cfg = &self.cfg;
        let mut summary = WriterSummary::default();
        let mut watchdog = Watchdog::from_env();
        let flush = Duration::from_secs_f64(cfg.recording.flush_interval_s);
        let status_every = Duration::from_secs_f64(cfg.health.status_interval_s);
        let silent_ns = (cfg.health.silent_after_s * 1e9) as u64;
        let setup = &cfg.setup;
        let mut rates = RateState {
            gyro_model: [
                setup
                    .imu1
                    .gyro_model()
                    .unwrap_or_else(|_| ErrorModel::identity()),
                setup
                    .imu2
                    .gyro_model()
                    .unwrap_or_else(|_| ErrorModel::identity()),
            ],
            last_gz: [None; 2],
            gyro_rate: None,
            last_steps: None,
            steps_rate: 0.0,
            steps_per_rev: setup.platforms.steps_per_revolution as f64,
        };
        let mut last_status = Instant::now();
        let mut status_buf = Vec::with_capacity(1024);
        let mut last_buttons: Option<u32> = None;
        let mut next_mark_id: u32 = cfg.control.first_button_mark_id;
        let started = hostclock::monotonic_ns();
        let mut tap = Tap::new();
        let mut session: Option<Session> = None;
        match &current {
            Some(c) => c.publish_state(&self.recording),
            None => self.recording.set_run(None),
        }

        let result: Result<(), RecordError> = (|| {
            let mut next_tick = Instant::now();
            loop {
                // Everything queued since the last tick (bounded, so housekeeping still runs
                // should the readers ever outpace the file).
                let mut disconnected = false;
                for _ in 0..MAX_PER_TICK {
                    match self.rx.try_recv() {
                        Ok(m) => self.write(
                            current.as_mut().map(|c| &mut c.rec),
                            m,
                            &mut rates,
                            &mut summary,
                            &mut last_buttons,
                            &mut next_mark_id,
                            &mut tap,
                            session.as_mut().map(|s| &mut s.guide),
                        )?,
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            disconnected = true;
                            break;
                        }
                    }
                }
                self.live
                    .drain(current.as_mut().map(|c| &mut c.rec), &mut next_mark_id)?;
                while let Ok(req) = self.run_rx.try_recv() {
                    match req.cmd {
                        RunCommand::CalibrationStart => {
                            self.calibration_start(&mut current, &mut session, req, &mut summary)?
                        }
                        RunCommand::CalibrationAbort => {
                            let answer = match session.as_mut() {
                                Some(s) => {
                                    s.aborted = true;
                                    Ok(json!({"action": "abort"}))
                                }
                                None => Err("no guided calibration is going on".to_string()),
                            };
                            let _ = req.reply.send(answer);
                        }
                        RunCommand::Start | RunCommand::Stop | RunCommand::Split
                            if session.is_some() =>
                        {
                            let _ = req.reply.send(Err(
                                "a guided calibration is recording; abort it first \
                                 (rims-cli guided-calibration --abort)"
                                    .into(),
                            ));
                        }
                        _ => self.run_command(&mut current, req, &mut summary)?,
                    }
                }
                if session.is_some() {
                    self.calibration_tick(&mut current, &mut session, &mut summary)?;
                }
                watchdog.tick();
                if let Some(c) = current.as_mut() {
                    c.rec.maybe_sync(flush)?;
                }
                if last_status.elapsed() >= status_every {
                    last_status = Instant::now();
                    let mono = hostclock::monotonic_ns();
                    self.check_silence(mono, started, silent_ns);
                    let events = self.health.take_events();
                    for e in &events {
                        self.push.publish(Topic::Events, || {
                            json!({"topic": "event", "t_ns": hostclock::to_host(mono).0, "text": e})
                                .to_string()
                        });
                    }
                    self.health
                        .encode(hostclock::to_host(mono), mono, &events, &mut status_buf);
                    if let Some(c) = current.as_mut() {
                        c.rec.writer()?.write_message(
                            STATUS_TOPIC,
                            STATUS_SCHEMA_NAME,
                            STATUS_SCHEMA_TEXT,
                            &status_buf,
                            hostclock::to_host(mono),
                        )?;
                    }
                    self.push.publish(Topic::Records, || {
                        record_line(
                            STATUS_TOPIC,
                            STATUS_SCHEMA_NAME,
                            hostclock::to_host(mono).0,
                            &status_buf,
                        )
                    });
                    let (file, bytes) = current.as_ref().map_or_else(
                        || ("not recording".to_string(), 0),
                        |c| (c.rec.path().display().to_string(), c.rec.bytes()),
                    );
                    crate::systemd::status(&format!(
                        "{}: {} ({} bytes){}",
                        self.health.state().name(),
                        file,
                        bytes,
                        self.health
                            .faults()
                            .first()
                            .map(|f| format!("; {f}"))
                            .unwrap_or_default()
                    ));
                }
                if session.is_none()
                    && current
                        .as_ref()
                        .is_some_and(|c| c.rec.should_split(&cfg.recording))
                {
                    if let Some(c) = current.take() {
                        let (next, closed) = c.split(cfg, &self.setup_toml)?;
                        summary.files.push(closed);
                        self.health.event(format!(
                            "split: now recording to {}",
                            next.rec.path().display()
                        ));
                        next.publish_state(&self.recording);
                        current = Some(next);
                    }
                }
                if disconnected || (self.finish.load(Ordering::Relaxed) && self.rx.is_empty()) {
                    break;
                }
                // One wake-up per tick, not per sample: the readers' `try_send` never has to
                // wake a waiting receiver, and a tick's samples are written in one go (the
                // queue holds > 1 s of data; latency to the file does not matter, the
                // received→queued latency is the readers').
                next_tick += TICK;
                let now = Instant::now();
                if next_tick > now {
                    std::thread::sleep(next_tick - now);
                } else {
                    next_tick = now;
                }
            }
            Ok(())
        })();
        match result {
            Ok(()) => {
                // A last status record with the final counters.
                let mono = hostclock::monotonic_ns();
                let events = self.health.take_events();
                self.health
                    .encode(hostclock::to_host(mono), mono, &events, &mut status_buf);
                if let Some(mut c) = current {
                    c.rec.writer()?.write_message(
                        STATUS_TOPIC,
                        STATUS_SCHEMA_NAME,
                        STATUS_SCHEMA_TEXT,
                        &status_buf,
                        hostclock::to_host(mono),
                    )?;
                    summary.files.push(c.finish()?);
                }
                self.recording.set_run(None);
                Ok(summary)
            }
            Err(e) => {
                if let Some(c) = current {
                    let path = c.rec.abandon();
                    tracing::error!(
                        "recording failed: {e}; what was flushed to {} stays readable",
                        path.display()
                    );
                }
                self.recording.set_run(None);
                Err(e)
            }
        }
    }

    /// One run command. A file that cannot be opened is the command's error (the daemon
    /// stays stopped); a file that cannot be closed is a recording failure.
    fn run_command(
        &self,
        current: &mut Option<Current>,
        req: RunRequest,
        summary: &mut WriterSummary,
    ) -> Result<(), RecordError> {
        let action = req.cmd.name();
        let file_json = |c: &Current| {
            json!({
                "action": action,
                "run_id": c.run.run_id,
                "part": c.run.part,
                "file": c.rec.path().display().to_string(),
            })
        };
        let answer: Result<serde_json::Value, String> = match (req.cmd, current.take()) {
            (RunCommand::Start, Some(c)) => {
                let e = format!("already recording to {}", c.rec.path().display());
                *current = Some(c);
                Err(e)
            }
            (RunCommand::Start, None) => match Current::start(&self.cfg, &self.setup_toml) {
                Ok(c) => {
                    let v = file_json(&c);
                    self.health.event(format!(
                        "run {} started: {}",
                        c.run.run_id,
                        c.rec.path().display()
                    ));
                    c.publish_state(&self.recording);
                    *current = Some(c);
                    Ok(v)
                }
                Err(e) => Err(format!("cannot open a recording: {e}")),
            },
            (RunCommand::CalibrationStart | RunCommand::CalibrationAbort, c) => {
                // answered by the writer loop, which owns the session
                *current = c;
                Err("not a run command".into())
            }
            (RunCommand::Stop | RunCommand::Split | RunCommand::Note(_), None) => {
                Err("not recording: start a run first (rims-cli run start)".into())
            }
            (RunCommand::Stop, Some(c)) => {
                let mut v = file_json(&c);
                let run_id = c.run.run_id.clone();
                let closed = c.finish().inspect_err(|e| {
                    let _ = req.reply.send(Err(format!("closing the file failed: {e}")));
                })?;
                v["bytes"] = json!(closed.1);
                summary.files.push(closed);
                self.recording.set_run(None);
                self.recording.set_file(std::path::Path::new(""), 0);
                self.health.event(format!("run {run_id} stopped"));
                Ok(v)
            }
            (RunCommand::Split, Some(c)) => {
                let (next, closed) = c.split(&self.cfg, &self.setup_toml).inspect_err(|e| {
                    let _ = req.reply.send(Err(format!("split failed: {e}")));
                })?;
                let mut v = file_json(&next);
                v["closed"] = json!({"file": closed.0.display().to_string(), "bytes": closed.1});
                summary.files.push(closed);
                self.health.event(format!(
                    "split: now recording to {}",
                    next.rec.path().display()
                ));
                next.publish_state(&self.recording);
                *current = Some(next);
                Ok(v)
            }
            (RunCommand::Note(text), Some(mut c)) => {
                let note = Note {
                    t: hostclock::now(),
                    text,
                };
                let mut buf = Vec::with_capacity(64 + note.text.len());
                rims_record::run::encode_note(&mut buf, &note);
                let written = c.rec.writer().and_then(|w| {
                    w.write_message(TOPIC_NOTE, NOTE_SCHEMA_NAME, NOTE_SCHEMA, &buf, note.t)
                });
                if let Err(e) = written {
                    let _ = req.reply.send(Err(format!("note not recorded: {e}")));
                    return Err(e);
                }
                self.push.publish(Topic::Records, || {
                    record_line(TOPIC_NOTE, NOTE_SCHEMA_NAME, note.t.0, &buf)
                });
                let v = json!({"t_ns": note.t.0, "text": note.text, "run_id": c.run.run_id});
                tracing::info!("note: {}", note.text);
                c.run.notes.push(note);
                c.publish_state(&self.recording);
                *current = Some(c);
                Ok(v)
            }
        };
        if let Ok(v) = &answer {
            self.push.publish(Topic::Run, || {
                let mut v = v.clone();
                v["topic"] = json!("run");
                v["action"] = json!(action);
                v.to_string()
            });
        }
        let _ = req.reply.send(answer);
        Ok(())
    }

    /// Begin a guided calibration: close the run's file, open the calibration recording,
    /// stand the platforms.
    fn calibration_start(
        &self,
        current: &mut Option<Current>,
        session: &mut Option<Session>,
        req: RunRequest,
        summary: &mut WriterSummary,
    ) -> Result<(), RecordError> {
        if session.is_some() {
            let _ = req
                .reply
                .send(Err("a guided calibration is already going on".into()));
            return Ok(());
        }
        let resume = current.is_some();
        if let Some(c) = current.take() {
            let run_id = c.run.run_id.clone();
            let closed = c.finish().inspect_err(|e| {
                let _ = req.reply.send(Err(format!("closing the file failed: {e}")));
            })?;
            summary.files.push(closed);
            self.recording.set_run(None);
            self.health
                .event(format!("run {run_id} stopped for a guided calibration"));
        }
        let mut rec_cfg = self.cfg.recording.clone();
        rec_cfg.output_dir = rec_cfg.output_dir.join(CALIBRATION_DIR);
        rec_cfg.split_minutes = None;
        rec_cfg.split_megabytes = None;
        let mut c = match Current::start_in(&rec_cfg, &self.setup_toml) {
            Ok(c) => c,
            Err(e) => {
                let _ = req.reply.send(Err(format!(
                    "cannot open the calibration recording in {}: {e}",
                    rec_cfg.output_dir.display()
                )));
                if resume {
                    self.resume_run(current);
                }
                return Ok(());
            }
        };
        let guide = Guide::new(
            &self.cfg.calibration,
            self.cfg.setup.platforms.steps_per_revolution,
        );
        let file = c.rec.path().display().to_string();
        let steps = guide.steps().len();
        self.write_note(&mut c, format!("guided calibration started: {steps} steps"))?;
        c.publish_state(&self.recording);
        *current = Some(c);
        self.calibration.command(Some(0.0));
        self.calibration.set(json!({
            "active": true,
            "state": "recording",
            "file": file,
            "started_ns": hostclock::now().0,
            "plan": guide.plan_json(),
            "current": guide.step_json(),
        }));
        self.health
            .event(format!("guided calibration started: recording to {file}"));
        let _ = req.reply.send(Ok(json!({
            "action": "start",
            "file": file,
            "steps": steps,
            "plan": guide.plan_json(),
        })));
        *session = Some(Session {
            last_progress: guide.progress(),
            guide,
            resume,
            last_publish: Instant::now() - Duration::from_secs(1),
            aborted: false,
            noted: 0,
        });
        self.publish_calibration();
        Ok(())
    }

    /// Publish the calibration's state on the push stream.
    fn publish_calibration(&self) {
        self.push.publish(Topic::Calibration, || {
            let mut v = json!({"topic": "calibration"});
            v["calibration"] = self.calibration.json();
            v.to_string()
        });
    }

    /// Follow the guide: command its platform rate, note finished steps, publish the state,
    /// and close the session when it is over.
    fn calibration_tick(
        &self,
        current: &mut Option<Current>,
        session: &mut Option<Session>,
        summary: &mut WriterSummary,
    ) -> Result<(), RecordError> {
        let Some(s) = session.as_mut() else {
            return Ok(());
        };
        self.calibration
            .command(Some(s.guide.platform_rate_rad_s()));
        let progress = s.guide.progress();
        let changed = progress != s.last_progress;
        if changed {
            s.last_progress = progress;
        }
        while s.noted < s.guide.completed().len() {
            let (i, t0, t1) = s.guide.completed()[s.noted];
            s.noted += 1;
            if let Some(c) = current.as_mut() {
                let text = format!(
                    "calibration step {} of {} done ({:.1} s): {}",
                    i + 1,
                    s.guide.steps().len(),
                    t1.saturating_sub(t0) as f64 * 1e-9,
                    s.guide.steps()[i].instruction()
                );
                tracing::info!("{text}");
                self.write_note(c, text)?;
            }
        }
        if changed || s.last_publish.elapsed() >= Duration::from_millis(500) {
            s.last_publish = Instant::now();
            self.calibration
                .update(json!({"current": s.guide.step_json()}));
            self.publish_calibration();
        }
        let over = s.aborted || matches!(progress, Progress::Done | Progress::TimedOut(_));
        if !over {
            return Ok(());
        }
        let Some(s) = session.take() else {
            return Ok(());
        };
        self.calibration.command(None);
        let closed = match current.take() {
            Some(c) => Some(c.finish()?),
            None => None,
        };
        self.recording.set_run(None);
        self.recording.set_file(std::path::Path::new(""), 0);
        let path = closed.as_ref().map(|(p, _)| p.clone());
        if let Some(c) = closed {
            summary.files.push(c);
        }
        match (s.aborted, progress, path) {
            (false, Progress::Done, Some(path)) => {
                self.calibration
                    .update(json!({"active": false, "state": "computing"}));
                self.health.event(format!(
                    "guided calibration recorded ({}); computing",
                    path.display()
                ));
                let shared = Arc::clone(&self.calibration);
                let push = Arc::clone(&self.push);
                let health = Arc::clone(&self.health);
                let setup = self.cfg.setup.clone();
                let gravity = self.cfg.calibration.gravity_m_s2;
                let spawned = std::thread::Builder::new()
                    .name("rims-calibration".into())
                    .spawn(move || {
                        let v = match crate::calibration::compute(&path, &setup, gravity) {
                            Ok(o) => {
                                health.event(format!(
                                    "guided calibration done: {} (apply with rims-cli calibrate --apply)",
                                    o.toml.display()
                                ));
                                json!({"state": "done", "result": o.toml.display().to_string(),
                                       "report": o.json.display().to_string(), "summary": o.summary})
                            }
                            Err(e) => {
                                health.event(format!("guided calibration failed: {e}"));
                                json!({"state": "failed", "error": e})
                            }
                        };
                        shared.update(v);
                        push.publish(Topic::Calibration, || {
                            json!({"topic": "calibration", "calibration": shared.json()}).to_string()
                        });
                    });
                if spawned.is_err() {
                    self.calibration.update(json!({"state": "failed",
                        "error": "cannot start the calibration thread"}));
                }
            }
            (true, _, _) => {
                self.calibration
                    .update(json!({"active": false, "state": "aborted"}));
                self.health.event("guided calibration aborted".to_string());
            }
            (false, Progress::TimedOut(i), _) => {
                let e = format!(
                    "step {} ({}) not done within calibration.step_timeout_s = {} s",
                    i + 1,
                    s.guide.steps()[i].instruction(),
                    self.cfg.calibration.step_timeout_s
                );
                self.health.event(format!("guided calibration failed: {e}"));
                self.calibration
                    .update(json!({"active": false, "state": "failed", "error": e}));
            }
            _ => {
                self.calibration
                    .update(json!({"active": false, "state": "failed",
                    "error": "the calibration recording was lost"}));
            }
        }
        self.publish_calibration();
        if s.resume {
            self.resume_run(current);
        }
        Ok(())
    }

    /// Start a new run after a calibration interrupted one.
    fn resume_run(&self, current: &mut Option<Current>) {
        match Current::start(&self.cfg, &self.setup_toml) {
            Ok(c) => {
                self.health.event(format!(
                    "run {} started after the calibration: {}",
                    c.run.run_id,
                    c.rec.path().display()
                ));
                c.publish_state(&self.recording);
                *current = Some(c);
            }
            Err(e) => self
                .health
                .event(format!("cannot start a run after the calibration: {e}")),
        }
    }

    /// Record an operator-style note (`/note` and `rims.run`) in `c`.
    fn write_note(&self, c: &mut Current, text: String) -> Result<(), RecordError> {
        let note = Note {
            t: hostclock::now(),
            text,
        };
        let mut buf = Vec::with_capacity(64 + note.text.len());
        rims_record::run::encode_note(&mut buf, &note);
        c.rec
            .writer()?
            .write_message(TOPIC_NOTE, NOTE_SCHEMA_NAME, NOTE_SCHEMA, &buf, note.t)?;
        self.push.publish(Topic::Records, || {
            record_line(TOPIC_NOTE, NOTE_SCHEMA_NAME, note.t.0, &buf)
        });
        c.run.notes.push(note);
        Ok(())
    }

    fn check_silence(&self, mono: u64, started: u64, silent_ns: u64) {
        for p in PortId::ALL {
            let last = self
                .health
                .port(p)
                .last_frame_mono_ns
                .load(Ordering::Relaxed);
            let since = if last == 0 { started } else { last };
            let age = mono.saturating_sub(since);
            let key = format!("{} silent", p.name());
            if age > silent_ns {
                self.health.set_fault(
                    &key,
                    Some(format!(
                        "{key}: no valid frame for {:.1} s",
                        age as f64 * 1e-9
                    )),
                );
            } else {
                self.health.set_fault(&key, None);
            }
        }
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn write(
        &self,
        rec: Option<&mut Recording>,
        msg: Msg,
        rates: &mut RateState,
        summary: &mut WriterSummary,
        last_buttons: &mut Option<u32>,
        next_mark_id: &mut u32,
        tap: &mut Tap,
        guide: Option<&mut Guide>,
    ) -> Result<(), RecordError> {
        match msg {
            Msg::Imu { imu, sample } => {
                if let Some(rec) = rec {
                    rec.writer()?.write_imu(imu, &sample, sample.t)?;
                }
                if let Some(g) = guide {
                    g.imu(imu, &sample);
                }
                self.live.imu(imu, &sample);
                if self.push.wants(Topic::Records) && tap.imu[imu.index()].take(sample.t.0) {
                    msg::encode_imu(&mut tap.buf, imu, &sample);
                    let topic = [schema::TOPIC_IMU1, schema::TOPIC_IMU2][imu.index()];
                    self.push.publish(Topic::Records, || {
                        record_line(topic, schema::IMU_SCHEMA_NAME, sample.t.0, &tap.buf)
                    });
                }
                summary.samples[imu.index()] += 1;
                let gz = rates.gyro_model[imu.index()]
                    .correct(&sample.gyro_body_rad_s)
                    .z;
                if let Some(r) = rates.on_gyro(imu, sample.t, gz) {
                    self.measured
                        .gyro_rad_s
                        .store(r.to_bits(), Ordering::Relaxed);
                    self.health.set_measured_rate(r);
                }
            }
            Msg::Mcu { t, telemetry } => {
                self.write_mcu(rec, t, &telemetry, rates, last_buttons, next_mark_id, tap)?;
                if let Some(g) = guide {
                    let c = self.health.commanded_rate();
                    g.platforms(&PlatformSample {
                        t,
                        commanded_rate_rad_s: [c, -c],
                        steps: telemetry.steps,
                    });
                }
                summary.samples[2] += 1;
            }
            Msg::Link { port, up, t } => {
                tracing::debug!(
                    "{} link {} at {}",
                    port.name(),
                    if up { "up" } else { "down" },
                    t.0
                );
            }
        }
        Ok(())
    }

    #[inline]
    #[allow(clippy::too_many_arguments)]
    fn write_mcu(
        &self,
        mut rec: Option<&mut Recording>,
        t: TimestampNs,
        m: &McuTelemetry,
        rates: &mut RateState,
        last_buttons: &mut Option<u32>,
        next_mark_id: &mut u32,
        tap: &mut Tap,
    ) -> Result<(), RecordError> {
        let commanded = self.health.commanded_rate();
        let platforms = PlatformSample {
            t,
            commanded_rate_rad_s: [commanded, -commanded],
            steps: m.steps,
        };
        if let Some(rec) = rec.as_deref_mut() {
            rec.writer()?.write_platforms(&platforms, t)?;
        }
        self.live.platforms(&platforms);
        let encoder = EncoderSample {
            t,
            count: m.encoder_count,
        };
        if let Some(rec) = rec.as_deref_mut() {
            rec.writer()?.write_encoder(&encoder, t)?;
        }
        self.live.encoder(&encoder);
        if self.push.wants(Topic::Records) {
            if tap.platforms.take(t.0) {
                msg::encode_platforms(&mut tap.buf, &platforms);
                self.push.publish(Topic::Records, || {
                    record_line(
                        schema::TOPIC_PLATFORMS,
                        schema::PLATFORMS_SCHEMA_NAME,
                        t.0,
                        &tap.buf,
                    )
                });
            }
            if tap.encoder.take(t.0) {
                msg::encode_encoder(&mut tap.buf, &encoder);
                self.push.publish(Topic::Records, || {
                    record_line(
                        schema::TOPIC_ENCODER,
                        schema::ENCODER_SCHEMA_NAME,
                        t.0,
                        &tap.buf,
                    )
                });
            }
        }
        if let Some(prev) = *last_buttons {
            let presses = m.button_presses.wrapping_sub(prev);
            for _ in 0..presses.min(16) {
                let mark = ControlPointMark {
                    t,
                    id: *next_mark_id,
                };
                // a press while stopped moves the id on (the operator counts presses) but
                // has no file to go to: it is said so in /status of the next file
                match rec.as_deref_mut() {
                    Some(rec) => rec.writer()?.write_control_point(&mark, t)?,
                    None => self.health.event(format!(
                        "control point {} pressed while not recording (not recorded)",
                        mark.id
                    )),
                }
                self.live.button_mark(&mark);
                self.health
                    .event(format!("control point {} marked (button)", mark.id));
                *next_mark_id += 1;
            }
        }
        *last_buttons = Some(m.button_presses);
        let r = rates.on_steps(t, m.steps);
        self.measured
            .steps_rad_s
            .store(r.to_bits(), Ordering::Relaxed);
        self.measured.homed.store(m.homed, Ordering::Relaxed);
        self.measured.enabled.store(m.enabled, Ordering::Relaxed);
        Ok(())
    }
}
