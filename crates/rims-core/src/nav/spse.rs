//! Stage 2 — the static part of the systematic error (SPSE): every raw sample is corrected
//! with its sensor's calibrated model, `true = matrix⁻¹ · (raw − bias)`
//! ([`crate::setup::ErrorModel`], conventions in [`crate::frames`]).

use crate::sample::ImuSample;
use crate::setup::{ErrorModel, Setup, SetupError};
use nalgebra::Vector3;

/// Calibrated error models of both IMUs (gyro and accelerometer), inverses precomputed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpseCorrector {
    gyro: [ErrorModel; 2],
    accel: [ErrorModel; 2],
}

/// One IMU sample after the SPSE correction, still in the body frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CorrectedImu {
    /// Angular rate, body frame, rad/s.
    pub gyro_body_rad_s: Vector3<f64>,
    /// Specific force, body frame, m/s².
    pub accel_body_m_s2: Vector3<f64>,
}

impl SpseCorrector {
    /// The models from the setup (errors name the offending key).
    pub fn from_setup(setup: &Setup) -> Result<Self, SetupError> {
        let model = |i: usize, gyro: bool| {
            let imu = setup.imu(i);
            let (m, key) = if gyro {
                (imu.gyro_model(), "gyro_matrix")
            } else {
                (imu.accel_model(), "accel_matrix")
            };
            m.map_err(|reason| SetupError::Invalid {
                key: format!("imu{}.{key}", i + 1),
                reason,
            })
        };
        Ok(Self {
            gyro: [model(0, true)?, model(1, true)?],
            accel: [model(0, false)?, model(1, false)?],
        })
    }

    /// No correction (identity models).
    pub fn identity() -> Self {
        Self {
            gyro: [ErrorModel::identity(); 2],
            accel: [ErrorModel::identity(); 2],
        }
    }

    /// Correct a raw sample of IMU `index` (0 = IMU1, 1 = IMU2).
    #[inline]
    pub fn correct(&self, index: usize, raw: &ImuSample) -> CorrectedImu {
        CorrectedImu {
            gyro_body_rad_s: self.gyro[index].correct(&raw.gyro_body_rad_s),
            accel_body_m_s2: self.accel[index].correct(&raw.accel_body_m_s2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::TimestampNs;
    use nalgebra::Matrix3;

    #[test]
    fn inverts_a_known_model() {
        let mut c = SpseCorrector::identity();
        c.accel[1] = ErrorModel::new(
            Matrix3::new(1.01, 0.002, 0.0, 0.0, 0.99, 0.001, 0.003, 0.0, 1.0),
            Vector3::new(0.05, -0.02, 0.1),
        )
        .unwrap();
        let truth = Vector3::new(0.2, -0.1, 9.81);
        let raw = ImuSample {
            t: TimestampNs(0),
            gyro_body_rad_s: Vector3::zeros(),
            accel_body_m_s2: c.accel[1].distort(&truth),
        };
        let out = c.correct(1, &raw);
        assert!((out.accel_body_m_s2 - truth).norm() < 1e-12);
    }
}
