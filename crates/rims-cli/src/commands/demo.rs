//! `rims-cli demo`: simulate the paper's experiment (built in, no files needed) into a folder,
//! analyse it with every method and print the comparison table and the report's path.
//!
//! The folder gets `run.mcap` (the recording, as the daemon would write it), `truth.csv` (the
//! simulator's ground truth, never part of a recording), `report.html` and `analysis.json`.

use crate::commands::analyze;
use crate::exit::{fail, Failure, WithFailure};
use anyhow::Result;
use rims_record::{RecordingWriter, WriterOptions};
use rims_sim::{Scenario, SimEvent, Simulator};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `rims-cli demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Folder for run.mcap, truth.csv, report.html and analysis.json (created if needed).
    #[arg(long, value_name = "DIR", default_value = "rims-demo")]
    pub out: PathBuf,
    /// Simulator seed (the scenario's default seed when omitted).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Scenario TOML instead of the built-in paper scenario.
    #[arg(long, value_name = "SCENARIO.toml")]
    pub scenario: Option<PathBuf>,
}

/// Header of `truth.csv`.
pub const TRUTH_HEADER: &str = "t_ns,x_m,y_m,heading_rad,distance_m,speed_m_s";

/// Simulate `scenario` with `seed` into `run` (recording) and `truth` (CSV). Returns the
/// number of messages written.
pub fn simulate_to(scenario: &Scenario, seed: u64, run: &Path, truth: &Path) -> Result<u64> {
    let mut sim = Simulator::new(scenario, seed).failure(Failure::Setup)?;
    let setup = sim.setup().to_toml_string();
    let mut writer = RecordingWriter::create(run, &setup, WriterOptions::default())
        .map_err(|e| fail(Failure::Internal, format!("{}: {e}", run.display())))?;
    let truth_file = std::fs::File::create(truth)
        .map_err(|e| fail(Failure::Internal, format!("{}: {e}", truth.display())))?;
    let mut truth_out = std::io::BufWriter::new(truth_file);
    let werr = |e: std::io::Error| fail(Failure::Internal, format!("{}: {e}", truth.display()));
    writeln!(truth_out, "{TRUTH_HEADER}").map_err(werr)?;
    let rec =
        |e: rims_record::RecordError| fail(Failure::Internal, format!("{}: {e}", run.display()));
    let mut n = 0u64;
    for ev in sim.by_ref() {
        match ev {
            SimEvent::Imu(imu, s) => writer.write_imu(imu, &s, s.t).map_err(rec)?,
            SimEvent::Encoder(s) => writer.write_encoder(&s, s.t).map_err(rec)?,
            SimEvent::Platforms(s) => writer.write_platforms(&s, s.t).map_err(rec)?,
            SimEvent::ControlPoint(s) => writer.write_control_point(&s, s.t).map_err(rec)?,
            SimEvent::Truth(t) => {
                writeln!(
                    truth_out,
                    "{},{},{},{},{},{}",
                    t.t.0, t.x_m, t.y_m, t.heading_rad, t.distance_m, t.speed_m_s
                )
                .map_err(werr)?;
                continue;
            }
        }
        n += 1;
    }
    writer.finish().map_err(rec)?;
    truth_out.flush().map_err(werr)?;
    Ok(n)
}

/// Run the command.
pub fn run(args: Args) -> Result<()> {
    let scenario = match &args.scenario {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| {
                fail(
                    Failure::Setup,
                    format!("{}: cannot read scenario: {e}", path.display()),
                )
            })?;
            Scenario::from_toml_str(&text)
                .map_err(|e| fail(Failure::Setup, format!("{}: {e}", path.display())))?
        }
        None => Scenario::default(),
    };
    let seed = args.seed.unwrap_or(scenario.seed);
    std::fs::create_dir_all(&args.out).map_err(|e| {
        fail(
            Failure::Internal,
            format!("{}: cannot create the folder: {e}", args.out.display()),
        )
    })?;
    let run_path = args.out.join("run.mcap");
    let truth_path = args.out.join("truth.csv");
    let report_path = args.out.join("report.html");
    let json_path = args.out.join("analysis.json");
    eprintln!(
        "rims-cli demo: simulating scenario `{}` (seed {seed}) into {}",
        scenario.name,
        run_path.display()
    );
    simulate_to(&scenario, seed, &run_path, &truth_path)?;

    let analyze_args = analyze::Args {
        inputs: vec![run_path],
        setup: None,
        control_points: None,
        methods: crate::report::METHOD_ORDER
            .iter()
            .map(|s| s.to_string())
            .collect(),
        json: false,
        report: Some(report_path.clone()),
        trajectory: None,
        trajectory_rate_hz: 100.0,
        causal: false,
        quiet: false,
        batch: false,
        jobs: None,
        summary: None,
        report_dir: None,
        memory_mib: None,
    };
    let analysis = analyze::analyze(&analyze_args)?;
    analyze::write_files(&analyze_args, &analysis)?;
    analyze::write_output(
        &json_path,
        crate::report::json::render(&analysis).as_bytes(),
    )?;
    let mut out = std::io::stdout().lock();
    let text = format!(
        "{}\nreport:   {}\njson:     {}\ntruth:    {}\n",
        crate::report::table::render(&analysis),
        report_path.display(),
        json_path.display(),
        truth_path.display()
    );
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(fail(Failure::Internal, format!("stdout: {e}"))),
    }
}
