//! `rims-daemon`: acquisition, platform control and recording on the trolley.
//!
//! ```text
//! rims-daemon run [--config /etc/rims/rims.toml]
//! rims-daemon check-config FILE
//! ```
//!
//! Exit codes (motors are never enabled when the daemon stops at start, codes ≥ 2), chosen so
//! the unit's `RestartPreventExitStatus=` can tell a fault that a restart may cure from one it
//! cannot:
//!
//! | code | meaning | restart helps |
//! |---|---|---|
//! | 0 | stopped cleanly | — |
//! | 1 | the recording failed while running (e.g. disk full; what was written stays readable) | maybe |
//! | 2 | bad command line | no |
//! | 69 | a serial device missing or not accessible at start (`EX_UNAVAILABLE`) | yes: it may be plugged in |
//! | 71 | the system refused a thread or signal handler at start (`EX_OSERR`) | maybe |
//! | 73 | the recording folder or first file cannot be created (`EX_CANTCREAT`) | maybe: a disk may be mounted |
//! | 78 | bad configuration (`EX_CONFIG`; also `check-config`) | no: fix the file |

use clap::{Parser, Subcommand};
use rims_daemon::config::{Config, DEFAULT_CONFIG_PATH};
use rims_daemon::run::{self, Outcome};
use std::path::PathBuf;
use std::process::ExitCode;

/// Exit code: the recording failed while running.
const EXIT_RUNTIME: u8 = 1;
/// Exit code: bad command line.
const EXIT_USAGE: u8 = 2;
/// Exit code: a serial device is missing or not accessible at start (`EX_UNAVAILABLE`).
const EXIT_DEVICE: u8 = 69;
/// Exit code: a thread or signal handler could not be set up at start (`EX_OSERR`).
const EXIT_OS: u8 = 71;
/// Exit code: the recording cannot be created at start (`EX_CANTCREAT`).
const EXIT_CANT_RECORD: u8 = 73;
/// Exit code: bad configuration (`EX_CONFIG`).
const EXIT_CONFIG: u8 = 78;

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
    /// Write man pages and shell completions into a folder (packaging only).
    #[cfg(feature = "gen-docs")]
    #[command(hide = true)]
    GenerateDocs {
        /// Output folder (`man/`, `completions/` inside).
        out: std::path::PathBuf,
    },
}

fn main() -> ExitCode {
    rims_daemon::logging::init();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() { EXIT_USAGE } else { 0 };
            let _ = e.print();
            return ExitCode::from(code);
        }
    };
    match cli.command {
        #[cfg(feature = "gen-docs")]
        Command::GenerateDocs { out } => {
            match rims_daemon::gen_docs::generate(<Cli as clap::CommandFactory>::command(), &out) {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    eprintln!("error: {}: {e}", out.display());
                    ExitCode::from(EXIT_OS)
                }
            }
        }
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
                ExitCode::from(EXIT_CONFIG)
            }
        },
        Command::Run { config } => {
            let cfg = match Config::load(&config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(EXIT_CONFIG);
                }
            };
            // the kernels' switch (docs/architecture.md): a typo must not silently mean `detect`
            if let Err(e) = rims_core::dsp::SimdMode::from_env() {
                eprintln!("error: {e}");
                return ExitCode::from(EXIT_CONFIG);
            }
            tracing::info!("kernels: {}", rims_core::dsp::SimdMode::kernels());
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
                    ExitCode::from(if e.is::<run::DeviceError>() {
                        EXIT_DEVICE
                    } else if e.is::<run::StartError>() {
                        EXIT_CANT_RECORD
                    } else {
                        EXIT_OS
                    })
                }
            }
        }
    }
}
