//! An IMU taken off its mount and turned by hand, as in a calibration cube standing on its
//! platform: the sensor's body frame `S` turns against the platform body frame `B` (where
//! [`crate::body_truth`] puts it) by `platform_from_sensor(t)`. With the move's relative rate
//! `ω_rel` (sensor frame) the sensor measures
//!
//! ```text
//! ω_S = Rᵀ ω_B + ω_rel        f_S = Rᵀ f_B        R = platform_from_sensor(t)
//! ```
//!
//! (the cube's own lever arm is left out, as in [`crate::calibration`]). Each move is a
//! rotation about one sensor-frame axis with a raised-cosine angle profile, so rate and
//! attitude are continuous.

use crate::kinematics::BodyTruth;
use nalgebra::{Rotation3, Unit, UnitQuaternion, Vector3};
use std::f64::consts::PI;

/// The sensor's attitude on its platform: a rest, or one move from a rest to the next.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reorientation {
    /// Attitude before the move (`platform_from_sensor`).
    start: Rotation3<f64>,
    /// Axis of the move, sensor frame.
    axis_sensor: Unit<Vector3<f64>>,
    /// Angle of the move, rad (0: resting at `start`).
    angle_rad: f64,
    /// Start of the move, s after the simulation start.
    t0_s: f64,
    /// Duration of the move, s.
    duration_s: f64,
}

impl Default for Reorientation {
    fn default() -> Self {
        Self::mounted()
    }
}

impl Reorientation {
    /// On the mount: the sensor frame is the platform body frame.
    pub fn mounted() -> Self {
        Self {
            start: Rotation3::identity(),
            axis_sensor: Vector3::z_axis(),
            angle_rad: 0.0,
            t0_s: 0.0,
            duration_s: 0.0,
        }
    }

    /// From the attitude at `t0_s` (this one's, wherever its move is), turn by `angle_rad`
    /// about `axis_sensor` (sensor frame) over `duration_s`.
    pub fn then_turn(
        &self,
        t0_s: f64,
        axis_sensor: Unit<Vector3<f64>>,
        angle_rad: f64,
        duration_s: f64,
    ) -> Self {
        Self {
            start: self.at(t0_s).0,
            axis_sensor,
            angle_rad,
            t0_s,
            duration_s: duration_s.max(0.0),
        }
    }

    /// From the attitude at `t0_s`, the shortest turn to `platform_from_sensor` over
    /// `duration_s`.
    pub fn then_to(
        &self,
        t0_s: f64,
        platform_from_sensor: Rotation3<f64>,
        duration_s: f64,
    ) -> Self {
        let from = self.at(t0_s).0;
        let delta = from.inverse() * platform_from_sensor;
        // through the quaternion: a half turn has no antisymmetric part to read the axis
        // from (`Rotation3::axis_angle` gives none or a wrong one), its vector part is unit
        let (axis, angle) = UnitQuaternion::from_rotation_matrix(&delta)
            .axis_angle()
            .unwrap_or((Vector3::z_axis(), 0.0));
        self.then_turn(t0_s, axis, angle, duration_s)
    }

    /// The attitude after the move.
    pub fn end(&self) -> Rotation3<f64> {
        self.start * Rotation3::from_axis_angle(&self.axis_sensor, self.angle_rad)
    }

    /// Whether the sensor is on its mount for good (nothing to apply).
    pub fn is_mounted(&self) -> bool {
        self.angle_rad == 0.0 && self.start == Rotation3::identity()
    }

    /// `(platform_from_sensor, relative rate in the sensor frame)` at `t_s`.
    #[inline]
    pub fn at(&self, t_s: f64) -> (Rotation3<f64>, Vector3<f64>) {
        if self.angle_rad == 0.0 || t_s <= self.t0_s {
            return (self.start, Vector3::zeros());
        }
        if self.duration_s <= 0.0 || t_s >= self.t0_s + self.duration_s {
            return (self.end(), Vector3::zeros());
        }
        let u = (t_s - self.t0_s) / self.duration_s;
        let s = 0.5 - 0.5 * (PI * u).cos();
        let ds = 0.5 * PI * (PI * u).sin() / self.duration_s;
        (
            self.start * Rotation3::from_axis_angle(&self.axis_sensor, self.angle_rad * s),
            self.axis_sensor.into_inner() * (self.angle_rad * ds),
        )
    }

    /// What the turned sensor measures at `t_s` given what it would on the mount.
    #[inline]
    pub fn apply(&self, t_s: f64, mounted: &BodyTruth) -> BodyTruth {
        let (r, rate) = self.at(t_s);
        let sensor_from_platform = r.inverse();
        BodyTruth {
            gyro_body_rad_s: sensor_from_platform * mounted.gyro_body_rad_s + rate,
            accel_body_m_s2: sensor_from_platform * mounted.accel_body_m_s2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, TAU};

    #[test]
    fn moves_integrate_to_their_attitude() {
        let up = BodyTruth {
            gyro_body_rad_s: Vector3::zeros(),
            accel_body_m_s2: Vector3::new(0.0, 0.0, 9.8),
        };
        let x_up = Rotation3::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2);
        let r = Reorientation::mounted().then_to(1.0, x_up, 2.0);
        // before: mounted; after: x up
        assert!((r.apply(0.5, &up).accel_body_m_s2 - up.accel_body_m_s2).norm() < 1e-12);
        let f = r.apply(3.5, &up).accel_body_m_s2;
        assert!((f - Vector3::new(9.8, 0.0, 0.0)).norm() < 1e-9, "{f}");
        // the relative rate integrates to the angle
        let dt = 1e-4;
        let mut angle = Vector3::zeros();
        let mut t = 1.0;
        while t < 3.0 {
            angle += r.at(t + 0.5 * dt).1 * dt;
            t += dt;
        }
        assert!((angle.norm() - FRAC_PI_2).abs() < 1e-6, "{angle}");
        // a whole turn about the vertical comes back to x up
        let v = r.end().inverse() * Vector3::z_axis().into_inner();
        let t2 = r.then_turn(5.0, Unit::new_normalize(v), TAU, 3.0);
        assert!((t2.end().matrix() - r.end().matrix()).norm() < 1e-9);
        assert!(t2.at(6.5).1.norm() > 1.0);
        // a half turn after a whole one (rounding noise in the attitude) lands on the pose
        let y_down = Rotation3::from_axis_angle(&Vector3::x_axis(), -FRAC_PI_2);
        let y_up = Rotation3::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        let r = Reorientation::mounted().then_to(0.0, y_up, 1.0);
        let v = r.end().inverse() * Vector3::z();
        let r = r.then_turn(2.0, Unit::new_normalize(v), TAU, 2.0);
        for target in [y_down, y_up, Rotation3::identity()] {
            let r2 = r.then_to(5.0, target, 1.0);
            assert!(
                (r2.end().matrix() - target.matrix()).norm() < 1e-9,
                "{target:?}"
            );
        }
    }
}
