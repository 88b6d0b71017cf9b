//! Stage 5 — counter-rotation fusion of the z gyros and the combination of the two IMUs.
//!
//! With `ω_z,i = ψ̇ + θ̇_i` ([`crate::frames`]), the pair gives the platform rate
//! `ω_rot = (ω_z,1 − ω_z,2)/2` (paper eq. 4) and the trolley's turn rate
//! `ω_motion = ω_z,1 − ω_rot = (ω_z,1 + ω_z,2)/2` (eq. 5), via
//! [`crate::frames::split_counter_rotation`]. Any gyro error proportional to the platform
//! rate with opposite sign on the two platforms cancels exactly in `ω_motion`. The
//! single-IMU heading rate is `ω_z,1 − θ̇_1` with `θ̇_1` from the step counts.
//!
//! An accelerometer at trolley-frame position `P` on a trolley turning at `ψ̇` sees, besides
//! the acceleration of the trolley origin, the turning terms `ψ̈ ẑ×P − ψ̇² P`
//! ([`turning_accel_trolley`]). For the pair at `±baseline/2` they cancel in the mean, which
//! is the acceleration of the baseline's midpoint `M`; [`origin_accel_from_point`] moves any
//! point's acceleration to the trolley origin.

pub use crate::frames::split_counter_rotation;

/// Turning acceleration `ψ̈ ẑ×P − ψ̇² P` of a point at trolley-frame position `p_m`, m/s².
#[inline]
pub fn turning_accel_trolley(p_m: [f64; 2], psi_dot_rad_s: f64, psi_ddot_rad_s2: f64) -> [f64; 2] {
    let w2 = psi_dot_rad_s * psi_dot_rad_s;
    [
        -psi_ddot_rad_s2 * p_m[1] - w2 * p_m[0],
        psi_ddot_rad_s2 * p_m[0] - w2 * p_m[1],
    ]
}

/// Acceleration of the trolley origin from that of a point at `p_m` (trolley frame).
///
/// The formula holds in any frame turning at `psi_dot_rad_s` about z: the front end applies
/// it in each IMU's body frame, with the body-frame lever arm and the IMU's own z rate, to
/// move the sensor's specific force to its platform axis.
#[inline]
pub fn origin_accel_from_point(
    accel_point_trolley_m_s2: [f64; 2],
    p_m: [f64; 2],
    psi_dot_rad_s: f64,
    psi_ddot_rad_s2: f64,
) -> [f64; 2] {
    let t = turning_accel_trolley(p_m, psi_dot_rad_s, psi_ddot_rad_s2);
    [
        accel_point_trolley_m_s2[0] - t[0],
        accel_point_trolley_m_s2[1] - t[1],
    ]
}

/// Mean of the two IMUs' trolley-frame horizontal accelerations: the acceleration of the
/// baseline's midpoint, with the turning terms at `±baseline/2` cancelled.
#[inline]
pub fn pair_mean(a1: [f64; 2], a2: [f64; 2]) -> [f64; 2] {
    [0.5 * (a1[0] + a2[0]), 0.5 * (a1[1] + a2[1])]
}

/// Smoothing of the turn rate used for the turning terms of an off-centre point, s.
pub(crate) const TURN_RATE_SMOOTHING_S: f64 = 0.1;

#[cfg(test)]
mod tests {
    use super::*;

    /// Opposite-sign rotation-correlated gyro errors (`±k·ω_r`, plus a common turn rate)
    /// cancel exactly in the pair, while IMU1 alone keeps `k·ω_r`.
    #[test]
    fn opposite_sign_rotation_errors_cancel_in_the_pair() {
        for &(psi_dot, wr, k) in &[
            (0.1, std::f64::consts::TAU, 6e-5),
            (-0.3, 3.0, -2e-4),
            (0.0, 25.1, 1e-3),
        ] {
            let w1 = psi_dot + wr + k * wr;
            let w2 = psi_dot - wr - k * wr;
            let (rot, motion) = split_counter_rotation(w1, w2);
            assert_eq!(motion, 0.5 * (w1 + w2));
            assert!((motion - psi_dot).abs() < 1e-15, "{motion} vs {psi_dot}");
            assert!((rot - wr * (1.0 + k)).abs() < 1e-12);
            let single = w1 - wr;
            assert!((single - psi_dot - k * wr).abs() < 1e-12);
        }
    }

    #[test]
    fn turning_terms_cancel_at_symmetric_baseline() {
        let (w, wd) = (0.4, -0.3);
        let p1 = [0.0, 0.25];
        let p2 = [0.0, -0.25];
        let a_origin = [0.1, w * 0.35];
        let t1 = turning_accel_trolley(p1, w, wd);
        let t2 = turning_accel_trolley(p2, w, wd);
        let a1 = [a_origin[0] + t1[0], a_origin[1] + t1[1]];
        let a2 = [a_origin[0] + t2[0], a_origin[1] + t2[1]];
        let m = pair_mean(a1, a2);
        assert!((m[0] - a_origin[0]).abs() < 1e-15 && (m[1] - a_origin[1]).abs() < 1e-15);
        // centripetal points inwards: at the left point (+y) while turning, −ψ̇²·P
        assert!((t1[1] + w * w * 0.25).abs() < 1e-15);
        let back = origin_accel_from_point(a1, p1, w, wd);
        assert!((back[0] - a_origin[0]).abs() < 1e-15);
    }
}
