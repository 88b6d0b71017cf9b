//! `rims-cli calibrate`: estimate one IMU's error model (SPSE) from a calibration recording
//! and write it in the setup's format (`[imuN]` with `accel_bias_m_s2`, `accel_matrix`,
//! `gyro_bias_rad_s`, `gyro_matrix`; `raw = matrix · true + bias`).
//!
//! The recording holds the IMU resting in at least six orientations (for example the
//! simulator's `six-position` scenario, or a cube turned by hand), optionally turns about the
//! vertical between rests (full gyro matrix, Ferraris-style) and, on the rig, platform turns
//! at two or more rates (z gyro scale from the stepper counts). See `rims_core::calib`.

use crate::exit::{fail, Failure, WithFailure};
use anyhow::Result;
use rims_core::calib::{calibrate, AccelMethod, CalibrationOptions, CalibrationReport};
use rims_core::sample::{ImuId, ImuSample, PlatformSample};
use rims_core::setup::{ImuSetup, Setup};
use rims_record::schema::{TOPIC_IMU1, TOPIC_IMU2};
use rims_record::{ReadOptions, Record, RecordingReader};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Accelerometer fit method (see `rims_core::calib::AccelMethod`).
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Magnitude fit with ≥ 9 orientations, else six-position when the poses are ± each axis.
    Auto,
    /// Orientation-free fit on the gravity magnitude.
    Magnitude,
    /// Each axis up and down (cube); gives the full matrix in the cube's frame.
    SixPosition,
}

/// Arguments of `rims-cli calibrate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The calibration recording (`.mcap`).
    #[arg(required_unless_present = "apply")]
    pub recording: Option<PathBuf>,
    /// Merge this calibration result (the `[imu1]`/`[imu2]` tables of the daemon's guided
    /// calibration, `<output_dir>/calibration/NAME.toml`, or of `calibrate -o`) into the
    /// daemon's configuration instead: shows the changes, asks, keeps a backup.
    #[arg(long, value_name = "RESULT.toml", conflicts_with = "recording")]
    pub apply: Option<PathBuf>,
    /// With --apply: the daemon configuration to change (its `[setup.imuN]` tables, or the
    /// file its `setup_file` names).
    #[arg(
        long,
        value_name = "rims.toml",
        default_value = "/etc/rims/rims.toml",
        requires = "apply"
    )]
    pub config: PathBuf,
    /// With --apply: do not ask for confirmation.
    #[arg(long, requires = "apply")]
    pub yes: bool,
    /// Only this IMU (default: every IMU in the recording).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub imu: Option<u8>,
    /// Write the `[imuN]` setup tables here (TOML); without it, they go to stdout.
    #[arg(short, long, value_name = "IMU.toml")]
    pub output: Option<PathBuf>,
    /// Accelerometer fit method.
    #[arg(long, value_enum, default_value_t = Method::Auto)]
    pub method: Method,
    /// Local gravity magnitude, m/s².
    #[arg(long, default_value_t = rims_core::calib::STANDARD_GRAVITY)]
    pub gravity: f64,
    /// Static-detection window, seconds.
    #[arg(long, default_value_t = 1.0)]
    pub window: f64,
    /// Shortest static interval used, seconds.
    #[arg(long, default_value_t = 2.0)]
    pub min_static: f64,
    /// Shortest constant-rate platform stretch used, seconds.
    #[arg(long, default_value_t = 2.0)]
    pub min_stretch: f64,
    /// Print the full report as JSON on stdout (the TOML then needs `-o`).
    #[arg(long)]
    pub json: bool,
    /// Ignore the platform step counts (no z-scale regression).
    #[arg(long)]
    pub no_platform: bool,
    /// Write an HTML report (static intervals on the time axis, fit residuals per pose,
    /// turn integrals, the platform regression; self-contained, inline SVG).
    #[arg(long, value_name = "CAL.html")]
    pub report: Option<PathBuf>,
}

/// What the command read from the recording.
pub(crate) struct Input {
    /// Samples of each IMU calibrated (IMU, samples).
    pub imus: Vec<(ImuId, Vec<ImuSample>)>,
    /// Platform samples.
    pub platforms: Vec<PlatformSample>,
    /// The embedded setup.
    pub setup: Option<Setup>,
    /// Reader warnings.
    pub warnings: Vec<String>,
}

fn read(path: &Path, only: Option<ImuId>) -> Result<Input> {
    let reader = RecordingReader::open_with(path, ReadOptions::lenient())
        .map_err(|e| fail(Failure::Input, format!("{}: {e}", path.display())))?;
    let present: Vec<String> = reader.channels().iter().map(|c| c.topic.clone()).collect();
    let wanted: Vec<ImuId> = [(ImuId::Imu1, TOPIC_IMU1), (ImuId::Imu2, TOPIC_IMU2)]
        .into_iter()
        .filter(|(id, topic)| only.is_none_or(|o| o == *id) && present.iter().any(|p| p == topic))
        .map(|(id, _)| id)
        .collect();
    if wanted.is_empty() {
        let listed = if present.is_empty() {
            "none".to_string()
        } else {
            present.join(", ")
        };
        let msg = match only {
            Some(id) => format!(
                "{}: no {} channel (channels: {listed})",
                path.display(),
                if id == ImuId::Imu1 {
                    TOPIC_IMU1
                } else {
                    TOPIC_IMU2
                }
            ),
            None => format!(
                "{}: no IMU channel ({TOPIC_IMU1} or {TOPIC_IMU2}; channels: {listed})",
                path.display()
            ),
        };
        return Err(fail(Failure::Input, msg));
    }
    let setup = match reader.setup_toml() {
        Some(text) => Some(
            Setup::from_toml_str(text)
                .map_err(|e| {
                    fail(
                        Failure::Setup,
                        format!("{}: embedded setup: {e}", path.display()),
                    )
                })?
                .setup,
        ),
        None => None,
    };
    let mut reader = reader;
    let mut imus: Vec<(ImuId, Vec<ImuSample>)> =
        wanted.iter().map(|id| (*id, Vec::new())).collect();
    let mut platforms = Vec::new();
    for rec in reader.by_ref() {
        match rec.map_err(|e| fail(Failure::Input, format!("{}: {e}", path.display())))? {
            Record::Imu {
                imu: id, sample, ..
            } => {
                if let Some((_, v)) = imus.iter_mut().find(|(x, _)| *x == id) {
                    v.push(sample);
                }
            }
            Record::Platforms { sample, .. } => platforms.push(sample),
            _ => {}
        }
    }
    let warnings = reader.warnings();
    // File order is time order per channel for our writer; sort anyway (stable) so a merged
    // or re-muxed file works too.
    for (_, v) in &mut imus {
        v.sort_by_key(|s| s.t);
    }
    platforms.sort_by_key(|s| s.t);
    Ok(Input {
        imus,
        platforms,
        setup,
        warnings,
    })
}

/// One IMU's result in the `--json` document.
#[derive(serde::Serialize)]
struct ImuJson<'a> {
    imu: &'static str,
    #[serde(flatten)]
    report: &'a CalibrationReport,
}

/// The `--json` document.
#[derive(serde::Serialize)]
struct Json<'a> {
    recording: String,
    imus: Vec<ImuJson<'a>>,
}

/// Run `rims-cli calibrate`.
pub fn run(args: Args) -> Result<()> {
    if let Some(result) = &args.apply {
        return super::apply::apply(result, &args.config, args.yes);
    }
    let Some(recording) = args.recording.clone() else {
        return Err(fail(
            Failure::Usage,
            "give a calibration recording (or --apply RESULT)",
        ));
    };
    if !(args.gravity.is_finite() && (9.0..10.5).contains(&args.gravity)) {
        return Err(fail(
            Failure::Usage,
            format!(
                "--gravity {} m/s² is not a plausible gravity magnitude",
                args.gravity
            ),
        ));
    }
    if !(args.window > 0.0 && args.min_static > 0.0 && args.min_stretch > 0.0) {
        return Err(fail(
            Failure::Usage,
            "--window, --min-static and --min-stretch must be positive",
        ));
    }
    let only = args
        .imu
        .map(|i| if i == 1 { ImuId::Imu1 } else { ImuId::Imu2 });
    let input = read(&recording, only)?;
    for w in &input.warnings {
        eprintln!("rims-cli: warning: {w}");
    }
    let mut opts = CalibrationOptions::default();
    opts.accel.gravity_m_s2 = args.gravity;
    opts.accel.method = match args.method {
        Method::Auto => AccelMethod::Auto,
        Method::Magnitude => AccelMethod::Magnitude,
        Method::SixPosition => AccelMethod::SixPosition,
    };
    opts.detector.window_s = args.window;
    opts.detector.min_duration_s = args.min_static;
    opts.platform_min_stretch_s = args.min_stretch;
    let mut reports = Vec::new();
    let mut toml_text = String::new();
    for (imu, samples) in &input.imus {
        let imu = *imu;
        if samples.is_empty() {
            if only.is_some() || input.imus.len() == 1 {
                return Err(fail(
                    Failure::Data,
                    format!("{}: no {} samples", recording.display(), imu.name()),
                ));
            }
            eprintln!(
                "rims-cli: warning: no {} samples; not calibrated",
                imu.name()
            );
            continue;
        }
        let platform = match (&input.setup, args.no_platform || input.platforms.len() < 2) {
            (Some(setup), false) => Some((
                input.platforms.as_slice(),
                imu.index(),
                setup.platforms.steps_per_revolution,
            )),
            _ => None,
        };
        let report = calibrate(samples, platform, &opts)
            .map_err(|e| fail(Failure::Data, format!("{}: {e}", imu.name())))?;
        let lever_arm = input
            .setup
            .as_ref()
            .map_or([0.0; 3], |s| s.imu(imu.index()).lever_arm_m);
        let mut imu_setup = match &input.setup {
            Some(s) => s.imu(imu.index()).clone(),
            None => ImuSetup::ideal(lever_arm),
        };
        if let Some(a) = &report.accel {
            imu_setup.accel_bias_m_s2 = a.bias_m_s2;
            imu_setup.accel_matrix = a.matrix;
        }
        imu_setup.gyro_bias_rad_s = report.gyro_bias_rad_s;
        imu_setup.gyro_matrix = report.gyro_matrix;
        if !toml_text.is_empty() {
            toml_text.push('\n');
        }
        toml_text.push_str(&setup_toml(&recording, imu, &imu_setup, &report)?);
        reports.push((imu, samples, report));
    }

    match &args.output {
        Some(path) => std::fs::write(path, &toml_text).map_err(|e| {
            fail(
                Failure::Internal,
                format!("{}: cannot write: {e}", path.display()),
            )
        })?,
        None if !args.json => print!("{toml_text}"),
        None => {}
    }
    if let Some(path) = &args.report {
        let html = crate::report::calibration::render(
            &recording.display().to_string(),
            &reports
                .iter()
                .map(|(imu, s, r)| (*imu, s.as_slice(), r))
                .collect::<Vec<_>>(),
        )
        .failure(Failure::Internal)?;
        std::fs::write(path, html).map_err(|e| {
            fail(
                Failure::Internal,
                format!("{}: cannot write: {e}", path.display()),
            )
        })?;
    }
    for (imu, _, r) in &reports {
        for w in &r.warnings {
            eprintln!("rims-cli: warning: {}: {w}", imu.name());
        }
    }
    if args.json {
        let doc = Json {
            recording: recording.display().to_string(),
            imus: reports
                .iter()
                .map(|(imu, _, r)| ImuJson {
                    imu: imu.name(),
                    report: r,
                })
                .collect(),
        };
        let json = serde_json::to_string_pretty(&doc).failure(Failure::Internal)?;
        println!("{json}");
    } else {
        for (imu, _, r) in &reports {
            eprintln!("== {}", imu.name());
            eprint!("{}", summary(r));
        }
    }
    Ok(())
}

/// The `[imuN]` table with a comment header saying where it came from.
fn setup_toml(
    recording: &Path,
    imu: ImuId,
    imu_setup: &ImuSetup,
    report: &CalibrationReport,
) -> Result<String> {
    let mut table = toml::Table::new();
    table.insert(
        imu.name().to_string(),
        toml::Value::try_from(imu_setup).failure(Failure::Internal)?,
    );
    let body = toml::to_string(&table).failure(Failure::Internal)?;
    let mut out = String::new();
    let file = recording.file_name().map_or_else(
        || recording.display().to_string(),
        |f| f.to_string_lossy().into_owned(),
    );
    let _ = writeln!(
        out,
        "# {} error model from `rims-cli calibrate {file} --imu {}`",
        imu.name(),
        imu.index() + 1
    );
    match &report.accel {
        Some(a) => {
            let _ = writeln!(
                out,
                "# accel: {:?} fit on {} static intervals ({} orientations), rms |g| residual {:.2e} m/s²",
                a.method,
                a.intervals_used.len(),
                a.orientations,
                a.rms_residual_m_s2
            );
        }
        None => {
            let _ = writeln!(
                out,
                "# accel: not estimated, kept from the recording's setup ({})",
                report.accel_note.as_deref().unwrap_or("no fit")
            );
        }
    }
    let estimated: Vec<String> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .filter(|&(i, j)| report.gyro_matrix_estimated[i][j])
        .map(|(i, j)| format!("[{i}][{j}]"))
        .collect();
    let _ = writeln!(
        out,
        "# gyro matrix entries estimated: {} (the rest nominal)",
        if estimated.is_empty() {
            "none".to_string()
        } else {
            estimated.join(" ")
        }
    );
    for p in &report.parameters {
        let _ = writeln!(
            out,
            "# {} = {:+.7e} ± {:.2e} {} (1σ; {})",
            p.name, p.value, p.std, p.unit, p.how
        );
    }
    out.push_str(&body);
    Ok(out)
}

/// Human-readable report (stderr).
fn summary(r: &CalibrationReport) -> String {
    let mut s = String::new();
    let d = &r.detection;
    let _ = writeln!(
        s,
        "static intervals: {} (window spread thresholds {:.4} m/s², {:.5} rad/s; {:.1} Hz)",
        d.intervals.len(),
        d.accel_threshold_m_s2,
        d.gyro_threshold_rad_s,
        d.sample_rate_hz
    );
    let _ = writeln!(
        s,
        "  #  start s  dur s   mean accel m/s²               |a| − g m/s²"
    );
    for (k, iv) in d.intervals.iter().enumerate() {
        let res = r
            .accel
            .as_ref()
            .and_then(|a| {
                let p = a.intervals_used.iter().position(|&u| u == k)?;
                Some(format!("{:+.2e}", a.residuals_m_s2[p]))
            })
            .unwrap_or_else(|| "   (unused)".to_string());
        let m = iv.mean_accel_m_s2;
        let _ = writeln!(
            s,
            "{k:>3} {:>8.2} {:>6.2}  [{:>7.3}, {:>7.3}, {:>7.3}]  {res}",
            iv.t_start_s, iv.duration_s, m[0], m[1], m[2]
        );
    }
    if let Some(n) = &r.accel_note {
        let _ = writeln!(s, "accelerometer: not estimated: {n}");
    }
    if let Some(a) = &r.accel {
        accel_summary(&mut s, a);
    }
    gyro_summary(&mut s, r);
    let _ = writeln!(s, "parameters (value ± 1σ, how):");
    for p in &r.parameters {
        let _ = writeln!(
            s,
            "  {:<22} {:+.7e} ± {:.2e} {:<5} {}",
            p.name, p.value, p.std, p.unit, p.how
        );
    }
    s
}

fn accel_summary(s: &mut String, a: &rims_core::calib::AccelCalibration) {
    let _ = writeln!(
        s,
        "accelerometer: {:?} fit, {} orientations, rms residual {:.2e} m/s², reduced χ² {:.2}{}",
        a.method,
        a.orientations,
        a.rms_residual_m_s2,
        a.reduced_chi2,
        if a.misalignment_estimated {
            ""
        } else {
            " (bias and scale only: misalignment needs ≥ 9 orientations)"
        }
    );
    for i in 0..3 {
        let _ = writeln!(
            s,
            "  bias {:+.5} ± {:.5} m/s²   matrix [{:+.6} {:+.6} {:+.6}]",
            a.bias_m_s2[i], a.bias_std_m_s2[i], a.matrix[i][0], a.matrix[i][1], a.matrix[i][2]
        );
    }
}

fn gyro_summary(s: &mut String, r: &CalibrationReport) {
    let g = &r.gyro_bias;
    let _ = writeln!(
        s,
        "gyro bias (static): [{:+.6}, {:+.6}, {:+.6}] rad/s ± [{:.1e}, {:.1e}, {:.1e}]",
        g.bias_rad_s[0],
        g.bias_rad_s[1],
        g.bias_rad_s[2],
        g.std_rad_s[0],
        g.std_rad_s[1],
        g.std_rad_s[2]
    );
    for t in &r.rotations.rotations {
        let _ = writeln!(
            s,
            "turn samples {}..{} about [{:+.3}, {:+.3}, {:+.3}] {:+.0}°: {}",
            t.samples[0],
            t.samples[1],
            t.axis[0],
            t.axis[1],
            t.axis[2],
            t.reference_angle_rad.to_degrees(),
            t.rejected.as_deref().unwrap_or("used")
        );
    }
    if let Some(p) = &r.platform {
        let _ = writeln!(
            s,
            "platform {}: z column [{:+.6}, {:+.6}, {:+.6}] ± [{:.1e}, {:.1e}, {:.1e}] from {} constant-rate stretches, rates {:+.2}..{:+.2} rad/s",
            p.platform + 1,
            p.z_column[0],
            p.z_column[1],
            p.z_column[2],
            p.z_column_std[0],
            p.z_column_std[1],
            p.z_column_std[2],
            p.stretches.iter().filter(|x| x.used).count(),
            p.rate_range_rad_s[0],
            p.rate_range_rad_s[1]
        );
    }
    if let Some(n) = &r.platform_note {
        let _ = writeln!(s, "platform: not used: {n}");
    }
}
