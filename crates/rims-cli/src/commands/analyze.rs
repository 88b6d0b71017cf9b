//! `rims-cli analyze`: reprocess one run (one or more recordings) with every navigation method
//! and report how good each was against the surveyed control points.
//!
//! Outputs: the terminal table (default), `--json` on stdout (`docs/analysis-json.md`),
//! `--trajectory` CSV and `--report` HTML (`docs/report.md`). The same input always gives
//! byte-identical outputs.

use crate::exit::{fail, Failure};
use crate::report::adapt::{NavRequest, Navigator};
use crate::report::collect::Collector;
use crate::report::input::{resolve_setup, JoinedInput};
use crate::report::{self, Analysis, METHOD_ORDER};
use anyhow::Result;
use rims_record::Record;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `rims-cli analyze`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Recording(s) of one run; parts of a split run are joined in time order.
    #[arg(required = true, value_name = "RUN.mcap")]
    pub inputs: Vec<PathBuf>,
    /// Rig description to use instead of the one embedded in the recording.
    #[arg(long, value_name = "SETUP.toml")]
    pub setup: Option<PathBuf>,
    /// Surveyed control points (CSV `id,x,y`, metres, x east, y north) replacing the setup's.
    #[arg(long, value_name = "CPS.csv")]
    pub control_points: Option<PathBuf>,
    /// Methods to run, comma-separated: zupt, rims_single, rims_pair, encoder, fused.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "zupt,rims_single,rims_pair,encoder,fused"
    )]
    pub methods: Vec<String>,
    /// Print the results as JSON on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write the self-contained HTML report here.
    #[arg(long, value_name = "REPORT.html")]
    pub report: Option<PathBuf>,
    /// Write the trajectories of all methods here (CSV `method,t_ns,x_m,y_m,heading_rad`).
    #[arg(long, value_name = "TRAJ.csv")]
    pub trajectory: Option<PathBuf>,
    /// Rate of the trajectory CSV, Hz (at least 10; the IMU rate when higher than it).
    #[arg(long, value_name = "HZ", default_value_t = 100.0)]
    pub trajectory_rate_hz: f64,
    /// Keep every stage causal (no zero-phase filtering, no smoother): the results equal what
    /// the daemon computes live.
    #[arg(long)]
    pub causal: bool,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
    /// Analyse every run found in the given folders and files (parts of a split run joined
    /// by their `rims.run` record, else by the `<stem>_NNN.mcap` names), in parallel; needs
    /// `--summary`.
    #[arg(long, requires = "summary")]
    pub batch: bool,
    /// Runs analysed at once in `--batch` (default: the number of cores), within the memory
    /// budget.
    #[arg(long, value_name = "N", requires = "batch")]
    pub jobs: Option<usize>,
    /// `--batch`: the summary table (CSV, one row per run, failures included).
    #[arg(long, value_name = "SUMMARY.csv", requires = "batch")]
    pub summary: Option<PathBuf>,
    /// `--batch`: write one HTML report per run here, and `index.html` linking them.
    #[arg(long, value_name = "DIR", requires = "batch")]
    pub report_dir: Option<PathBuf>,
    /// `--batch`: memory budget of the runs in flight, MiB (default: half the available
    /// memory). A run is budgeted at its IMU epochs × 220 bytes + 64 MiB.
    #[arg(long, value_name = "MIB", requires = "batch")]
    pub memory_mib: Option<u64>,
}

/// Check `--methods` and return them in the canonical order.
pub fn parse_methods(list: &[String]) -> Result<Vec<String>> {
    let mut wanted = Vec::new();
    for m in list.iter().map(|m| m.trim()).filter(|m| !m.is_empty()) {
        if !METHOD_ORDER.contains(&m) {
            return Err(fail(
                Failure::Usage,
                format!(
                    "unknown method `{m}` in --methods (known: {})",
                    METHOD_ORDER.join(", ")
                ),
            ));
        }
        wanted.push(m.to_string());
    }
    if wanted.is_empty() {
        return Err(fail(Failure::Usage, "--methods lists no method"));
    }
    Ok(METHOD_ORDER
        .iter()
        .filter(|m| wanted.iter().any(|w| w == *m))
        .map(|m| m.to_string())
        .collect())
}

/// Run the whole analysis and return its result (no output is written).
pub fn analyze(args: &Args) -> Result<Analysis> {
    let methods = parse_methods(&args.methods)?;
    if !(args.trajectory_rate_hz.is_finite() && args.trajectory_rate_hz >= 10.0) {
        return Err(fail(
            Failure::Usage,
            format!(
                "--trajectory-rate-hz must be at least 10 (got {})",
                args.trajectory_rate_hz
            ),
        ));
    }
    let mut input = JoinedInput::open(&args.inputs)?;
    let resolved = resolve_setup(
        args.setup.as_deref(),
        args.control_points.as_deref(),
        &input.setup_texts(),
    )?;
    let setup = resolved.setup;
    let request = NavRequest {
        setup: &setup,
        methods: &methods,
        causal: args.causal,
        trajectory_rate_hz: args.trajectory_rate_hz,
    };
    let mut nav = Navigator::new(&request)?;
    let mut collector = Collector::new(&setup);

    let progress = progress_bar(args, &input);
    stream(&mut input, &mut collector, &mut nav, progress.as_ref())?;
    if let Some(p) = progress {
        p.finish_and_clear();
    }

    let mut warnings = input.warnings();
    warnings.extend(resolved.warnings);
    let summary = &collector.summary;
    if summary.imu_messages[0] == 0 {
        return Err(fail(
            Failure::Input,
            format!(
                "{}: no messages on /imu1/data_raw: no method can run without IMU1",
                input
                    .paths()
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    warnings.extend(collector.gap_warnings());

    let spinner = show_progress(args, &input).then(|| {
        let s = indicatif::ProgressBar::new_spinner();
        s.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
        s.set_message(if args.causal {
            "computing trajectories and metrics"
        } else {
            "reprocessing: zero-phase filtering, ZUPT re-integration, smoother"
        });
        s.enable_steady_tick(std::time::Duration::from_millis(150));
        s
    });
    let mut analysis = nav.finish(&collector)?;
    if let Some(s) = spinner {
        s.finish_and_clear();
    }
    analysis.warnings.splice(0..0, warnings);
    let mut summary = collector.summary.clone();
    summary.files = input
        .paths()
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    summary.imu_rate_hz = collector.imu_rate_hz();
    summary.processing = if args.causal {
        "causal".into()
    } else {
        "zero-phase+smoother".into()
    };
    summary.setup_source = resolved.source;
    summary.control_points_source = resolved.control_points_source;
    analysis.recording = summary;
    analysis.control_points = setup
        .course
        .as_ref()
        .map(|c| c.control_points.clone())
        .unwrap_or_default();
    Ok(analysis)
}

/// Records per batch handed from the reading thread to the navigation thread.
const BATCH: usize = 4096;
/// Batches in flight (bounds the memory between the two threads).
const BATCHES_IN_FLIGHT: usize = 4;

/// Stream every record through the collector and the pipeline. Reading (decompression, CDR
/// decoding) runs on one thread, the collector and the navigation pipeline on the caller's;
/// batches of [`BATCH`] records pass through a bounded channel, so memory stays bounded and
/// the two halves overlap on a two-core machine. Record order is preserved.
fn stream(
    input: &mut JoinedInput,
    collector: &mut Collector,
    nav: &mut Navigator,
    progress: Option<&indicatif::ProgressBar>,
) -> Result<()> {
    let (full_tx, full_rx) = std::sync::mpsc::sync_channel::<Vec<Record>>(BATCHES_IN_FLIGHT);
    let (empty_tx, empty_rx) = std::sync::mpsc::channel::<Vec<Record>>();
    std::thread::scope(|scope| {
        let reader = scope.spawn(move || -> Result<()> {
            let mut n: u64 = 0;
            loop {
                let mut batch = empty_rx
                    .try_recv()
                    .unwrap_or_else(|_| Vec::with_capacity(BATCH));
                batch.clear();
                while batch.len() < BATCH {
                    match input.next_record()? {
                        Some(r) => batch.push(r),
                        None => break,
                    }
                }
                let done = batch.len() < BATCH;
                n += batch.len() as u64;
                if let Some(p) = progress {
                    p.set_position(n);
                }
                if !batch.is_empty() && full_tx.send(batch).is_err() {
                    return Ok(());
                }
                if done {
                    return Ok(());
                }
            }
        });
        for batch in full_rx.iter() {
            for r in &batch {
                collector.record(r);
                nav.push(r);
            }
            let _ = empty_tx.send(batch);
        }
        reader
            .join()
            .unwrap_or_else(|_| Err(fail(Failure::Internal, "the reading thread panicked")))
    })
}

/// Progress is shown only to a person: stderr is a terminal, the input is large, no `--quiet`.
fn show_progress(args: &Args, input: &JoinedInput) -> bool {
    crate::progress::shown(args.quiet, input.total_bytes)
}

fn progress_bar(args: &Args, input: &JoinedInput) -> Option<indicatif::ProgressBar> {
    show_progress(args, input).then(|| crate::progress::reading_bar(input.total_messages))
}

/// Write `bytes` to `path` through a temporary file in the same directory, so a failed run
/// never leaves a half-written output.
pub fn write_output(path: &Path, bytes: &[u8]) -> Result<()> {
    let err = |e: std::io::Error| {
        fail(
            Failure::Internal,
            format!("{}: cannot write: {e}", path.display()),
        )
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(fail(
            Failure::Internal,
            format!(
                "{}: cannot write: directory {} does not exist",
                path.display(),
                dir.display()
            ),
        ));
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "output".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(err)
}

/// Write the file outputs requested by `args`.
pub fn write_files(args: &Args, analysis: &Analysis) -> Result<()> {
    if let Some(path) = &args.trajectory {
        let mut buf = Vec::new();
        report::csv::write(analysis, &mut buf)
            .map_err(|e| fail(Failure::Internal, format!("trajectory CSV: {e}")))?;
        write_output(path, &buf)?;
    }
    if let Some(path) = &args.report {
        let html = report::html::render(analysis)?;
        write_output(path, html.as_bytes())?;
    }
    Ok(())
}

/// Run the command.
pub fn run(args: Args) -> Result<()> {
    if args.batch {
        return crate::commands::batch::run(&args);
    }
    let analysis = analyze(&args)?;
    write_files(&args, &analysis)?;
    let mut out = std::io::stdout().lock();
    let text = if args.json {
        report::json::render(&analysis)
    } else {
        report::table::render(&analysis)
    };
    if args.json {
        for w in &analysis.warnings {
            eprintln!("rims-cli: warning: {w}");
        }
    }
    // A closed pipe (e.g. `| head`) is not an error worth a message.
    match out.write_all(text.as_bytes()).and_then(|_| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        Err(e) => Err(fail(Failure::Internal, format!("stdout: {e}"))),
    }
}
