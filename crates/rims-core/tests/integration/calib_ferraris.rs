//! Calibration of a real IMU from the imucal example Ferraris session (six static poses and
//! one 360° turn about each axis, 102.4 Hz): the automatic static detection must find the
//! six poses of the session's own section list, and the fit must be plausible with small
//! residuals.

use crate::allan_support;

use nalgebra::Vector3;
use rims_core::calib::{calibrate, AccelMethod, CalibrationOptions};
use rims_core::sample::ImuSample;
use rims_core::time::TimestampNs;

#[test]
fn ferraris_session_calibrates() {
    let Some(s) = allan_support::load_ferraris() else {
        return;
    };
    let samples: Vec<ImuSample> = s
        .gyro_rad_s
        .iter()
        .zip(&s.accel_m_s2)
        .enumerate()
        .map(|(k, (g, a))| ImuSample {
            t: TimestampNs((k as f64 * 1e9 / s.rate_hz).round() as u64),
            gyro_body_rad_s: Vector3::from(*g),
            accel_body_m_s2: Vector3::from(*a),
        })
        .collect();
    // Erlangen, about 49.6° N: g ≈ 9.8105 m/s² (the exact value only scales the matrix).
    let mut opts = CalibrationOptions::default();
    opts.accel.gravity_m_s2 = 9.8105;
    let rep = calibrate(&samples, None, &opts).unwrap();
    let det = &rep.detection;
    eprintln!(
        "{} static intervals (thresholds {:.4} m/s², {:.5} rad/s)",
        det.intervals.len(),
        det.accel_threshold_m_s2,
        det.gyro_threshold_rad_s
    );
    for iv in &det.intervals {
        eprintln!("  {}..{} {:?}", iv.start, iv.end, iv.mean_accel_m_s2);
    }
    // Every listed pose overlaps a detected interval for most of its length.
    for (name, a, b) in s.sections.iter().filter(|x| !x.0.ends_with("rot")) {
        let best = det
            .intervals
            .iter()
            .map(|iv| iv.end.min(*b).saturating_sub(iv.start.max(*a)))
            .max()
            .unwrap_or(0);
        assert!(
            best * 2 > b - a,
            "pose {name} ({a}..{b}) not detected: {best} samples overlap"
        );
    }
    let acc = rep.accel.as_ref().unwrap();
    assert_eq!(acc.method, AccelMethod::SixPosition, "{acc:?}");
    eprintln!(
        "accel matrix {:?}\naccel bias {:?} ± {:?}",
        acc.matrix, acc.bias_m_s2, acc.bias_std_m_s2
    );
    eprintln!(
        "residuals {:?} (rms {:.2e})",
        acc.residuals_m_s2, acc.rms_residual_m_s2
    );
    // Plausible for a consumer MEMS accelerometer: scale within 5 %, cross-axis terms under
    // 3 %, bias under 1 m/s²; the six poses then agree on |g| to 10 mg.
    for i in 0..3 {
        assert!(
            (acc.matrix[i][i] - 1.0).abs() < 0.05,
            "scale {i}: {}",
            acc.matrix[i][i]
        );
        for j in 0..3 {
            if i != j {
                assert!(
                    acc.matrix[i][j].abs() < 0.03,
                    "cross {i}{j}: {}",
                    acc.matrix[i][j]
                );
            }
        }
        assert!(acc.bias_m_s2[i].abs() < 1.0, "bias {i}");
    }
    assert!(
        acc.rms_residual_m_s2 < 0.1,
        "rms residual {}",
        acc.rms_residual_m_s2
    );
    // Gyro bias matches the raw static means (≈ −0.6, −0.37, 0.06 °/s).
    let deg = 1f64.to_radians();
    let gb = rep.gyro_bias.bias_rad_s;
    assert!(
        (gb[0] / deg + 0.60).abs() < 0.02 && (gb[1] / deg + 0.37).abs() < 0.02,
        "{gb:?}"
    );
    // The three turns (x_rot, y_rot, z_rot) are found, each a whole −360° turn about the
    // vertical, and give the gyro matrix (exactly determined by three turns); the pose changes
    // between them are rejected as not being turns about the vertical.
    let used: Vec<_> = rep
        .rotations
        .rotations
        .iter()
        .filter(|r| r.rejected.is_none())
        .collect();
    for r in &rep.rotations.rotations {
        eprintln!(
            "turn {:?}: axis {:?} ref {:.1}° {:?}",
            r.samples,
            r.axis,
            r.reference_angle_rad / deg,
            r.rejected
        );
    }
    assert_eq!(used.len(), 3);
    for ((name, a, b), r) in s
        .sections
        .iter()
        .filter(|x| x.0.ends_with("rot"))
        .zip(&used)
    {
        assert!(
            r.samples[0] <= *a && r.samples[1] >= *b,
            "{name}: {:?}",
            r.samples
        );
        assert!((r.reference_angle_rad / deg + 360.0).abs() < 1e-9, "{name}");
    }
    let m = rep.rotations.matrix.expect("full gyro matrix");
    eprintln!(
        "gyro matrix {m:?}\nresiduals {:?} rad",
        rep.rotations.residuals_rad
    );
    for (i, row) in m.iter().enumerate() {
        assert!((row[i] - 1.0).abs() < 0.06, "gyro scale {i}: {}", row[i]);
    }
    assert!(rep
        .rotations
        .residuals_rad
        .iter()
        .all(|r| r.abs() < 0.5 * deg));
    assert_eq!(rep.gyro_matrix, m);
}
