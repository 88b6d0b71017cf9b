//! Exact rigid-body kinematics of a sensor on a turning platform on a moving trolley.
//!
//! Frames and signs are those of [`rims_core::frames`]. The trolley frame `T` may be tilted
//! against local level by a constant roll/pitch (fixed in the trolley, like a rig that does
//! not sit level on its wheels); the trolley turns at ψ̇ about the *vertical*. The sensor sits
//! at `p = c + Rz(θ')·r` in `T` (platform axis `c`, lever arm `r` in the body frame,
//! `θ' = θ + mounting yaw`). Its specific force, in the body frame, is
//!
//! ```text
//! a_T = a_ref + Ω̇ × p + Ω × (Ω × p) + 2 Ω × v_rel + a_rel         (inertial acceleration)
//!       Ω = ψ̇·k, Ω̇ = ψ̈·k, k = the vertical in T
//!       v_rel = θ̇ ẑ × ρ, a_rel = θ̈ ẑ × ρ − θ̇² ρ_xy, ρ = Rz(θ')·r
//! f_body = Rz(θ')ᵀ · (a_T + g·k)                                   (specific force, +g up)
//! ω_body = Rz(θ')ᵀ · (ψ̇·k + θ̇ ẑ + ω_earth,T)
//! ```
//!
//! so it contains the trolley's forward and centripetal acceleration, the tangential and
//! centripetal terms of the trolley's yaw at the platform position and at the lever arm, and
//! the platform's centripetal (`−θ̇² r`), tangential (`θ̈ ẑ × r`) and Coriolis (`−2ψ̇θ̇ r`)
//! terms. Gravity has no x/y part only when the tilt is zero. All of it is allocation-free.

use nalgebra::{Matrix3, Rotation3, Vector2, Vector3};

use crate::course::TrolleyState;
use crate::platform::PlatformState;

/// Earth rotation rate, rad/s (WGS-84).
pub const EARTH_RATE_RAD_S: f64 = 7.292_115e-5;

/// Where one sensor sits on its platform.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorMount {
    /// Platform axis in the trolley frame, m (z = 0: the trolley reference plane).
    pub platform_position_trolley_m: Vector3<f64>,
    /// Sensor origin from the platform axis, body frame, m.
    pub lever_arm_body_m: Vector3<f64>,
    /// True body x lies this far counter-clockwise from where the step count puts it, rad.
    pub mounting_yaw_rad: f64,
}

impl SensorMount {
    /// A sensor at `lever_arm_body_m` on a platform at `platform_position_m` (trolley x, y).
    pub fn new(
        platform_position_m: Vector2<f64>,
        lever_arm_body_m: Vector3<f64>,
        mounting_yaw_rad: f64,
    ) -> Self {
        Self {
            platform_position_trolley_m: Vector3::new(
                platform_position_m.x,
                platform_position_m.y,
                0.0,
            ),
            lever_arm_body_m,
            mounting_yaw_rad,
        }
    }
}

/// Constant attitude of the trolley frame against local level, and the environment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Environment {
    /// `trolley_from_level`: rotates level-heading-frame vectors into the (tilted) trolley
    /// frame; identity when level.
    pub trolley_from_level: Matrix3<f64>,
    /// The vertical (up) expressed in the trolley frame.
    pub up_trolley: Vector3<f64>,
    /// Gravity magnitude, m/s².
    pub gravity_m_s2: f64,
    /// Earth rate in the navigation frame (east, north, up), rad/s; zero to leave it out.
    pub earth_rate_nav_rad_s: Vector3<f64>,
}

impl Environment {
    /// A level trolley, no earth rate.
    pub fn level(gravity_m_s2: f64) -> Self {
        Self::new(0.0, 0.0, gravity_m_s2, None)
    }

    /// A trolley rolled by `roll_rad` about its x axis then pitched by `pitch_rad` about its
    /// y axis (`level_from_trolley = Rx(roll)·Ry(pitch)`), with the earth rate at
    /// `latitude_rad` when given.
    pub fn new(
        roll_rad: f64,
        pitch_rad: f64,
        gravity_m_s2: f64,
        latitude_rad: Option<f64>,
    ) -> Self {
        let level_from_trolley = Rotation3::from_axis_angle(&Vector3::x_axis(), roll_rad)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_rad);
        let trolley_from_level = level_from_trolley.inverse().into_inner();
        let earth = latitude_rad.map_or(Vector3::zeros(), |lat| {
            EARTH_RATE_RAD_S * Vector3::new(0.0, lat.cos(), lat.sin())
        });
        Self {
            trolley_from_level,
            up_trolley: trolley_from_level * Vector3::z(),
            gravity_m_s2,
            earth_rate_nav_rad_s: earth,
        }
    }
}

/// What an error-free IMU would measure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BodyTruth {
    /// Angular rate, body frame, rad/s.
    pub gyro_body_rad_s: Vector3<f64>,
    /// Specific force, body frame, m/s².
    pub accel_body_m_s2: Vector3<f64>,
}

/// The exact angular rate and specific force of a sensor (see the module docs).
#[inline]
pub fn body_truth(
    trolley: &TrolleyState,
    platform: &PlatformState,
    mount: &SensorMount,
    env: &Environment,
) -> BodyTruth {
    let theta = platform.angle_rad + mount.mounting_yaw_rad;
    let (sin, cos) = theta.sin_cos();
    let r = &mount.lever_arm_body_m;
    // ρ = Rz(θ')·r in the trolley frame
    let rho = Vector3::new(cos * r.x - sin * r.y, sin * r.x + cos * r.y, r.z);
    let p = mount.platform_position_trolley_m + rho;
    let k = env.up_trolley;
    let omega = trolley.yaw_rate_rad_s * k;
    let omega_dot = trolley.yaw_accel_rad_s2 * k;
    let (td, tdd) = (platform.rate_rad_s, platform.accel_rad_s2);
    let z_cross_rho = Vector3::new(-rho.y, rho.x, 0.0);
    let v_rel = td * z_cross_rho;
    let a_rel = tdd * z_cross_rho - td * td * Vector3::new(rho.x, rho.y, 0.0);
    let a_level = trolley.accel_level_m_s2();
    let a_ref = env.trolley_from_level * Vector3::new(a_level.x, a_level.y, 0.0);
    let a = a_ref
        + omega_dot.cross(&p)
        + omega.cross(&omega.cross(&p))
        + 2.0 * omega.cross(&v_rel)
        + a_rel;
    let f_trolley = a + env.gravity_m_s2 * k;
    let mut w_trolley = omega + Vector3::new(0.0, 0.0, td);
    if env.earth_rate_nav_rad_s != Vector3::zeros() {
        let (sp, cp) = trolley.heading_rad.sin_cos();
        let e = &env.earth_rate_nav_rad_s;
        // level-heading frame = Rz(ψ)ᵀ · nav
        let e_level = Vector3::new(cp * e.x + sp * e.y, -sp * e.x + cp * e.y, e.z);
        w_trolley += env.trolley_from_level * e_level;
    }
    // body = Rz(θ')ᵀ · trolley
    let to_body =
        |v: Vector3<f64>| Vector3::new(cos * v.x + sin * v.y, -sin * v.x + cos * v.y, v.z);
    BodyTruth {
        gyro_body_rad_s: to_body(w_trolley),
        accel_body_m_s2: to_body(f_trolley),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use std::f64::consts::PI;

    const G: f64 = 9.81;

    fn rest() -> TrolleyState {
        TrolleyState::at_rest(Vector2::zeros(), 0.3, 0.0)
    }

    #[test]
    fn static_level_imu_reads_plus_g_on_z() {
        let mount = SensorMount::new(Vector2::new(0.0, 0.25), Vector3::zeros(), 0.0);
        let t = body_truth(
            &rest(),
            &PlatformState::default(),
            &mount,
            &Environment::level(G),
        );
        assert!((t.accel_body_m_s2 - Vector3::new(0.0, 0.0, G)).norm() < 1e-15);
        assert!(t.gyro_body_rad_s.norm() < 1e-15);
    }

    #[test]
    fn spinning_platform_reads_centripetal_toward_the_axis() {
        let (w, r) = (2.0 * PI, Vector3::new(0.011, 0.004, 0.0));
        let mount = SensorMount::new(Vector2::new(0.0, -0.25), r, 0.0);
        for angle in [0.0, 1.0, 2.5, 100.0] {
            let p = PlatformState {
                angle_rad: angle,
                rate_rad_s: w,
                accel_rad_s2: 0.0,
            };
            let t = body_truth(&rest(), &p, &mount, &Environment::level(G));
            let expect = Vector3::new(-w * w * r.x, -w * w * r.y, G);
            assert!((t.accel_body_m_s2 - expect).norm() < 1e-12, "{angle}");
            assert!((t.gyro_body_rad_s - Vector3::new(0.0, 0.0, w)).norm() < 1e-15);
        }
        // tangential: θ̈ ẑ × r in the body frame
        let p = PlatformState {
            angle_rad: 0.7,
            rate_rad_s: 0.0,
            accel_rad_s2: 3.0,
        };
        let t = body_truth(&rest(), &p, &mount, &Environment::level(G));
        let expect = Vector3::new(-3.0 * r.y, 3.0 * r.x, G);
        assert!((t.accel_body_m_s2 - expect).norm() < 1e-12);
    }

    #[test]
    fn gyro_z_is_yaw_rate_plus_platform_rate_and_turning_terms() {
        // trolley on an arc of radius R at speed v: ψ̇ = v/R; sensor on the axis at c
        let (v, radius) = (0.4, 1.0);
        let trolley = TrolleyState {
            position_nav_m: Vector2::zeros(),
            heading_rad: 0.0,
            distance_m: 0.0,
            speed_m_s: v,
            accel_m_s2: 0.0,
            yaw_rate_rad_s: v / radius,
            yaw_accel_rad_s2: 0.0,
        };
        let c = Vector2::new(0.1, 0.25);
        let mount = SensorMount::new(c, Vector3::zeros(), 0.0);
        let p = PlatformState {
            angle_rad: PI / 2.0,
            rate_rad_s: -2.0 * PI,
            accel_rad_s2: 0.0,
        };
        let t = body_truth(&trolley, &p, &mount, &Environment::level(G));
        assert!((t.gyro_body_rad_s.z - (v / radius - 2.0 * PI)).abs() < 1e-15);
        // point c on the turning trolley: a = (0, v ψ̇) − ψ̇² c, in trolley frame
        let psi_dot = v / radius;
        let a_t = Vector2::new(0.0, v * psi_dot) - psi_dot * psi_dot * c;
        // body x = trolley y at θ = 90°: body = Rz(−90°)·trolley = (a_y, −a_x)
        assert!((t.accel_body_m_s2.x - a_t.y).abs() < 1e-12);
        assert!((t.accel_body_m_s2.y + a_t.x).abs() < 1e-12);
    }

    #[test]
    fn coriolis_term_is_minus_two_psi_dot_theta_dot_r() {
        let psi_dot = 0.3;
        let trolley = TrolleyState {
            yaw_rate_rad_s: psi_dot,
            ..rest()
        };
        let r = Vector3::new(0.02, 0.0, 0.0);
        let mount = SensorMount::new(Vector2::zeros(), r, 0.0);
        let w = 5.0;
        let p = PlatformState {
            angle_rad: 0.0,
            rate_rad_s: w,
            accel_rad_s2: 0.0,
        };
        let t = body_truth(&trolley, &p, &mount, &Environment::level(G));
        // total body rate about the axis is ψ̇ + θ̇: centripetal (ψ̇ + θ̇)² r
        let expect = -(psi_dot + w).powi(2) * r.x;
        assert!((t.accel_body_m_s2.x - expect).abs() < 1e-12);
    }

    #[test]
    fn tilt_leaks_gravity_and_earth_rate_is_seen() {
        let roll = 0.03_f64.to_radians();
        let env = Environment::new(roll, 0.0, G, Some(45f64.to_radians()));
        let mount = SensorMount::new(Vector2::zeros(), Vector3::zeros(), 0.0);
        let t = body_truth(&rest(), &PlatformState::default(), &mount, &env);
        // rolled right side down by +roll about x: up in trolley = (0, sin, cos)
        assert!((t.accel_body_m_s2.y - G * roll.sin()).abs() < 1e-12);
        assert!((t.accel_body_m_s2.norm() - G).abs() < 1e-12);
        assert!((t.gyro_body_rad_s.norm() - EARTH_RATE_RAD_S).abs() < 1e-15);
        // heading 0.3 rad: north rate has a level-frame y part cos(0.3)·cos φ, tilted away
        let lat = 45f64.to_radians();
        let expect_z =
            EARTH_RATE_RAD_S * (lat.sin() * roll.cos() - lat.cos() * 0.3f64.cos() * roll.sin());
        assert!((t.gyro_body_rad_s.z - expect_z).abs() < 1e-18);
    }
}
