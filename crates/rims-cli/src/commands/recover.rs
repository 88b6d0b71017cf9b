//! `rims-cli recover`: rewrite what is readable of a damaged recording (cut off by a power
//! failure, a garbage tail, a missing summary) into a complete, indexed MCAP file, and say
//! how much was lost.

use crate::exit::{fail, Failure};
use rims_record::recover::{recover, RecoveryReport};
use rims_record::RecordError;
use std::path::PathBuf;

/// Arguments of `rims-cli recover`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The damaged recording (`.mcap`).
    pub recording: PathBuf,
    /// Where to write the recovered recording (must differ from the input).
    #[arg(long, short = 'o', value_name = "FIXED.mcap")]
    pub output: PathBuf,
    /// Print the report as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

fn secs(t0: u64, t: u64) -> f64 {
    t.saturating_sub(t0) as f64 * 1e-9
}

/// The report as JSON (times in ns and in seconds after the first recovered message).
fn to_json(args: &Args, r: &RecoveryReport) -> serde_json::Value {
    let t0 = r.log_time_span().map_or(0, |(a, _)| a.0);
    serde_json::json!({
        "input": args.recording.display().to_string(),
        "output": args.output.display().to_string(),
        "input_bytes": r.input_bytes,
        "input_had_summary": r.input_had_summary,
        "messages": r.messages,
        "metadata_records": r.metadata_records,
        "has_setup": r.has_setup,
        "salvaged_from_cut_chunk": r.salvaged_from_cut_chunk,
        "unreadable_tail_bytes": r.unreadable_tail_bytes,
        "unreadable_tail": r.unreadable_tail,
        "known_lost_messages": r.known_lost(),
        "log_time_span_ns": r.log_time_span().map(|(a, b)| [a.0, b.0]),
        "channels": r.channels.iter().map(|c| serde_json::json!({
            "topic": c.topic,
            "messages": c.messages,
            "first_log_time_ns": c.first_log_time.map(|t| t.0),
            "last_log_time_ns": c.last_log_time.map(|t| t.0),
            "first_s": c.first_log_time.map(|t| secs(t0, t.0)),
            "last_s": c.last_log_time.map(|t| secs(t0, t.0)),
            "expected": c.expected,
            "lost": c.expected.map(|e| e.saturating_sub(c.messages)),
        })).collect::<Vec<_>>(),
        "skipped_chunks": r.skipped_chunks.iter().map(|c| serde_json::json!({
            "message_start_time_ns": c.message_start_time.0,
            "message_end_time_ns": c.message_end_time.0,
            "bytes": c.bytes,
            "reason": c.reason,
        })).collect::<Vec<_>>(),
        "warnings": r.warnings,
    })
}

fn print_text(args: &Args, r: &RecoveryReport) {
    let span = r.log_time_span();
    let t0 = span.map_or(0, |(a, _)| a.0);
    println!(
        "recovered  {} messages into {} ({})",
        r.messages,
        args.output.display(),
        match span {
            Some((a, b)) => format!("{:.3} s of log time", secs(a.0, b.0)),
            None => "no messages".into(),
        }
    );
    let w = r
        .channels
        .iter()
        .map(|c| c.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!(
        "{:<w$}  {:>9}  {:>9}  {:>9}  {:>9}",
        "topic", "messages", "first s", "last s", "lost"
    );
    for c in &r.channels {
        let t = |x: Option<rims_core::time::TimestampNs>| {
            x.map_or("-".to_string(), |t| format!("{:.3}", secs(t0, t.0)))
        };
        println!(
            "{:<w$}  {:>9}  {:>9}  {:>9}  {:>9}",
            c.topic,
            c.messages,
            t(c.first_log_time),
            t(c.last_log_time),
            c.expected
                .map_or("?".into(), |e| e.saturating_sub(c.messages).to_string()),
        );
    }
    println!(
        "metadata   {} record(s) copied{}",
        r.metadata_records,
        if r.has_setup {
            ""
        } else {
            " (NO rims.setup: analyze needs --setup)"
        }
    );
    if r.unreadable_tail_bytes > 0 {
        let last = span.map_or("the start".to_string(), |(_, b)| {
            format!("log time {:.3} s", secs(t0, b.0))
        });
        println!(
            "lost       the last {} of {} bytes ({}); {} message(s) salvaged from it; nothing after {last} is readable{}",
            r.unreadable_tail_bytes,
            r.input_bytes,
            r.unreadable_tail,
            r.salvaged_from_cut_chunk,
            if r.input_had_summary { "" } else { " (the input has no summary, so how many messages followed is unknown)" }
        );
    }
    for c in &r.skipped_chunks {
        println!(
            "lost       a damaged chunk of {} bytes, log time {:.3} .. {:.3} s: {}",
            c.bytes,
            secs(t0, c.message_start_time.0),
            secs(t0, c.message_end_time.0),
            c.reason
        );
    }
    if let Some(n) = r.known_lost() {
        println!("lost       {n} message(s) of those the input's summary counts");
    }
    if r.unreadable_tail_bytes == 0 && r.skipped_chunks.is_empty() && r.known_lost() == Some(0) {
        println!("lost       nothing");
    }
}

/// Run the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !args.recording.exists() {
        return Err(fail(
            Failure::Input,
            format!("{}: no such file", args.recording.display()),
        ));
    }
    let report = recover(&args.recording, &args.output).map_err(|e| {
        let failure = match &e {
            RecordError::InvalidRequest(_) => Failure::Usage,
            RecordError::Io { .. } => Failure::Internal,
            RecordError::Mcap { path, .. } if path != &args.recording => Failure::Internal,
            _ => Failure::Input,
        };
        fail(
            failure,
            format!("recover {}: {e}", args.recording.display()),
        )
    })?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&to_json(&args, &report)).expect("JSON of plain values")
        );
    } else {
        print_text(&args, &report);
    }
    for w in &report.warnings {
        eprintln!("rims-cli: warning: {w}");
    }
    Ok(())
}
