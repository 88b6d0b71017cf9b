//! `rims-cli mark ID`: record a control-point mark (`/control_point`) through the running
//! daemon's control socket; the daemon acknowledges it with its timestamp.

use super::status::{Client, DEFAULT_SOCKET};
use anyhow::Result;
use serde_json::json;
use std::path::PathBuf;

/// Arguments of `rims-cli mark`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Control-point id (0..=4294967295), as in the course's control-point list.
    #[arg(value_name = "ID")]
    pub id: u32,
    /// The daemon's control socket.
    #[arg(long, value_name = "PATH", default_value = DEFAULT_SOCKET)]
    pub socket: PathBuf,
    /// Print the acknowledgement as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Run `rims-cli mark`.
pub fn run(args: Args) -> Result<()> {
    let mut client = Client::connect(&args.socket)?;
    let ack = client.request(&json!({"cmd": "mark", "id": args.id}), "mark")?;
    if args.json {
        println!("{ack}");
    } else {
        println!(
            "control point {} marked at {} (t_ns {})",
            ack["id"].as_u64().unwrap_or(u64::from(args.id)),
            ack["time"].as_str().unwrap_or("?"),
            ack["t_ns"].as_u64().unwrap_or(0)
        );
        if let Some(w) = ack["warning"].as_str() {
            eprintln!("warning: {w}");
        }
    }
    Ok(())
}
