//! The causal navigators behind the stop detector's delay line (`NavBank`): each epoch's
//! [`NavInput`] waits until the detector's verdict for it is known, then every method
//! completes its [`LiveEstimate`] in place.

use crate::dsp::ring::Ring;
use crate::dsp::Recip;
use crate::frames::rotate_xy;
use crate::nav::config::NavConfig;
use crate::nav::encoder::{LiveEncoder, LiveEncoderEpoch};
use crate::nav::frontend::{settle_time_s, settled, NavInput};
use crate::nav::fusion::pair_mean;
use crate::nav::inertial::{navigators_epoch, InertialNav, Kind, NavEpoch};
use crate::nav::kalman::{FusedFilter, KalmanConfig};
use crate::nav::mechanize::Pose;
use crate::nav::platform::AngleSource;
use crate::nav::static_align::AlignmentProgress;
use crate::nav::zupt::{QuietDetector, SegmentAccumulator, StopConfig, ZuptCorrection};
use crate::setup::Setup;
use crate::time::TimestampNs;
use nalgebra::Vector2;

/// What the live pipeline emits per epoch (latency: the stop detector's look-ahead).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveEstimate {
    /// Epoch time.
    pub t: TimestampNs,
    /// Whether the trolley is detected standing.
    pub stationary: bool,
    /// Pose per method ([`Method::ALL`](crate::nav::Method::ALL) order); `None` when the method cannot run.
    pub poses: [Option<Pose>; 5],
    /// The stages' inputs at this epoch.
    pub input: NavInput,
}

/// What [`NavBank`] does with its estimates: the ZUPT corrections of an epoch (rare: at
/// the start of a stop), then the completed estimate, which the sink either takes at once or
/// leaves in the bank's delay line for [`NavBank::take_ref`].
pub(crate) trait EstimateSink {
    /// A ZUPT correction method `index` (0 `zupt`, 1 `rims_single`, 2 `rims_pair`)
    /// applied at this epoch.
    fn correction(&mut self, index: usize, c: ZuptCorrection);
    /// The estimate is complete: whether the bank keeps it for taking later.
    fn done(&mut self, est: &LiveEstimate) -> bool;
}

/// A sink that hands each estimate to a closure (and drops the corrections).
struct ClosureSink<F> {
    f: F,
}

impl<F: FnMut(&LiveEstimate)> EstimateSink for ClosureSink<F> {
    #[inline]
    fn correction(&mut self, _: usize, _: ZuptCorrection) {}
    #[inline]
    fn done(&mut self, est: &LiveEstimate) -> bool {
        (self.f)(est);
        false
    }
}

/// The live pipeline's sink: estimates stay in the bank until polled; corrections go to
/// the log, if one is kept.
pub(crate) struct PendingSink<'a> {
    pub(crate) log: &'a mut Option<[Vec<ZuptCorrection>; 3]>,
}

impl EstimateSink for PendingSink<'_> {
    #[inline]
    fn correction(&mut self, index: usize, c: ZuptCorrection) {
        if let Some(l) = self.log {
            l[index].push(c);
        }
    }
    #[inline]
    fn done(&mut self, _: &LiveEstimate) -> bool {
        true
    }
}

impl LiveEstimate {
    /// A placeholder (storage fill).
    pub(crate) fn blank() -> Self {
        Self {
            t: TimestampNs(0),
            stationary: false,
            poses: [None; 5],
            input: NavInput::blank(),
        }
    }
}

/// The causal navigators behind the stop detector's delay line.
///
/// The delay line holds estimate slots: each epoch's input is written into the `input` of a
/// new slot, and the slot is completed in place once the detector's verdict for it is
/// known. A sink that keeps estimates (the live pipeline's queue) leaves the completed ones
/// at the front of the line until they are taken ([`NavBank::take_ref`]), so an estimate is
/// never copied between the input, the navigators and the caller.
/// What a [`NavBank`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum BankMode {
    /// Every method, the fused filter as [`NavConfig::live_fused`] says (the live pipeline).
    Live,
    /// Only the pair's navigator, no fused filter: the stop flags of the offline pass.
    StopFlags,
}

/// The fused filter's setup, resolved from the rig and the configuration.
#[derive(Clone, Copy, Debug)]
pub(crate) struct FusedSetup {
    /// Its tuning.
    pub(crate) kalman: KalmanConfig,
    /// Start position, m, and heading, rad.
    pub(crate) p0: [f64; 2],
    pub(crate) psi0: f64,
    /// Accelerometer noise density of the pair mean, m/s²/√Hz (the configured one, or the
    /// IMUs' datasheet values combined).
    pub(crate) accel_noise_m_s2_sqrt_hz: f64,
    /// Gyro noise density, rad/s/√Hz (likewise).
    pub(crate) gyro_noise_rad_s_sqrt_hz: f64,
    /// The point whose acceleration the filter gets (the baseline's midpoint), m.
    pub(crate) point_m: [f64; 2],
    /// Neither the configuration nor the setup gives the accelerometers' noise density:
    /// the filter measures it over the initial static period.
    pub(crate) accel_noise_from_static: bool,
    /// Likewise for the gyros.
    pub(crate) gyro_noise_from_static: bool,
}

impl FusedSetup {
    /// The filter for samples `dt_s` apart, keeping `history_blocks` smoother records.
    pub(crate) fn filter(&self, dt_s: f64, history_blocks: usize) -> FusedFilter {
        FusedFilter::new(
            self.kalman,
            self.p0,
            self.psi0,
            dt_s,
            self.accel_noise_m_s2_sqrt_hz,
            self.gyro_noise_rad_s_sqrt_hz,
            history_blocks,
        )
        .with_point(self.point_m)
        .with_noise_from_static(self.accel_noise_from_static, self.gyro_noise_from_static)
    }
}

pub(crate) struct NavBank {
    delay: Ring<LiveEstimate>,
    /// Completed estimates at the front of `delay`, not taken yet.
    ready: usize,
    /// Room for completed estimates left untaken (older ones are dropped beyond that).
    keep_capacity: usize,
    /// Where an input goes before [`NavBank::init`] (dropped).
    scratch: NavInput,
    flag_seen: bool,
    core: NavCore,
}

/// Everything of [`NavBank`] but its delay line: what completing an estimate changes.
pub(crate) struct NavCore {
    detector: Option<QuietDetector>,
    navs: [InertialNav; 3],
    encoder: LiveEncoder,
    fused: Option<FusedFilter>,
    fused_setup: FusedSetup,
    t0: Option<TimestampNs>,
    cfg_stop: StopConfig,
    /// The density of the pair mean's acceleration noise (configured or from the setup),
    /// which the stop detector's thresholds must clear ([`QuietDetector::with_accel_noise`]).
    detector_accel_noise: Option<f64>,
    /// IMU2 is present (without it only `rims_single` runs).
    has_pair: bool,
    /// Run the fused filter.
    live_fused: bool,
    /// Step only the pair's navigator ([`BankMode::StopFlags`]).
    flags_only: bool,
    inv_dt: Recip,
    /// The epoch interval [`NavBank::init`] was given, s.
    dt_s: f64,
    /// The motion segment since the last stop: the same for every navigator (they all
    /// enter and leave stops at the same epochs), read by them at stationary epochs,
    /// advanced in [`NavCore::emit`] at the others.
    seg: SegmentAccumulator,
}

impl NavBank {
    /// The navigators of `setup` starting at `p0` (m) with heading `psi0` (rad);
    /// `has_pair`: IMU2 is present. Ready for samples after [`NavBank::init`].
    pub(crate) fn new(
        setup: &Setup,
        cfg: &NavConfig,
        p0: [f64; 2],
        psi0: f64,
        has_pair: bool,
        mode: BankMode,
    ) -> Self {
        let p1 = setup.platform_position_m(0);
        let p2 = setup.platform_position_m(1);
        let mid = [0.5 * (p1.x + p2.x), 0.5 * (p1.y + p2.y)];
        // the pair mean's density: the configured one, else the setup's (both IMUs), else
        // measured by the filter over the initial static period (`None` here)
        let pair = |n: [Option<f64>; 2]| match n {
            [Some(a), Some(b)] => Some(0.5 * (a * a + b * b).sqrt()),
            _ => None,
        };
        let accel_noise = cfg.kalman.accel_noise_m_s2_sqrt_hz.or_else(|| {
            pair([
                setup.imu1.accel_noise_density_m_s2_sqrt_hz,
                setup.imu2.accel_noise_density_m_s2_sqrt_hz,
            ])
        });
        let gyro_noise = cfg.kalman.gyro_noise_rad_s_sqrt_hz.or_else(|| {
            pair([
                setup.imu1.gyro_noise_density_rad_s_sqrt_hz,
                setup.imu2.gyro_noise_density_rad_s_sqrt_hz,
            ])
        });
        let core = NavCore {
            detector: None,
            navs: [
                InertialNav::new(Kind::Zupt, p0, psi0, mid, cfg),
                InertialNav::new(Kind::Single, p0, psi0, [p1.x, p1.y], cfg),
                InertialNav::new(Kind::Pair, p0, psi0, mid, cfg),
            ],
            encoder: LiveEncoder::new(p0),
            fused: None,
            fused_setup: FusedSetup {
                kalman: cfg.kalman,
                p0,
                psi0,
                accel_noise_m_s2_sqrt_hz: accel_noise.unwrap_or(1e-3),
                gyro_noise_rad_s_sqrt_hz: gyro_noise.unwrap_or(1e-4),
                point_m: mid,
                accel_noise_from_static: accel_noise.is_none(),
                gyro_noise_from_static: gyro_noise.is_none(),
            },
            t0: None,
            cfg_stop: cfg.stop,
            detector_accel_noise: accel_noise,
            has_pair,
            live_fused: cfg.live_fused && mode == BankMode::Live,
            flags_only: mode == BankMode::StopFlags,
            inv_dt: Recip::new(),
            dt_s: 0.0,
            seg: SegmentAccumulator::default(),
        };
        Self {
            delay: Ring::new(2, LiveEstimate::blank()),
            ready: 0,
            keep_capacity: 0,
            scratch: NavInput::blank(),
            flag_seen: false,
            core,
        }
    }

    /// Ready the bank for samples `dt_s` apart, keeping up to `keep` completed estimates
    /// for a sink that keeps them.
    pub(crate) fn init(&mut self, dt_s: f64, keep: usize) {
        let c = &mut self.core;
        let d = QuietDetector::new(c.cfg_stop, dt_s).with_accel_noise(c.detector_accel_noise, dt_s);
        self.delay = Ring::new(2 * d.lag() + 4 + keep, LiveEstimate::blank());
        self.keep_capacity = keep;
        c.dt_s = dt_s;
        c.detector = Some(d);
        if c.live_fused {
            c.fused = Some(c.fused_setup.filter(dt_s, 0));
        }
    }

    /// The static-alignment progress of the pair's navigator (IMU1's without IMU2), as of
    /// the newest navigated epoch, with the platform rate of the newest epoch pushed
    /// ([`AlignmentProgress`]); `None` before [`NavBank::init`].
    pub(crate) fn alignment(
        &self,
        settle_s: f64,
        settle_periods: f64,
    ) -> Option<AlignmentProgress> {
        let c = &self.core;
        c.detector.as_ref()?;
        let nav = &c.navs[if c.has_pair { 2 } else { 1 }];
        let (steady_s, omega) = self.delay.last_ref().map_or((0.0, f64::NAN), |e| {
            let f = &e.input.front;
            (f.rate_steady_s, f.omega_rot_smoothed_rad_s)
        });
        let aligned = nav.err.gyro.is_initialised();
        let stationary = nav.in_stop;
        let counted = if stationary { nav.acc.n } else { 0.0 };
        Some(AlignmentProgress {
            stationary,
            static_s: counted * c.dt_s,
            rate_steady_s: steady_s,
            required_s: settle_time_s(omega, settle_s, settle_periods),
            aligned,
            ok_to_move: aligned || counted >= 1.0,
        })
    }

    /// The fused filter's setup (the offline pass runs the filter itself, with its smoother).
    pub(crate) fn fused_setup(&self) -> &FusedSetup {
        &self.core.fused_setup
    }

    /// The oldest completed estimate not taken yet, if any (valid until the next push).
    #[inline]
    pub(crate) fn take_ref(&mut self) -> Option<&LiveEstimate> {
        if self.ready == 0 {
            return None;
        }
        self.ready -= 1;
        self.delay.pop_ref()
    }

    /// Push one input; emits zero or more delayed outputs through `out`.
    pub(crate) fn push(&mut self, x: NavInput, out: &mut impl FnMut(&LiveEstimate)) {
        self.push_with(|slot| *slot = x, &mut ClosureSink { f: out });
    }

    /// [`NavBank::push`] with the input written by `write` straight into its slot of the
    /// delay line, and the estimates completed there and handed to `sink`.
    #[inline]
    pub(crate) fn push_with(
        &mut self,
        write: impl FnOnce(&mut NavInput),
        sink: &mut impl EstimateSink,
    ) {
        write(self.input_slot());
        self.commit(sink);
    }

    /// The slot for the next input, to be written and then [`NavBank::commit`]ted (before
    /// [`NavBank::init`], a scratch slot that `commit` ignores).
    #[inline(always)]
    pub(crate) fn input_slot(&mut self) -> &mut NavInput {
        if self.core.detector.is_none() {
            return &mut self.scratch;
        }
        // never full: it holds at most the detector's first window (`2·lag + 1` pending)
        // plus `keep_capacity` completed ones, which `emit_oldest` keeps to that
        debug_assert!(!self.delay.is_full());
        &mut self.delay.push_slot().input
    }

    /// Run the stop detector on the input just written into [`NavBank::input_slot`], and
    /// complete the estimates its verdict releases.
    #[inline(always)]
    pub(crate) fn commit(&mut self, sink: &mut impl EstimateSink) {
        let c = &mut self.core;
        let Some(det) = &mut c.detector else {
            return;
        };
        let Some(newest) = self.delay.last_ref() else {
            return;
        };
        let x = &newest.input;
        let pair = &c.navs[2];
        let t_s = c.t0.map_or(0.0, |t0| x.front.t.seconds_since(t0));
        let a = pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]);
        // the level is known after the first stop; before, the detector tests the window's
        // spread instead of its mean
        let level = (pair.stops_done > 0).then(|| pair.level(t_s));
        let check_accel = settled(x, pair.settle_s, pair.settle_periods);
        let flag = det.push(
            a,
            x.front.omega_motion_rad_s,
            x.front.encoder_count,
            level,
            check_accel,
            pair.gyro_error(t_s, x.front.omega_rot_smoothed_rad_s),
        );
        if let Some(f) = flag {
            // one estimate per verdict; at the first verdict, also the backlog beyond the
            // detector's look-ahead (the epochs before the window was first full)
            let first = !self.flag_seen;
            self.flag_seen = true;
            let lag = det.lag();
            loop {
                self.emit_oldest(f, sink);
                if !first || self.delay.len() - self.ready <= lag {
                    break;
                }
            }
        }
    }

    pub(crate) fn flush(&mut self, out: &mut impl FnMut(&LiveEstimate)) {
        self.flush_with(&mut ClosureSink { f: out });
    }

    /// [`NavBank::flush`] into `sink`.
    pub(crate) fn flush_with(&mut self, sink: &mut impl EstimateSink) {
        let last = self.core.navs[2].in_stop;
        while self.delay.len() > self.ready {
            self.emit_oldest(last, sink);
        }
    }

    /// Complete the oldest pending estimate of the delay line (if any) in place.
    #[inline(always)]
    fn emit_oldest(&mut self, quiet: bool, sink: &mut impl EstimateSink) {
        let Some(est) = self.delay.get_mut(self.ready) else {
            return;
        };
        self.core.emit(est, quiet, sink);
        if sink.done(est) {
            self.ready += 1;
            if self.ready > self.keep_capacity {
                // nobody takes them: the oldest goes
                self.ready -= 1;
                self.delay.discard();
            }
        } else {
            // handed over: the slot is free (it is the front one: nothing is kept)
            self.delay.discard();
        }
    }
}

impl NavCore {
    /// Complete estimate `est` of its input in place; its ZUPT corrections go to `sink`.
    #[inline(always)]
    pub(crate) fn emit(
        &mut self,
        est: &mut LiveEstimate,
        quiet: bool,
        sink: &mut impl EstimateSink,
    ) {
        // disjoint borrows: the input is read while the rest is written
        let LiveEstimate {
            t: est_t,
            stationary: est_stationary,
            poses,
            input: x,
        } = est;
        let x = &*x;
        let t0 = *self.t0.get_or_insert(x.front.t);
        let t_s = x.front.t.seconds_since(t0);
        let before_first_stop = self.navs[2].stops_done == 0;
        // the mechanised speed decides only when nothing else does (the encoder decides only
        // while it is fresh over the stop detector's windows: a held count is no evidence)
        let encoder_decides = self
            .detector
            .as_ref()
            .is_some_and(QuietDetector::encoder_decides);
        let stationary = quiet
            && (self.navs[2].in_stop || before_first_stop || encoder_decides || {
                let pair = &mut self.navs[2];
                let v = pair.mech.state.v_m_s;
                let a = pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]);
                let lv = pair.level(t_s);
                let an = pair.mech.to_nav([a[0] - lv[0], a[1] - lv[1]]);
                let v1 = [v[0] + an[0] * x.front.dt_s, v[1] + an[1] * x.front.dt_s];
                (v1[0] * v1[0] + v1[1] * v1[1]).sqrt() < self.cfg_stop.speed_threshold_m_s
            });
        let inv_dt = self.inv_dt.of(x.front.dt_s);
        let flags_only = self.flags_only;
        let settled = stationary && settled(x, self.navs[2].settle_s, self.navs[2].settle_periods);
        let leaving_stop = !stationary && self.navs[2].in_stop;
        let navs = navigators_epoch(
            &mut self.navs,
            &NavEpoch {
                x,
                t_s,
                inv_dt,
                stationary,
                settled,
                seg: &self.seg,
            },
            flags_only,
        );
        [poses[0], poses[1], poses[2]] = navs.poses;
        let (s_pair, c_pair) = navs.pair_sin_cos;
        if leaving_stop {
            self.seg.start();
        }
        if !stationary {
            self.seg.step(x.front.dt_s);
        }
        if !self.has_pair {
            poses[0] = None;
            poses[2] = None;
        }
        if x.front.angle_source != AngleSource::Steps {
            poses[1] = None;
        }
        // encoder: distance increments along the pair's heading, gaps in /encoder bridged
        // with the pair's along-track speed (nav::encoder)
        if let Some(e) = x.front.encoder_m {
            let pair = &mut self.navs[2];
            let p = self.encoder.step(&LiveEncoderEpoch {
                encoder_m: e,
                fresh: x.front.encoder_count.is_some(),
                dt_s: x.front.dt_s,
                inv_dt,
                heading_rad: pair.mech.state.heading_rad,
                heading_unit: {
                    // `pair.mech.to_nav([1.0, 0.0])`
                    let u = rotate_xy(Vector2::new(1.0, 0.0), c_pair, s_pair);
                    [u.x, u.y]
                },
                velocity_m_s: pair.mech.state.v_m_s,
                stationary,
            });
            poses[3] = self.has_pair.then_some(p);
        } else {
            poses[3] = None;
        }
        poses[4] = None;
        if let (Some(f), true) = (&mut self.fused, self.has_pair) {
            f.step(&x.fused_input_with(
                stationary,
                self.navs[2].settle_s,
                self.navs[2].settle_periods,
            ));
            let s = &f.state;
            poses[4] = Some(Pose::new(s.p_m, s.v_m_s, s.heading_rad));
        }
        *est_t = x.front.t;
        *est_stationary = stationary;
        // a correction happens only where a stop starts
        if stationary {
            for (i, n) in self.navs.iter().enumerate() {
                if let Some(c) = n.last_correction {
                    sink.correction(i, c);
                }
            }
        }
    }
}
