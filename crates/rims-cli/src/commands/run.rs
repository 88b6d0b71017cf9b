//! `rims-cli run start|stop|split` and `rims-cli note TEXT`: run control through the running
//! daemon's control socket. `stop` closes the file (the platforms keep turning), `start`
//! opens a new run, `split` closes the file and continues the run in its next part; a note
//! goes to `/note` and into the file's `rims.run` record.

use super::status::{Client, DEFAULT_SOCKET};
use anyhow::Result;
use serde_json::json;
use std::path::PathBuf;

/// What `rims-cli run` does.
#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    /// Open a new run (a new file).
    Start,
    /// Close the file.
    Stop,
    /// Close the file and continue the run in a new part.
    Split,
}

impl Action {
    fn name(self) -> &'static str {
        match self {
            Action::Start => "start",
            Action::Stop => "stop",
            Action::Split => "split",
        }
    }
}

/// Arguments of `rims-cli run`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// start, stop or split.
    #[arg(value_enum)]
    pub action: Action,
    /// The daemon's control socket.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Print the acknowledgement as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `rims-cli run`.
pub fn run(args: Args) -> Result<()> {
    let mut client = Client::connect(&args.socket)?;
    let ack = client.request(&json!({"cmd": "run", "action": args.action.name()}), "run")?;
    if args.json {
        println!("{ack}");
        return Ok(());
    }
    let file = ack["file"].as_str().unwrap_or("?");
    let run_id = ack["run_id"].as_str().unwrap_or("?");
    match args.action {
        Action::Start => println!("recording run {run_id} to {file}"),
        Action::Stop => println!(
            "stopped run {run_id}: {file} ({} bytes)",
            ack["bytes"].as_u64().unwrap_or(0)
        ),
        Action::Split => println!(
            "run {run_id} part {} now in {file} (closed {})",
            ack["part"],
            ack["closed"]["file"].as_str().unwrap_or("?")
        ),
    }
    Ok(())
}

/// Arguments of `rims-cli note`.
#[derive(clap::Args, Debug, Clone)]
pub struct NoteArgs {
    /// The note (at most 1000 bytes).
    #[arg(value_name = "TEXT", required = true, num_args = 1..)]
    pub text: Vec<String>,
    /// The daemon's control socket.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Print the acknowledgement as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `rims-cli note`.
pub fn note(args: NoteArgs) -> Result<()> {
    let mut client = Client::connect(&args.socket)?;
    let text = args.text.join(" ");
    let ack = client.request(&json!({"cmd": "note", "text": text}), "note")?;
    if args.json {
        println!("{ack}");
    } else {
        println!(
            "note recorded in run {} (t_ns {})",
            ack["run_id"].as_str().unwrap_or("?"),
            ack["t_ns"].as_u64().unwrap_or(0)
        );
    }
    Ok(())
}
