//! Frames, rotations and **every sign convention of the project**, in one place.
//!
//! Other modules refer here instead of restating conventions.
//!
//! # Frames
//!
//! | frame | symbol | axes |
//! |---|---|---|
//! | navigation (local level) | `nav` | x east, y north, z up |
//! | trolley | `trolley` | x forward, y left, z up |
//! | body of IMU *i* (sensor axes) | `body` | z along the platform's rotation axis (up); x, y turn with the platform |
//!
//! Rotations are named `a_from_b`, so that `v_a = a_from_b * v_b` reads like the maths
//! (`accel_trolley_m_s2 = trolley_from_body * accel_body_m_s2`).
//!
//! # Angles and rates
//!
//! * **Platform angle** `θ_i` (rad): counter-clockwise about +z from the trolley x axis to the
//!   body x axis. `θ_i = 2π · steps_i / steps_per_revolution`; at `steps = 0` (after homing)
//!   body x lies on trolley x. Hence `trolley_from_body = Rz(θ_i)`.
//! * **Platform rate** `θ̇_i` (rad/s), as commanded in `/platforms`: about the platform's +z.
//!   Counter-rotation means opposite signs; by convention IMU1 turns at `+ω_r`, IMU2 at `−ω_r`.
//! * **Heading** `ψ` (rad): counter-clockwise about +z from east (nav x) to the trolley x
//!   axis, so `nav_from_trolley = Rz(ψ)`. `initial_heading_deg` in the setup is `ψ` at start.
//! * A z gyro on platform *i* measures `ω_z,i = ψ̇ + θ̇_i` (plus errors). Therefore
//!   `ω_rot = (ω_z,1 − ω_z,2)/2` is the platform rate and `ω_motion = ω_z,1 − ω_rot` the
//!   trolley's turn rate (paper eqs. 4 and 5). `f_rot = |ω_rot| / 2π` (eq. 3).
//!
//! # Measurements
//!
//! * Accelerometers measure **specific force** `f = a − g` in m/s²; with gravity pointing
//!   down, a level sensor at rest reads `+9.81` on z.
//! * Gyroscopes measure angular rate in rad/s, positive counter-clockwise about each axis
//!   (right-hand rule).
//! * Error model (static part, SPSE): `raw = matrix · true + bias`, so
//!   `true = matrix⁻¹ · (raw − bias)` (see [`crate::setup::ErrorModel`]).
//! * **Lever arm** `r_body` (m): the sensor origin measured from the platform axis, in the
//!   body frame. The sensor sits at `p_trolley = platform_position + Rz(θ) · r_body`; turning
//!   the platform makes it see centripetal `−θ̇² r` and tangential `θ̈ × r` accelerations.
//! * Encoder counts are cumulative ticks, positive when the trolley moves forward (+x).
//! * Timestamps: see [`crate::time`].

use nalgebra::{Rotation3, Vector2, Vector3};

/// Full circle in radians.
pub const TAU: f64 = std::f64::consts::TAU;

/// Rotation about +z by `angle_rad` (counter-clockwise seen from above).
pub fn rot_z(angle_rad: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), angle_rad)
}

/// `trolley_from_body` for a platform at angle `platform_angle_rad` (see the module docs).
pub fn trolley_from_body(platform_angle_rad: f64) -> Rotation3<f64> {
    rot_z(platform_angle_rad)
}

/// `nav_from_trolley` for a trolley heading `heading_rad` (counter-clockwise from east).
pub fn nav_from_trolley(heading_rad: f64) -> Rotation3<f64> {
    rot_z(heading_rad)
}

/// Platform angle in radians from cumulative signed step counts.
pub fn platform_angle_from_steps(steps: i64, steps_per_revolution: u32) -> f64 {
    // Reduce first so the conversion stays exact for very long runs.
    let per_rev = steps_per_revolution as i64;
    let reduced = steps.rem_euclid(per_rev);
    TAU * reduced as f64 / per_rev as f64
}

/// Rotate a planar vector counter-clockwise by an angle given as its cosine and sine.
/// This is the allocation-free, trigonometry-free hot-loop form of `Rz(θ)` on the xy plane.
#[inline]
pub fn rotate_xy(v: Vector2<f64>, cos: f64, sin: f64) -> Vector2<f64> {
    Vector2::new(cos * v.x - sin * v.y, sin * v.x + cos * v.y)
}

/// Wrap an angle to `(-π, π]`.
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let pi = std::f64::consts::PI;
    let mut a = (angle_rad + pi).rem_euclid(TAU) - pi;
    if a <= -pi {
        a += TAU;
    }
    a
}

/// Rotation rate split of a counter-rotating pair (paper eqs. 4 and 5): returns
/// `(ω_rot, ω_motion)` from the z rates of IMU1 (turning at `+ω_r`) and IMU2 (`−ω_r`),
/// both already in rad/s.
#[inline]
pub fn split_counter_rotation(omega_z1_rad_s: f64, omega_z2_rad_s: f64) -> (f64, f64) {
    let omega_rot = 0.5 * (omega_z1_rad_s - omega_z2_rad_s);
    (omega_rot, omega_z1_rad_s - omega_rot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn body_x_at_quarter_turn_is_trolley_y() {
        let v = trolley_from_body(TAU / 4.0) * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-15);
        let w = rotate_xy(Vector2::x(), 0.0, 1.0);
        assert!((w - Vector2::y()).norm() < 1e-15);
    }

    #[test]
    fn steps_to_angle() {
        assert_eq!(platform_angle_from_steps(0, 3200), 0.0);
        assert!((platform_angle_from_steps(800, 3200) - TAU / 4.0).abs() < 1e-15);
        assert!((platform_angle_from_steps(-800, 3200) - 3.0 * TAU / 4.0).abs() < 1e-15);
        assert!(
            (platform_angle_from_steps(3200 * 1_000_000 + 1600, 3200) - TAU / 2.0).abs() < 1e-15
        );
    }

    #[test]
    fn wrap() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-0.5) + 0.5).abs() < 1e-15);
    }

    #[test]
    fn counter_rotation_split() {
        let (psi_dot, wr) = (0.1, 6.0);
        let (rot, motion) = split_counter_rotation(psi_dot + wr, psi_dot - wr);
        assert!((rot - wr).abs() < 1e-15);
        assert!((motion - psi_dot).abs() < 1e-15);
    }
}
