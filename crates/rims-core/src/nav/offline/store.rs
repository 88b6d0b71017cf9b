//! What the offline stages keep and share: the front end's output column by column
//! ([`FrontStore`]), the per-epoch view of it, and the trackers that stream each method's
//! poses into the sink while the metrics accumulate.

use crate::nav::config::NavConfig;
use crate::nav::encoder::GapDistributor;
use crate::nav::frontend::{settled, FrontEpoch, NavInput};
use crate::nav::mechanize::Pose;
use crate::nav::metrics::{MarkAcc, Plan, TravelAcc};
use crate::nav::platform::AngleSource;
use crate::nav::zupt::ZuptCorrection;
use crate::time::TimestampNs;

use super::TrackSink;

/// What the streaming stages hand back for the metrics and the output.
pub(super) struct Streamed {
    pub(super) n: usize,
    pub(super) counts: [usize; 5],
    pub(super) accs: [MarkAcc; 5],
    pub(super) zupts: [Vec<ZuptCorrection>; 5],
    /// Travelled length at each used mark.
    pub(super) travelled: Vec<f64>,
    pub(super) plan: Plan,
    pub(super) stops: Vec<(TimestampNs, TimestampNs)>,
    /// Warnings found while streaming.
    pub(super) notes: Vec<String>,
}

/// The front end's output for every epoch, column by column: the exact [`FrontEpoch`]s in
/// 121 bytes per epoch instead of 152 (options as flag bits, no padding).
#[derive(Default)]
pub(super) struct FrontStore {
    pub(super) t: Vec<TimestampNs>,
    pub(super) dt: Vec<f64>,
    pub(super) omega_z: Vec<[f64; 2]>,
    pub(super) omega_rot: Vec<f64>,
    pub(super) omega_rot_smoothed: Vec<f64>,
    pub(super) omega_motion: Vec<f64>,
    pub(super) omega_single: Vec<f64>,
    /// Unfiltered trolley-frame accelerations, four per epoch (x, y of IMU1, then IMU2): the
    /// zero-phase filter's frame layout.
    pub(super) accel: Vec<f64>,
    pub(super) encoder_m: Vec<f64>,
    pub(super) encoder_count: Vec<f64>,
    pub(super) rate_steady: Vec<f64>,
    /// [`FrontStore::SINGLE`], [`FrontStore::ENCODER_M`], [`FrontStore::ENCODER_COUNT`],
    /// [`FrontStore::STEPS`].
    pub(super) bits: Vec<u8>,
}

impl FrontStore {
    const SINGLE: u8 = 1;
    const ENCODER_M: u8 = 2;
    const ENCODER_COUNT: u8 = 4;
    const STEPS: u8 = 8;

    pub(super) fn len(&self) -> usize {
        self.t.len()
    }

    pub(super) fn push(&mut self, f: &FrontEpoch) {
        let mut bits = 0;
        let mut opt = |v: Option<f64>, bit: u8| {
            v.map_or(0.0, |x| {
                bits |= bit;
                x
            })
        };
        let single = opt(f.omega_single_rad_s, Self::SINGLE);
        let enc_m = opt(f.encoder_m, Self::ENCODER_M);
        let enc_c = opt(f.encoder_count, Self::ENCODER_COUNT);
        if f.angle_source == AngleSource::Steps {
            bits |= Self::STEPS;
        }
        self.t.push(f.t);
        self.dt.push(f.dt_s);
        self.omega_z.push(f.omega_z_rad_s);
        self.omega_rot.push(f.omega_rot_rad_s);
        self.omega_rot_smoothed.push(f.omega_rot_smoothed_rad_s);
        self.omega_motion.push(f.omega_motion_rad_s);
        self.omega_single.push(single);
        let a = f.accel_trolley_m_s2;
        self.accel
            .extend_from_slice(&[a[0][0], a[0][1], a[1][0], a[1][1]]);
        self.encoder_m.push(enc_m);
        self.encoder_count.push(enc_c);
        self.rate_steady.push(f.rate_steady_s);
        self.bits.push(bits);
    }

    #[inline]
    pub(super) fn opt(&self, k: usize, bit: u8, v: &[f64]) -> Option<f64> {
        (self.bits[k] & bit != 0).then(|| v[k])
    }

    #[inline]
    pub(super) fn encoder_m(&self, k: usize) -> Option<f64> {
        self.opt(k, Self::ENCODER_M, &self.encoder_m)
    }

    /// Whether the encoder count at epoch `k` is fresh (not held).
    #[inline]
    pub(super) fn encoder_fresh(&self, k: usize) -> bool {
        self.bits[k] & Self::ENCODER_COUNT != 0
    }

    pub(super) fn has_encoder(&self) -> bool {
        self.bits.iter().any(|b| b & Self::ENCODER_M != 0)
    }

    /// Epoch `k` as the front end produced it.
    #[inline]
    pub(super) fn get(&self, k: usize) -> FrontEpoch {
        let a = &self.accel[4 * k..4 * k + 4];
        FrontEpoch {
            t: self.t[k],
            dt_s: self.dt[k],
            omega_z_rad_s: self.omega_z[k],
            omega_rot_rad_s: self.omega_rot[k],
            omega_rot_smoothed_rad_s: self.omega_rot_smoothed[k],
            omega_motion_rad_s: self.omega_motion[k],
            omega_single_rad_s: self.opt(k, Self::SINGLE, &self.omega_single),
            accel_trolley_m_s2: [[a[0], a[1]], [a[2], a[3]]],
            encoder_m: self.encoder_m(k),
            encoder_count: self.opt(k, Self::ENCODER_COUNT, &self.encoder_count),
            rate_steady_s: self.rate_steady[k],
            angle_source: if self.bits[k] & Self::STEPS != 0 {
                AngleSource::Steps
            } else {
                AngleSource::IntegratedRate
            },
        }
    }
}

/// The per-epoch store of the offline stages: the front-end epochs, the zero-phase filtered
/// accelerations (four per epoch) and the stop flags.
pub(super) struct Store<'a> {
    pub(super) fronts: &'a FrontStore,
    pub(super) frames: &'a [f64],
    pub(super) flags: &'a [bool],
    pub(super) cfg: &'a NavConfig,
    pub(super) t0: TimestampNs,
}

impl Store<'_> {
    /// The navigators' input at epoch `k`.
    #[inline]
    pub(super) fn input(&self, k: usize) -> NavInput {
        let f = self.fronts.get(k);
        let a = &self.frames[4 * k..4 * k + 4];
        NavInput {
            front: f,
            accel_filtered_m_s2: [[a[0], a[1]], [a[2], a[3]]],
            f_rot_hz: self.cfg.filter.f_rot_for(f.omega_rot_smoothed_rad_s),
        }
    }

    /// Seconds since the first epoch.
    #[inline]
    pub(super) fn ts(&self, k: usize) -> f64 {
        self.fronts.t[k].seconds_since(self.t0)
    }
}

/// Where a method's poses go: epoch index `k` in order.
pub(super) trait Emit {
    fn pose(&mut self, k: usize, p: &Pose);
    fn zupt(&mut self, _c: &ZuptCorrection) {}
}

/// What the metrics need that is shared by all methods.
pub(super) struct Ctx<'a> {
    pub(super) plan: &'a Plan,
    pub(super) t: &'a [TimestampNs],
    pub(super) flags: &'a [bool],
    pub(super) motion_start: TimestampNs,
}

/// One method's poses on their way to the sink, accumulating its metrics.
pub(super) struct Tracker<'a, T> {
    pub(super) sink: T,
    pub(super) ctx: &'a Ctx<'a>,
    pub(super) acc: MarkAcc,
    pub(super) count: usize,
    /// The pair's path length at the marks (when there is no encoder).
    pub(super) travel: Option<TravelAcc>,
    pub(super) prev: Option<Pose>,
}

impl<'a, T: TrackSink> Tracker<'a, T> {
    pub(super) fn new(sink: T, ctx: &'a Ctx<'a>, travel: bool) -> Self {
        Self {
            sink,
            ctx,
            acc: MarkAcc::new(ctx.plan),
            count: 0,
            travel: travel.then(|| TravelAcc::new(ctx.plan)),
            prev: None,
        }
    }

    /// The next pose (the `count`-th).
    pub(super) fn pose(&mut self, t: TimestampNs, p: &Pose) {
        let j = self.count;
        let c = self.ctx;
        if j < c.t.len() {
            self.acc.add(
                c.plan,
                j,
                [p.x_m, p.y_m, p.heading_rad],
                !c.flags[j],
                c.t[j],
                c.motion_start,
            );
            if let Some(tv) = &mut self.travel {
                let d = self.prev.as_ref().map_or(0.0, |a| path_step(a, p));
                tv.step(c.plan, j, d);
            }
        }
        self.prev = Some(*p);
        self.sink.pose(t, p);
        self.count += 1;
    }
}

impl<T: TrackSink> Emit for Tracker<'_, T> {
    fn pose(&mut self, k: usize, p: &Pose) {
        Tracker::pose(self, self.ctx.t[k], p);
    }
    fn zupt(&mut self, c: &ZuptCorrection) {
        self.sink.zupt(c);
    }
}

/// The pair's poses, also driving the encoder method.
pub(super) struct PairOut<'x, 'a, T> {
    pub(super) pair: &'x mut Tracker<'a, T>,
    pub(super) encoder: Option<(&'x mut Tracker<'a, T>, GapDistributor)>,
    pub(super) fronts: &'x FrontStore,
}

impl<T: TrackSink> Emit for PairOut<'_, '_, T> {
    fn pose(&mut self, k: usize, p: &Pose) {
        Emit::pose(self.pair, k, p);
        if let Some((tr, dr)) = &mut self.encoder {
            let f = self.fronts;
            dr.step(
                k,
                f.encoder_m(k),
                f.encoder_fresh(k),
                f.dt[k],
                p.heading_rad,
                [p.x_m, p.y_m],
                &mut |j, e| Emit::pose(*tr, j, e),
            );
        }
    }
    fn zupt(&mut self, c: &ZuptCorrection) {
        self.pair.sink.zupt(c);
    }
}

/// A warning when the run starts standing but the platform rate never settles during that
/// initial static period (too short after the spin-up): the initial alignment (gyro bias,
/// rate sensitivity, level) then waits for the next stop whose rate has settled, and the
/// estimates before it go without.
pub(super) fn initial_static_notes(
    st: &Store<'_>,
    stops: &[(TimestampNs, TimestampNs)],
    cfg: &NavConfig,
) -> Vec<String> {
    let t = &st.fronts.t;
    let Some(&(a, b)) = stops.first() else {
        return Vec::new();
    };
    if t.is_empty() || a != t[0] {
        return Vec::new();
    }
    let mut k = 0;
    while k < t.len() && t[k] <= b {
        if settled(&st.input(k), cfg.settle_s, cfg.settle_periods) {
            return Vec::new();
        }
        k += 1;
    }
    vec![format!(
        "the initial static period ({:.1} s) ended before the platform rate had settled (steady \
         for {} s and {} rotation periods): the initial alignment waits for the next stop with \
         a settled rate; start moving later after the spin-up",
        b.seconds_since(a),
        cfg.settle_s,
        cfg.settle_periods
    )]
}

/// Travelled-length increment from the encoder between two epochs.
pub(super) fn encoder_step(now: Option<f64>, before: Option<f64>) -> f64 {
    match (now, before) {
        (Some(a), Some(b)) => (a - b).abs(),
        _ => 0.0,
    }
}

/// Travelled-length increment along a path between two poses.
pub(super) fn path_step(a: &Pose, b: &Pose) -> f64 {
    ((b.x_m - a.x_m).powi(2) + (b.y_m - a.y_m).powi(2)).sqrt()
}

/// The end of the initial static period (the start when the run does not begin standing).
pub(super) fn motion_start(t: &[TimestampNs], stops: &[(TimestampNs, TimestampNs)]) -> TimestampNs {
    let first = t.first().copied().unwrap_or_default();
    stops
        .first()
        .filter(|s| s.0 == first)
        .map_or(first, |s| s.1)
}

/// Maximal runs of `stationary` as `(start, end)` times.
pub(super) fn stop_intervals(
    t: &[TimestampNs],
    stationary: &[bool],
) -> Vec<(TimestampNs, TimestampNs)> {
    let mut out = Vec::new();
    let mut start = None;
    for (k, &s) in stationary.iter().enumerate() {
        match (s, start) {
            (true, None) => start = Some(k),
            (false, Some(b)) => {
                out.push((t[b], t[k - 1]));
                start = None;
            }
            _ => {}
        }
    }
    if let Some(b) = start {
        out.push((t[b], t[t.len() - 1]));
    }
    out
}
