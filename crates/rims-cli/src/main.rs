//! `rims-cli`: simulate, inspect, analyse and report on RIMS recordings.
//!
//! Exit codes are documented in [`exit`].

mod commands;

mod exit;
mod report;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// RIMS — rotating inertial measurement systems for trolley surveying.
#[derive(Parser, Debug)]
#[command(name = "rims-cli", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Design a Butterworth filter and print its sections and response.
    Filter(commands::filter::Args),
    /// Show what a recording holds: channels, counts, rates, gaps, duration, setup.
    Info(commands::info::Args),
    /// Export one topic's decoded messages as CSV, JSON or JSON Lines.
    Export(commands::export::Args),
    /// Reprocess a recording with every method and compare them at the control points.
    Analyze(commands::analyze::Args),
    /// Simulate the paper's experiment, analyse it and write a report (start here).
    Demo(commands::demo::Args),
    /// Simulate the rig into a recording (and the ground truth into a CSV).
    Simulate(commands::simulate::Args),
    /// Estimate an IMU's error model from a calibration recording (static poses, turns).
    Calibrate(commands::calibrate::Args),
    /// Allan deviation and noise terms of every IMU axis in a static recording.
    Allan(commands::allan::Args),
    /// Ask the running daemon for its health: streams, rates, file, disk, live position.
    Status(commands::status::Args),
    /// Record a control-point mark through the running daemon.
    Mark(commands::mark::Args),
    /// Start, stop or split the running daemon's recording.
    Run(commands::run::Args),
    /// Record an operator note in the running daemon's recording.
    Note(commands::run::NoteArgs),
    /// Run a guided calibration in the running daemon (poses, turns, platform rates) and
    /// wait for its result.
    GuidedCalibration(commands::guided::Args),
    /// Write man pages and shell completions into a folder (packaging only).
    #[cfg(feature = "gen-docs")]
    #[command(hide = true)]
    GenerateDocs {
        /// Output folder (`man/`, `completions/` inside).
        out: std::path::PathBuf,
    },
}

/// Write the man pages (one per command and subcommand) and the bash, zsh and fish
/// completions of `cmd` into `out/man` and `out/completions` (for the Debian package).
#[cfg(feature = "gen-docs")]
fn generate_docs(mut cmd: clap::Command, out: &std::path::Path) -> std::io::Result<()> {
    let name = cmd.get_name().to_string();
    let man = out.join("man");
    let completions = out.join("completions");
    std::fs::create_dir_all(&man)?;
    std::fs::create_dir_all(&completions)?;
    clap_mangen::generate_to(cmd.clone(), &man)?;
    for shell in [
        clap_complete::Shell::Bash,
        clap_complete::Shell::Zsh,
        clap_complete::Shell::Fish,
    ] {
        clap_complete::generate_to(shell, &mut cmd, &name, &completions)?;
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    exit::install_panic_hook();
    // A panic is a bug: the hook names it; unwinding to here runs the destructors that
    // remove partial output files, then the process exits with code 1 (not Rust's 101).
    match std::panic::catch_unwind(|| run(cli)) {
        Ok(Ok(())) => ExitCode::SUCCESS,
        Ok(Err(e)) => exit::report(&e),
        Err(_) if exit::stdout_closed() => ExitCode::from(exit::BROKEN_PIPE_CODE),
        Err(_) => ExitCode::from(exit::Failure::Internal.code()),
    }
}

/// The environment variable that makes a debug build panic before running its command:
/// the trigger of the test that a panic is reported as a bug (`tests/integration/cli_panic.rs`).
/// Release builds ignore it.
#[cfg(debug_assertions)]
const DEBUG_PANIC_ENV: &str = "RIMS_CLI_DEBUG_PANIC";

fn run(cli: Cli) -> anyhow::Result<()> {
    #[cfg(debug_assertions)]
    if std::env::var_os(DEBUG_PANIC_ENV).is_some() {
        panic!("{DEBUG_PANIC_ENV} is set (the panic test's trigger in debug builds)");
    }
    match cli.command {
        Command::Filter(args) => commands::filter::run(args),
        Command::Info(args) => commands::info::run(args),
        Command::Export(args) => commands::export::run(args),
        Command::Analyze(args) => commands::analyze::run(args),
        Command::Demo(args) => commands::demo::run(args),
        Command::Simulate(args) => commands::simulate::run(args),
        Command::Calibrate(args) => commands::calibrate::run(args),
        Command::Allan(args) => commands::allan::run(args),
        Command::Status(args) => commands::status::run(args),
        Command::Mark(args) => commands::mark::run(args),
        Command::Run(args) => commands::run::run(args),
        Command::Note(args) => commands::run::note(args),
        Command::GuidedCalibration(args) => commands::guided::run(args),
        #[cfg(feature = "gen-docs")]
        Command::GenerateDocs { out } => {
            generate_docs(<Cli as clap::CommandFactory>::command(), &out).map_err(Into::into)
        }
    }
}
