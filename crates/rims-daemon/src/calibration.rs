//! The guided calibration's recording and result (the steps are [`crate::guided`]).
//!
//! `{"cmd":"calibration","action":"start"}` makes the writer thread close the current file
//! (if a run is going on), record the session to `<output_dir>/calibration/` (one MCAP, the
//! steps as `/note` messages), command the platform rates the [`Guide`] asks for, and publish
//! the current step in `status` (`calibration`) and on the push stream (topic
//! `calibration`). When every step is done the file is closed and [`compute`] runs
//! [`rims_core::calib::calibrate`] on it in a thread of its own, writing next to it
//! `NAME.toml` (the `[imu1]`/`[imu2]` tables to merge with `rims-cli calibrate --apply`, each
//! parameter with its 1σ in a comment) and `NAME.json` (the full reports). A run that was
//! going on continues in a new file afterwards. `<output_dir>` is `/var/lib/rims` under the
//! unit: the only place it may write.

use crate::guided::Guide;
use rims_core::calib::{calibrate, CalibrationOptions, CalibrationReport};
use rims_core::sample::{ImuId, ImuSample, PlatformSample};
use rims_core::setup::Setup;
use rims_record::{ReadOptions, Record, RecordingReader};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

/// Folder of the calibration sessions and results, under the output folder.
pub const CALIBRATION_DIR: &str = "calibration";

/// What the writer thread, the controller and the control socket share of a calibration.
#[derive(Default)]
pub struct CalibrationShared {
    /// The `calibration` object of `status` (`null` before the first one).
    state: Mutex<Value>,
    /// The platform rate the calibration commands (IMU1, rad/s, `f64` bits).
    rate_bits: AtomicU64,
    /// The calibration commands the platforms (the controller follows `rate`).
    commanding: AtomicBool,
}

impl CalibrationShared {
    /// The `calibration` object of `status`.
    pub fn json(&self) -> Value {
        self.state.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Replace the published state.
    pub fn set(&self, v: Value) {
        *self.state.lock().unwrap_or_else(|e| e.into_inner()) = v;
    }

    /// Merge `fields` into the published state.
    pub fn update(&self, fields: Value) {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if !s.is_object() {
            *s = json!({});
        }
        if let (Some(m), Value::Object(f)) = (s.as_object_mut(), fields) {
            m.extend(f);
        }
    }

    /// Command the platforms at `rate` (IMU1, rad/s), or give them back (`None`).
    pub fn command(&self, rate: Option<f64>) {
        if let Some(r) = rate {
            self.rate_bits.store(r.to_bits(), Ordering::Relaxed);
        }
        self.commanding.store(rate.is_some(), Ordering::Relaxed);
    }

    /// The rate the calibration commands, when it does.
    pub fn commanded_rate(&self) -> Option<f64> {
        self.commanding
            .load(Ordering::Relaxed)
            .then(|| f64::from_bits(self.rate_bits.load(Ordering::Relaxed)))
    }

    /// A calibration is recording (runs cannot start, stop or split meanwhile).
    pub fn active(&self) -> bool {
        self.json()["active"] == true
    }
}

/// A session in the writer thread.
pub struct Session {
    /// The steps.
    pub guide: Guide,
    /// A run was going on: continue it in a new file afterwards.
    pub resume: bool,
    /// The step last published.
    pub last_progress: crate::guided::Progress,
    /// When the state was last published.
    pub last_publish: std::time::Instant,
    /// Abort requested.
    pub aborted: bool,
    /// Completed steps already written as notes.
    pub noted: usize,
}

/// The result of [`compute`]: the files written and a summary for `status`.
#[derive(Debug)]
pub struct Outcome {
    /// `NAME.toml`.
    pub toml: PathBuf,
    /// `NAME.json`.
    pub json: PathBuf,
    /// Per IMU: `{"imu", "parameters": [{name, value, std, unit}], "warnings"}`.
    pub summary: Value,
}

/// Read a calibration recording, calibrate both IMUs, write `NAME.toml` and `NAME.json` next
/// to it.
pub fn compute(recording: &Path, setup: &Setup, gravity_m_s2: f64) -> Result<Outcome, String> {
    let shown = recording.display();
    let reader = RecordingReader::open_with(recording, ReadOptions::lenient())
        .map_err(|e| format!("{shown}: {e}"))?;
    let mut imus: [Vec<ImuSample>; 2] = [Vec::new(), Vec::new()];
    let mut platforms: Vec<PlatformSample> = Vec::new();
    for rec in reader {
        match rec.map_err(|e| format!("{shown}: {e}"))? {
            Record::Imu { imu, sample, .. } => imus[imu.index()].push(sample),
            Record::Platforms { sample, .. } => platforms.push(sample),
            _ => {}
        }
    }
    for v in &mut imus {
        v.sort_by_key(|s| s.t);
    }
    platforms.sort_by_key(|s| s.t);
    let mut opts = CalibrationOptions::default();
    opts.accel.gravity_m_s2 = gravity_m_s2;
    let mut toml_text = format!(
        "# Guided calibration recorded by rims-daemon: {}\n# Merge into the configuration with `rims-cli calibrate --apply {}`.\n",
        recording.display(),
        recording.with_extension("toml").display()
    );
    let mut reports: Vec<(ImuId, CalibrationReport)> = Vec::new();
    for (k, samples) in imus.iter().enumerate() {
        let imu = if k == 0 { ImuId::Imu1 } else { ImuId::Imu2 };
        if samples.is_empty() {
            return Err(format!("{shown}: no {} samples", imu.name()));
        }
        let platform = (platforms.len() >= 2).then_some((
            platforms.as_slice(),
            k,
            setup.platforms.steps_per_revolution,
        ));
        let report =
            calibrate(samples, platform, &opts).map_err(|e| format!("{}: {e}", imu.name()))?;
        let mut imu_setup = setup.imu(k).clone();
        if let Some(a) = &report.accel {
            imu_setup.accel_bias_m_s2 = a.bias_m_s2;
            imu_setup.accel_matrix = a.matrix;
        }
        imu_setup.gyro_bias_rad_s = report.gyro_bias_rad_s;
        imu_setup.gyro_matrix = report.gyro_matrix;
        let _ = writeln!(toml_text);
        for p in &report.parameters {
            let _ = writeln!(
                toml_text,
                "# {} = {:+.7e} ± {:.2e} {} (1σ; {})",
                p.name, p.value, p.std, p.unit, p.how
            );
        }
        for w in &report.warnings {
            let _ = writeln!(toml_text, "# warning: {w}");
        }
        let mut table = toml::Table::new();
        table.insert(
            imu.name().to_string(),
            toml::Value::try_from(&imu_setup).map_err(|e| e.to_string())?,
        );
        toml_text.push_str(&toml::to_string(&table).map_err(|e| e.to_string())?);
        reports.push((imu, report));
    }
    let doc = json!({
        "recording": recording.display().to_string(),
        "imus": reports.iter().map(|(imu, r)| {
            let mut v = serde_json::to_value(r).unwrap_or(Value::Null);
            v["imu"] = json!(imu.name());
            v
        }).collect::<Vec<_>>(),
    });
    let summary = json!(reports
        .iter()
        .map(|(imu, r)| json!({
            "imu": imu.name(),
            "parameters": r.parameters.iter().map(|p| json!({
                "name": p.name, "value": p.value, "std": p.std, "unit": p.unit,
            })).collect::<Vec<_>>(),
            "warnings": r.warnings,
        }))
        .collect::<Vec<_>>());
    let toml_path = recording.with_extension("toml");
    let json_path = recording.with_extension("json");
    write_atomic(&toml_path, toml_text.as_bytes())?;
    write_atomic(
        &json_path,
        serde_json::to_string_pretty(&doc)
            .map_err(|e| e.to_string())?
            .as_bytes(),
    )?;
    Ok(Outcome {
        toml: toml_path,
        json: json_path,
        summary,
    })
}

/// Write `bytes` to a temporary file beside `path`, `fsync` it and rename it over `path`.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    r.map_err(|e| format!("cannot write {}: {e}", path.display()))
}
