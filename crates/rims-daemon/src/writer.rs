//! The writer thread: the only consumer of the readers' queue and the only owner of the
//! recording file. It writes every sample, publishes the measured rotation for the platform
//! controller, watches for silent streams, writes the `/status` record, flushes and `fsync`s
//! on schedule, splits files, and pings the systemd watchdog from its loop.

use crate::acquisition::Msg;
use crate::config::Config;
use crate::framing::McuTelemetry;
use crate::hostclock;
use crate::platform::Measured;
use crate::recorder::Recording;
use crate::status::{Health, PortId, STATUS_SCHEMA_NAME, STATUS_SCHEMA_TEXT, STATUS_TOPIC};
use crate::systemd::Watchdog;
use crossbeam_channel::{Receiver, TryRecvError};
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, PlatformSample};
use rims_core::setup::ErrorModel;
use rims_core::time::TimestampNs;
use rims_record::RecordError;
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
    /// Run on the freshly created `rec` until `finish` is set and the queue is drained (or the
    /// recording fails).
    pub fn run(self, mut rec: Recording) -> Result<WriterSummary, RecordError> {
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

        let result: Result<(), RecordError> = (|| {
            let mut next_tick = Instant::now();
            loop {
                // Everything queued since the last tick (bounded, so housekeeping still runs
                // should the readers ever outpace the file).
                let mut disconnected = false;
                for _ in 0..MAX_PER_TICK {
                    match self.rx.try_recv() {
                        Ok(m) => self.write(
                            &mut rec,
                            m,
                            &mut rates,
                            &mut summary,
                            &mut last_buttons,
                            &mut next_mark_id,
                        )?,
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            disconnected = true;
                            break;
                        }
                    }
                }
                self.live.drain(&mut rec, &mut next_mark_id)?;
                watchdog.tick();
                rec.maybe_sync(flush)?;
                if last_status.elapsed() >= status_every {
                    last_status = Instant::now();
                    let mono = hostclock::monotonic_ns();
                    self.check_silence(mono, started, silent_ns);
                    let events = self.health.take_events();
                    self.health
                        .encode(hostclock::to_host(mono), mono, &events, &mut status_buf);
                    rec.writer()?.write_message(
                        STATUS_TOPIC,
                        STATUS_SCHEMA_NAME,
                        STATUS_SCHEMA_TEXT,
                        &status_buf,
                        hostclock::to_host(mono),
                    )?;
                    crate::systemd::status(&format!(
                        "{}: {} ({} bytes){}",
                        self.health.state().name(),
                        rec.path().display(),
                        rec.bytes(),
                        self.health
                            .faults()
                            .first()
                            .map(|f| format!("; {f}"))
                            .unwrap_or_default()
                    ));
                }
                if rec.should_split(&cfg.recording) {
                    let next = Recording::create(&cfg.recording, &self.setup_toml)?;
                    let old = std::mem::replace(&mut rec, next);
                    summary.files.push(old.finish()?);
                    self.health
                        .event(format!("split: now recording to {}", rec.path().display()));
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
                rec.writer()?.write_message(
                    STATUS_TOPIC,
                    STATUS_SCHEMA_NAME,
                    STATUS_SCHEMA_TEXT,
                    &status_buf,
                    hostclock::to_host(mono),
                )?;
                summary.files.push(rec.finish()?);
                Ok(summary)
            }
            Err(e) => {
                let path = rec.abandon();
                tracing::error!(
                    "recording failed: {e}; what was flushed to {} stays readable",
                    path.display()
                );
                Err(e)
            }
        }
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
    fn write(
        &self,
        rec: &mut Recording,
        msg: Msg,
        rates: &mut RateState,
        summary: &mut WriterSummary,
        last_buttons: &mut Option<u32>,
        next_mark_id: &mut u32,
    ) -> Result<(), RecordError> {
        match msg {
            Msg::Imu { imu, sample } => {
                rec.writer()?.write_imu(imu, &sample, sample.t)?;
                self.live.imu(imu, &sample);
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
                self.write_mcu(rec, t, &telemetry, rates, last_buttons, next_mark_id)?;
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
    fn write_mcu(
        &self,
        rec: &mut Recording,
        t: TimestampNs,
        m: &McuTelemetry,
        rates: &mut RateState,
        last_buttons: &mut Option<u32>,
        next_mark_id: &mut u32,
    ) -> Result<(), RecordError> {
        let w = rec.writer()?;
        let commanded = self.health.commanded_rate();
        let platforms = PlatformSample {
            t,
            commanded_rate_rad_s: [commanded, -commanded],
            steps: m.steps,
        };
        w.write_platforms(&platforms, t)?;
        self.live.platforms(&platforms);
        let encoder = EncoderSample {
            t,
            count: m.encoder_count,
        };
        w.write_encoder(&encoder, t)?;
        self.live.encoder(&encoder);
        if let Some(prev) = *last_buttons {
            let presses = m.button_presses.wrapping_sub(prev);
            for _ in 0..presses.min(16) {
                let mark = ControlPointMark {
                    t,
                    id: *next_mark_id,
                };
                w.write_control_point(&mark, t)?;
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
