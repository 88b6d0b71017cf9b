//! `rims-daemon`: acquisition, platform control and recording on the trolley.
//!
//! ```text
//! rims-daemon run [--config /etc/rims/rims.toml]
//! rims-daemon check-config FILE
//! ```
//!
//! Exit codes: 0 stopped cleanly; 1 the recording failed while running (e.g. disk full; what
//! was written stays readable); 2 bad configuration or a port/file that cannot be opened at
//! start (motors never enabled).

use clap::{Parser, Subcommand};
use rims_daemon::config::{Config, DEFAULT_CONFIG_PATH};
use rims_daemon::run::{self, Outcome};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit code: the recording failed while running.
const EXIT_RUNTIME: u8 = 1;
/// Exit code: bad configuration or start-up failure (nothing was enabled).
const EXIT_START: u8 = 2;

#[derive(Parser)]
#[command(
    name = "rims-daemon",
    version,
    about = "RIMS acquisition daemon: reads both IMUs and the MCU, drives the platforms, records MCAP"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Acquire and record until SIGTERM/SIGINT.
    Run {
        /// Configuration file.
        #[arg(long, short, default_value = DEFAULT_CONFIG_PATH)]
        config: PathBuf,
    },
    /// Validate a configuration file; errors name the key and line.
    CheckConfig {
        /// Configuration file.
        file: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("RIMS_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_START } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match cli.command {
        Command::CheckConfig { file } => match Config::load(&file) {
            Ok(c) => {
                println!(
                    "{}: ok (imu1 {} {}, imu2 {} {}, mcu {}; rate {} °/s, ramp {} s; output {})",
                    file.display(),
                    c.ports.imu1.path.display(),
                    c.ports.imu1.protocol.name(),
                    c.ports.imu2.path.display(),
                    c.ports.imu2.protocol.name(),
                    c.ports.mcu.path.display(),
                    c.rotation.rate_deg_s,
                    c.rotation.ramp_s,
                    c.recording.output_dir.display()
                );
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(EXIT_START)
            }
        },
        Command::Run { config } => {
            let cfg = match Config::load(&config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(EXIT_START);
                }
            };
            match run::run(cfg) {
                Ok(Outcome::Stopped(summary)) => {
                    for (path, bytes) in &summary.files {
                        eprintln!("recorded {} ({bytes} bytes)", path.display());
                    }
                    ExitCode::SUCCESS
                }
                Ok(Outcome::RecordingFailed(e)) => {
                    eprintln!("error: recording failed: {e:#}");
                    ExitCode::from(EXIT_RUNTIME)
                }
                Err(e) => {
                    eprintln!("error: {e:#}");
                    ExitCode::from(EXIT_START)
                }
            }
        }
    }
}
