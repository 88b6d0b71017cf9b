//! `rims-cli export`: the decoded messages of one topic, one row each, as CSV, JSON or JSON
//! Lines, for users' own tools.

use crate::exit::{fail, Failure, WithFailure};
use anyhow::Context;
use rims_record::msg;
use rims_record::reader::{ChannelKind, RawMessage};
use rims_record::{ReadOptions, RecordingReader};
use std::io::{BufWriter, Write};
use std::path::PathBuf;

/// Output format.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// Comma-separated values with a header row.
    Csv,
    /// One JSON array; one object per message, one per line.
    Json,
    /// JSON Lines: one object per line, nothing else.
    Jsonl,
}

/// Arguments of `rims-cli export`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The recording (`.mcap`).
    pub recording: PathBuf,
    /// Topic to export, e.g. `/imu1/data_raw` (see `rims-cli info`).
    #[arg(
        long,
        short = 't',
        required_unless_present = "rosbag2",
        conflicts_with = "rosbag2"
    )]
    pub topic: Option<String>,
    /// Write a rosbag2 bag directory instead (`metadata.yaml` beside the recording, which is
    /// hard-linked, else symlinked, else copied); `ros2 bag play DIR` replays it.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["output", "format"])]
    pub rosbag2: Option<PathBuf>,
    /// Output file (default: standard output).
    #[arg(long, short = 'o')]
    pub output: Option<PathBuf>,
    /// Output format.
    #[arg(long, short = 'f', value_enum, default_value = "csv")]
    pub format: Format,
    /// No progress bar.
    #[arg(long, short)]
    pub quiet: bool,
}

/// A cell of a row.
enum Cell<'a> {
    U(u64),
    I(i64),
    F(f64),
    S(&'a str),
}

fn columns(kind: ChannelKind) -> &'static [&'static str] {
    match kind {
        ChannelKind::Imu(_) => &[
            "stamp_ns",
            "log_time_ns",
            "frame_id",
            "gyro_x_rad_s",
            "gyro_y_rad_s",
            "gyro_z_rad_s",
            "accel_x_m_s2",
            "accel_y_m_s2",
            "accel_z_m_s2",
        ],
        ChannelKind::Encoder => &["stamp_ns", "log_time_ns", "count"],
        ChannelKind::Platforms => &[
            "stamp_ns",
            "log_time_ns",
            "commanded_rate_1_rad_s",
            "commanded_rate_2_rad_s",
            "steps_1",
            "steps_2",
        ],
        ChannelKind::ControlPoint => &["stamp_ns", "log_time_ns", "id"],
        ChannelKind::NavPose => &[
            "stamp_ns",
            "log_time_ns",
            "frame_id",
            "x_m",
            "y_m",
            "z_m",
            "qx",
            "qy",
            "qz",
            "qw",
            "heading_rad",
        ],
        ChannelKind::RotationRate => &[
            "stamp_ns",
            "log_time_ns",
            "omega_rot_rad_s",
            "omega_rot_smoothed_rad_s",
            "f_rot_hz",
        ],
        ChannelKind::Other => &["log_time_ns", "publish_time_ns", "sequence", "cdr_hex"],
    }
}

/// Decode one message into cells (in [`columns`] order), or why it cannot be decoded.
fn cells<'a>(m: &RawMessage<'a>, hex: &'a mut String) -> Result<Vec<Cell<'a>>, String> {
    let lt = Cell::U(m.log_time.0);
    let bad = |e: rims_record::cdr::CdrError| {
        format!(
            "{}: message at log time {} ns cannot be decoded: {e}",
            m.channel.topic, m.log_time.0
        )
    };
    Ok(match m.channel.kind {
        ChannelKind::Imu(_) => {
            let (s, frame) = msg::decode_imu(m.data).map_err(bad)?;
            let g = s.gyro_body_rad_s;
            let a = s.accel_body_m_s2;
            vec![
                Cell::U(s.t.0),
                lt,
                Cell::S(frame),
                Cell::F(g.x),
                Cell::F(g.y),
                Cell::F(g.z),
                Cell::F(a.x),
                Cell::F(a.y),
                Cell::F(a.z),
            ]
        }
        ChannelKind::Encoder => {
            let s = msg::decode_encoder(m.data).map_err(bad)?;
            vec![Cell::U(s.t.0), lt, Cell::I(s.count)]
        }
        ChannelKind::Platforms => {
            let s = msg::decode_platforms(m.data).map_err(bad)?;
            vec![
                Cell::U(s.t.0),
                lt,
                Cell::F(s.commanded_rate_rad_s[0]),
                Cell::F(s.commanded_rate_rad_s[1]),
                Cell::I(s.steps[0]),
                Cell::I(s.steps[1]),
            ]
        }
        ChannelKind::ControlPoint => {
            let s = msg::decode_control_point(m.data).map_err(bad)?;
            vec![Cell::U(s.t.0), lt, Cell::U(s.id as u64)]
        }
        ChannelKind::NavPose => {
            let (t, frame, p) = msg::decode_pose_stamped(m.data).map_err(bad)?;
            let [x, y, z] = p.position_m;
            let [qx, qy, qz, qw] = p.orientation_xyzw;
            vec![
                Cell::U(t.0),
                lt,
                Cell::S(frame),
                Cell::F(x),
                Cell::F(y),
                Cell::F(z),
                Cell::F(qx),
                Cell::F(qy),
                Cell::F(qz),
                Cell::F(qw),
                Cell::F(p.heading_rad()),
            ]
        }
        ChannelKind::RotationRate => {
            let r = msg::decode_rotation_rate(m.data).map_err(bad)?;
            vec![
                Cell::U(r.t.0),
                lt,
                Cell::F(r.omega_rot_rad_s),
                Cell::F(r.omega_rot_smoothed_rad_s),
                Cell::F(r.f_rot_hz),
            ]
        }
        ChannelKind::Other => {
            hex.clear();
            for b in m.data {
                use std::fmt::Write as _;
                let _ = write!(hex, "{b:02x}");
            }
            vec![
                lt,
                Cell::U(m.publish_time.0),
                Cell::U(m.sequence as u64),
                Cell::S(hex.as_str()),
            ]
        }
    })
}

fn write_csv_cell(out: &mut impl Write, c: &Cell) -> std::io::Result<()> {
    match c {
        Cell::U(v) => write!(out, "{v}"),
        Cell::I(v) => write!(out, "{v}"),
        // `{:?}` is the shortest text that reads back to the same f64.
        Cell::F(v) => write!(out, "{v:?}"),
        Cell::S(s) => {
            if s.contains([',', '"', '\n']) {
                write!(out, "\"{}\"", s.replace('"', "\"\""))
            } else {
                out.write_all(s.as_bytes())
            }
        }
    }
}

/// One row as a JSON object, keys in column order.
fn write_json_row(out: &mut impl Write, cols: &[&str], row: &[Cell]) -> std::io::Result<()> {
    out.write_all(b"{")?;
    for (i, (k, c)) in cols.iter().zip(row).enumerate() {
        if i > 0 {
            out.write_all(b",")?;
        }
        write!(out, "\"{k}\":")?;
        match c {
            Cell::U(v) => write!(out, "{v}")?,
            Cell::I(v) => write!(out, "{v}")?,
            // `{:?}` is the shortest text that reads back to the same f64, and valid JSON.
            Cell::F(v) if v.is_finite() => write!(out, "{v:?}")?,
            Cell::F(_) => out.write_all(b"null")?,
            Cell::S(s) => out.write_all(serde_json::Value::from(*s).to_string().as_bytes())?,
        }
    }
    out.write_all(b"}")
}

/// Run the command. A closed pipe on standard output (`rims-cli export … | head`) ends the
/// export quietly.
pub fn run(args: Args) -> anyhow::Result<()> {
    match export(args) {
        Err(e)
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) =>
        {
            Ok(())
        }
        other => other,
    }
}

fn export(args: Args) -> anyhow::Result<()> {
    if let Some(dir) = &args.rosbag2 {
        return crate::commands::rosbag2::export(&args.recording, dir);
    }
    let topic = args.topic.clone().unwrap_or_default();
    let mut reader = RecordingReader::open_with(&args.recording, ReadOptions::lenient())
        .failure(Failure::Input)?;
    // With a summary the channels are known now; otherwise read until the topic appears.
    let mut out: Box<dyn Write> = match &args.output {
        Some(p) => Box::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("create {}", p.display()))?,
        )),
        None => Box::new(BufWriter::new(std::io::stdout().lock())),
    };
    let mut rows = 0u64;
    let mut hex = String::new();
    let mut header_done = false;
    let mut progress = crate::progress::ReadProgress::new(&args.recording, &reader, args.quiet);
    while let Some(m) = reader.next_raw() {
        progress.tick();
        let m = m.failure(Failure::Input)?;
        if m.channel.topic != topic {
            continue;
        }
        let cols = columns(m.channel.kind);
        if !header_done {
            header_done = true;
            match args.format {
                Format::Csv => writeln!(out, "{}", cols.join(","))?,
                Format::Json => out.write_all(b"[\n")?,
                Format::Jsonl => {}
            }
        }
        let row = cells(&m, &mut hex).map_err(|e| fail(Failure::Input, e))?;
        match args.format {
            Format::Csv => {
                for (i, c) in row.iter().enumerate() {
                    if i > 0 {
                        out.write_all(b",")?;
                    }
                    write_csv_cell(&mut out, c)?;
                }
                out.write_all(b"\n")?;
            }
            Format::Json | Format::Jsonl => {
                if args.format == Format::Json && rows > 0 {
                    out.write_all(b",\n")?;
                }
                write_json_row(&mut out, cols, &row)?;
                if args.format == Format::Jsonl {
                    out.write_all(b"\n")?;
                }
            }
        }
        rows += 1;
    }
    progress.finish();
    for w in reader.warnings() {
        eprintln!("rims-cli: warning: {w}");
    }
    if !reader.channels().iter().any(|c| c.topic == topic) {
        // Nothing was written; remove an empty output file rather than leave it behind.
        drop(out);
        if let Some(p) = &args.output {
            let _ = std::fs::remove_file(p);
        }
        let topics: Vec<&str> = reader.channels().iter().map(|c| c.topic.as_str()).collect();
        return Err(fail(
            Failure::Input,
            format!(
                "{}: no channel `{}` (channels: {})",
                args.recording.display(),
                topic,
                if topics.is_empty() {
                    "none".to_string()
                } else {
                    topics.join(", ")
                }
            ),
        ));
    }
    if !header_done {
        // The channel exists but has no messages: still a well-formed, empty table.
        let kind = reader
            .channels()
            .iter()
            .find(|c| c.topic == topic)
            .map(|c| c.kind)
            .unwrap_or(ChannelKind::Other);
        match args.format {
            Format::Csv => writeln!(out, "{}", columns(kind).join(","))?,
            Format::Json => out.write_all(b"[")?,
            Format::Jsonl => {}
        }
    }
    if args.format == Format::Json {
        out.write_all(b"\n]\n")?;
    }
    out.flush()?;
    Ok(())
}
