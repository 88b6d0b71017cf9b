//! Stages 6–8 for one method: a planar inertial navigator (`zupt`, `rims_single`,
//! `rims_pair`) with its gyro and level error model, updated at every stop, and the ZUPT
//! correction at the start of each stop.

use crate::dsp::smooth::OnePole;
use crate::nav::config::NavConfig;
use crate::nav::frontend::{FrontEpoch, NavInput};
use crate::nav::fusion::{origin_accel_from_point, pair_mean, TURN_RATE_SMOOTHING_S};
use crate::nav::mechanize::{Mechanizer, Pose};
use crate::nav::static_align::{stop_update, BiasTracker, ErrorLines, ErrorState, StopAcc};
use crate::nav::zupt::{SegmentAccumulator, ZuptCorrection};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kind {
    Zupt,
    Single,
    Pair,
}

pub(crate) struct InertialNav {
    pub(crate) kind: Kind,
    pub(crate) mech: Mechanizer,
    pub(crate) err: ErrorState,
    /// `err` as lines (refreshed with it).
    pub(crate) lines: ErrorLines,
    pub(crate) zaru: bool,
    pub(crate) in_stop: bool,
    pub(crate) stops_done: usize,
    pub(crate) acc: StopAcc,
    /// The smoothed turn rate of the previous epoch (valid when `has_prev_rate`).
    pub(crate) prev_rate: f64,
    pub(crate) has_prev_rate: bool,
    /// The smoothed turn rate of the previous epoch as this epoch's turning terms used it.
    pub(crate) turn_prev: f64,
    pub(crate) turn_smooth: OnePole,
    pub(crate) point_m: [f64; 2],
    /// `point_m` is off the trolley origin (turning terms to remove).
    pub(crate) off_origin: bool,
    pub(crate) settle_s: f64,
    pub(crate) settle_periods: f64,
    pub(crate) last_correction: Option<ZuptCorrection>,
}

/// A navigator's turn rate before its error model: the pair's `ω_motion`, or the single
/// IMU's `ω_z,1 − θ̇_1`, which before the first platform sample falls back on the measured
/// rotation rate (so there always is one).
#[inline]
pub(crate) fn method_rate(kind: Kind, f: &FrontEpoch) -> f64 {
    match kind {
        Kind::Single => f
            .omega_single_rad_s
            .unwrap_or(f.omega_z_rad_s[0] - f.omega_rot_rad_s),
        _ => f.omega_motion_rad_s,
    }
}

pub(crate) fn method_accel(kind: Kind, x: &NavInput) -> [f64; 2] {
    match kind {
        Kind::Zupt => pair_mean(x.front.accel_trolley_m_s2[0], x.front.accel_trolley_m_s2[1]),
        Kind::Pair => pair_mean(x.accel_filtered_m_s2[0], x.accel_filtered_m_s2[1]),
        Kind::Single => x.accel_filtered_m_s2[0],
    }
}

impl InertialNav {
    pub(crate) fn new(
        kind: Kind,
        p0: [f64; 2],
        psi0: f64,
        point_m: [f64; 2],
        cfg: &NavConfig,
    ) -> Self {
        let zaru = match kind {
            Kind::Single => cfg.zaru_single,
            _ => true,
        };
        Self {
            kind,
            mech: Mechanizer::new(p0, psi0),
            err: ErrorState::new(
                BiasTracker::new(cfg.gyro_bias, false),
                [
                    BiasTracker::new(cfg.level, false),
                    BiasTracker::new(cfg.level, false),
                ],
                kind != Kind::Single,
            ),
            lines: ErrorLines::zero(),
            zaru,
            in_stop: false,
            stops_done: 0,
            acc: StopAcc::new(),
            prev_rate: 0.0,
            has_prev_rate: false,
            turn_prev: 0.0,
            turn_smooth: OnePole::new(TURN_RATE_SMOOTHING_S),
            point_m,
            off_origin: point_m != [0.0, 0.0],
            settle_s: cfg.settle_s,
            settle_periods: cfg.settle_periods,
            last_correction: None,
        }
    }

    #[inline]
    pub(crate) fn gyro_error(&self, t_s: f64, omega_rot: f64) -> f64 {
        self.lines.gyro_error(t_s, omega_rot)
    }

    #[inline]
    pub(crate) fn level(&self, t_s: f64) -> [f64; 2] {
        self.lines.level(t_s)
    }

    /// At the start of a stop: the ZUPT correction, a fresh stop accumulator.
    #[inline(always)]
    pub(crate) fn enter_stop(&mut self, x: &NavInput, seg: &SegmentAccumulator) {
        // (read only at stationary epochs)
        self.last_correction = None;
        if !self.in_stop {
            let e = self.mech.state.v_m_s;
            let c = seg.position_correction(e);
            if self.stops_done > 0 || seg.duration_s() > 0.0 {
                self.mech.state.p_m[0] -= c[0];
                self.mech.state.p_m[1] -= c[1];
                self.last_correction = Some(ZuptCorrection {
                    t: x.front.t,
                    velocity_error_m_s: e,
                });
            }
            self.in_stop = true;
            self.acc = StopAcc::new();
        }
    }

    /// At the end of a stop: the stop's measurements update the error model.
    #[inline(always)]
    pub(crate) fn leave_stop(&mut self) {
        if self.in_stop {
            let first = self.stops_done == 0;
            stop_update(&mut self.err, &self.acc, first, self.zaru);
            self.lines = ErrorLines::of(&self.err);
            self.stops_done += 1;
            self.in_stop = false;
        }
    }

    /// The first half of [`InertialNav::step`] without a lead: the stop bookkeeping and the
    /// heading. The caller then makes sure the mechaniser's sine and cosine are the new
    /// heading's and finishes with [`InertialNav::motion`].
    #[inline(always)]
    fn turn(&mut self, kind: Kind, e: &NavEpoch<'_>) -> Turn {
        debug_assert_eq!(kind, self.kind);
        let NavEpoch {
            x,
            t_s,
            stationary,
            settled,
            seg,
            ..
        } = *e;
        let rate_raw = method_rate(kind, &x.front);
        let a_raw = method_accel(kind, x);
        let dt = x.front.dt_s;
        let wrot = x.front.omega_rot_smoothed_rad_s;
        if stationary {
            self.enter_stop(x, seg);
            self.acc.add(
                settled,
                x.front.omega_rot_smoothed_rad_s,
                t_s,
                rate_raw,
                a_raw,
            );
            let hold = self.zaru || self.stops_done == 0;
            let rate = rate_raw - self.gyro_error(t_s, wrot);
            self.mech.heading_step(rate, dt, hold);
            self.prev_rate = self.turn_smooth.update(0.0, dt);
            self.has_prev_rate = true;
            Turn {
                a_raw,
                rs: 0.0,
                prev: 0.0,
            }
        } else {
            self.leave_stop();
            let rate = rate_raw - self.gyro_error(t_s, wrot);
            self.mech.heading_step(rate, dt, false);
            // turning terms from a smoothed rate: a step-derived platform rate is
            // quantised (one step per sample is 0.2 rad/s at 100 Hz), and ψ̇² would
            // rectify that noise
            let rs = self.turn_smooth.update(rate, dt);
            Turn {
                a_raw,
                rs,
                prev: if self.has_prev_rate {
                    self.prev_rate
                } else {
                    rs
                },
            }
        }
    }

    /// The second half of [`InertialNav::step`]: velocity and position. When moving, the
    /// mechaniser's cached sine and cosine must be the current heading's (at a stop they
    /// are not needed: [`Mechanizer::hold_still_zero`]).
    #[inline(always)]
    fn motion(&mut self, e: &NavEpoch<'_>, turn: Turn) -> Pose {
        let NavEpoch {
            x,
            t_s,
            inv_dt,
            stationary,
            ..
        } = *e;
        if stationary {
            self.mech.hold_still_zero();
        } else {
            let (s, c) = self.mech.cached_sin_cos();
            let dt = x.front.dt_s;
            let Turn { a_raw, rs, prev } = turn;
            let lv = self.level(t_s);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            if self.off_origin {
                let wd = if dt > 0.0 { (rs - prev) * inv_dt } else { 0.0 };
                a = origin_accel_from_point(a, self.point_m, rs, wd);
            }
            self.turn_prev = prev;
            self.prev_rate = rs;
            self.has_prev_rate = true;
            self.mech.accel_step_with(a, dt, s, c);
        }
        self.pose()
    }

    /// One epoch of a navigator (`zupt`) that integrates the same corrected turn rate as
    /// `lead` (the pair's navigator, already stepped at this epoch) — the same `ω_motion`,
    /// and a gyro error model fed the same stop data — so that the heading, its sine and
    /// cosine `(s, c)` and the turning terms are taken from it instead of being computed
    /// again (bit for bit the same values). This navigator's own turn-rate state is never
    /// used.
    #[inline(always)]
    fn follow(
        &mut self,
        kind: Kind,
        e: &NavEpoch<'_>,
        l: &InertialNav,
        (s, c): (f64, f64),
    ) -> Pose {
        debug_assert_eq!(kind, self.kind);
        let NavEpoch {
            x,
            t_s,
            inv_dt,
            stationary,
            settled,
            seg,
        } = *e;
        let a_raw = method_accel(kind, x);
        let dt = x.front.dt_s;
        if stationary {
            self.enter_stop(x, seg);
            // the turn rate's stop statistics are the lead's
            self.acc.add_level_settled(settled, t_s, a_raw);
            self.mech.state.heading_rad = l.mech.state.heading_rad;
            self.mech.hold_still_zero();
        } else {
            self.leave_stop();
            let lv = self.level(t_s);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            self.mech.state.heading_rad = l.mech.state.heading_rad;
            if self.off_origin {
                let rs = if l.has_prev_rate { l.prev_rate } else { 0.0 };
                let prev = l.turn_prev;
                let wd = if dt > 0.0 { (rs - prev) * inv_dt } else { 0.0 };
                a = origin_accel_from_point(a, self.point_m, rs, wd);
            }
            self.mech.accel_step_with(a, dt, s, c);
        }
        self.pose()
    }

    #[inline]
    pub(crate) fn pose(&self) -> Pose {
        Pose::from(&self.mech.state)
    }
}

/// One epoch as every navigator reads it: the input, its time since the first epoch, the
/// stop detector's verdict and what it implies for static alignment, and the motion segment
/// since the last stop (common to the navigators).
#[derive(Clone, Copy)]
pub(crate) struct NavEpoch<'a> {
    /// The epoch's input.
    pub(crate) x: &'a NavInput,
    /// Seconds since the first epoch.
    pub(crate) t_s: f64,
    /// `1/dt` of the epoch (0 when `dt` is 0).
    pub(crate) inv_dt: f64,
    /// The trolley is standing.
    pub(crate) stationary: bool,
    /// Standing with the platform rate settled ([`crate::nav::frontend::settled`]): the
    /// sample counts for static alignment.
    pub(crate) settled: bool,
    /// The motion segment since the last stop, read only at stationary epochs (the caller
    /// advances it at the others).
    pub(crate) seg: &'a SegmentAccumulator,
}

/// The poses of the three inertial navigators at one epoch and the pair's heading sine and
/// cosine (what the encoder method rotates by).
pub(crate) struct NavsEpoch {
    /// `zupt`, `rims_single`, `rims_pair` ([`crate::nav::Method::ALL`] order); `None`
    /// where a navigator was not run.
    pub(crate) poses: [Option<Pose>; 3],
    /// `(sin, cos)` of the pair's heading after the epoch.
    pub(crate) pair_sin_cos: (f64, f64),
}

/// One epoch of the three inertial navigators `[zupt, single, pair]`, or of the pair alone
/// (`pair_only`: the offline stop-flag pass). This is the one entry point per epoch; inside,
/// the pair runs first: its heading, then the single IMU's, the sines and cosines of both
/// at once, the pair's velocity and position, `zupt` taking the pair's heading and turning
/// terms (it integrates the same turn rate), and the single IMU's velocity and position.
#[inline(always)]
pub(crate) fn navigators_epoch(
    navs: &mut [InertialNav; 3],
    e: &NavEpoch<'_>,
    pair_only: bool,
) -> NavsEpoch {
    let [zupt, single, pair] = navs;
    if pair_only {
        let turn = pair.turn(Kind::Pair, e);
        // brings the cached sine and cosine up to the heading
        pair.mech.heading_sin_cos();
        let p = pair.motion(e, turn);
        return NavsEpoch {
            poses: [None, None, Some(p)],
            pair_sin_cos: pair.mech.cached_sin_cos(),
        };
    }
    // both headings first, then their sines and cosines together
    let turn_pair = pair.turn(Kind::Pair, e);
    let turn_single = single.turn(Kind::Single, e);
    if e.stationary {
        // no rotation at a stop (`hold_still_zero`) but the encoder's heading unit (the
        // pair holds its heading at stops: the cache is current)
        pair.mech.heading_sin_cos();
    } else {
        Mechanizer::update_sin_cos2(&mut pair.mech, &mut single.mech);
    }
    let sc = pair.mech.cached_sin_cos();
    let p2 = pair.motion(e, turn_pair);
    let p0 = zupt.follow(Kind::Zupt, e, pair, sc);
    let p1 = single.motion(e, turn_single);
    NavsEpoch {
        poses: [Some(p0), Some(p1), Some(p2)],
        pair_sin_cos: sc,
    }
}

/// What [`InertialNav::turn`] leaves for [`InertialNav::motion`]: the method's
/// acceleration, the smoothed turn rate and the previous epoch's (moving epochs only).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Turn {
    a_raw: [f64; 2],
    rs: f64,
    prev: f64,
}
