//! Readers for the real recordings in `<repo>/../shared/real-data` used by the Allan and
//! calibration tests, with the same unit conversions as `scripts/gen_allan_reference.py`.
//!
//! The data are never copied into the project. A missing directory fails the test under
//! `CI=true` and skips it (with a printed note) elsewhere.

#![allow(dead_code)] // each test binary uses a subset

use std::io::Read;
use std::path::PathBuf;

/// 1 g in m/s² (the conversion used for files recorded in g).
pub const G: f64 = 9.80665;
/// Degrees to radians.
pub const DEG: f64 = std::f64::consts::PI / 180.0;
/// Arc seconds to radians.
pub const ARCSEC: f64 = std::f64::consts::PI / 648_000.0;

/// `<repo>/../shared/real-data/<rel>`, or `None` (after a note) when it is missing outside CI.
pub fn real_data(rel: &str) -> Option<PathBuf> {
    // `RIMS_REAL_DATA` overrides the repository-relative location (for worktrees elsewhere).
    let root = std::env::var_os("RIMS_REAL_DATA").map_or_else(
        || {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../../shared/real-data"
            ))
        },
        PathBuf::from,
    );
    let p = root.join(rel);
    if p.exists() {
        return Some(p);
    }
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "real data {} is missing (required under CI=true)",
            p.display()
        );
    }
    eprintln!("note: {} is missing; test skipped", p.display());
    None
}

/// Six columns of SI samples: gyro x/y/z rad/s, then accel x/y/z m/s².
pub struct Columns {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// `gyro_x_rad_s, gyro_y_rad_s, gyro_z_rad_s, accel_x_m_s2, accel_y_m_s2, accel_z_m_s2`.
    pub axes: [(&'static str, Vec<f64>); 6],
}

fn empty_axes() -> [(&'static str, Vec<f64>); 6] {
    [
        ("gyro_x_rad_s", Vec::new()),
        ("gyro_y_rad_s", Vec::new()),
        ("gyro_z_rad_s", Vec::new()),
        ("accel_x_m_s2", Vec::new()),
        ("accel_y_m_s2", Vec::new()),
        ("accel_z_m_s2", Vec::new()),
    ]
}

/// HiPNUC CH104 static recording (CSV, gzip): `t_s, acc g ×3, gyr °/s ×3` at 100 Hz.
pub fn load_hipnuc() -> Option<Columns> {
    let path = real_data("static/hipnuc_ch104_static_100hz.csv.gz")?;
    let mut text = String::new();
    flate2::read::GzDecoder::new(std::fs::File::open(&path).unwrap())
        .read_to_string(&mut text)
        .unwrap();
    let mut axes = empty_axes();
    for line in text.lines() {
        if line.is_empty() || line.starts_with('#') || line.starts_with('t') {
            continue;
        }
        let v: Vec<f64> = line.split(',').map(|s| s.parse().unwrap()).collect();
        for i in 0..3 {
            axes[i].1.push(v[4 + i] * DEG);
            axes[3 + i].1.push(v[1 + i] * G);
        }
    }
    Some(Columns {
        rate_hz: 100.0,
        axes,
    })
}

/// PSINS laser-gyro SIMU log: integer increments (gyro 0.1″, accel 125 µg·s) every 10 ms.
pub fn load_psins() -> Option<Columns> {
    let path = real_data("static/psins_lasergyro.imu")?;
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('%'))
        .collect();
    let nums = |l: &str| -> Vec<f64> { l.split_whitespace().map(|s| s.parse().unwrap()).collect() };
    let params = nums(lines[1]);
    let scale = nums(lines[2]);
    let dt = params[4] * 1e-3;
    let mut axes = empty_axes();
    for l in &lines[3..] {
        let v = nums(l);
        for i in 0..3 {
            axes[i].1.push(v[i] * scale[i] * ARCSEC / dt);
            axes[3 + i].1.push(v[3 + i] * scale[3 + i] * 1e-6 * G / dt);
        }
    }
    Some(Columns {
        rate_hz: 1.0 / dt,
        axes,
    })
}

/// One row of the imucal Ferraris session: gyro °/s converted to rad/s, accel m/s².
pub struct FerrarisSession {
    /// Sample rate, Hz (102.4).
    pub rate_hz: f64,
    /// Gyro, rad/s.
    pub gyro_rad_s: Vec<[f64; 3]>,
    /// Accel, m/s².
    pub accel_m_s2: Vec<[f64; 3]>,
    /// The section list (`x_p`, …, `z_rot`): name, first sample, end sample (exclusive).
    pub sections: Vec<(String, usize, usize)>,
}

/// The mad-lab-fau/imucal example Ferraris session and its section list.
pub fn load_ferraris() -> Option<FerrarisSession> {
    let csv = real_data("rotating/imucal_example_ferraris_session.csv")?;
    let list = real_data("rotating/imucal_example_ferraris_session_list.json")?;
    let text = std::fs::read_to_string(csv).unwrap();
    let mut gyro = Vec::new();
    let mut accel = Vec::new();
    for line in text.lines().skip(1) {
        let v: Vec<f64> = line.split(',').map(|s| s.parse().unwrap()).collect();
        gyro.push([v[1] * DEG, v[2] * DEG, v[3] * DEG]);
        accel.push([v[4], v[5], v[6]]);
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(list).unwrap()).unwrap();
    let mut sections: Vec<(String, usize, usize)> = json
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v["start"].as_u64().unwrap() as usize,
                v["end"].as_u64().unwrap() as usize,
            )
        })
        .collect();
    sections.sort_by_key(|s| s.1);
    Some(FerrarisSession {
        rate_hz: 102.4,
        gyro_rad_s: gyro,
        accel_m_s2: accel,
        sections,
    })
}
