//! Stage 7 — planar mechanisation in the local level frame (x east, y north).
//!
//! Heading `ψ` integrates the corrected turn rate, `nav_from_trolley = Rz(ψ)`
//! ([`crate::frames::nav_from_trolley`]); velocity integrates the trolley-frame horizontal
//! acceleration of the trolley origin rotated into the navigation frame; position integrates
//! velocity. All three use the trapezoidal rule, so a constant rate, a constant acceleration
//! and a linear velocity are integrated exactly.

use crate::frames::rotate_xy;
use crate::nav::trig::sin_cos;
use nalgebra::Vector2;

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
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Mechanizer {
    /// The state.
    pub state: PlanarState,
    prev_rate: Option<f64>,
    prev_accel_nav: Option<[f64; 2]>,
    /// `(heading bits, sin, cos)` of the last heading rotated by: the heading often stays
    /// the same between uses (held at stops, read again by the encoder and the stop
    /// detector), and then the same values are reused.
    sin_cos: Option<(u64, f64, f64)>,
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
            prev_rate: None,
            prev_accel_nav: None,
            sin_cos: None,
        }
    }

    /// `(sin, cos)` of the current heading ([`crate::nav::trig::sin_cos`]).
    #[inline]
    fn heading_sin_cos(&mut self) -> (f64, f64) {
        let h = self.state.heading_rad;
        match self.sin_cos {
            Some((bits, s, c)) if bits == h.to_bits() => (s, c),
            _ => {
                let (s, c) = sin_cos(h);
                self.sin_cos = Some((h.to_bits(), s, c));
                (s, c)
            }
        }
    }

    /// [`trolley_to_nav`] by the current heading.
    #[inline(always)]
    pub fn to_nav(&mut self, v_trolley: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.heading_sin_cos();
        let v = rotate_xy(Vector2::new(v_trolley[0], v_trolley[1]), c, s);
        [v.x, v.y]
    }

    /// Integrate the heading over `dt_s` with the corrected turn rate (rad/s). With `hold`
    /// (zero angular-rate update) the heading is kept.
    #[inline]
    pub fn heading_step(&mut self, rate_rad_s: f64, dt_s: f64, hold: bool) {
        let prev = self.prev_rate.unwrap_or(rate_rad_s);
        if !hold {
            self.state.heading_rad += 0.5 * (prev + rate_rad_s) * dt_s;
        }
        self.prev_rate = Some(rate_rad_s);
    }

    /// Take the heading (and its cached sine and cosine) of another mechaniser that
    /// integrates the same turn rate, instead of integrating it again (the `zupt` method
    /// shares the pair's heading).
    #[inline]
    pub fn follow_heading(&mut self, other: &Mechanizer) {
        self.state.heading_rad = other.state.heading_rad;
        self.prev_rate = other.prev_rate;
        self.sin_cos = other.sin_cos;
    }

    /// Integrate velocity and position over `dt_s` with the trolley-frame horizontal
    /// acceleration of the origin (m/s²), rotated by the current heading.
    #[inline]
    pub fn accel_step(&mut self, accel_trolley_m_s2: [f64; 2], dt_s: f64) {
        let a = self.to_nav(accel_trolley_m_s2);
        self.accel_nav_step(a, dt_s);
    }

    /// As [`Mechanizer::accel_step`] with the acceleration already in the navigation frame.
    #[inline]
    pub fn accel_nav_step(&mut self, a: [f64; 2], dt_s: f64) {
        let prev = self.prev_accel_nav.unwrap_or(a);
        let v0 = self.state.v_m_s;
        let v1 = [
            v0[0] + 0.5 * (prev[0] + a[0]) * dt_s,
            v0[1] + 0.5 * (prev[1] + a[1]) * dt_s,
        ];
        self.state.p_m[0] += 0.5 * (v0[0] + v1[0]) * dt_s;
        self.state.p_m[1] += 0.5 * (v0[1] + v1[1]) * dt_s;
        self.state.v_m_s = v1;
        self.prev_accel_nav = Some(a);
    }

    /// Zero velocity: stand still (velocity 0, position kept).
    #[inline]
    pub fn hold_still(&mut self, accel_trolley_m_s2: [f64; 2]) {
        self.state.v_m_s = [0.0; 2];
        self.prev_accel_nav = Some(self.to_nav(accel_trolley_m_s2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
