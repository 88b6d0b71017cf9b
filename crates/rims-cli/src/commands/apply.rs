//! `rims-cli calibrate --apply RESULT`: merge a calibration result (the `[imu1]`/`[imu2]`
//! tables written by the daemon's guided calibration or by `rims-cli calibrate -o`) into the
//! daemon's configuration: the `[setup.imuN]` tables of `rims.toml`, or the file its
//! `setup_file` names. Only the error model changes (`gyro_bias_rad_s`, `gyro_matrix`,
//! `accel_bias_m_s2`, `accel_matrix`); comments, order and every other key stay as they are
//! (`toml_edit`). The changes are shown first and applied after a confirmation (`--yes`
//! skips it); the old file is kept as `FILE.bak-UNIXSECONDS`, the new one written to a
//! temporary file and renamed over it.

use crate::exit::{fail, Failure};
use anyhow::Result;
use rims_core::setup::{ImuSetup, Setup};
use std::io::{BufRead, IsTerminal, Write};
use std::path::{Path, PathBuf};

/// The keys of an IMU's error model that a calibration sets.
const KEYS: [&str; 4] = [
    "gyro_bias_rad_s",
    "gyro_matrix",
    "accel_bias_m_s2",
    "accel_matrix",
];

/// One changed key: `(dotted key, old value text, new value text)`.
type Change = (String, String, String);

fn vector(v: &[f64; 3]) -> toml_edit::Value {
    let mut a = toml_edit::Array::new();
    for x in v {
        a.push(*x);
    }
    toml_edit::Value::Array(a)
}

fn matrix(m: &[[f64; 3]; 3]) -> toml_edit::Value {
    let mut a = toml_edit::Array::new();
    for row in m {
        a.push(vector(row));
    }
    toml_edit::Value::Array(a)
}

/// Read the result file's IMU tables.
fn read_result(path: &Path) -> Result<Vec<(&'static str, ImuSetup)>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| fail(Failure::Input, format!("{}: {e}", path.display())))?;
    let table: toml::Table = toml::from_str(&text)
        .map_err(|e| fail(Failure::Input, format!("{}: not TOML: {e}", path.display())))?;
    let mut out = Vec::new();
    for name in ["imu1", "imu2"] {
        if let Some(v) = table.get(name) {
            let imu: ImuSetup = v.clone().try_into().map_err(|e| {
                fail(
                    Failure::Input,
                    format!(
                        "{}: [{name}] is not an IMU setup table: {e}",
                        path.display()
                    ),
                )
            })?;
            rims_core::setup::ErrorModel::new(
                nalgebra::Matrix3::from_fn(|i, j| imu.gyro_matrix[i][j]),
                imu.gyro_bias_rad_s.into(),
            )
            .and_then(|_| {
                rims_core::setup::ErrorModel::new(
                    nalgebra::Matrix3::from_fn(|i, j| imu.accel_matrix[i][j]),
                    imu.accel_bias_m_s2.into(),
                )
            })
            .map_err(|e| fail(Failure::Input, format!("{}: [{name}]: {e}", path.display())))?;
            out.push((name, imu));
        }
    }
    if out.is_empty() {
        return Err(fail(
            Failure::Input,
            format!(
                "{}: no [imu1] or [imu2] table (expected a calibration result)",
                path.display()
            ),
        ));
    }
    Ok(out)
}

/// Where the IMU tables live: the file and the table path of each IMU in it.
fn target(config: &Path, doc: &toml_edit::DocumentMut) -> Result<(PathBuf, bool)> {
    match doc.get("setup_file").and_then(|v| v.as_str()) {
        Some(f) => {
            let p = Path::new(f);
            let p = if p.is_absolute() {
                p.to_path_buf()
            } else {
                config.parent().unwrap_or(Path::new(".")).join(p)
            };
            Ok((p, false))
        }
        None => Ok((config.to_path_buf(), true)),
    }
}

/// Apply `result` to the configuration `config`.
pub fn apply(result: &Path, config: &Path, yes: bool) -> Result<()> {
    let imus = read_result(result)?;
    let config_text = std::fs::read_to_string(config)
        .map_err(|e| fail(Failure::Input, format!("{}: {e}", config.display())))?;
    let config_doc: toml_edit::DocumentMut = config_text.parse().map_err(|e| {
        fail(
            Failure::Input,
            format!("{}: not TOML: {e}", config.display()),
        )
    })?;
    let (file, nested) = target(config, &config_doc)?;
    let text = if file == config {
        config_text
    } else {
        std::fs::read_to_string(&file).map_err(|e| {
            fail(
                Failure::Input,
                format!(
                    "{} (setup_file of {}): {e}",
                    file.display(),
                    config.display()
                ),
            )
        })?
    };
    let mut doc: toml_edit::DocumentMut = text
        .parse()
        .map_err(|e| fail(Failure::Input, format!("{}: not TOML: {e}", file.display())))?;
    let mut changes: Vec<Change> = Vec::new();
    for (name, imu) in &imus {
        let prefix = if nested {
            format!("setup.{name}")
        } else {
            (*name).to_string()
        };
        let table = if nested {
            doc.get_mut("setup")
                .and_then(|s| s.get_mut(name))
                .and_then(|t| t.as_table_like_mut())
        } else {
            doc.get_mut(name).and_then(|t| t.as_table_like_mut())
        };
        let Some(table) = table else {
            return Err(fail(
                Failure::Setup,
                format!("{}: no [{prefix}] table to merge into", file.display()),
            ));
        };
        for key in KEYS {
            let new = match key {
                "gyro_bias_rad_s" => vector(&imu.gyro_bias_rad_s),
                "gyro_matrix" => matrix(&imu.gyro_matrix),
                "accel_bias_m_s2" => vector(&imu.accel_bias_m_s2),
                _ => matrix(&imu.accel_matrix),
            };
            let old = table
                .get(key)
                .and_then(|i| i.as_value())
                .map(|v| v.to_string().trim().to_string())
                .unwrap_or_else(|| "(absent)".into());
            let new_text = new.to_string().trim().to_string();
            if old != new_text {
                changes.push((format!("{prefix}.{key}"), old, new_text));
                let decor = table
                    .get(key)
                    .and_then(|i| i.as_value())
                    .map(|v| v.decor().clone());
                let mut v = new;
                if let Some(d) = decor {
                    *v.decor_mut() = d;
                }
                table.insert(key, toml_edit::Item::Value(v));
            }
        }
    }
    let new_text = doc.to_string();
    // The merged file must still be a valid setup.
    let check = if nested {
        let t: toml::Table =
            toml::from_str(&new_text).map_err(|e| fail(Failure::Internal, e.to_string()))?;
        let setup = t
            .get("setup")
            .cloned()
            .unwrap_or(toml::Value::Table(toml::Table::new()));
        toml::to_string(&setup).map_err(|e| fail(Failure::Internal, e.to_string()))?
    } else {
        new_text.clone()
    };
    Setup::from_toml_str(&check).map_err(|e| {
        fail(
            Failure::Setup,
            format!("{}: the merged setup is not valid: {e}", file.display()),
        )
    })?;
    let mut err = std::io::stderr().lock();
    if changes.is_empty() {
        writeln!(
            err,
            "{}: already holds this calibration; nothing to change",
            file.display()
        )?;
        return Ok(());
    }
    writeln!(
        err,
        "changes to {} (from {}):",
        file.display(),
        result.display()
    )?;
    for (key, old, new) in &changes {
        writeln!(err, "- {key} = {old}")?;
        writeln!(err, "+ {key} = {new}")?;
    }
    err.flush()?;
    if !yes {
        let stdin = std::io::stdin();
        if !stdin.is_terminal() {
            writeln!(
                err,
                "apply these changes? [y/N] (reading the answer from stdin)"
            )?;
        } else {
            write!(err, "apply these changes? [y/N] ")?;
        }
        err.flush()?;
        let mut answer = String::new();
        stdin.lock().read_line(&mut answer)?;
        if !matches!(answer.trim().to_ascii_lowercase().as_str(), "y" | "yes") {
            return Err(fail(
                Failure::Usage,
                format!("not applied: {} unchanged", file.display()),
            ));
        }
    }
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let name = file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "rims.toml".into());
    let backup = file.with_file_name(format!("{name}.bak-{stamp}"));
    std::fs::copy(&file, &backup).map_err(|e| {
        fail(
            Failure::Internal,
            format!(
                "cannot keep a backup {}: {e}; nothing changed",
                backup.display()
            ),
        )
    })?;
    let tmp = file.with_file_name(format!(".{name}.tmp"));
    let written = (|| -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(new_text.as_bytes())?;
        f.sync_all()?;
        let perms = std::fs::metadata(&file)?.permissions();
        std::fs::set_permissions(&tmp, perms)?;
        std::fs::rename(&tmp, &file)
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(fail(
            Failure::Internal,
            format!("cannot write {}: {e}; it is unchanged", file.display()),
        ));
    }
    writeln!(
        err,
        "applied to {} (backup {}); restart the daemon to use it (systemctl restart rims-daemon)",
        file.display(),
        backup.display()
    )?;
    Ok(())
}
