//! `rims-cli simulate`: run the rig simulator and write a recording in the RIMS format
//! (exactly what the daemon would record) and, separately, the ground truth as CSV.
//!
//! The truth never goes into the recording. Its columns are [`TRUTH_HEADER`]: time on the
//! recording's clock (ns since the UNIX epoch), the trolley reference point (east, north, m),
//! the heading (rad, counter-clockwise from east, continuous: laps add 2π), the distance
//! travelled along the path (m) and the forward speed (m/s).
//!
//! `--scenario six-position` / `--scenario rotating-platform` write a calibration recording
//! instead ([`rims_sim::calibration`]), for `rims-cli calibrate`; then `--truth` gets the true
//! error models as TOML ([`models_toml`]).

use crate::exit::{fail, Failure, WithFailure};
use anyhow::Result;
use rims_core::time::TimestampNs;
use rims_record::{Compression, RecordingWriter, WriterOptions};
use rims_sim::calibration::{CalibrationKind, CalibrationPlan};
use rims_sim::{Scenario, SimEvent, Simulator, TruthSample};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Arguments of `rims-cli simulate`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario TOML (every key optional; defaults = the paper's experiment, see
    /// scenarios/paper.toml; unknown keys are an error), or a built-in calibration recording:
    /// `six-position` (each IMU in a cube, every axis up and down, then a turn about the
    /// vertical with x, y and z up) or `rotating-platform` (still, level trolley, platforms at
    /// ±0.5 and ±1 rev/s), for `rims-cli calibrate`. A file of that name takes precedence.
    #[arg(long, value_name = "FILE|KIND")]
    pub scenario: Option<PathBuf>,
    /// With a calibration `--scenario` only: the scenario TOML whose sensors (errors, noise),
    /// sampling, Earth rate and geometry the calibration recording uses (default: the
    /// built-in default scenario).
    #[arg(long, value_name = "FILE")]
    pub base: Option<PathBuf>,
    /// Random seed (default: the scenario's `seed`). Same seed, same recording.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Run length in seconds (default: one lap after the initial static period). Longer runs
    /// drive further laps, stopping and marking at every control point. Not for calibration
    /// scenarios (their motion plan fixes the length).
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    pub duration: Option<f64>,
    /// IMU sample rate in Hz, both IMUs (default: the scenario's, 100 Hz).
    #[arg(long, value_name = "HZ", allow_negative_numbers = true)]
    pub rate: Option<f64>,
    /// Ideal sensors: exact calibration, no dynamic errors, noise and quantisation only.
    #[arg(long)]
    pub ideal: bool,
    /// The recording to write (MCAP).
    #[arg(
        short = 'o',
        long = "output",
        value_name = "run.mcap",
        required_unless_present = "print_scenario"
    )]
    pub output: Option<PathBuf>,
    /// Also write the ground truth to this file: for a rig run, the trajectory as CSV
    /// (t_ns,x_m,y_m,heading_rad,distance_m,speed_m_s); for a calibration scenario, the true static error models of both
    /// IMUs as TOML `[imu1]`/`[imu2]` tables in the setup's format (the same keys
    /// `rims-cli calibrate -o` writes: lever_arm_m, gyro_bias_rad_s, gyro_matrix,
    /// accel_bias_m_s2, accel_matrix; raw = matrix · true + bias).
    #[arg(long, value_name = "truth.csv|truth.toml")]
    pub truth: Option<PathBuf>,
    /// Chunk compression of the recording.
    #[arg(long, value_enum, default_value = "lz4")]
    pub compression: CompressionArg,
    /// Print the effective scenario (after --scenario, --duration, --rate, --ideal) as TOML
    /// with every key, and exit.
    #[arg(long)]
    pub print_scenario: bool,
    /// No progress bar.
    #[arg(short, long)]
    pub quiet: bool,
}

/// Compression choice on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum CompressionArg {
    /// LZ4 (fast).
    Lz4,
    /// Zstandard (smaller).
    Zstd,
    /// None.
    None,
}

/// Header of the truth CSV (`--truth`): the five contract columns, then the speed.
pub const TRUTH_HEADER: &str = "t_ns,x_m,y_m,heading_rad,distance_m,speed_m_s";

/// One truth CSV row (without the newline), matching [`TRUTH_HEADER`].
pub fn write_truth_row(out: &mut impl Write, t: &TruthSample) -> std::io::Result<()> {
    writeln!(
        out,
        "{},{},{},{},{},{}",
        t.t.0, t.x_m, t.y_m, t.heading_rad, t.distance_m, t.speed_m_s
    )
}

/// Message counts of a simulated recording.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// IMU messages (both IMUs).
    pub imu: u64,
    /// Encoder messages.
    pub encoder: u64,
    /// Platform messages.
    pub platforms: u64,
    /// Control-point marks.
    pub control_points: u64,
    /// Truth rows written.
    pub truth: u64,
}

/// Read a scenario file (exit code 3 if unreadable, 4 if invalid).
pub fn load_scenario(path: &Path) -> Result<Scenario> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        fail(
            Failure::Input,
            format!("{}: cannot read the scenario: {e}", path.display()),
        )
    })?;
    Scenario::from_toml_str(&text)
        .map_err(|e| fail(Failure::Setup, format!("{}: {e}", path.display())))
}

/// The truth written next to a recording (`--truth`).
#[derive(Clone, Copy, Debug)]
pub enum TruthOut<'a> {
    /// No truth file.
    None,
    /// The trajectory truth CSV ([`TRUTH_HEADER`]), from the [`SimEvent::Truth`] events.
    Csv(&'a Path),
    /// A fixed text (the true error models of a calibration recording, TOML).
    Text(&'a Path, &'a str),
}

impl<'a> TruthOut<'a> {
    fn path(self) -> Option<&'a Path> {
        match self {
            TruthOut::None => None,
            TruthOut::Csv(p) | TruthOut::Text(p, _) => Some(p),
        }
    }
}

/// What goes into a recording: the setup TOML it carries, its start time (for the progress
/// bar) and the events in time order.
pub struct Source<I> {
    /// The setup TOML embedded in the recording.
    pub setup: String,
    /// Start of the run on the recording's clock.
    pub start: TimestampNs,
    /// The events, in time order.
    pub events: I,
}

impl Source<Simulator> {
    /// A rig run of the simulator.
    pub fn rig(sim: Simulator) -> Self {
        Self {
            setup: sim.setup().to_toml_string(),
            start: sim.start_time(),
            events: sim,
        }
    }
}

/// Write `source` into the recording `run` and, when given, the truth file. Both are
/// written under a temporary name in their folder and renamed when complete, so a failed run
/// never leaves a half-written file under the requested name.
pub fn simulate_into<I: Iterator<Item = SimEvent>>(
    source: Source<I>,
    run: &Path,
    truth: TruthOut<'_>,
    compression: Compression,
    progress: Option<&indicatif::ProgressBar>,
) -> Result<Counts> {
    let partial = |p: &Path| {
        let mut name = p.file_name().unwrap_or_default().to_os_string();
        name.push(".partial");
        p.with_file_name(name)
    };
    let run_tmp = partial(run);
    let truth_tmp = truth.path().map(partial);
    let truth_partial = match (truth, &truth_tmp) {
        (TruthOut::Csv(_), Some(t)) => TruthOut::Csv(t),
        (TruthOut::Text(_, text), Some(t)) => TruthOut::Text(t, text),
        _ => TruthOut::None,
    };
    let result = write_partial(source, &run_tmp, truth_partial, compression, progress);
    let rename = |from: &Path, to: &Path| {
        std::fs::rename(from, to).map_err(|e| {
            fail(
                Failure::Internal,
                format!("{}: cannot rename to {}: {e}", from.display(), to.display()),
            )
        })
    };
    let result = result.and_then(|counts| {
        rename(&run_tmp, run)?;
        if let (Some(from), Some(to)) = (&truth_tmp, truth.path()) {
            rename(from, to)?;
        }
        Ok(counts)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&run_tmp);
        if let Some(t) = &truth_tmp {
            let _ = std::fs::remove_file(t);
        }
    }
    result
}

fn write_partial<I: Iterator<Item = SimEvent>>(
    source: Source<I>,
    run: &Path,
    truth: TruthOut<'_>,
    compression: Compression,
    progress: Option<&indicatif::ProgressBar>,
) -> Result<Counts> {
    let Source {
        setup,
        start,
        events,
    } = source;
    let mut next_tick_s = 1_u64;
    let options = WriterOptions {
        compression,
        // deterministic input, byte-identical output: flush by log time only, and rarely (an
        // offline file needs no fsync every second; the writer still fsyncs at the end)
        flush_on_wall_clock: false,
        flush_interval: std::time::Duration::from_secs(600),
        ..WriterOptions::default()
    };
    let rec =
        |e: rims_record::RecordError| fail(Failure::Internal, format!("{}: {e}", run.display()));
    let mut writer = RecordingWriter::create(run, &setup, options).map_err(rec)?;
    let mut truth_out = match truth.path() {
        Some(path) => {
            let file = std::fs::File::create(path).map_err(|e| {
                fail(
                    Failure::Internal,
                    format!("{}: cannot create the truth file: {e}", path.display()),
                )
            })?;
            Some((std::io::BufWriter::with_capacity(1 << 20, file), path))
        }
        None => None,
    };
    let werr = |path: &Path, e: std::io::Error| {
        fail(Failure::Internal, format!("{}: {e}", path.display()))
    };
    if let Some((out, path)) = truth_out.as_mut() {
        match truth {
            TruthOut::Csv(_) => writeln!(out, "{TRUTH_HEADER}"),
            TruthOut::Text(_, text) => out.write_all(text.as_bytes()),
            TruthOut::None => Ok(()),
        }
        .map_err(|e| werr(path, e))?;
    }
    let csv = matches!(truth, TruthOut::Csv(_));
    let mut counts = Counts::default();
    for event in events {
        match event {
            SimEvent::Imu(imu, s) => {
                writer.write_imu(imu, &s, s.t).map_err(rec)?;
                counts.imu += 1;
                if let Some(bar) = progress {
                    let elapsed_ns = s.t.ns_since(start).max(0) as u64;
                    if elapsed_ns >= next_tick_s * 1_000_000_000 {
                        next_tick_s = elapsed_ns / 1_000_000_000 + 1;
                        bar.set_position(elapsed_ns / 1_000_000_000);
                    }
                }
            }
            SimEvent::Encoder(s) => {
                writer.write_encoder(&s, s.t).map_err(rec)?;
                counts.encoder += 1;
            }
            SimEvent::Platforms(s) => {
                writer.write_platforms(&s, s.t).map_err(rec)?;
                counts.platforms += 1;
            }
            SimEvent::ControlPoint(s) => {
                writer.write_control_point(&s, s.t).map_err(rec)?;
                counts.control_points += 1;
            }
            SimEvent::Truth(t) => {
                if let (true, Some((out, path))) = (csv, truth_out.as_mut()) {
                    write_truth_row(out, &t).map_err(|e| werr(path, e))?;
                    counts.truth += 1;
                }
            }
        }
    }
    writer.finish().map_err(rec)?;
    if let Some((mut out, path)) = truth_out {
        out.flush().map_err(|e| werr(path, e))?;
    }
    Ok(counts)
}

/// The true error models of a calibration recording as `[imu1]`/`[imu2]` tables in the
/// setup's format (lever arms from `setup`), with a comment header.
pub fn models_toml(
    kind_name: &str,
    seed: u64,
    setup: &rims_core::setup::Setup,
    cal: &rims_sim::calibration::CalibrationRun,
) -> Result<String> {
    let rows = |m: &nalgebra::Matrix3<f64>| [0, 1, 2].map(|r| [m[(r, 0)], m[(r, 1)], m[(r, 2)]]);
    let mut table = toml::Table::new();
    for (i, (gyro, accel)) in cal.true_models.iter().enumerate() {
        let mut imu = setup.imu(i).clone();
        imu.gyro_bias_rad_s = gyro.bias.into();
        imu.gyro_matrix = rows(&gyro.matrix);
        imu.accel_bias_m_s2 = accel.bias.into();
        imu.accel_matrix = rows(&accel.matrix);
        table.insert(
            format!("imu{}", i + 1),
            toml::Value::try_from(&imu).failure(Failure::Internal)?,
        );
    }
    let body = toml::to_string(&table).failure(Failure::Internal)?;
    Ok(format!(
        "# true static error models of the simulated `{kind_name}` calibration recording, seed \
         {seed} (raw = matrix · true + bias)\n# rotation-correlated z-gyro scale (adds to \
         gyro_matrix[2][2] while a platform turns): imu1 {:e}, imu2 {:e}\n{body}",
        cal.rotation_scale_z[0], cal.rotation_scale_z[1]
    ))
}

/// Run the command.
pub fn run(args: Args) -> Result<()> {
    let kind = args
        .scenario
        .as_deref()
        .filter(|p| !p.exists())
        .and_then(|p| p.to_str())
        .and_then(|name| CalibrationKind::from_name(name).map(|k| (k, name)));
    if kind.is_none() && args.base.is_some() {
        return Err(fail(
            Failure::Usage,
            "--base is only for a calibration --scenario (six-position, rotating-platform)",
        ));
    }
    if let (Some((_, name)), Some(_)) = (kind, args.duration) {
        return Err(fail(
            Failure::Usage,
            format!(
                "--duration: not for the `{name}` calibration scenario (its plan fixes the length)"
            ),
        ));
    }
    let mut scenario = match (&args.scenario, kind, &args.base) {
        (_, Some(_), Some(base)) => load_scenario(base)?,
        (_, Some(_), None) | (None, None, _) => Scenario::default(),
        (Some(path), None, _) => load_scenario(path)?,
    };
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            return Err(fail(
                Failure::Usage,
                format!("--duration {d}: must be a positive number of seconds"),
            ));
        }
        scenario.duration_s = Some(d);
    }
    if let Some(r) = args.rate {
        if !(r.is_finite() && r > 0.0 && r <= 100_000.0) {
            return Err(fail(
                Failure::Usage,
                format!("--rate {r}: must be a sample rate in Hz, above 0 and at most 100000"),
            ));
        }
        scenario.sampling.imu_rate_hz = r;
    }
    if args.ideal {
        scenario.ideal = true;
    }
    scenario.validate().failure(Failure::Setup)?;
    if args.print_scenario {
        print!("{}", scenario.to_toml_string());
        return Ok(());
    }
    let run = args
        .output
        .as_deref()
        .ok_or_else(|| fail(Failure::Usage, "-o/--output is required"))?;
    let seed = args.seed.unwrap_or(scenario.seed);
    let compression = match args.compression {
        CompressionArg::Lz4 => Compression::Lz4,
        CompressionArg::Zstd => Compression::Zstd,
        CompressionArg::None => Compression::None,
    };
    if let Some((kind, name)) = kind {
        return run_calibration(&args, &scenario, kind, name, seed, run, compression);
    }
    let sim = Simulator::new(&scenario, seed).failure(Failure::Setup)?;
    let duration_s = sim.duration_s();
    let progress =
        (!args.quiet && std::io::stderr().is_terminal() && duration_s >= 60.0).then(|| {
            let bar = indicatif::ProgressBar::new(duration_s.ceil() as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} simulating {bar:30} {pos}/{len} s, ETA {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            bar.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
            bar
        });
    let started = Instant::now();
    let truth = args.truth.as_deref().map_or(TruthOut::None, TruthOut::Csv);
    let counts = simulate_into(Source::rig(sim), run, truth, compression, progress.as_ref());
    if let Some(bar) = &progress {
        bar.finish_and_clear();
    }
    let counts = counts?;
    let elapsed = started.elapsed().as_secs_f64();
    let size = std::fs::metadata(run).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "rims-cli simulate: scenario `{}`, seed {seed}, {duration_s:.1} s at {} Hz: {} IMU, {} encoder, \
         {} platform, {} control-point messages -> {} ({:.1} MB) in {elapsed:.2} s",
        scenario.name,
        scenario.sampling.imu_rate_hz,
        counts.imu,
        counts.encoder,
        counts.platforms,
        counts.control_points,
        run.display(),
        size as f64 / 1e6,
    );
    if let Some(path) = &args.truth {
        eprintln!(
            "rims-cli simulate: ground truth ({} rows, not in the recording) -> {}",
            counts.truth,
            path.display()
        );
    }
    Ok(())
}

/// `simulate --scenario six-position|rotating-platform`: generate the calibration recording
/// and write it like a rig run.
fn run_calibration(
    args: &Args,
    scenario: &Scenario,
    kind: CalibrationKind,
    name: &str,
    seed: u64,
    run: &Path,
    compression: Compression,
) -> Result<()> {
    let started = Instant::now();
    let plan = CalibrationPlan::new(kind);
    let cal = rims_sim::calibration::generate(scenario, &plan, seed).failure(Failure::Setup)?;
    let setup = cal.setup.clone();
    let models = match &args.truth {
        Some(_) => models_toml(name, seed, &setup, &cal)?,
        None => String::new(),
    };
    let truth = match &args.truth {
        Some(path) => TruthOut::Text(path, &models),
        None => TruthOut::None,
    };
    let start = TimestampNs(scenario.sampling.start_epoch_s * 1_000_000_000);
    let duration_s = cal
        .events
        .last()
        .map_or(0.0, |e| e.t().ns_since(start) as f64 * 1e-9);
    let source = Source {
        setup: setup.to_toml_string(),
        start,
        events: cal.events.into_iter(),
    };
    let counts = simulate_into(source, run, truth, compression, None)?;
    let elapsed = started.elapsed().as_secs_f64();
    let size = std::fs::metadata(run).map(|m| m.len()).unwrap_or(0);
    eprintln!(
        "rims-cli simulate: calibration scenario `{name}` (sensors of `{}`), seed {seed}, \
         {duration_s:.1} s at {} Hz: {} IMU, {} platform messages -> {} ({:.1} MB) in {elapsed:.2} s",
        scenario.name,
        scenario.sampling.imu_rate_hz,
        counts.imu,
        counts.platforms,
        run.display(),
        size as f64 / 1e6,
    );
    if let Some(path) = &args.truth {
        eprintln!(
            "rims-cli simulate: true error models (not in the recording) -> {}",
            path.display()
        );
    }
    Ok(())
}
