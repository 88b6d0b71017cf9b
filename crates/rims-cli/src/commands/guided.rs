//! `rims-cli guided-calibration`: start a guided calibration in the running daemon and follow
//! it: each step's instruction and progress are printed as they change (the same text the
//! operator page shows), until the daemon has recorded the session and written its result
//! under `<output_dir>/calibration/`; then the result's path and how to apply it.
//! `--abort` ends a calibration that is going on (its recording is kept, nothing computed).

use super::status::{Client, DEFAULT_SOCKET};
use crate::exit::{fail, Failure};
use anyhow::Result;
use serde_json::{json, Value};
use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `rims-cli guided-calibration`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// The daemon's control socket.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Start it and return at once (follow it with `rims-cli status` or the operator page).
    #[arg(long, conflicts_with = "abort")]
    pub no_wait: bool,
    /// Abort the calibration that is going on.
    #[arg(long)]
    pub abort: bool,
    /// Print the final `calibration` state as JSON on stdout.
    #[arg(long)]
    pub json: bool,
}

/// How often the progress is asked for.
const POLL: Duration = Duration::from_millis(250);

/// Run `rims-cli guided-calibration`.
pub fn run(args: Args) -> Result<()> {
    let mut client = Client::connect(&args.socket)?;
    if args.abort {
        client.request(
            &json!({"cmd": "calibration", "action": "abort"}),
            "calibration",
        )?;
        eprintln!("guided calibration aborted");
        return Ok(());
    }
    let ack = client.request(
        &json!({"cmd": "calibration", "action": "start"}),
        "calibration",
    )?;
    let mut err = std::io::stderr().lock();
    writeln!(
        err,
        "guided calibration: {} steps, recording to {}",
        ack["steps"],
        ack["file"].as_str().unwrap_or("?")
    )?;
    if let Some(plan) = ack["plan"].as_array() {
        for (i, s) in plan.iter().enumerate() {
            writeln!(
                err,
                "  {:>2}. {}",
                i + 1,
                s["instruction"].as_str().unwrap_or("?")
            )?;
        }
    }
    err.flush()?;
    if args.no_wait {
        return Ok(());
    }
    let mut last_line = String::new();
    let state = loop {
        let c = client.request(
            &json!({"cmd": "calibration", "action": "status"}),
            "calibration",
        )?;
        let st = c["state"].as_str().unwrap_or("");
        if matches!(st, "done" | "failed" | "aborted") {
            break c;
        }
        let line = if st == "computing" {
            "recorded; computing the calibration…".to_string()
        } else {
            let cur = &c["current"];
            format!(
                "step {}/{} [{}] {}",
                cur["step"],
                cur["of"],
                cur["indication"].as_str().unwrap_or("?"),
                cur["message"].as_str().unwrap_or("")
            )
        };
        // print when the step, the indication or the whole seconds held change
        let key: String = line.split(" — ").next().unwrap_or("").to_string()
            + &format!(
                "{}",
                c["current"]["held_s"].as_f64().unwrap_or(0.0) as u64 / 5
            );
        if key != last_line {
            writeln!(err, "{line}")?;
            err.flush()?;
            last_line = key;
        }
        std::thread::sleep(POLL);
    };
    if args.json {
        println!("{state}");
    }
    match state["state"].as_str() {
        Some("done") => {
            for imu in state["summary"].as_array().into_iter().flatten() {
                writeln!(err, "== {}", imu["imu"].as_str().unwrap_or("?"))?;
                for p in imu["parameters"].as_array().into_iter().flatten() {
                    writeln!(
                        err,
                        "  {:<22} {:+.7e} ± {:.2e} {}",
                        p["name"].as_str().unwrap_or("?"),
                        p["value"].as_f64().unwrap_or(f64::NAN),
                        p["std"].as_f64().unwrap_or(f64::NAN),
                        p["unit"].as_str().unwrap_or("")
                    )?;
                }
                for w in imu["warnings"].as_array().into_iter().flatten() {
                    writeln!(err, "  warning: {}", w.as_str().unwrap_or("?"))?;
                }
            }
            let result = state["result"].as_str().unwrap_or("?");
            writeln!(
                err,
                "result: {result}\nreport: {}\napply it with: rims-cli calibrate --apply {result}",
                state["report"].as_str().unwrap_or("?")
            )?;
            Ok(())
        }
        Some("aborted") => Err(fail(Failure::Data, "the guided calibration was aborted")),
        _ => Err(fail(
            Failure::Data,
            format!(
                "the guided calibration failed: {}",
                state["error"].as_str().unwrap_or("no reason given")
            ),
        )),
    }
}

/// The `calibration` state's one-line summary for `rims-cli status` (`None` when none ran).
pub fn status_line(c: &Value) -> Option<String> {
    let st = c.get("state")?.as_str()?;
    Some(match st {
        "recording" => format!(
            "calibration: step {}/{} [{}] {}",
            c["current"]["step"],
            c["current"]["of"],
            c["current"]["indication"].as_str().unwrap_or("?"),
            c["current"]["message"].as_str().unwrap_or("")
        ),
        "done" => format!("calibration: done, {}", c["result"].as_str().unwrap_or("?")),
        "failed" => format!(
            "calibration: failed: {}",
            c["error"].as_str().unwrap_or("?")
        ),
        other => format!("calibration: {other}"),
    })
}
