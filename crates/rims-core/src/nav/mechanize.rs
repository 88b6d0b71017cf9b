//! Stage 7 — planar mechanisation in the local level frame (x east, y north).
//!
//! Heading `ψ` integrates the corrected turn rate, `nav_from_trolley = Rz(ψ)`
//! ([`crate::frames::nav_from_trolley`]); velocity integrates the trolley-frame horizontal
//! acceleration of the trolley origin rotated into the navigation frame; position integrates
//! velocity. All three use the trapezoidal rule, so a constant rate, a constant acceleration
//! and a linear velocity are integrated exactly.

use crate::dsp::trig::{sin_cos, sin_cos2};
use crate::frames::rotate_xy;
use nalgebra::Vector2;
use serde::Serialize;

/// Planar navigation state of the trolley origin.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PlanarState {
    /// Position, east/north, m.
    pub p_m: [f64; 2],
    /// Velocity, east/north, m/s.
    pub v_m_s: [f64; 2],
    /// Heading, rad, counter-clockwise from east (unwrapped).
    pub heading_rad: f64,
}

/// Trapezoidal planar mechaniser (keeps the previous rate and navigation-frame acceleration).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Mechanizer {
    /// The state.
    pub state: PlanarState,
    /// The previous turn rate, valid when `has_prev_rate` (before the first step, the
    /// first step's own rate stands in for it).
    prev_rate: f64,
    has_prev_rate: bool,
    /// The previous navigation-frame acceleration, valid when `has_prev_accel`.
    prev_accel_nav: [f64; 2],
    has_prev_accel: bool,
    /// `(heading bits, sin, cos)` of the last heading rotated by (that of the initial
    /// heading at first): the heading often stays the same between uses (held at stops,
    /// read again by the encoder and the stop detector), and then the same values are
    /// reused.
    sin_cos: (u64, f64, f64),
}

impl Default for Mechanizer {
    /// At the origin, heading 0 (east), at rest.
    fn default() -> Self {
        Self::new([0.0; 2], 0.0)
    }
}

/// One trapezoid step of a heading over `dt_s`: `ψ + ½(ω_prev + ω)·dt`, with the turn rate
/// `prev_rate_rad_s` of the previous epoch and `rate_rad_s` of this one (the step of every
/// navigator: live, offline and the fused filter).
#[inline]
pub fn heading_trapezoid(
    heading_rad: f64,
    prev_rate_rad_s: f64,
    rate_rad_s: f64,
    dt_s: f64,
) -> f64 {
    heading_rad + 0.5 * (prev_rate_rad_s + rate_rad_s) * dt_s
}

/// One trapezoid step of velocity and position over `dt_s` with the navigation-frame
/// accelerations of the previous epoch (`prev_accel_nav_m_s2`) and of this one:
/// `v₁ = v₀ + ½(a₀ + a₁)·dt`, `p₁ = p₀ + ½(v₀ + v₁)·dt`. Returns `(v₁, p₁)`.
#[inline]
pub fn velocity_position_trapezoid(
    v_m_s: [f64; 2],
    p_m: [f64; 2],
    prev_accel_nav_m_s2: [f64; 2],
    accel_nav_m_s2: [f64; 2],
    dt_s: f64,
) -> ([f64; 2], [f64; 2]) {
    let (v0, a0, a1) = (v_m_s, prev_accel_nav_m_s2, accel_nav_m_s2);
    let v1 = [
        v0[0] + 0.5 * (a0[0] + a1[0]) * dt_s,
        v0[1] + 0.5 * (a0[1] + a1[1]) * dt_s,
    ];
    let p1 = [
        p_m[0] + 0.5 * (v0[0] + v1[0]) * dt_s,
        p_m[1] + 0.5 * (v0[1] + v1[1]) * dt_s,
    ];
    (v1, p1)
}

/// Rotate a trolley-frame horizontal vector into the navigation frame.
#[inline]
pub fn trolley_to_nav(v_trolley: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (s, c) = sin_cos(heading_rad);
    let v = rotate_xy(Vector2::new(v_trolley[0], v_trolley[1]), c, s);
    [v.x, v.y]
}

/// Rotate a navigation-frame horizontal vector into the trolley frame.
#[inline]
pub fn nav_to_trolley(v_nav: [f64; 2], heading_rad: f64) -> [f64; 2] {
    let (s, c) = sin_cos(heading_rad);
    let v = rotate_xy(Vector2::new(v_nav[0], v_nav[1]), c, -s);
    [v.x, v.y]
}

impl Mechanizer {
    /// Start at `p_m` with heading `heading_rad`, at rest.
    pub fn new(p_m: [f64; 2], heading_rad: f64) -> Self {
        Self {
            state: PlanarState {
                p_m,
                v_m_s: [0.0; 2],
                heading_rad,
            },
            prev_rate: 0.0,
            has_prev_rate: false,
            prev_accel_nav: [0.0; 2],
            has_prev_accel: false,
            sin_cos: {
                let (s, c) = sin_cos(heading_rad);
                (heading_rad.to_bits(), s, c)
            },
        }
    }

    /// `(sin, cos)` of the current heading ([`crate::dsp::trig::sin_cos`]).
    #[inline]
    pub(crate) fn heading_sin_cos(&mut self) -> (f64, f64) {
        let h = self.state.heading_rad;
        match self.sin_cos {
            (bits, s, c) if bits == h.to_bits() => (s, c),
            _ => {
                let (s, c) = sin_cos(h);
                self.sin_cos = (h.to_bits(), s, c);
                (s, c)
            }
        }
    }

    /// Whether the cached sine and cosine are the current heading's.
    #[inline]
    pub(crate) fn sin_cos_current(&self) -> bool {
        self.sin_cos.0 == self.state.heading_rad.to_bits()
    }

    /// The cached `(sin, cos)`, the current heading's (after
    /// [`Mechanizer::update_sin_cos2`] or a rotation by it).
    #[inline]
    pub(crate) fn cached_sin_cos(&self) -> (f64, f64) {
        debug_assert!(self.sin_cos_current());
        (self.sin_cos.1, self.sin_cos.2)
    }

    /// Bring the cached sines and cosines of two mechanisers up to their current headings:
    /// both at once, two lanes ([`sin_cos2`]: the bits of [`sin_cos`]), unless both
    /// are current already.
    #[inline]
    pub(crate) fn update_sin_cos2(a: &mut Mechanizer, b: &mut Mechanizer) {
        if a.sin_cos_current() && b.sin_cos_current() {
            return;
        }
        let h = [a.state.heading_rad, b.state.heading_rad];
        let (s, c) = sin_cos2(h);
        a.sin_cos = (h[0].to_bits(), s[0], c[0]);
        b.sin_cos = (h[1].to_bits(), s[1], c[1]);
    }

    /// [`trolley_to_nav`] by the current heading.
    #[inline]
    pub fn to_nav(&mut self, v_trolley: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.heading_sin_cos();
        let v = rotate_xy(Vector2::new(v_trolley[0], v_trolley[1]), c, s);
        [v.x, v.y]
    }

    /// Integrate the heading over `dt_s` with the corrected turn rate (rad/s). With `hold`
    /// (zero angular-rate update) the heading is kept.
    #[inline]
    pub fn heading_step(&mut self, rate_rad_s: f64, dt_s: f64, hold: bool) {
        if !self.has_prev_rate {
            self.prev_rate = rate_rad_s;
            self.has_prev_rate = true;
        }
        if !hold {
            self.state.heading_rad =
                heading_trapezoid(self.state.heading_rad, self.prev_rate, rate_rad_s, dt_s);
        }
        self.prev_rate = rate_rad_s;
    }

    /// Take the heading (and its cached sine and cosine) of another mechaniser that
    /// integrates the same turn rate, instead of integrating it again (the `zupt` method
    /// shares the pair's heading).
    #[inline]
    pub fn follow_heading(&mut self, other: &Mechanizer) {
        self.state.heading_rad = other.state.heading_rad;
        self.prev_rate = other.prev_rate;
        self.has_prev_rate = other.has_prev_rate;
        self.sin_cos = other.sin_cos;
    }

    /// Integrate velocity and position over `dt_s` with the trolley-frame horizontal
    /// acceleration of the origin (m/s²), rotated by the current heading.
    #[inline]
    pub fn accel_step(&mut self, accel_trolley_m_s2: [f64; 2], dt_s: f64) {
        let a = self.to_nav(accel_trolley_m_s2);
        self.accel_nav_step(a, dt_s);
    }

    /// [`Mechanizer::accel_step`] with `(sin, cos)` of the current heading given.
    #[inline]
    pub(crate) fn accel_step_with(&mut self, a: [f64; 2], dt_s: f64, sin: f64, cos: f64) {
        let v = rotate_xy(Vector2::new(a[0], a[1]), cos, sin);
        self.accel_nav_step([v.x, v.y], dt_s);
    }

    /// As [`Mechanizer::accel_step`] with the acceleration already in the navigation frame.
    #[inline]
    pub fn accel_nav_step(&mut self, a: [f64; 2], dt_s: f64) {
        if !self.has_prev_accel {
            self.prev_accel_nav = a;
            self.has_prev_accel = true;
        }
        let s = &mut self.state;
        (s.v_m_s, s.p_m) =
            velocity_position_trapezoid(s.v_m_s, s.p_m, self.prev_accel_nav, a, dt_s);
        self.prev_accel_nav = a;
    }

    /// Zero velocity: stand still (velocity 0, position kept).
    #[inline]
    pub fn hold_still(&mut self, accel_trolley_m_s2: [f64; 2]) {
        self.state.v_m_s = [0.0; 2];
        self.prev_accel_nav = self.to_nav(accel_trolley_m_s2);
        self.has_prev_accel = true;
    }

    /// [`Mechanizer::hold_still`] with zero acceleration, without rotating it: the held
    /// acceleration is `+0` instead of `Rz(ψ)·0` (zeros whose signs follow the heading's
    /// sine and cosine), which gives the very same states afterwards. That value is read
    /// only by the next [`Mechanizer::accel_nav_step`], as `v₁ = v₀ + ½(prev + a)·dt` with
    /// `v₀ = +0` (held; nothing changes the velocity in between): a zero `prev` leaves
    /// `prev + a` exactly `a` unless that is a zero too, and then `v₁ = +0 + (±0) = +0`
    /// whatever the signs.
    #[inline]
    pub(crate) fn hold_still_zero(&mut self) {
        self.state.v_m_s = [0.0; 2];
        self.prev_accel_nav = [0.0; 2];
        self.has_prev_accel = true;
    }
}

/// Pose estimate of one method at one epoch.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize)]
pub struct Pose {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Heading, rad, counter-clockwise from east (unwrapped).
    pub heading_rad: f64,
    /// Velocity east, m/s.
    pub vx_m_s: f64,
    /// Velocity north, m/s.
    pub vy_m_s: f64,
}

impl Pose {
    /// The pose at position `p_m` (east, north), velocity `v_m_s` and heading `heading_rad`.
    #[inline]
    pub fn new(p_m: [f64; 2], v_m_s: [f64; 2], heading_rad: f64) -> Self {
        Self {
            x_m: p_m[0],
            y_m: p_m[1],
            heading_rad,
            vx_m_s: v_m_s[0],
            vy_m_s: v_m_s[1],
        }
    }
}

impl From<&PlanarState> for Pose {
    #[inline]
    fn from(s: &PlanarState) -> Self {
        Pose::new(s.p_m, s.v_m_s, s.heading_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both mechanisers' cached sines and cosines, brought up to date at once on two lanes
    /// ([`sin_cos2`], whose lanes are [`sin_cos`]'s bits: tested in `trig`), are those of
    /// their headings.
    #[test]
    fn two_headings_sin_cos_cached_bit_for_bit() {
        let bits = |v: (f64, f64)| (v.0.to_bits(), v.1.to_bits());
        let mut a = Mechanizer::new([0.0; 2], 0.3);
        let mut b = Mechanizer::new([0.0; 2], -2.0);
        a.heading_step(1.0, 0.01, false);
        b.heading_step(-3.0, 0.01, false);
        Mechanizer::update_sin_cos2(&mut a, &mut b);
        assert_eq!(bits(a.cached_sin_cos()), bits(sin_cos(a.state.heading_rad)));
        assert_eq!(bits(b.cached_sin_cos()), bits(sin_cos(b.state.heading_rad)));
    }

    #[test]
    fn constant_acceleration_and_rate_are_exact() {
        let mut m = Mechanizer::new([1.0, 2.0], std::f64::consts::FRAC_PI_2);
        let dt = 0.01;
        for _ in 0..1000 {
            m.heading_step(0.0, dt, false);
            m.accel_step([0.2, 0.0], dt);
        }
        // heading north: x forward = +y nav; p = ½ a t² = 0.1·100 = 10 m
        assert!((m.state.p_m[1] - 12.0).abs() < 1e-9, "{:?}", m.state);
        assert!((m.state.p_m[0] - 1.0).abs() < 1e-9);
        assert!((m.state.v_m_s[1] - 2.0).abs() < 1e-12);
        let mut h = Mechanizer::new([0.0; 2], 0.0);
        for _ in 0..100 {
            h.heading_step(0.5, dt, false);
        }
        assert!((h.state.heading_rad - 0.5).abs() < 1e-12);
        let v = nav_to_trolley(trolley_to_nav([0.3, -0.1], 0.7), 0.7);
        assert!((v[0] - 0.3).abs() < 1e-15 && (v[1] + 0.1).abs() < 1e-15);
    }
}
