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
    planar: [Planar; 2],
}

/// The rows of the inverse models the planar pipeline needs: the gyro's z row and the
/// accelerometer's x and y rows, with the biases.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Planar {
    gyro_z_row: [f64; 3],
    gyro_bias: [f64; 3],
    /// The accelerometer's x and y rows by columns, (x, y) pairs (the two rows on lanes).
    accel_cols: [[f64; 2]; 3],
    accel_bias: [f64; 3],
}

/// One IMU sample after the SPSE correction, reduced to what the planar pipeline uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarImu {
    /// z angular rate, body frame, rad/s.
    pub gyro_z_rad_s: f64,
    /// x and y specific force, body frame, m/s².
    pub accel_xy_m_s2: [f64; 2],
}

impl Planar {
    fn new(gyro: &ErrorModel, accel: &ErrorModel) -> Self {
        // the inverse's columns, bit for bit: a model with the same matrix and no bias
        // corrects a unit vector to one column of the very inverse `correct` applies
        let inv = |m: &ErrorModel| {
            let z = ErrorModel::new(m.matrix, Vector3::zeros()).expect("a valid model's matrix");
            let c = [
                z.correct(&Vector3::x()),
                z.correct(&Vector3::y()),
                z.correct(&Vector3::z()),
            ];
            let row = |i: usize| [c[0][i], c[1][i], c[2][i]];
            [row(0), row(1), row(2)]
        };
        let (g, a) = (inv(gyro), inv(accel));
        Self {
            gyro_z_row: g[2],
            gyro_bias: [gyro.bias.x, gyro.bias.y, gyro.bias.z],
            accel_cols: [[a[0][0], a[1][0]], [a[0][1], a[1][1]], [a[0][2], a[1][2]]],
            accel_bias: [accel.bias.x, accel.bias.y, accel.bias.z],
        }
    }
}

#[inline]
fn dot(row: &[f64; 3], raw: &Vector3<f64>, bias: &[f64; 3]) -> f64 {
    // the order of nalgebra's `Matrix3 * Vector3` (column by column), so the result is
    // bit-identical to the full correction
    let d = [raw.x - bias[0], raw.y - bias[1], raw.z - bias[2]];
    row[0] * d[0] + row[1] * d[1] + row[2] * d[2]
}

/// [`dot`] of two rows at once, given as the columns `cols` (lane 0 the first row's), the
/// same operations lane by lane.
#[inline]
fn dot2(cols: &[[f64; 2]; 3], raw: &Vector3<f64>, bias: &[f64; 3]) -> [f64; 2] {
    use crate::dsp::lanes::F2;
    let d = [raw.x - bias[0], raw.y - bias[1], raw.z - bias[2]];
    let c = |j: usize| F2::new(cols[j][0], cols[j][1]);
    let r = c(0) * F2::splat(d[0]) + c(1) * F2::splat(d[1]) + c(2) * F2::splat(d[2]);
    [r.lo(), r.hi()]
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
        Ok(Self::from_models(
            [model(0, true)?, model(1, true)?],
            [model(0, false)?, model(1, false)?],
        ))
    }

    fn from_models(gyro: [ErrorModel; 2], accel: [ErrorModel; 2]) -> Self {
        Self {
            gyro,
            accel,
            planar: [
                Planar::new(&gyro[0], &accel[0]),
                Planar::new(&gyro[1], &accel[1]),
            ],
        }
    }

    /// No correction (identity models).
    pub fn identity() -> Self {
        Self::from_models([ErrorModel::identity(); 2], [ErrorModel::identity(); 2])
    }

    /// [`SpseCorrector::correct`] reduced to the z rate and the x, y specific force (the
    /// same values, bit for bit, at a third of the cost).
    #[inline]
    pub fn correct_planar(&self, index: usize, raw: &ImuSample) -> PlanarImu {
        let p = &self.planar[index];
        PlanarImu {
            gyro_z_rad_s: dot(&p.gyro_z_row, &raw.gyro_body_rad_s, &p.gyro_bias),
            accel_xy_m_s2: dot2(&p.accel_cols, &raw.accel_body_m_s2, &p.accel_bias),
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
        let c = SpseCorrector::identity();
        let m = ErrorModel::new(
            Matrix3::new(1.01, 0.002, 0.0, 0.0, 0.99, 0.001, 0.003, 0.0, 1.0),
            Vector3::new(0.05, -0.02, 0.1),
        )
        .unwrap();
        let c = SpseCorrector::from_models([c.gyro[0], m], [c.accel[0], m]);
        let truth = Vector3::new(0.2, -0.1, 9.81);
        let raw = ImuSample {
            t: TimestampNs(0),
            gyro_body_rad_s: Vector3::zeros(),
            accel_body_m_s2: c.accel[1].distort(&truth),
        };
        let out = c.correct(1, &raw);
        assert!((out.accel_body_m_s2 - truth).norm() < 1e-12);
    }

    /// The planar correction equals the full one bit for bit.
    #[test]
    fn planar_correction_is_the_full_one() {
        let g = ErrorModel::new(
            Matrix3::new(1.003, -2e-4, 7e-4, 3e-4, 0.998, -1e-3, 5e-4, 2e-4, 1.0011),
            Vector3::new(1e-3, -2e-3, 4e-4),
        )
        .unwrap();
        let a = ErrorModel::new(
            Matrix3::new(
                0.99, 0.002, -0.001, 0.0015, 1.01, 0.001, 0.003, -0.002, 1.002,
            ),
            Vector3::new(0.05, -0.02, 0.1),
        )
        .unwrap();
        let c = SpseCorrector::from_models([g, a], [a, g]);
        let mut x = 0.3_f64;
        for _ in 0..1000 {
            let mut v = [0.0; 6];
            for e in &mut v {
                x = (x * 7919.0 + 0.618_033_988_7).fract();
                *e = (x - 0.5) * 20.0;
            }
            let raw = ImuSample {
                t: TimestampNs(0),
                gyro_body_rad_s: Vector3::new(v[0], v[1], v[2]),
                accel_body_m_s2: Vector3::new(v[3], v[4], v[5]),
            };
            for i in 0..2 {
                let full = c.correct(i, &raw);
                let p = c.correct_planar(i, &raw);
                assert_eq!(p.gyro_z_rad_s.to_bits(), full.gyro_body_rad_s.z.to_bits());
                assert_eq!(
                    p.accel_xy_m_s2[0].to_bits(),
                    full.accel_body_m_s2.x.to_bits()
                );
                assert_eq!(
                    p.accel_xy_m_s2[1].to_bits(),
                    full.accel_body_m_s2.y.to_bits()
                );
            }
        }
    }
}
