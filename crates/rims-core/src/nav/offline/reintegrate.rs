//! The offline stages proper: zero-phase rotation filtering along the measured rate track,
//! bias and level tracks smoothed over all stops, the exact ZUPT re-integration of every
//! segment, and the fused filter with its RTS smoother; results streamed into the sink.

use crate::dsp::smooth::OnePole;
use crate::filter::zero_phase;
use crate::nav::config::{Method, NavError};
use crate::nav::encoder::GapDistributor;
use crate::nav::frontend::settled;
use crate::nav::fusion::{origin_accel_from_point, TURN_RATE_SMOOTHING_S};
use crate::nav::inertial::{method_accel, method_rate, Kind};
use crate::nav::kalman::FusedState;
use crate::nav::kalman::{for_each_epoch_correction, rts_smooth};
use crate::nav::live::bank::{BankMode, FusedSetup, NavBank};
use crate::nav::live::initial_pose;
use crate::nav::mechanize::{heading_trapezoid, trolley_to_nav, velocity_position_trapezoid, Pose};
use crate::nav::metrics::{MarkAcc, Plan, TravelAcc};
use crate::nav::static_align::{stop_update, ErrorState, StopAcc};
use crate::nav::static_align::{BiasTrack, BiasTracker};
use crate::nav::zupt::linear_velocity_correction;
use crate::nav::zupt::ZuptCorrection;
use crate::setup::ControlPoint;

use super::store::{
    encoder_step, initial_static_notes, motion_start, stop_intervals, Ctx, Emit, FrontStore,
    PairOut, Store, Streamed, Tracker,
};
use super::{EpochSignals, OutputSink, Pipeline, RunInfo};

impl Pipeline {
    /// Offline stages: zero-phase filter, smoothed error tracks, exact ZUPT re-integration,
    /// Kalman filter + RTS smoother; results streamed into `sink`.
    pub(super) fn stream_offline<S: OutputSink>(
        &self,
        fronts: FrontStore,
        cps: &[ControlPoint],
        sink: &mut S,
    ) -> Result<Streamed, NavError> {
        let n = fronts.len();
        let cfg = &self.cfg;
        let fs = cfg.imu_rate_hz.unwrap_or_else(|| {
            let span = fronts.t[n - 1].seconds_since(fronts.t[0]);
            (n - 1) as f64 / span.max(1e-9)
        });
        let mut frames = fronts.accel.clone();
        // zero-lag rate track for the zero-phase filter: the raw rate smoothed forward and
        // backward with the live smoother's time constant
        let mut track = fronts.omega_rot.clone();
        let mut sm = OnePole::new(cfg.omega_rot_smoothing_s);
        for (k, w) in track.iter_mut().enumerate() {
            *w = sm.update(*w, fronts.dt[k]);
        }
        let mut sm = OnePole::new(cfg.omega_rot_smoothing_s);
        for k in (0..n).rev() {
            let dt = fronts.dt[(k + 1).min(n - 1)];
            track[k] = sm.update(track[k], dt);
        }
        // the filter tuning along the track, in place (what `zero_phase_accels` computes
        // into a second vector)
        for w in track.iter_mut() {
            *w = cfg.filter.f_rot_for(*w);
        }
        zero_phase(&cfg.filter.spec(), fs, &track, 4, &mut frames)?;
        drop(track);
        let t0 = fronts.t[0];
        let mut store = Store {
            fronts: &fronts,
            frames: &frames,
            flags: &[],
            cfg,
            t0,
        };
        // Causal pass over the zero-phase inputs: stop flags.
        let (p0, psi0) = initial_pose(&self.setup, self.marks.first().map(|m| m.1));
        // this pass only needs the stop flags: the fused filter runs below, with its smoother
        let mut bank = NavBank::new(
            &self.setup,
            cfg,
            p0,
            psi0,
            self.saw_imu2,
            BankMode::StopFlags,
        );
        bank.init(1.0 / fs, 0);
        let mut flags = Vec::with_capacity(n);
        for k in 0..n {
            bank.push(store.input(k), &mut |e| flags.push(e.stationary));
        }
        bank.flush(&mut |e| flags.push(e.stationary));
        let fused_setup = *bank.fused_setup();
        drop(bank);
        debug_assert_eq!(flags.len(), n);
        store.flags = &flags;
        let t = &fronts.t;
        let stops = stop_intervals(t, &flags);
        let motion_start = motion_start(t, &stops);
        let notes = initial_static_notes(&store, &stops, cfg);
        let plan = Plan::new(t, &self.marks, cps);
        let ctx = Ctx {
            plan: &plan,
            t,
            flags: &flags,
            motion_start,
        };
        sink.begin(&RunInfo {
            t,
            stops: &stops,
            causal: false,
        });
        let use_enc = fronts.has_encoder();
        let mut zupt = Tracker::new(sink.track(Method::Zupt), &ctx, false);
        let mut single = Tracker::new(sink.track(Method::RimsSingle), &ctx, false);
        let mut pair = Tracker::new(sink.track(Method::RimsPair), &ctx, !use_enc);
        let mut encoder = Tracker::new(sink.track(Method::Encoder), &ctx, false);
        let mut fused = Tracker::new(sink.track(Method::Fused), &ctx, false);
        let p1 = self.setup.platform_position_m(0);
        let p2 = self.setup.platform_position_m(1);
        let mid = [0.5 * (p1.x + p2.x), 0.5 * (p1.y + p2.y)];
        let (saw_imu2, saw_platforms, saw_encoder) =
            (self.saw_imu2, self.saw_platforms, self.saw_encoder);
        let store = &store;
        let mut zupts: [Vec<ZuptCorrection>; 5] = Default::default();
        let pair_zupts = std::thread::scope(|scope| {
            // the pair (with the encoder, which follows its heading) and the fused filter
            let other = scope.spawn(|| {
                let mut z = Vec::new();
                if saw_imu2 {
                    let mut out = PairOut {
                        pair: &mut pair,
                        encoder: saw_encoder.then(|| (&mut encoder, GapDistributor::new(p0))),
                        fronts: store.fronts,
                    };
                    z = reintegrate(Kind::Pair, store, p0, psi0, mid, &mut out);
                    // a gap in /encoder at the end of the run
                    if let Some((tr, dr)) = &mut out.encoder {
                        dr.finish(&mut |j, e| Emit::pose(*tr, j, e));
                    }
                    fused_track(store, &fused_setup, fs, &mut fused);
                }
                z
            });
            // this thread: the stage signals, zupt and rims_single
            for k in 0..n {
                sink.epoch(&EpochSignals::of(&store.input(k), store.flags[k]));
            }
            if saw_imu2 {
                zupts[Method::Zupt.index()] =
                    reintegrate(Kind::Zupt, store, p0, psi0, mid, &mut zupt);
            }
            if saw_platforms {
                zupts[Method::RimsSingle.index()] =
                    reintegrate(Kind::Single, store, p0, psi0, [p1.x, p1.y], &mut single);
            }
            match other.join() {
                Ok(z) => z,
                Err(panic) => std::panic::resume_unwind(panic),
            }
        });
        zupts[Method::RimsPair.index()] = pair_zupts;
        let travelled = if use_enc {
            let mut tv = TravelAcc::new(&plan);
            for k in 0..n {
                let d = if k > 0 {
                    encoder_step(fronts.encoder_m(k), fronts.encoder_m(k - 1))
                } else {
                    0.0
                };
                tv.step(&plan, k, d);
            }
            tv.at
        } else {
            match &pair.travel {
                Some(tv) if pair.count == n => tv.at.clone(),
                _ => vec![0.0; plan.used.len()],
            }
        };
        let counts = [
            zupt.count,
            single.count,
            pair.count,
            encoder.count,
            fused.count,
        ];
        let mut accs = Vec::with_capacity(5);
        for (m, tr) in Method::ALL
            .into_iter()
            .zip([zupt, single, pair, encoder, fused])
        {
            accs.push(tr.acc);
            sink.end_track(m, tr.sink);
        }
        let accs: [MarkAcc; 5] = match accs.try_into() {
            Ok(a) => a,
            Err(_) => unreachable!("five methods"),
        };
        Ok(Streamed {
            n,
            counts,
            accs,
            zupts,
            travelled,
            plan,
            stops,
            notes,
        })
    }
}

/// `fused`: the forward filter with its block history, the RTS smoother over the blocks,
/// then the forward filter once more, each epoch's state plus its smoothed correction going
/// straight to `out` (the forward states are recomputed instead of stored).
pub(super) fn fused_track(st: &Store<'_>, fc: &FusedSetup, fs: f64, out: &mut impl Emit) {
    let n = st.fronts.len();
    let cfg = st.cfg;
    let input = |j: usize| st.input(j).fused_input(st.flags[j], cfg);
    let new = |blocks: usize| fc.filter(1.0 / fs, blocks);
    let blocks = n / ((fc.kalman.block_s * fs).round() as usize).max(1) + 2;
    let mut f = new(blocks);
    for j in 0..n {
        f.step(&input(j));
    }
    let sm = rts_smooth(f.history());
    let mut g = new(0);
    let mut next = 0usize;
    let pose = |s: &FusedState, c: ([f64; 2], [f64; 2], f64)| {
        let p = [s.p_m[0] + c.0[0], s.p_m[1] + c.0[1]];
        let v = [s.v_m_s[0] + c.1[0], s.v_m_s[1] + c.1[1]];
        Pose::new(p, v, s.heading_rad + c.2)
    };
    let uncorrected = |s: &FusedState| Pose::new(s.p_m, s.v_m_s, s.heading_rad);
    for_each_epoch_correction(f.history(), &sm, n, |j, c| {
        while next < j.min(n) {
            g.step(&input(next));
            out.pose(next, &uncorrected(&g.state));
            next += 1;
        }
        if j == next && j < n {
            g.step(&input(j));
            out.pose(j, &pose(&g.state, c));
            next += 1;
        }
    });
    while next < n {
        g.step(&input(next));
        out.pose(next, &uncorrected(&g.state));
        next += 1;
    }
}

/// The heading of an inertial method, epoch by epoch (held at stops where ZARU applies).
pub(super) struct Heading {
    pub(super) gi: usize,
    pub(super) stops_seen: usize,
    pub(super) prev_r: Option<f64>,
    pub(super) psi: f64,
}

impl Heading {
    pub(super) fn new(psi0: f64) -> Self {
        Self {
            gi: 0,
            stops_seen: 0,
            prev_r: None,
            psi: psi0,
        }
    }

    /// Heading at epoch `k` (in order) and the turn rate used there (0 at stops).
    #[inline]
    pub(super) fn step(
        &mut self,
        kind: Kind,
        st: &Store<'_>,
        k: usize,
        e: &HeadingModel<'_>,
    ) -> (f64, f64) {
        let f = &st.fronts.get(k);
        let flags = st.flags;
        let r = method_rate(kind, f)
            - e.gyro.at(st.ts(k), &mut self.gi)
            - e.slope * f.omega_rot_smoothed_rad_s;
        if k > 0 && !flags[k] && flags[k - 1] {
            self.stops_seen += 1;
        }
        let hold = flags[k] && (e.zaru || self.stops_seen == 0);
        let psi_prev = if k > 0 { self.psi } else { e.psi0 };
        let pr = self.prev_r.unwrap_or(r);
        let h = if hold || k == 0 {
            psi_prev
        } else {
            heading_trapezoid(psi_prev, pr, r, f.dt_s)
        };
        self.psi = h;
        let rate = if flags[k] { 0.0 } else { r };
        self.prev_r = Some(rate);
        (h, rate)
    }
}

/// The smoothed gyro error of one method.
pub(super) struct HeadingModel<'a> {
    pub(super) gyro: &'a BiasTrack,
    pub(super) slope: f64,
    pub(super) zaru: bool,
    pub(super) psi0: f64,
}

/// Offline re-integration of one inertial method: smoothed error tracks from every stop,
/// heading held at stops (ZARU, where enabled), velocity from zero after each stop, the
/// paper's linear velocity-error correction over each segment, position re-integrated.
/// Poses go to `out` in epoch order as soon as they are final (a segment's at its closing
/// stop); only the current segment is buffered. Returns the ZUPT corrections.
pub(super) fn reintegrate(
    kind: Kind,
    st: &Store<'_>,
    p0: [f64; 2],
    psi0: f64,
    point: [f64; 2],
    out: &mut impl Emit,
) -> Vec<ZuptCorrection> {
    let n = st.fronts.len();
    let cfg = st.cfg;
    let flags = st.flags;
    let zaru = kind != Kind::Single || cfg.zaru_single;
    let mut err = ErrorState::new(
        BiasTracker::new(cfg.gyro_bias, true),
        [
            BiasTracker::new(cfg.level, true),
            BiasTracker::new(cfg.level, true),
        ],
        kind != Kind::Single,
    );
    // stop measurements, twice: the first pass pools the rate sensitivity `c` over every
    // stop whose bias is measured, the second measures each stop's bias with that `c`
    for pass in 0..2 {
        let mut k = 0;
        let mut stop_no = 0;
        while k < n {
            if !flags[k] {
                k += 1;
                continue;
            }
            let mut acc = StopAcc::new();
            while k < n && flags[k] {
                let r = method_rate(kind, &st.fronts.get(k));
                let x = st.input(k);
                let a = method_accel(kind, &x);
                acc.add(
                    settled(&x, cfg.settle_s, cfg.settle_periods),
                    x.front.omega_rot_smoothed_rad_s,
                    st.ts(k),
                    r,
                    a,
                );
                k += 1;
            }
            stop_update(&mut err, &acc, stop_no == 0, zaru);
            stop_no += 1;
        }
        if pass == 0 {
            let slope = err.slope;
            err = ErrorState::new(
                BiasTracker::new(cfg.gyro_bias, true),
                [
                    BiasTracker::new(cfg.level, true),
                    BiasTracker::new(cfg.level, true),
                ],
                kind != Kind::Single,
            );
            err.fixed_slope = Some(slope);
        }
    }
    let track =
        |b: &BiasTracker| BiasTrack::new(b.smooth().into_iter().map(|(t, b, _)| (t, b)).collect());
    let gyro_track = track(&err.gyro);
    let level_tracks = [track(&err.level[0]), track(&err.level[1])];
    let model = HeadingModel {
        gyro: &gyro_track,
        slope: err.slope,
        zaru,
        psi0,
    };
    // zero-phase smoothed turn rate for the turning terms (forward and backward one-pole)
    let mut rate_s = vec![0.0; n];
    let mut head = Heading::new(psi0);
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for (k, r) in rate_s.iter_mut().enumerate() {
        let (_, rate) = head.step(kind, st, k, &model);
        *r = f.update(rate, st.fronts.dt[k]);
    }
    let mut f = OnePole::new(TURN_RATE_SMOOTHING_S);
    for k in (0..n).rev() {
        let dt = st.fronts.dt[(k + 1).min(n - 1)];
        rate_s[k] = f.update(rate_s[k], dt);
    }
    // velocity per segment, corrected, position; the heading once more (same arithmetic)
    let mut head = Heading::new(psi0);
    let (mut li0, mut li1) = (0usize, 0usize);
    let mut a_prev: Option<[f64; 2]> = None;
    // v and p of the previous epoch
    let mut v_prev = [0.0; 2];
    let mut p_prev = p0;
    // the last stationary epoch, not yet emitted: it opens the next segment if one follows
    let mut held: Option<(usize, f64, [f64; 2])> = None;
    let mut in_seg = false;
    let mut seg_k0 = 0usize;
    let mut seg_ts: Vec<f64> = Vec::new();
    let mut seg_v: Vec<[f64; 2]> = Vec::new();
    let mut seg_p: Vec<[f64; 2]> = Vec::new();
    let mut seg_h: Vec<f64> = Vec::new();
    let mut corrections: Vec<ZuptCorrection> = Vec::new();
    for k in 0..n {
        let (h, _) = head.step(kind, st, k, &model);
        if !flags[k] && !in_seg {
            in_seg = true;
            seg_ts.clear();
            seg_v.clear();
            seg_p.clear();
            seg_h.clear();
            a_prev = None;
            if k > 0 {
                // v[k−1] = 0: the held stationary epoch opens the segment
                v_prev = [0.0; 2];
                let (kh, hh, ph) = held.take().unwrap_or((k - 1, h, p_prev));
                seg_k0 = kh;
                seg_ts.push(st.ts(kh));
                seg_v.push([0.0; 2]);
                seg_p.push(ph);
                seg_h.push(hh);
            } else {
                seg_k0 = 0;
                seg_ts.push(st.ts(0));
                seg_v.push([0.0; 2]);
                seg_p.push(p0);
                seg_h.push(h);
            }
        }
        if in_seg && k > 0 {
            let ts = st.ts(k);
            let lv = [
                level_tracks[0].at(ts, &mut li0),
                level_tracks[1].at(ts, &mut li1),
            ];
            let x = st.input(k);
            let a_raw = method_accel(kind, &x);
            let mut a = [a_raw[0] - lv[0], a_raw[1] - lv[1]];
            let dt = x.front.dt_s;
            if point != [0.0, 0.0] {
                let wd = if dt > 0.0 {
                    (rate_s[k] - rate_s[k - 1]) / dt
                } else {
                    0.0
                };
                a = origin_accel_from_point(a, point, rate_s[k], wd);
            }
            let an = trolley_to_nav(a, h);
            let ap = a_prev.unwrap_or(an);
            let (v, p) = velocity_position_trapezoid(v_prev, p_prev, ap, an, dt);
            a_prev = Some(an);
            v_prev = v;
            p_prev = p;
            seg_ts.push(ts);
            seg_v.push(v);
            seg_p.push(p);
            seg_h.push(h);
        }
        if flags[k] {
            if in_seg {
                in_seg = false;
                // segment seg_k0..=k: k is the first stationary sample, where v must be zero
                let start = seg_p[0];
                let e = linear_velocity_correction(&seg_ts, &mut seg_v, &mut seg_p, start);
                let c = ZuptCorrection {
                    t: st.fronts.t[k],
                    velocity_error_m_s: e,
                };
                // the correction goes first, then the poses it concerns
                out.zupt(&c);
                corrections.push(c);
                let last = seg_p.len() - 1;
                for i in 0..last {
                    emit_pose(out, seg_k0 + i, seg_h[i], seg_v[i], seg_p[i]);
                }
                p_prev = seg_p[last];
                held = Some((k, seg_h[last], p_prev));
            } else {
                // v[k] = 0, p[k] = p[k−1] (p0 at the first epoch)
                if let Some((kh, hh, ph)) = held.take() {
                    emit_pose(out, kh, hh, [0.0; 2], ph);
                }
                held = Some((k, h, p_prev));
            }
            v_prev = [0.0; 2];
        }
    }
    // the run ends moving: the last segment stays uncorrected
    if in_seg {
        for i in 0..seg_p.len() {
            emit_pose(out, seg_k0 + i, seg_h[i], seg_v[i], seg_p[i]);
        }
    }
    if let Some((kh, hh, ph)) = held.take() {
        emit_pose(out, kh, hh, [0.0; 2], ph);
    }
    corrections
}

/// One pose of an inertial method to `out`.
#[inline]
pub(super) fn emit_pose(out: &mut impl Emit, k: usize, h: f64, v: [f64; 2], p: [f64; 2]) {
    out.pose(k, &Pose::new(p, v, h));
}
