//! Stage 9 — the `encoder` method: encoder distance along the pair's heading, with gaps in
//! `/encoder` bridged.
//!
//! Between two fresh epochs the encoder moves the position by its distance increment `d`
//! along the pair's heading `ψ`: `p += Rz(ψ)·(d, 0)`. While the aligner holds the encoder at
//! its last value (a late stream or a gap: [`FrontEpoch::encoder_count`] is `None`, the held
//! [`FrontEpoch::encoder_m`] is stale), the increments are not known yet; the count is
//! cumulative, so the first fresh count after the gap gives the true distance `D` over the
//! whole gap (from the last fresh epoch before it). Two bridges use that:
//!
//! * **Live** ([`LiveEncoder`], causal): during the gap the position advances at an
//!   along-track speed `v̂ = v_pair·u(ψ) + b`, the pair navigator's mechanised velocity
//!   projected on its heading plus `b`, the encoder's along-track speed minus that
//!   projection smoothed over [`SPEED_OFFSET_TAU_S`] while the counts were fresh (so the
//!   bridge starts at the encoder's own speed and follows the inertial speed changes; the
//!   pair's slowly growing velocity error between stops cancels). At a detected stop
//!   `v̂ = 0`. When the counts return, the remaining difference `D − Σ v̂·dt` is applied at
//!   that epoch along the heading, so the total along-track distance over the gap is exactly
//!   `D`: nothing lost, nothing counted twice. The velocity reported during the gap and at the
//!   returning epoch is `v̂·u(ψ)` (not the correction divided by `dt`). A gap at the end of
//!   the run stays bridged (no count comes back to correct it).
//! * **Offline** ([`GapDistributor`]): the whole gap is known, so `D` is distributed over the
//!   gap's epochs along the pair's heading history: each epoch's inertial along-track
//!   increment `s_k` (the re-integrated pair's position increment projected on the heading)
//!   becomes `s_k + (D − Σs)·|s_k|/Σ|s|` — for motion in one direction simply
//!   `s_k·D/Σs`, the inertial increments scaled to sum to the encoder's distance; without
//!   inertial motion (`Σ|s| ≈ 0`), `D` is spread in proportion to time. No jump. A gap at the
//!   end of the run keeps the unscaled inertial increments.
//!
//! Epochs outside gaps give exactly the unbridged dead reckoning (same arithmetic).
//! Nothing here allocates per sample on the live path ([`LiveEncoder`] is `Copy`); the
//! offline distributor buffers one gap at a time.
//!
//! [`FrontEpoch::encoder_count`]: crate::nav::FrontEpoch::encoder_count
//! [`FrontEpoch::encoder_m`]: crate::nav::FrontEpoch::encoder_m

use crate::dsp::smooth::OnePole;
use crate::frames::rotate_xy;
use crate::nav::mechanize::trolley_to_nav;
use crate::nav::mechanize::Pose;
use nalgebra::Vector2;

/// Time constant of the live bridge's speed offset `b` (encoder along-track speed minus the
/// pair's), s: long enough to average the count quantisation (±½ count is ±0.16 mm at
/// 3183 counts/m, i.e. well below 1 mm/s after 0.5 s), short against the growth of the pair's
/// velocity error between stops (mm/s per second).
pub const SPEED_OFFSET_TAU_S: f64 = 0.5;

/// One epoch of the live encoder method's input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LiveEncoderEpoch {
    /// Encoder distance since the first epoch, m (held while the encoder is held).
    pub encoder_m: f64,
    /// Whether `encoder_m` is fresh (interpolated between counts), not held.
    pub fresh: bool,
    /// Seconds since the previous epoch.
    pub dt_s: f64,
    /// `1/dt_s` (∞ for 0).
    pub inv_dt: f64,
    /// The pair's heading, rad.
    pub heading_rad: f64,
    /// `(cos ψ, sin ψ)` of that heading.
    pub heading_unit: [f64; 2],
    /// The pair navigator's mechanised velocity (east, north), m/s.
    pub velocity_m_s: [f64; 2],
    /// Whether the stop detector says standing.
    pub stationary: bool,
}

/// Live (causal) encoder dead reckoning with gaps bridged (see the module docs).
#[derive(Clone, Copy, Debug)]
pub struct LiveEncoder {
    p: [f64; 2],
    /// `encoder_m` at the last fresh epoch (or the first epoch seen).
    last_m: Option<f64>,
    /// Whether the epochs since `last_m` were held.
    in_gap: bool,
    /// Along-track distance advanced since `last_m` while held, m.
    bridged_m: f64,
    /// Encoder minus inertial along-track speed, smoothed, m/s.
    offset: OnePole,
    /// Completed gaps and the last one's closing correction `D − Σ v̂·dt`, m.
    gaps: usize,
    last_correction_m: f64,
}

impl LiveEncoder {
    /// Start at `p0_m`.
    pub fn new(p0_m: [f64; 2]) -> Self {
        Self {
            p: p0_m,
            last_m: None,
            in_gap: false,
            bridged_m: 0.0,
            offset: OnePole::new(SPEED_OFFSET_TAU_S),
            gaps: 0,
            last_correction_m: 0.0,
        }
    }

    /// Whether the last epoch was bridged (held counts).
    pub fn in_gap(&self) -> bool {
        self.in_gap
    }

    /// Gaps closed so far and the last one's correction `D − Σ v̂·dt` applied when its
    /// counts returned, m (the bridge's along-track error over that gap).
    pub fn closed_gaps(&self) -> (usize, f64) {
        (self.gaps, self.last_correction_m)
    }

    /// The bridge's along-track speed estimate `v̂` for an epoch, m/s.
    #[inline]
    fn bridge_speed(&self, x: &LiveEncoderEpoch) -> f64 {
        if x.stationary {
            return 0.0;
        }
        let u = x.heading_unit;
        let along = x.velocity_m_s[0] * u[0] + x.velocity_m_s[1] * u[1];
        along + self.offset.value().unwrap_or(0.0)
    }

    /// One epoch: the encoder method's pose.
    #[inline(always)]
    pub fn step(&mut self, x: &LiveEncoderEpoch) -> Pose {
        let [c, s] = x.heading_unit;
        let (dn, v) = match (self.last_m, x.fresh) {
            (None, _) => {
                self.last_m = Some(x.encoder_m);
                ([0.0; 2], [0.0; 2])
            }
            (Some(last), true) => {
                let d_total = x.encoder_m - last;
                self.last_m = Some(x.encoder_m);
                if self.in_gap {
                    // the count tells the distance over the whole gap: apply what the bridge
                    // did not (this epoch's own increment is in it)
                    let vb = self.bridge_speed(x);
                    let d = d_total - self.bridged_m;
                    self.last_correction_m = d - vb * x.dt_s;
                    self.gaps += 1;
                    self.in_gap = false;
                    self.bridged_m = 0.0;
                    let dn = rotate_xy(Vector2::new(d, 0.0), c, s);
                    ([dn.x, dn.y], [vb * c, vb * s])
                } else {
                    let dn = rotate_xy(Vector2::new(d_total, 0.0), c, s);
                    let dn = [dn.x, dn.y];
                    let v = if x.dt_s > 0.0 {
                        let u = x.heading_unit;
                        let along = x.velocity_m_s[0] * u[0] + x.velocity_m_s[1] * u[1];
                        self.offset.update(d_total * x.inv_dt - along, x.dt_s);
                        [dn[0] * x.inv_dt, dn[1] * x.inv_dt]
                    } else {
                        [0.0; 2]
                    };
                    (dn, v)
                }
            }
            (Some(_), false) => {
                let vb = self.bridge_speed(x);
                let d = vb * x.dt_s;
                self.bridged_m += d;
                self.in_gap = true;
                ([d * c, d * s], [vb * c, vb * s])
            }
        };
        self.p[0] += dn[0];
        self.p[1] += dn[1];
        Pose::new(self.p, v, x.heading_rad)
    }
}

/// One held epoch waiting for the end of its gap (offline).
#[derive(Clone, Copy, Debug)]
struct GapEpoch {
    k: usize,
    heading_rad: f64,
    /// The mean heading over the epoch's interval, rad.
    psi_rad: f64,
    /// The inertial along-track increment, m.
    along_m: f64,
    dt_s: f64,
}

/// Offline encoder dead reckoning along the pair's heading history, each gap's true distance
/// distributed over its epochs (see the module docs). Poses come out in epoch order, a gap's
/// when its counts return (or at [`GapDistributor::finish`]).
#[derive(Clone, Debug)]
pub struct GapDistributor {
    p: [f64; 2],
    prev_heading: f64,
    prev_pair_p: [f64; 2],
    /// `encoder_m` at the last fresh epoch.
    last_m: Option<f64>,
    prev_m: Option<f64>,
    gap: Vec<GapEpoch>,
}

impl GapDistributor {
    /// Start at `p0_m`.
    pub fn new(p0_m: [f64; 2]) -> Self {
        Self {
            p: p0_m,
            prev_heading: 0.0,
            prev_pair_p: p0_m,
            last_m: None,
            prev_m: None,
            gap: Vec::new(),
        }
    }

    /// Epoch `k` (`0, 1, 2, …` in order): the encoder distance (`None` without an encoder),
    /// whether it is fresh, the interval, the pair's heading and position. Emits zero or
    /// more `(k, pose)` through `out`, in epoch order.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        k: usize,
        encoder_m: Option<f64>,
        fresh: bool,
        dt_s: f64,
        heading_rad: f64,
        pair_p_m: [f64; 2],
        out: &mut impl FnMut(usize, &Pose),
    ) {
        let psi = if k == 0 {
            heading_rad
        } else {
            0.5 * (heading_rad + self.prev_heading)
        };
        self.prev_heading = heading_rad;
        let dp = [
            pair_p_m[0] - self.prev_pair_p[0],
            pair_p_m[1] - self.prev_pair_p[1],
        ];
        self.prev_pair_p = pair_p_m;
        let prev_m = self.prev_m;
        self.prev_m = encoder_m;
        match (encoder_m, self.last_m) {
            (Some(e), Some(last)) if k > 0 => {
                let (sn, cs) = crate::dsp::trig::sin_cos(psi);
                let along = dp[0] * cs + dp[1] * sn;
                if !fresh {
                    self.gap.push(GapEpoch {
                        k,
                        heading_rad,
                        psi_rad: psi,
                        along_m: along,
                        dt_s,
                    });
                    return;
                }
                self.last_m = Some(e);
                if self.gap.is_empty() {
                    // as without gaps: the increment since the previous epoch
                    let d = match prev_m {
                        Some(b) => e - b,
                        None => 0.0,
                    };
                    self.emit(k, d, psi, heading_rad, dt_s, out);
                    return;
                }
                self.gap.push(GapEpoch {
                    k,
                    heading_rad,
                    psi_rad: psi,
                    along_m: along,
                    dt_s,
                });
                self.close_gap(Some(e - last), out);
            }
            _ => {
                // (an encoder that disappears mid-gap: the gap keeps its inertial increments)
                self.finish(out);
                if encoder_m.is_some() && self.last_m.is_none() {
                    self.last_m = encoder_m;
                }
                let d = match (encoder_m, prev_m) {
                    (Some(a), Some(b)) if k > 0 => a - b,
                    _ => 0.0,
                };
                self.emit(k, d, psi, heading_rad, dt_s, out);
            }
        }
    }

    /// End of the run: a gap still open keeps its inertial increments.
    pub fn finish(&mut self, out: &mut impl FnMut(usize, &Pose)) {
        if !self.gap.is_empty() {
            self.close_gap(None, out);
        }
    }

    /// Emit the buffered gap, its increments distributed to sum to `distance_m` (unscaled
    /// when `None`).
    fn close_gap(&mut self, distance_m: Option<f64>, out: &mut impl FnMut(usize, &Pose)) {
        let gap = std::mem::take(&mut self.gap);
        let sum: f64 = gap.iter().map(|g| g.along_m).sum();
        let abs: f64 = gap.iter().map(|g| g.along_m.abs()).sum();
        let time: f64 = gap.iter().map(|g| g.dt_s).sum();
        for g in &gap {
            let d = match distance_m {
                None => g.along_m,
                // no inertial motion to follow: in proportion to time
                Some(dist) if abs <= 1e-9 => {
                    if time > 0.0 {
                        dist * g.dt_s / time
                    } else {
                        dist / gap.len() as f64
                    }
                }
                Some(dist) => g.along_m + (dist - sum) * g.along_m.abs() / abs,
            };
            self.emit(g.k, d, g.psi_rad, g.heading_rad, g.dt_s, out);
        }
        // keep the buffer's capacity for the next gap
        self.gap = gap;
        self.gap.clear();
    }

    fn emit(
        &mut self,
        k: usize,
        d: f64,
        psi: f64,
        heading_rad: f64,
        dt_s: f64,
        out: &mut impl FnMut(usize, &Pose),
    ) {
        let dn = trolley_to_nav([d, 0.0], psi);
        self.p[0] += dn[0];
        self.p[1] += dn[1];
        let v = if dt_s > 0.0 {
            [dn[0] / dt_s, dn[1] / dt_s]
        } else {
            [0.0; 2]
        };
        out(k, &Pose::new(self.p, v, heading_rad));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::trig::sin_cos;

    const DT: f64 = 0.01;

    /// One synthetic epoch: what the front end and the pair give the encoder method.
    #[derive(Clone, Copy)]
    struct Ep {
        enc_m: f64,
        fresh: bool,
        psi: f64,
        /// the pair's along-track speed over the epoch's interval (its velocity is that along
        /// the heading)
        pair_speed: f64,
        /// the pair's position (integrated along the mean heading)
        pair_p: [f64; 2],
        stationary: bool,
        /// the true distance since the start
        true_m: f64,
    }

    /// `n` epochs at `DT`: true speed `v(k)` and turn rate `w(k)` over interval `k`, the
    /// pair's along-track speed `pair(k, v)`, the gap `[g0, g1)` (epoch indices, held at the
    /// count of epoch `g0`: a stale sample after the last fresh epoch), standing where
    /// `stand(k)`.
    fn scenario(
        n: usize,
        v: impl Fn(usize) -> f64,
        w: impl Fn(usize) -> f64,
        pair: impl Fn(usize, f64) -> f64,
        gap: (usize, usize),
        stand: impl Fn(usize) -> bool,
    ) -> Vec<Ep> {
        let mut out = Vec::with_capacity(n);
        let (mut m, mut psi, mut pp) = (0.0, 0.3, [0.0; 2]);
        let mut held = 0.0;
        for k in 0..n {
            let (vk, sp) = if k == 0 {
                (0.0, 0.0)
            } else {
                (v(k), pair(k, v(k)))
            };
            let psi_prev = psi;
            if k > 0 {
                psi += w(k) * DT;
                m += vk * DT;
                let (s, c) = sin_cos(0.5 * (psi + psi_prev));
                pp = [pp[0] + sp * DT * c, pp[1] + sp * DT * s];
            }
            let fresh = !(gap.0..gap.1).contains(&k);
            if k == gap.0 {
                held = m;
            }
            out.push(Ep {
                enc_m: if fresh { m } else { held },
                fresh,
                psi,
                pair_speed: sp,
                pair_p: pp,
                stationary: stand(k),
                true_m: m,
            });
        }
        out
    }

    fn live(eps: &[Ep]) -> Vec<Pose> {
        let mut enc = LiveEncoder::new([0.0; 2]);
        eps.iter()
            .enumerate()
            .map(|(k, e)| enc.step(&live_epoch(k, e)))
            .collect()
    }

    fn live_epoch(k: usize, e: &Ep) -> LiveEncoderEpoch {
        let (s, c) = sin_cos(e.psi);
        let dt = if k == 0 { 0.0 } else { DT };
        LiveEncoderEpoch {
            encoder_m: e.enc_m,
            fresh: e.fresh,
            dt_s: dt,
            inv_dt: 1.0 / dt,
            heading_rad: e.psi,
            heading_unit: [c, s],
            velocity_m_s: if e.stationary {
                [0.0; 2]
            } else {
                [e.pair_speed * c, e.pair_speed * s]
            },
            stationary: e.stationary,
        }
    }

    fn offline(eps: &[Ep]) -> Vec<Pose> {
        let mut dr = GapDistributor::new([0.0; 2]);
        let mut out: Vec<(usize, Pose)> = Vec::new();
        for (k, e) in eps.iter().enumerate() {
            let dt = if k == 0 { 0.0 } else { DT };
            dr.step(
                k,
                Some(e.enc_m),
                e.fresh,
                dt,
                e.psi,
                e.pair_p,
                &mut |j, p| out.push((j, *p)),
            );
        }
        dr.finish(&mut |j, p| out.push((j, *p)));
        let ks: Vec<usize> = out.iter().map(|o| o.0).collect();
        assert_eq!(
            ks,
            (0..eps.len()).collect::<Vec<_>>(),
            "every epoch once, in order"
        );
        out.into_iter().map(|o| o.1).collect()
    }

    /// The dead reckoning with every count known (no gap): the reference.
    fn no_gap(eps: &[Ep]) -> Vec<Ep> {
        eps.iter()
            .map(|e| Ep {
                enc_m: e.true_m,
                fresh: true,
                ..*e
            })
            .collect()
    }

    fn dist(p: &Pose, q: [f64; 2]) -> f64 {
        (p.x_m - q[0]).hypot(p.y_m - q[1])
    }

    fn on_line(e: &Ep, m: f64) -> [f64; 2] {
        let (s, c) = sin_cos(e.psi);
        [m * c, m * s]
    }

    #[test]
    fn straight_line_at_constant_speed_gap_is_exact() {
        // 0.5 m/s on a straight line, gap 3–4 s; the pair's speed 2 cm/s too fast
        let eps = scenario(
            1000,
            |_| 0.5,
            |_| 0.0,
            |_, v| v + 0.02,
            (300, 400),
            |_| false,
        );
        let (l, o) = (live(&eps), offline(&eps));
        for (k, e) in eps.iter().enumerate() {
            let truth = on_line(e, 0.5 * DT * k as f64);
            assert!(dist(&l[k], truth) < 1e-9, "live at {k}: {:?}", l[k]);
            assert!(dist(&o[k], truth) < 1e-9, "offline at {k}: {:?}", o[k]);
            // velocity sane during and after the gap: 0.5 m/s along the line
            for p in [&l[k], &o[k]] {
                if k > 0 {
                    assert!(
                        ((p.vx_m_s.hypot(p.vy_m_s)) - 0.5).abs() < 1e-6,
                        "{k}: {p:?}"
                    );
                }
            }
        }
        // without the bridge's speed offset the live gap would be 2 cm/s × 1 s off before
        // the counts return; with it, the closing correction is nil
        let mut enc = LiveEncoder::new([0.0; 2]);
        for (k, e) in eps.iter().enumerate() {
            enc.step(&live_epoch(k, e));
        }
        let (gaps, c) = enc.closed_gaps();
        assert_eq!(gaps, 1);
        assert!(c.abs() < 1e-12, "{c}");
    }

    #[test]
    fn epochs_without_gaps_are_the_plain_dead_reckoning() {
        // bit for bit: p += Rz(ψ)·(d, 0), v = Δp/dt
        let eps = scenario(
            500,
            |k| 0.3 + 0.001 * k as f64,
            |k| 0.2 * (k as f64 * 0.01).sin(),
            |_, v| v,
            (usize::MAX, usize::MAX),
            |_| false,
        );
        let l = live(&eps);
        let mut p = [0.0; 2];
        for k in 0..eps.len() {
            let d = if k == 0 {
                0.0
            } else {
                eps[k].enc_m - eps[k - 1].enc_m
            };
            let (s, c) = sin_cos(eps[k].psi);
            let dn = rotate_xy(Vector2::new(d, 0.0), c, s);
            p = [p[0] + dn.x, p[1] + dn.y];
            assert_eq!([l[k].x_m, l[k].y_m], p, "{k}");
            if k > 0 {
                assert_eq!(
                    [l[k].vx_m_s, l[k].vy_m_s],
                    [dn.x * (1.0 / DT), dn.y * (1.0 / DT)]
                );
            }
        }
        let o = offline(&eps);
        let mut p = [0.0; 2];
        for k in 0..eps.len() {
            let (d, psi) = if k == 0 {
                (0.0, eps[0].psi)
            } else {
                (
                    eps[k].enc_m - eps[k - 1].enc_m,
                    0.5 * (eps[k].psi + eps[k - 1].psi),
                )
            };
            let dn = trolley_to_nav([d, 0.0], psi);
            p = [p[0] + dn[0], p[1] + dn[1]];
            assert_eq!([o[k].x_m, o[k].y_m], p, "{k}");
        }
    }

    #[test]
    fn a_turn_during_the_gap_follows_the_arc() {
        // 0.4 m/s, a 90° left turn at 0.5 rad/s from 2 s (π s long), gap 2.5–4 s inside it
        let w = 0.5;
        let (t0, t1) = (200, 200 + (std::f64::consts::PI / w / DT).round() as usize);
        let turn = move |k: usize| if k > t0 && k <= t1 { w } else { 0.0 };
        let eps = scenario(800, |_| 0.4, turn, |_, v| v, (250, 400), |_| false);
        let reference = no_gap(&eps);
        let (l, o) = (live(&eps), offline(&eps));
        let (lr, or) = (live(&reference), offline(&reference));
        for k in 0..eps.len() {
            let (a, b) = ([lr[k].x_m, lr[k].y_m], [or[k].x_m, or[k].y_m]);
            assert!(dist(&l[k], a) < 1e-9, "live at {k}");
            assert!(dist(&o[k], b) < 1e-9, "offline at {k}");
        }
        // offline on the circle of radius v/ω about the turn's centre: the chord along the
        // mean heading is exact for a circular arc, up to ωdt/2 in the chord length
        let r = 0.4 / w;
        let start = [o[t0].x_m, o[t0].y_m];
        let psi0 = eps[t0].psi;
        let centre = [start[0] - r * psi0.sin(), start[1] + r * psi0.cos()];
        for (k, p) in o.iter().enumerate().take(t1 + 1).skip(t0) {
            let rad = (p.x_m - centre[0]).hypot(p.y_m - centre[1]);
            assert!((rad - r).abs() < 1e-5, "offline at {k}: radius {rad}");
        }
    }

    #[test]
    fn a_gap_while_standing_stays_put() {
        // moving 0–3 s, standing 3–7 s with the gap 4–6 s inside, moving again; the pair's
        // speed has an error while moving (the bridge's offset) but it is standing
        let v = |k: usize| if (300..700).contains(&k) { 0.0 } else { 0.5 };
        let pair = |_: usize, v: f64| if v == 0.0 { 0.0 } else { v + 0.01 };
        let stand = |k: usize| (300..700).contains(&k);
        let eps = scenario(1000, v, |_| 0.0, pair, (400, 600), stand);
        let (l, o) = (live(&eps), offline(&eps));
        let p_stop = on_line(&eps[300], eps[300].true_m);
        for k in 300..700 {
            assert!(dist(&l[k], p_stop) < 1e-9, "live at {k}: {:?}", l[k]);
            assert!(dist(&o[k], p_stop) < 1e-9, "offline at {k}: {:?}", o[k]);
            assert_eq!([l[k].vx_m_s, l[k].vy_m_s], [0.0; 2], "{k}");
            assert!(o[k].vx_m_s.abs() < 1e-9 && o[k].vy_m_s.abs() < 1e-9, "{k}");
        }
        let end = on_line(&eps[999], eps[999].true_m);
        assert!(dist(&l[999], end) < 1e-9 && dist(&o[999], end) < 1e-9);
    }

    #[test]
    fn a_gap_at_the_end_keeps_the_inertial_bridge() {
        // gap from 8 s to the end (10 s): no count comes back; the pair 2 cm/s too fast
        let eps = scenario(
            1000,
            |_| 0.5,
            |_| 0.0,
            |_, v| v + 0.02,
            (800, 1000),
            |_| false,
        );
        let (l, o) = (live(&eps), offline(&eps));
        let last = eps.len() - 1;
        let gap_s = (last - 799) as f64 * DT;
        // live: the encoder's speed (the offset removes the pair's error)
        let live_end = on_line(&eps[last], 0.5 * 7.99 + 0.5 * gap_s);
        assert!(dist(&l[last], live_end) < 1e-9, "{:?}", l[last]);
        // offline: the pair's increments as they are
        let off_end = on_line(&eps[last], 0.5 * 7.99 + 0.52 * gap_s);
        assert!(dist(&o[last], off_end) < 1e-9, "{:?}", o[last]);
    }

    #[test]
    fn a_count_that_goes_backwards_is_followed_exactly() {
        // forward at 0.5 m/s, during the gap (3–5 s) the trolley reverses at 4 s to −0.5 m/s,
        // the counts come back lower than before the gap
        let v = |k: usize| if (400..700).contains(&k) { -0.5 } else { 0.5 };
        // live: the pair misses the reversal (its along-track speed stays +0.5 m/s) — the
        // bridge runs ahead, the returning count brings it back
        let eps = scenario(800, v, |_| 0.0, |_, _| 0.5, (300, 500), |_| false);
        let l = live(&eps);
        for k in 500..800 {
            let truth = on_line(&eps[k], eps[k].true_m);
            assert!(dist(&l[k], truth) < 1e-9, "live at {k}: {:?}", l[k]);
        }
        let mut enc = LiveEncoder::new([0.0; 2]);
        for (k, e) in eps.iter().enumerate() {
            enc.step(&live_epoch(k, e));
        }
        // bridged +1 m (2 s at 0.5 m/s) and this epoch's 0.5·dt, true D (about zero)
        let d = eps[500].true_m - eps[299].true_m;
        assert!(d < 0.0, "{d}");
        assert!((enc.closed_gaps().1 - (d - 1.0 - 0.5 * DT)).abs() < 1e-9);
        // offline: the pair sees the reversal with a 10 % scale error; its increments s_k
        // become s_k + (D − Σs)·|s_k|/Σ|s|, D the true distance
        let eps = scenario(800, v, |_| 0.0, |_, v| 1.1 * v, (300, 500), |_| false);
        let o = offline(&eps);
        let (d_true, sum, abs) = {
            let ks = 300..=500;
            let d: f64 = ks.clone().map(|k| v(k) * DT).sum();
            (d, 1.1 * d, ks.map(|k| 1.1 * (v(k) * DT).abs()).sum::<f64>())
        };
        let mut m = eps[299].true_m;
        for (k, e) in eps.iter().enumerate().take(501).skip(300) {
            let s = 1.1 * v(k) * DT;
            m += s + (d_true - sum) * s.abs() / abs;
            assert!(dist(&o[k], on_line(e, m)) < 1e-9, "offline at {k}");
        }
        for (k, e) in eps.iter().enumerate().skip(500) {
            assert!(dist(&o[k], on_line(e, e.true_m)) < 1e-9, "offline at {k}");
        }
    }

    #[test]
    fn the_live_bridge_does_not_allocate() {
        let eps = scenario(2000, |_| 0.5, |_| 0.01, |_, v| v, (500, 900), |_| false);
        let inputs: Vec<LiveEncoderEpoch> = eps
            .iter()
            .enumerate()
            .map(|(k, e)| live_epoch(k, e))
            .collect();
        let mut enc = LiveEncoder::new([0.0; 2]);
        let info = allocation_counter::measure(|| {
            for x in &inputs {
                std::hint::black_box(enc.step(x));
            }
        });
        assert_eq!(info.count_total, 0);
        assert_eq!(enc.closed_gaps().0, 1);
    }
}
