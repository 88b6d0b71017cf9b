//! `rims-emulator`: the RIMS rig (two IMUs and the MCU) on pseudo-terminals, driven by the
//! simulator, with fault switches. See [`rims_daemon::emulator`] for the fault commands.
//!
//! ```text
//! rims-emulator --dir /tmp/rig [--scenario FILE] [--imu-protocol rims|witmotion]
//!               [--imu-rate-hz 1000] [--mcu-rate-hz 1000] [--seed N] [--duration S]
//!               [--fault "3.0 unplug imu1 0.5"]...
//! ```

use anyhow::Context;
use clap::{Parser, ValueEnum};
use rims_daemon::emulator::{self, ImuProtocol, Options};
use rims_sim::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Clone, Copy, ValueEnum)]
enum Proto {
    Rims,
    Witmotion,
}

#[derive(Parser)]
#[command(
    name = "rims-emulator",
    version,
    about = "Emulate the RIMS rig on pseudo-terminals (links DIR/imu1, DIR/imu2, DIR/mcu; control socket DIR/control.sock)"
)]
struct Cli {
    /// Folder for the device links, the control socket and state.json.
    #[arg(long)]
    dir: PathBuf,
    /// Scenario TOML (rims-sim); default: the paper's experiment.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Protocol of both emulated IMUs.
    #[arg(long, value_enum, default_value = "rims")]
    imu_protocol: Proto,
    /// IMU sample rate, Hz (overrides the scenario).
    #[arg(long)]
    imu_rate_hz: Option<f64>,
    /// MCU telemetry rate, Hz (overrides the scenario's platforms and encoder rates).
    #[arg(long)]
    mcu_rate_hz: Option<f64>,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long)]
    duration: Option<f64>,
    /// Scheduled fault "SECONDS COMMAND ARGS" (repeatable), e.g. "3 unplug imu1 0.5".
    #[arg(long = "fault")]
    faults: Vec<String>,
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rims-emulator: error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let mut scenario = match &cli.scenario {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("read {}", p.display()))?;
            Scenario::from_toml_str(&text).with_context(|| format!("scenario {}", p.display()))?
        }
        None => Scenario::default(),
    };
    if let Some(r) = cli.imu_rate_hz {
        scenario.sampling.imu_rate_hz = r;
    }
    if let Some(r) = cli.mcu_rate_hz {
        scenario.sampling.platforms_rate_hz = r;
        scenario.sampling.encoder_rate_hz = r;
    }
    let mut faults = Vec::new();
    for f in &cli.faults {
        let (t, cmd) = f
            .trim()
            .split_once(char::is_whitespace)
            .with_context(|| format!("--fault {f:?}: expected \"SECONDS COMMAND ...\""))?;
        let t: f64 = t
            .parse()
            .with_context(|| format!("--fault {f:?}: bad start time {t:?}"))?;
        faults.push((t, cmd.trim().to_string()));
    }
    emulator::run(Options {
        dir: cli.dir,
        scenario,
        seed: cli.seed,
        imu_protocol: match cli.imu_protocol {
            Proto::Rims => ImuProtocol::Rims,
            Proto::Witmotion => ImuProtocol::Witmotion,
        },
        faults,
        duration_s: cli.duration,
    })
}
