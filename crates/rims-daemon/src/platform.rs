//! Platform control: home, ramp both platforms to `±ω_r` (IMU1 `+`, IMU2 `−`, see
//! [`rims_core::frames`]), hold, send heartbeats, compare the gyro-measured rotation
//! `ω_rot = (ω_z1 − ω_z2)/2` and the step-count rate with the command, and on stop ramp down
//! and disable the motors.
//!
//! The decisions are the pure [`RateProfile`] and [`RateMonitor`]; [`Controller::run`] is the
//! thread that applies them to the MCU link.

use crate::acquisition::McuLink;
use crate::config::Config;
use crate::framing::McuCommand;
use crate::hostclock;
use crate::status::{Health, PortId};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Linear ramp between two rates over a duration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RateProfile {
    /// Rate at the start of the ramp, rad/s.
    pub from_rad_s: f64,
    /// Rate at its end, rad/s.
    pub to_rad_s: f64,
    /// Ramp duration, seconds (0: a step).
    pub ramp_s: f64,
}

impl RateProfile {
    /// Commanded rate `t_s` seconds after the ramp started.
    pub fn rate_at(&self, t_s: f64) -> f64 {
        if self.ramp_s <= 0.0 || t_s >= self.ramp_s {
            return self.to_rad_s;
        }
        let a = (t_s / self.ramp_s).max(0.0);
        self.from_rad_s + (self.to_rad_s - self.from_rad_s) * a
    }

    /// The ramp is over.
    pub fn done(&self, t_s: f64) -> bool {
        self.ramp_s <= 0.0 || t_s >= self.ramp_s
    }
}

/// Verdict of the rate monitor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RateVerdict {
    /// Measured rate follows the command.
    Ok,
    /// Not judged (ramping, or no fresh measurement).
    Unknown,
    /// Steps follow the command but the gyros see a different rotation: the motor stalls or
    /// misses steps.
    StallOrMissedSteps {
        /// Gyro-measured `ω_rot`, rad/s.
        gyro_rad_s: f64,
        /// Rate from the step counters, rad/s.
        steps_rad_s: f64,
    },
    /// Neither gyros nor steps follow the command: the MCU does not act on the commands.
    NotFollowing {
        /// Gyro-measured `ω_rot`, rad/s.
        gyro_rad_s: f64,
        /// Rate from the step counters, rad/s.
        steps_rad_s: f64,
    },
}

/// Compares the measured with the commanded rate; a deviation must persist for `after_s`.
#[derive(Clone, Debug)]
pub struct RateMonitor {
    tolerance: f64,
    after_s: f64,
    bad_since_s: Option<f64>,
}

impl RateMonitor {
    /// A monitor with relative `tolerance` and persistence `after_s`.
    pub fn new(tolerance: f64, after_s: f64) -> Self {
        Self {
            tolerance,
            after_s,
            bad_since_s: None,
        }
    }

    /// Forget a pending deviation (e.g. when a ramp starts).
    pub fn reset(&mut self) {
        self.bad_since_s = None;
    }

    /// Judge at time `t_s` (seconds, any origin) the commanded, gyro-measured and
    /// step-counted rates (rad/s, IMU1's sign).
    pub fn check(&mut self, t_s: f64, commanded: f64, gyro: f64, steps: f64) -> RateVerdict {
        let tol = self.tolerance * commanded.abs().max(0.1);
        let gyro_ok = (gyro - commanded).abs() <= tol;
        if gyro_ok {
            self.bad_since_s = None;
            return RateVerdict::Ok;
        }
        let since = *self.bad_since_s.get_or_insert(t_s);
        if t_s - since < self.after_s {
            return RateVerdict::Unknown;
        }
        if (steps - commanded).abs() <= tol {
            RateVerdict::StallOrMissedSteps {
                gyro_rad_s: gyro,
                steps_rad_s: steps,
            }
        } else {
            RateVerdict::NotFollowing {
                gyro_rad_s: gyro,
                steps_rad_s: steps,
            }
        }
    }
}

/// Measured rates published by the writer thread (`f64` bits) for the controller.
#[derive(Default)]
pub struct Measured {
    /// `ω_rot` from the z gyros, rad/s.
    pub gyro_rad_s: AtomicU64,
    /// `ω_rot` from the step counters, rad/s.
    pub steps_rad_s: AtomicU64,
    /// Both platforms report homed.
    pub homed: AtomicBool,
    /// The MCU reports the motors enabled.
    pub enabled: AtomicBool,
}

impl Measured {
    fn gyro(&self) -> f64 {
        f64::from_bits(self.gyro_rad_s.load(Ordering::Relaxed))
    }
    fn steps(&self) -> f64 {
        f64::from_bits(self.steps_rad_s.load(Ordering::Relaxed))
    }
}

/// The controller thread.
pub struct Controller {
    /// MCU command link.
    pub link: Arc<McuLink>,
    /// Shared health.
    pub health: Arc<Health>,
    /// Measurements from the writer.
    pub measured: Arc<Measured>,
    /// Set to ramp down and finish.
    pub stop: Arc<AtomicBool>,
    /// Set by the controller once it has given the start-up its best (READY may go out).
    pub started: Arc<AtomicBool>,
    /// Whether a file is open; with `rotation.stop_with_recording` the platforms stand
    /// while it is not.
    pub recording: Arc<AtomicBool>,
    /// A guided calibration commanding the platform rate (it overrides the configured one).
    pub calibration: Arc<crate::calibration::CalibrationShared>,
}

/// The controller's cadence (ramp steps, heartbeats, monitoring); heartbeats go out every
/// `rotation.heartbeat_ms` rounded up to ticks.
const TICK: Duration = Duration::from_millis(20);

impl Controller {
    /// Run: home, ramp up, hold (heartbeats, monitoring, MCU loss handling) until `stop`,
    /// then ramp down and disable.
    pub fn run(self, cfg: &Config) {
        let rate = cfg.rate_rad_s();
        let ramp_s = cfg.rotation.ramp_s;
        let heartbeat = Duration::from_millis(cfg.rotation.heartbeat_ms);
        let silent_ns = (cfg.health.silent_after_s * 1e9) as u64;
        let mut monitor = RateMonitor::new(cfg.rotation.rate_tolerance, cfg.rotation.stall_after_s);
        let t0 = Instant::now();
        let mut last_hb = Instant::now() - heartbeat;
        let mcu_alive = |health: &Health| {
            let last = health
                .port(PortId::Mcu)
                .last_frame_mono_ns
                .load(Ordering::Relaxed);
            last != 0 && hostclock::monotonic_ns().saturating_sub(last) < silent_ns
        };

        // Homing.
        if cfg.rotation.home {
            tracing::info!("homing platforms");
            let deadline = Instant::now() + Duration::from_secs_f64(cfg.rotation.home_timeout_s);
            // Commands sent before the MCU's link is up would be lost: wait for its first
            // telemetry (within the same deadline) before enabling and homing.
            while !mcu_alive(&self.health)
                && Instant::now() < deadline
                && !self.stop.load(Ordering::Relaxed)
            {
                std::thread::sleep(TICK);
            }
            // Homing needs the drivers enabled.
            self.link.send(McuCommand::Enable(true));
            self.link.send(McuCommand::Home);
            while !self.measured.homed.load(Ordering::Relaxed) {
                if self.stop.load(Ordering::Relaxed) {
                    self.link.send(McuCommand::Enable(false));
                    self.health.set_commanded_rate(0.0);
                    self.started.store(true, Ordering::Relaxed);
                    return;
                }
                if Instant::now() > deadline {
                    self.health.set_fault(
                        "homing",
                        Some(format!(
                            "homing: MCU did not report both platforms homed within {} s",
                            cfg.rotation.home_timeout_s
                        )),
                    );
                    break;
                }
                if last_hb.elapsed() >= heartbeat {
                    self.link.send(McuCommand::Heartbeat);
                    last_hb = Instant::now();
                }
                std::thread::sleep(TICK);
            }
        }

        // Ramp up and hold, with re-start after the MCU comes back.
        let mut current = 0.0f64;
        let mut profile = RateProfile {
            from_rad_s: 0.0,
            to_rad_s: rate,
            ramp_s,
        };
        let mut ramp_start = Instant::now();
        let mut enabled = cfg.rotation.home;
        let mut mcu_lost = false;
        let ready_deadline = Instant::now() + Duration::from_secs_f64(ramp_s + 3.0);
        while !self.stop.load(Ordering::Relaxed) {
            let now = Instant::now();
            if !mcu_alive(&self.health) {
                if !mcu_lost {
                    mcu_lost = true;
                    // Stop heartbeats: the MCU stops the motors by itself; tell it too.
                    self.link.send(McuCommand::SetRates([0.0, 0.0]));
                    self.link.send(McuCommand::Enable(false));
                    enabled = false;
                    current = 0.0;
                    self.health.set_commanded_rate(0.0);
                    self.health.set_fault(
                        "mcu silent",
                        Some("mcu silent: heartbeats stopped, motors stopped".into()),
                    );
                }
                std::thread::sleep(TICK);
                continue;
            }
            if mcu_lost {
                mcu_lost = false;
                self.health.set_fault("mcu silent", None);
                profile = RateProfile {
                    from_rad_s: 0.0,
                    to_rad_s: rate,
                    ramp_s,
                };
                ramp_start = now;
                monitor.reset();
            }
            if !enabled {
                self.link.send(McuCommand::Enable(true));
                enabled = true;
                ramp_start = now;
            }
            // `rotation.stop_with_recording`: stand while no file is open, spin up again
            // when the next run starts (a ramp from wherever the rate is).
            // A guided calibration commands its own rates (zero while the IMUs are off the
            // platforms).
            let calibrating = self.calibration.commanded_rate();
            let want = if let Some(r) = calibrating {
                r
            } else if cfg.rotation.stop_with_recording && !self.recording.load(Ordering::Relaxed) {
                0.0
            } else {
                rate
            };
            if want != profile.to_rad_s {
                let here = profile.rate_at(now.duration_since(ramp_start).as_secs_f64());
                profile = RateProfile {
                    from_rad_s: here,
                    to_rad_s: want,
                    ramp_s: ramp_s * ((want - here).abs() / rate.abs().max(1e-9)).min(1.0),
                };
                ramp_start = now;
                monitor.reset();
                if calibrating.is_some() {
                    tracing::info!("platforms to {want:.3} rad/s (guided calibration)");
                } else {
                    tracing::info!(
                        "platforms {}",
                        if want == 0.0 {
                            "stopping with the recording (rotation.stop_with_recording)"
                        } else {
                            "back to the configured rate"
                        }
                    );
                }
            }
            if last_hb.elapsed() >= heartbeat {
                self.link.send(McuCommand::Heartbeat);
                last_hb = now;
            }
            let t = now.duration_since(ramp_start).as_secs_f64();
            let target = profile.rate_at(t);
            if target != current || last_hb == now {
                current = target;
                self.link.send(McuCommand::SetRates([current, -current]));
                self.health.set_commanded_rate(current);
            }
            if profile.done(t) && profile.to_rad_s == 0.0 {
                // standing by request: nothing to monitor, nothing to wait for
                self.health.set_fault("platforms", None);
                self.started.store(true, Ordering::Relaxed);
            } else if profile.done(t) {
                let verdict = monitor.check(
                    t0.elapsed().as_secs_f64(),
                    current,
                    self.measured.gyro(),
                    self.measured.steps(),
                );
                match verdict {
                    RateVerdict::Ok => {
                        self.health.set_fault("platforms", None);
                        if !self.started.load(Ordering::Relaxed) {
                            tracing::info!("platforms at rate {:.3} rad/s", current);
                            self.started.store(true, Ordering::Relaxed);
                        }
                    }
                    RateVerdict::Unknown => {}
                    RateVerdict::StallOrMissedSteps {
                        gyro_rad_s,
                        steps_rad_s,
                    } => self.health.set_fault(
                        "platforms",
                        Some(format!(
                            "platforms: stall or missed steps: gyros measure {gyro_rad_s:.3} rad/s, steps {steps_rad_s:.3} rad/s, commanded {current:.3} rad/s"
                        )),
                    ),
                    RateVerdict::NotFollowing {
                        gyro_rad_s,
                        steps_rad_s,
                    } => self.health.set_fault(
                        "platforms",
                        Some(format!(
                            "platforms: not following commands: gyros measure {gyro_rad_s:.3} rad/s, steps {steps_rad_s:.3} rad/s, commanded {current:.3} rad/s"
                        )),
                    ),
                }
                if !self.started.load(Ordering::Relaxed) && now > ready_deadline {
                    tracing::warn!("platforms not at rate after the ramp; recording anyway");
                    self.started.store(true, Ordering::Relaxed);
                }
            }
            std::thread::sleep(TICK);
        }

        // Ramp down, then disable.
        tracing::info!("ramping down");
        let down = RateProfile {
            from_rad_s: current,
            to_rad_s: 0.0,
            ramp_s: ramp_s * (current.abs() / rate.abs().max(1e-9)).min(1.0),
        };
        let start = Instant::now();
        let mut last_sent = Instant::now() - heartbeat;
        loop {
            let t = start.elapsed().as_secs_f64();
            let r = down.rate_at(t);
            if enabled {
                self.link.send(McuCommand::SetRates([r, -r]));
            }
            self.health.set_commanded_rate(r);
            if last_sent.elapsed() >= heartbeat {
                self.link.send(McuCommand::Heartbeat);
                last_sent = Instant::now();
            }
            if down.done(t) {
                break;
            }
            std::thread::sleep(TICK);
        }
        self.link.send(McuCommand::SetRates([0.0, 0.0]));
        self.link.send(McuCommand::Enable(false));
        tracing::info!("motors disabled");
        self.started.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_is_linear_and_holds() {
        let p = RateProfile {
            from_rad_s: 0.0,
            to_rad_s: 2.0,
            ramp_s: 4.0,
        };
        assert_eq!(p.rate_at(0.0), 0.0);
        assert!((p.rate_at(1.0) - 0.5).abs() < 1e-12);
        assert_eq!(p.rate_at(4.0), 2.0);
        assert_eq!(p.rate_at(100.0), 2.0);
        assert!(!p.done(3.9) && p.done(4.0));
        let step = RateProfile { ramp_s: 0.0, ..p };
        assert_eq!(step.rate_at(0.0), 2.0);
    }

    #[test]
    fn monitor_flags_persistent_deviation_only() {
        let mut m = RateMonitor::new(0.05, 1.0);
        assert_eq!(m.check(0.0, 3.0, 3.01, 3.0), RateVerdict::Ok);
        // A short dip is not flagged.
        assert_eq!(m.check(0.1, 3.0, 1.0, 3.0), RateVerdict::Unknown);
        assert_eq!(m.check(0.5, 3.0, 3.0, 3.0), RateVerdict::Ok);
        // A long one is: steps fine, gyros not → stall / missed steps.
        assert_eq!(m.check(1.0, 3.0, 1.0, 3.0), RateVerdict::Unknown);
        assert!(matches!(
            m.check(2.1, 3.0, 1.0, 3.0),
            RateVerdict::StallOrMissedSteps { .. }
        ));
        // Neither follows → the MCU ignores commands.
        let mut m = RateMonitor::new(0.05, 1.0);
        m.check(0.0, 3.0, 0.0, 0.0);
        assert!(matches!(
            m.check(1.5, 3.0, 0.0, 0.0),
            RateVerdict::NotFollowing { .. }
        ));
    }
}
