//! `rims-cli allan`: overlapping Allan deviation of every axis of the IMUs in a static
//! recording, with the IEEE Std 952 noise terms (white noise density = angle / velocity
//! random walk, bias instability, rate random walk), a table, `--json`, an HTML report with
//! a log-log plot, and the fitted densities written into a setup (`--into`) or a simulator
//! scenario fragment (`--scenario-out`). See `rims_core::allan`.

use crate::exit::{fail, Failure, WithFailure};
use anyhow::Result;
use plotters::prelude::*;
use rims_core::allan::{
    fit_noise, kalibr_noise, log_spaced_cluster_sizes, AllanPoint, AllanWorkspace, KalibrNoise,
    NoiseFit,
};
use rims_core::sample::ImuId;
use rims_record::schema::{TOPIC_IMU1, TOPIC_IMU2};
use rims_record::{ReadOptions, Record, RecordingReader};
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Arguments of `rims-cli allan`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The static recording (`.mcap`).
    pub recording: PathBuf,
    /// Only this IMU (default: every IMU in the recording).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=2))]
    pub imu: Option<u8>,
    /// Cluster times per decade.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub points_per_decade: u32,
    /// Print curves and fits as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write an HTML report with the log-log plot (self-contained, inline SVG).
    #[arg(long, value_name = "ALLAN.html")]
    pub report: Option<PathBuf>,
    /// Write the fitted noise densities into this setup TOML (the `[imuN]` tables' optional
    /// `*_noise_density_*` and `*_bias_instability_*` keys; other keys are kept; the file
    /// is created when missing).
    #[arg(long, value_name = "SETUP.toml")]
    pub into: Option<PathBuf>,
    /// Write the fitted noise as Kalibr's IMU YAML (`accelerometer_noise_density`,
    /// `accelerometer_random_walk`, `gyroscope_noise_density`, `gyroscope_random_walk`,
    /// `rostopic`, `update_rate`; the mean over the three axes). With two IMUs, one file per
    /// IMU: `-imu1` / `-imu2` go before the extension.
    #[arg(long, value_name = "IMU.yaml")]
    pub kalibr: Option<PathBuf>,
    /// Write a simulator scenario fragment (`[errors.gyro]`, `[errors.accel]` noise
    /// densities and bias random walks, averaged over the axes and IMUs).
    #[arg(long, value_name = "NOISE.toml")]
    pub scenario_out: Option<PathBuf>,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// One axis' result.
#[derive(Serialize, Debug)]
pub struct AxisResult {
    /// `imu1` or `imu2`.
    pub imu: &'static str,
    /// `gyro_x` … `accel_z`.
    pub axis: &'static str,
    /// `rad/s` or `m/s²`.
    pub unit: &'static str,
    /// Mean of the samples.
    pub mean: f64,
    /// The curve.
    pub curve: Vec<AllanPoint>,
    /// The noise terms.
    pub fit: NoiseFit,
}

/// The whole result (the `--json` document).
#[derive(Serialize, Debug)]
pub struct AllanResult {
    /// The recording.
    pub recording: String,
    /// Sample rate per IMU (median interval), Hz.
    pub sample_rate_hz: Vec<(&'static str, f64)>,
    /// Samples per IMU.
    pub samples: Vec<(&'static str, usize)>,
    /// Every axis.
    pub axes: Vec<AxisResult>,
    /// Warnings (gaps, reader notes).
    pub warnings: Vec<String>,
}

const AXES: [(&str, &str); 6] = [
    ("gyro_x", "rad/s"),
    ("gyro_y", "rad/s"),
    ("gyro_z", "rad/s"),
    ("accel_x", "m/s²"),
    ("accel_y", "m/s²"),
    ("accel_z", "m/s²"),
];

/// Six columns plus timestamps of one IMU.
struct Columns {
    t_ns: Vec<u64>,
    axes: [Vec<f64>; 6],
}

/// Read the IMUs' columns. `explicit`: the IMU was asked for with `--imu`, so a missing
/// channel is an error; otherwise the IMUs without a channel are left out, and a recording
/// with no IMU channel at all is an error.
fn read(
    path: &Path,
    requested: &[ImuId],
    explicit: bool,
    quiet: bool,
) -> Result<(Vec<ImuId>, Vec<Columns>, Vec<String>)> {
    let mut reader = RecordingReader::open_with(path, ReadOptions::lenient())
        .map_err(|e| fail(Failure::Input, format!("{}: {e}", path.display())))?;
    let known: Vec<&str> = reader.channels().iter().map(|c| c.topic.as_str()).collect();
    let listed = if known.is_empty() {
        "none".to_string()
    } else {
        known.join(", ")
    };
    let topic_of = |imu: &ImuId| {
        if *imu == ImuId::Imu1 {
            TOPIC_IMU1
        } else {
            TOPIC_IMU2
        }
    };
    let mut imus = Vec::new();
    for imu in requested {
        let topic = topic_of(imu);
        if known.contains(&topic) {
            imus.push(*imu);
        } else if explicit {
            return Err(fail(
                Failure::Input,
                format!(
                    "{}: no {topic} channel (channels: {listed})",
                    path.display()
                ),
            ));
        }
    }
    if imus.is_empty() {
        return Err(fail(
            Failure::Input,
            format!(
                "{}: no IMU channel ({TOPIC_IMU1} or {TOPIC_IMU2}; channels: {listed})",
                path.display()
            ),
        ));
    }
    let imus_ref = &imus;
    let mut cols: Vec<Columns> = imus_ref
        .iter()
        .map(|_| Columns {
            t_ns: Vec::new(),
            axes: Default::default(),
        })
        .collect();
    let mut progress = crate::progress::ReadProgress::new(path, &reader, quiet);
    for rec in reader.by_ref() {
        progress.tick();
        let rec = rec.map_err(|e| fail(Failure::Input, format!("{}: {e}", path.display())))?;
        if let Record::Imu { imu, sample, .. } = rec {
            if let Some(i) = imus_ref.iter().position(|x| *x == imu) {
                let c = &mut cols[i];
                c.t_ns.push(sample.t.0);
                for k in 0..3 {
                    c.axes[k].push(sample.gyro_body_rad_s[k]);
                    c.axes[3 + k].push(sample.accel_body_m_s2[k]);
                }
            }
        }
    }
    progress.finish();
    let warnings = reader.warnings();
    Ok((imus, cols, warnings))
}

/// Median sample interval (ns) and how many intervals exceed 1.5 of it (or go backwards).
fn timing(t: &[u64]) -> (u64, usize) {
    let mut d: Vec<u64> = t.windows(2).map(|w| w[1].saturating_sub(w[0])).collect();
    if d.is_empty() {
        return (0, 0);
    }
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable(mid).1;
    let irregular = t
        .windows(2)
        .filter(|w| w[1] <= w[0] || (w[1] - w[0]) * 2 > median * 3)
        .count();
    (median, irregular)
}

/// Run `rims-cli allan`.
pub fn run(args: Args) -> Result<()> {
    let requested: Vec<ImuId> = match args.imu {
        Some(1) => vec![ImuId::Imu1],
        Some(_) => vec![ImuId::Imu2],
        None => vec![ImuId::Imu1, ImuId::Imu2],
    };
    let (requested, cols, mut warnings) =
        read(&args.recording, &requested, args.imu.is_some(), args.quiet)?;
    let mut present = Vec::new();
    let mut rates = Vec::new();
    let mut counts = Vec::new();
    for (imu, c) in requested.iter().zip(&cols) {
        if c.t_ns.is_empty() {
            if args.imu.is_some() {
                return Err(fail(
                    Failure::Data,
                    format!("{}: no {} samples", args.recording.display(), imu.name()),
                ));
            }
            continue;
        }
        if c.t_ns.len() < 3 {
            return Err(fail(
                Failure::Data,
                format!("{}: only {} samples", imu.name(), c.t_ns.len()),
            ));
        }
        let (median, irregular) = timing(&c.t_ns);
        if median == 0 {
            return Err(fail(
                Failure::Data,
                format!("{}: timestamps do not advance", imu.name()),
            ));
        }
        if irregular > 0 {
            warnings.push(format!(
                "{}: {irregular} of {} sample intervals are gaps or out of order; the Allan \
                 deviation assumes uniform sampling at the median interval",
                imu.name(),
                c.t_ns.len() - 1
            ));
        }
        present.push((*imu, c, 1e9 / median as f64));
        rates.push((imu.name(), 1e9 / median as f64));
        counts.push((imu.name(), c.t_ns.len()));
    }
    if present.is_empty() {
        let mut msg = format!(
            "{}: no IMU samples (no {TOPIC_IMU1} or {TOPIC_IMU2} messages)",
            args.recording.display()
        );
        for w in &warnings {
            msg.push_str("; ");
            msg.push_str(w);
        }
        return Err(fail(Failure::Input, msg));
    }
    for w in &warnings {
        eprintln!("rims-cli: warning: {w}");
    }

    // Jobs: every (IMU, axis); two workers, one workspace each.
    let jobs: Vec<(usize, usize)> = (0..present.len())
        .flat_map(|i| (0..6).map(move |k| (i, k)))
        .collect();
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 2);
    let present_ref = &present;
    let ppd = args.points_per_decade;
    let mut results: Vec<(usize, AxisResult)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..workers)
            .map(|w| {
                let jobs = &jobs;
                s.spawn(move || {
                    let mut ws = AllanWorkspace::new();
                    let mut out = Vec::new();
                    for (j, &(i, k)) in jobs.iter().enumerate().filter(|(j, _)| j % workers == w) {
                        let (imu, c, rate) = &present_ref[i];
                        let y = &c.axes[k];
                        let sizes = log_spaced_cluster_sizes(y.len(), ppd);
                        let mut curve = Vec::with_capacity(sizes.len());
                        let r = ws.overlapping_adev(y.iter().copied(), *rate, &sizes, &mut curve);
                        out.push((j, imu.name(), k, y, r.map(|()| curve)));
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("Allan worker panicked"))
            .map(|(j, imu, k, y, r)| {
                r.map(|curve| {
                    let fit = fit_noise(&curve);
                    let mean = y.iter().sum::<f64>() / y.len() as f64;
                    (
                        j,
                        AxisResult {
                            imu,
                            axis: AXES[k].0,
                            unit: AXES[k].1,
                            mean,
                            curve,
                            fit,
                        },
                    )
                })
            })
            .collect::<Result<Vec<_>, _>>()
    })
    .failure(Failure::Data)?;
    results.sort_by_key(|r| r.0);
    let result = AllanResult {
        recording: args.recording.display().to_string(),
        sample_rate_hz: rates,
        samples: counts,
        axes: results.into_iter().map(|r| r.1).collect(),
        warnings,
    };

    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&result).failure(Failure::Internal)?
        );
    } else {
        print!("{}", table(&result));
    }
    if let Some(path) = &args.report {
        write_file(path, &html(&result)?)?;
    }
    if let Some(path) = &args.into {
        update_setup(path, &result)?;
    }
    if let Some(path) = &args.scenario_out {
        write_file(path, &scenario_fragment(&result))?;
    }
    if let Some(path) = &args.kalibr {
        let many = result.sample_rate_hz.len() > 1;
        for (imu, rate) in &result.sample_rate_hz {
            let target = if many {
                let stem = path
                    .file_stem()
                    .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
                let ext = path
                    .extension()
                    .map(|e| format!(".{}", e.to_string_lossy()))
                    .unwrap_or_default();
                path.with_file_name(format!("{stem}-{imu}{ext}"))
            } else {
                path.clone()
            };
            let (text, notes) = kalibr_yaml(&result, imu, *rate);
            for n in notes {
                eprintln!("rims-cli: warning: {}: {n}", target.display());
            }
            write_file(&target, &text)?;
        }
    }
    Ok(())
}

fn write_file(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| {
        fail(
            Failure::Internal,
            format!("{}: cannot write: {e}", path.display()),
        )
    })
}

const DEG: f64 = std::f64::consts::PI / 180.0;
const G0: f64 = rims_core::calib::STANDARD_GRAVITY;

fn show(term: Option<&rims_core::allan::NoiseTerm>, scale: f64) -> String {
    match term {
        Some(t) if t.upper_bound => format!("<{:.4}", t.value * scale),
        Some(t) => format!("{:.4}", t.value * scale),
        None => "—".to_string(),
    }
}

/// The terminal table: SI and the usual datasheet units.
fn table(r: &AllanResult) -> String {
    let mut s = String::new();
    for ((imu, rate), (_, n)) in r.sample_rate_hz.iter().zip(&r.samples) {
        let _ = writeln!(
            s,
            "{imu}: {n} samples at {rate:.3} Hz ({:.1} min)",
            *n as f64 / rate / 60.0
        );
    }
    let _ = writeln!(
        s,
        "{:<5} {:<8} {:>14} {:>14} {:>14}   {:>10} {:>10} {:>10}",
        "imu", "axis", "N (SI/√Hz)", "B (SI)", "K (SI/√s)", "N", "B", "K"
    );
    for a in &r.axes {
        let gyro = a.axis.starts_with("gyro");
        // Datasheet units: gyro °/√h, °/h, °/h/√h; accel µg/√Hz, µg, µg/√s.
        let (sn, sb, sk) = if gyro {
            (60.0 / DEG, 3600.0 / DEG, 3600.0 * 60.0 / DEG)
        } else {
            (1e6 / G0, 1e6 / G0, 1e6 / G0)
        };
        let _ = writeln!(
            s,
            "{:<5} {:<8} {:>14} {:>14} {:>14}   {:>10} {:>10} {:>10}",
            a.imu,
            a.axis,
            show(a.fit.white.as_ref(), 1.0),
            show(a.fit.bias_instability.as_ref(), 1.0),
            show(a.fit.rate_random_walk.as_ref(), 1.0),
            show(a.fit.white.as_ref(), sn),
            show(a.fit.bias_instability.as_ref(), sb),
            show(a.fit.rate_random_walk.as_ref(), sk),
        );
    }
    let _ = writeln!(
        s,
        "datasheet units: gyro N °/√h, B °/h, K °/h/√h; accel N µg/√Hz, B µg, K µg/√s. \
         \"<\": the curve had not levelled off (upper bound); \"—\": no such region."
    );
    s
}

/// Mean over axes of a term (ignoring missing ones).
fn mean_term(
    r: &AllanResult,
    imu: Option<&str>,
    gyro: bool,
    pick: fn(&NoiseFit) -> Option<f64>,
) -> Option<f64> {
    let v: Vec<f64> = r
        .axes
        .iter()
        .filter(|a| imu.is_none_or(|i| a.imu == i) && a.axis.starts_with("gyro") == gyro)
        .filter_map(|a| pick(&a.fit))
        .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn white(f: &NoiseFit) -> Option<f64> {
    f.white.map(|t| t.value)
}
fn bias_inst(f: &NoiseFit) -> Option<f64> {
    f.bias_instability.map(|t| t.value)
}
fn rrw(f: &NoiseFit) -> Option<f64> {
    f.rate_random_walk.map(|t| t.value)
}

/// Set the optional noise keys of `[imuN]` in a setup TOML (kept otherwise).
fn update_setup(path: &Path, r: &AllanResult) -> Result<()> {
    let mut doc: toml::Table = if path.exists() {
        let text = std::fs::read_to_string(path).map_err(|e| {
            fail(
                Failure::Setup,
                format!("{}: cannot read: {e}", path.display()),
            )
        })?;
        text.parse()
            .map_err(|e| fail(Failure::Setup, format!("{}: {e}", path.display())))?
    } else {
        toml::Table::new()
    };
    for (imu, _) in &r.sample_rate_hz {
        let entry = doc
            .entry(imu.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let Some(t) = entry.as_table_mut() else {
            return Err(fail(
                Failure::Setup,
                format!("{}: `{imu}` is not a table", path.display()),
            ));
        };
        let set = |t: &mut toml::Table, key: &str, v: Option<f64>| {
            if let Some(v) = v {
                t.insert(key.into(), toml::Value::Float(v));
            }
        };
        set(
            t,
            "gyro_noise_density_rad_s_sqrt_hz",
            mean_term(r, Some(imu), true, white),
        );
        set(
            t,
            "accel_noise_density_m_s2_sqrt_hz",
            mean_term(r, Some(imu), false, white),
        );
        set(
            t,
            "gyro_bias_instability_rad_s",
            mean_term(r, Some(imu), true, bias_inst),
        );
        set(
            t,
            "accel_bias_instability_m_s2",
            mean_term(r, Some(imu), false, bias_inst),
        );
    }
    write_file(path, &toml::to_string(&doc).failure(Failure::Internal)?)
}

/// A float as YAML 1.1 reads it (PyYAML, which Kalibr uses, needs a dot in the mantissa
/// and a sign in the exponent).
fn yaml_float(v: f64) -> String {
    let s = format!("{v:.6e}");
    match s.split_once('e') {
        Some((m, e)) if !e.starts_with('-') => format!("{m}e+{e}"),
        _ => s,
    }
}

/// Kalibr's IMU YAML for one IMU (as `allan_variance_ros` writes it):
/// [`rims_core::allan::kalibr_noise`] of the gyro and the accelerometer axes.
fn kalibr_yaml(r: &AllanResult, imu: &str, rate_hz: f64) -> (String, Vec<String>) {
    let mut notes = Vec::new();
    let mut triad = |gyro: bool| -> KalibrNoise {
        let name = if gyro { "gyroscope" } else { "accelerometer" };
        let axes: Vec<(&[AllanPoint], &NoiseFit)> = r
            .axes
            .iter()
            .filter(|a| a.imu == imu && a.axis.starts_with(if gyro { "gyro" } else { "accel" }))
            .map(|a| (a.curve.as_slice(), &a.fit))
            .collect();
        match kalibr_noise(&axes) {
            Some(k) => {
                if k.random_walk_bound_axes > 0 {
                    notes.push(format!(
                        "{name}_random_walk: {} of 3 axes show no rate random walk; the upper \
                         bound σ(τ)·√(3/τ) at the longest reliable τ is used for them",
                        k.random_walk_bound_axes
                    ));
                }
                if k.missing_noise_axes > 0 {
                    notes.push(format!(
                        "{name}_noise_density: {} of 3 axes have no white-noise estimate",
                        k.missing_noise_axes
                    ));
                }
                k
            }
            None => {
                notes.push(format!(
                    "{name}: no white-noise estimate on any axis; written as 0"
                ));
                KalibrNoise {
                    noise_density: 0.0,
                    random_walk: 0.0,
                    random_walk_bound_axes: 0,
                    missing_noise_axes: axes.len(),
                }
            }
        }
    };
    let acc = triad(false);
    let gyr = triad(true);
    let topic = if imu == "imu1" {
        TOPIC_IMU1
    } else {
        TOPIC_IMU2
    };
    let text = format!(
        "# Kalibr IMU noise model of {imu} from `rims-cli allan {}` (means over the axes).\n\
         #Accelerometer\n\
         accelerometer_noise_density: {}  # m/s^2/sqrt(Hz)\n\
         accelerometer_random_walk: {}  # m/s^3/sqrt(Hz)\n\
         #Gyroscope\n\
         gyroscope_noise_density: {}  # rad/s/sqrt(Hz)\n\
         gyroscope_random_walk: {}  # rad/s^2/sqrt(Hz)\n\
         rostopic: '{topic}'\n\
         update_rate: {}  # Hz\n",
        Path::new(&r.recording)
            .file_name()
            .map_or(r.recording.clone(), |f| f.to_string_lossy().into_owned()),
        yaml_float(acc.noise_density),
        yaml_float(acc.random_walk),
        yaml_float(gyr.noise_density),
        yaml_float(gyr.random_walk),
        yaml_float(rate_hz),
    );
    (text, notes)
}

/// `[errors.gyro]` / `[errors.accel]` noise keys of a simulator scenario (rims-sim units).
fn scenario_fragment(r: &AllanResult) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Noise fitted by `rims-cli allan {}` (mean over axes and IMUs).\n\
         # Merge into a scenario's [errors.gyro] / [errors.accel] tables.",
        Path::new(&r.recording)
            .file_name()
            .map_or(r.recording.clone(), |f| f.to_string_lossy().into_owned())
    );
    let _ = writeln!(s, "[errors.gyro]");
    if let Some(n) = mean_term(r, None, true, white) {
        let _ = writeln!(s, "noise_density_deg_s_sqrt_hz = {:e}", n / DEG);
    }
    if let Some(k) = mean_term(r, None, true, rrw) {
        let _ = writeln!(s, "bias_random_walk_deg_s_sqrt_s = {:e}", k / DEG);
    }
    let _ = writeln!(s, "\n[errors.accel]");
    if let Some(n) = mean_term(r, None, false, white) {
        let _ = writeln!(s, "noise_density_ug_sqrt_hz = {:e}", n / G0 * 1e6);
    }
    if let Some(k) = mean_term(r, None, false, rrw) {
        let _ = writeln!(s, "bias_random_walk_ug_sqrt_s = {:e}", k / G0 * 1e6);
    }
    s
}

const COLORS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];

/// One log-log chart (SVG text) of the three axes of one sensor.
fn chart(axes: &[&AxisResult], title: &str, unit: &str) -> Result<String> {
    let pts = axes
        .iter()
        .flat_map(|a| a.curve.iter())
        .filter(|p| p.adev > 0.0);
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, 0.0f64, f64::INFINITY, 0.0f64);
    for p in pts {
        x0 = x0.min(p.tau_s);
        x1 = x1.max(p.tau_s);
        y0 = y0.min(p.adev);
        y1 = y1.max(p.adev);
    }
    if !(x0 < x1 && y0 <= y1 && y0 > 0.0) {
        return Ok(String::new());
    }
    let (y0, y1) = (y0 / 2.0, y1 * 2.0);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (760, 480)).into_drawing_area();
        root.fill(&WHITE).failure(Failure::Internal)?;
        let mut c = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(80)
            .build_cartesian_2d((x0..x1).log_scale(), (y0..y1).log_scale())
            .failure(Failure::Internal)?;
        c.configure_mesh()
            .x_desc("cluster time τ [s]")
            .y_desc(format!("Allan deviation σ(τ) [{unit}]"))
            .x_label_formatter(&|v| format!("{v:.0e}"))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()
            .failure(Failure::Internal)?;
        for (a, color) in axes.iter().zip(COLORS) {
            let line: Vec<(f64, f64)> = a
                .curve
                .iter()
                .filter(|p| p.adev > 0.0)
                .map(|p| (p.tau_s, p.adev))
                .collect();
            c.draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))
                .failure(Failure::Internal)?
                .label(a.axis)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
            c.draw_series(line.iter().map(|&p| Circle::new(p, 2, color.filled())))
                .failure(Failure::Internal)?;
            // The fitted white-noise line N/√τ, over the whole τ range, thin.
            if let Some(n) = a.fit.white {
                let fitted: Vec<(f64, f64)> = [x0, x1]
                    .iter()
                    .map(|&t| (t, n.value / t.sqrt()))
                    .filter(|p| p.1 >= y0 && p.1 <= y1)
                    .collect();
                if fitted.len() == 2 {
                    c.draw_series(LineSeries::new(fitted, color.mix(0.35).stroke_width(1)))
                        .failure(Failure::Internal)?;
                }
            }
        }
        c.configure_series_labels()
            .border_style(BLACK)
            .background_style(WHITE.mix(0.8))
            .draw()
            .failure(Failure::Internal)?;
        root.present().failure(Failure::Internal)?;
    }
    Ok(svg)
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// The self-contained HTML report (no network: inline SVG, inline style).
fn html(r: &AllanResult) -> Result<String> {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>Allan deviation — {}</title>\
         <style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}\
         pre{{background:#f6f6f6;padding:1em}}</style></head><body>\n<h1>Allan deviation</h1>\n<p>{}</p>\n",
        escape(&r.recording),
        escape(&r.recording)
    );
    for w in &r.warnings {
        let _ = writeln!(h, "<p><b>warning:</b> {}</p>", escape(w));
    }
    let _ = writeln!(h, "<pre>{}</pre>", escape(&table(r)));
    for (imu, _) in &r.sample_rate_hz {
        for (prefix, unit, name) in [
            ("gyro", "rad/s", "gyroscopes"),
            ("accel", "m/s²", "accelerometers"),
        ] {
            let axes: Vec<&AxisResult> = r
                .axes
                .iter()
                .filter(|a| a.imu == *imu && a.axis.starts_with(prefix))
                .collect();
            let svg = chart(&axes, &format!("{imu} {name}"), unit)?;
            let _ = writeln!(h, "<h2>{imu} {name}</h2>\n{svg}");
        }
    }
    let _ = writeln!(
        h,
        "<p>Overlapping Allan deviation (rims_core::allan, validated against allantools). \
         Thin lines: fitted white noise N/√τ.</p></body></html>"
    );
    Ok(h)
}
