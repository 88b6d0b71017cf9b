//! `rims-cli info`: what a recording holds — channels, message counts, rates, duration, gaps
//! and dropped samples, and a summary of the embedded setup.

use crate::exit::{fail, Failure, WithFailure};
use rims_record::reader::ChannelKind;
use rims_record::schema::REQUIRED_TOPICS;
use rims_record::{msg, ReadOptions, RecordError, RecordingReader};
use serde::Serialize;
use std::path::PathBuf;

/// Arguments of `rims-cli info`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The recording (`.mcap`).
    pub recording: PathBuf,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Intervals used to estimate a channel's nominal sample period.
const PERIOD_WINDOW: usize = 1001;

/// Timing statistics of one channel, built while streaming.
#[derive(Default)]
struct Timing {
    count: u64,
    first: Option<u64>,
    last: u64,
    prev: Option<u64>,
    early: Vec<u64>,
    nominal: Option<u64>,
    gaps: u64,
    dropped: u64,
    max_gap_ns: u64,
    out_of_order: u64,
}

impl Timing {
    fn add(&mut self, t: u64) {
        self.count += 1;
        if self.first.is_none() {
            self.first = Some(t);
        }
        self.last = self.last.max(t);
        if let Some(p) = self.prev {
            if t < p {
                self.out_of_order += 1;
            } else if let Some(n) = self.nominal {
                self.check(t - p, n);
            } else {
                self.early.push(t - p);
                if self.early.len() == PERIOD_WINDOW {
                    self.settle();
                }
            }
        }
        self.prev = Some(t);
    }

    /// Fix the nominal period from the median of the first intervals and judge them.
    fn settle(&mut self) {
        let mut sorted = self.early.clone();
        sorted.sort_unstable();
        let Some(&median) = sorted.get(sorted.len() / 2) else {
            return;
        };
        if median == 0 {
            return;
        }
        self.nominal = Some(median);
        for dt in std::mem::take(&mut self.early) {
            self.check(dt, median);
        }
    }

    /// An interval longer than 1.5 nominal periods is a gap; it hides round(dt/T) − 1 samples.
    fn check(&mut self, dt: u64, nominal: u64) {
        if dt * 2 > nominal * 3 {
            self.gaps += 1;
            self.dropped += ((dt as f64 / nominal as f64).round() as u64).saturating_sub(1);
            self.max_gap_ns = self.max_gap_ns.max(dt);
        }
    }
}

/// One channel in the report.
#[derive(Serialize)]
struct ChannelReport {
    topic: String,
    schema: String,
    messages: u64,
    /// Which clock the timing columns use: `header.stamp` or `log_time`.
    clock: &'static str,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
    rate_hz: Option<f64>,
    nominal_period_s: Option<f64>,
    gaps: Option<u64>,
    dropped: Option<u64>,
    max_gap_s: Option<f64>,
    out_of_order: u64,
}

/// A short description of the embedded setup.
#[derive(Serialize)]
struct SetupReport {
    encoder_counts_per_metre: f64,
    platform_positions_m: [[f64; 2]; 2],
    steps_per_revolution: u32,
    lever_arms_m: [[f64; 3]; 2],
    gyro_bias_rad_s: [[f64; 3]; 2],
    accel_bias_m_s2: [[f64; 3]; 2],
    control_points: usize,
    initial_heading_deg: Option<f64>,
    warnings: Vec<String>,
}

/// The whole report.
#[derive(Serialize)]
struct Report {
    path: String,
    file_bytes: u64,
    finished: bool,
    chunks: Option<u32>,
    messages: u64,
    start_ns: Option<u64>,
    end_ns: Option<u64>,
    duration_s: Option<f64>,
    channels: Vec<ChannelReport>,
    missing_required: Vec<String>,
    setup: Option<SetupReport>,
    setup_error: Option<String>,
    run: Option<RunReport>,
    run_error: Option<String>,
    warnings: Vec<String>,
}

/// The file's `rims.run` record.
#[derive(Serialize)]
struct RunReport {
    run_id: String,
    part: u32,
    run_started_ns: u64,
    clock: String,
    complete: bool,
    notes: Vec<NoteReport>,
}

/// One operator note of the run record.
#[derive(Serialize)]
struct NoteReport {
    t_ns: u64,
    text: String,
}

fn stamp_of(kind: ChannelKind, data: &[u8]) -> Option<u64> {
    // Standard messages start with std_msgs/Header; everything else is timed by log_time.
    match kind {
        ChannelKind::Other => None,
        _ => rims_record::cdr::Decoder::new(data)
            .and_then(|mut d| d.time())
            .ok()
            .map(|t| t.0),
    }
}

/// Run the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut reader = RecordingReader::open_with(&args.recording, ReadOptions::lenient())
        .failure(Failure::Input)?;
    let file_bytes = std::fs::metadata(&args.recording)
        .map(|m| m.len())
        .unwrap_or(0);
    let finished = reader.summary().is_some();
    let chunks = reader.summary().map(|s| s.chunk_count);
    let mut timings: Vec<Timing> = Vec::new();
    let mut total = 0u64;
    while let Some(m) = reader.next_raw() {
        let m = m.failure(Failure::Input)?;
        let idx = m.channel_index;
        if timings.len() <= idx {
            timings.resize_with(idx + 1, Timing::default);
        }
        let t = match m.channel.kind {
            ChannelKind::Other => m.log_time.0,
            kind => match stamp_of(kind, m.data) {
                Some(t) => t,
                None => {
                    // Decode fully for the precise error.
                    let e = m.decode().err().map_or_else(
                        || format!("{}: undecodable header", m.channel.topic),
                        |e| e.to_string(),
                    );
                    return Err(fail(Failure::Input, e));
                }
            },
        };
        // Catch malformed bodies of standard messages, not just their headers.
        let undecodable = |e: rims_record::cdr::CdrError| {
            fail(
                Failure::Input,
                format!(
                    "{}: message at log time {} ns: {e}",
                    m.channel.topic, m.log_time.0
                ),
            )
        };
        match m.channel.kind {
            ChannelKind::Imu(_) => {
                if msg::decode_imu(m.data).is_err() {
                    return Err(fail(Failure::Input, m.decode().unwrap_err().to_string()));
                }
            }
            ChannelKind::NavPose => {
                msg::decode_pose_stamped(m.data).map_err(undecodable)?;
            }
            ChannelKind::RotationRate => {
                msg::decode_rotation_rate(m.data).map_err(undecodable)?;
            }
            ChannelKind::Other => {}
            _ => {
                if let Err(e) = m.decode() {
                    return Err(fail(Failure::Input, e.to_string()));
                }
            }
        }
        timings[idx].add(t);
        total += 1;
    }
    let mut channels = Vec::new();
    let (mut start, mut end) = (None::<u64>, None::<u64>);
    for (i, c) in reader.channels().iter().enumerate() {
        let tm = timings.get_mut(i);
        let mut tm = tm.map(std::mem::take).unwrap_or_default();
        if tm.nominal.is_none() && tm.early.len() >= 2 {
            tm.settle();
        }
        let regular = !matches!(c.kind, ChannelKind::ControlPoint | ChannelKind::Other);
        if let Some(f) = tm.first {
            start = Some(start.map_or(f, |s| s.min(f)));
            end = Some(end.map_or(tm.last, |e| e.max(tm.last)));
        }
        let span = tm.first.map(|f| tm.last - f).unwrap_or(0);
        channels.push(ChannelReport {
            topic: c.topic.clone(),
            schema: c.schema_name.clone(),
            messages: tm.count,
            clock: if c.kind == ChannelKind::Other {
                "log_time"
            } else {
                "header.stamp"
            },
            first_ns: tm.first,
            last_ns: tm.first.map(|_| tm.last),
            rate_hz: (tm.count >= 2 && span > 0)
                .then(|| (tm.count - 1) as f64 / (span as f64 * 1e-9)),
            nominal_period_s: tm.nominal.filter(|_| regular).map(|n| n as f64 * 1e-9),
            gaps: (regular && tm.nominal.is_some()).then_some(tm.gaps),
            dropped: (regular && tm.nominal.is_some()).then_some(tm.dropped),
            max_gap_s: (regular && tm.gaps > 0).then_some(tm.max_gap_ns as f64 * 1e-9),
            out_of_order: tm.out_of_order,
        });
    }
    let missing_required: Vec<String> = REQUIRED_TOPICS
        .iter()
        .filter(|t| !reader.channels().iter().any(|c| c.topic == **t))
        .map(|t| t.to_string())
        .collect();
    let (setup, setup_error) = match reader.setup() {
        Ok(parsed) => {
            let s = &parsed.setup;
            (
                Some(SetupReport {
                    encoder_counts_per_metre: s.trolley.encoder_counts_per_metre,
                    platform_positions_m: s.trolley.platform_positions_m,
                    steps_per_revolution: s.platforms.steps_per_revolution,
                    lever_arms_m: [s.imu1.lever_arm_m, s.imu2.lever_arm_m],
                    gyro_bias_rad_s: [s.imu1.gyro_bias_rad_s, s.imu2.gyro_bias_rad_s],
                    accel_bias_m_s2: [s.imu1.accel_bias_m_s2, s.imu2.accel_bias_m_s2],
                    control_points: s.course.as_ref().map_or(0, |c| c.control_points.len()),
                    initial_heading_deg: s.course.as_ref().map(|c| c.initial_heading_deg),
                    warnings: parsed.warnings.clone(),
                }),
                None,
            )
        }
        Err(e) => (None, Some(e.to_string())),
    };
    let (run, run_error) = match reader.run_record() {
        Some(Ok(r)) => (
            Some(RunReport {
                run_id: r.run_id,
                part: r.part,
                run_started_ns: r.run_started_ns,
                clock: r.clock,
                complete: r.complete,
                notes: r
                    .notes
                    .into_iter()
                    .map(|n| NoteReport {
                        t_ns: n.t.0,
                        text: n.text,
                    })
                    .collect(),
            }),
            None,
        ),
        Some(Err(e)) => (None, Some(e.to_string())),
        None => (None, None),
    };
    let report = Report {
        path: args.recording.display().to_string(),
        file_bytes,
        finished,
        chunks,
        messages: total,
        start_ns: start,
        end_ns: end,
        duration_s: start.zip(end).map(|(s, e)| (e - s) as f64 * 1e-9),
        channels,
        missing_required,
        setup,
        setup_error,
        run,
        run_error,
        warnings: reader.warnings(),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
    }
    for w in &report.warnings {
        eprintln!("rims-cli: warning: {w}");
    }
    if !report.missing_required.is_empty() {
        let e = RecordError::MissingChannel {
            topic: report.missing_required.join(", "),
            present: report
                .channels
                .iter()
                .map(|c| c.topic.as_str())
                .collect::<Vec<_>>()
                .join(", "),
        };
        return Err(fail(Failure::Input, e.to_string()));
    }
    if let Some(e) = &report.setup_error {
        return Err(fail(Failure::Setup, e.clone()));
    }
    Ok(())
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{x:.prec$}"))
}

fn fmt_time(ns: u64) -> String {
    let secs = ns / 1_000_000_000;
    let frac = ns % 1_000_000_000;
    let days = secs / 86_400;
    let rem = secs % 86_400;
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}.{:03}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60,
        frac / 1_000_000
    )
}

fn print_text(r: &Report) {
    println!("recording  {}", r.path);
    println!(
        "file       {} bytes, {}",
        r.file_bytes,
        if r.finished {
            format!(
                "finished (summary present, {} chunks)",
                r.chunks.unwrap_or(0)
            )
        } else {
            "NOT finished (no summary: recorder stopped abruptly; data read up to the cut)"
                .to_string()
        }
    );
    match (r.start_ns, r.end_ns, r.duration_s) {
        (Some(s), Some(e), Some(d)) => println!(
            "time       {} .. {}  ({d:.3} s, header.stamp)",
            fmt_time(s),
            fmt_time(e)
        ),
        _ => println!("time       no messages"),
    }
    println!("messages   {}", r.messages);
    println!();
    let w = r
        .channels
        .iter()
        .map(|c| c.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let ws = r
        .channels
        .iter()
        .map(|c| c.schema.len())
        .max()
        .unwrap_or(6)
        .max(6);
    println!(
        "{:<w$}  {:<ws$}  {:>9}  {:>9}  {:>5}  {:>7}  {:>9}",
        "topic", "schema", "messages", "rate Hz", "gaps", "dropped", "max gap s"
    );
    for c in &r.channels {
        println!(
            "{:<w$}  {:<ws$}  {:>9}  {:>9}  {:>5}  {:>7}  {:>9}",
            c.topic,
            c.schema,
            c.messages,
            fmt_opt(c.rate_hz, 3),
            c.gaps.map_or("-".into(), |g| g.to_string()),
            c.dropped.map_or("-".into(), |g| g.to_string()),
            fmt_opt(c.max_gap_s, 3),
        );
        if c.out_of_order > 0 {
            println!("{:<w$}  ({} stamps went backwards)", "", c.out_of_order);
        }
    }
    if !r.missing_required.is_empty() {
        println!();
        println!(
            "MISSING required channels: {}",
            r.missing_required.join(", ")
        );
    }
    println!();
    match (&r.run, &r.run_error) {
        (Some(run), _) => {
            println!(
                "run        {} part {}, started {}, clock {}, {}",
                run.run_id,
                run.part,
                fmt_time(run.run_started_ns),
                run.clock,
                if run.complete {
                    "complete (closed cleanly)"
                } else {
                    "NOT complete (the part was not closed cleanly)"
                }
            );
            if run.notes.is_empty() {
                println!("  notes    none");
            }
            for n in &run.notes {
                println!("  note     {}  {}", fmt_time(n.t_ns), n.text);
            }
        }
        (None, Some(e)) => println!("run        INVALID: {e}"),
        (None, None) => println!("run        no rims.run record (not written by rims-daemon)"),
    }
    println!();
    match (&r.setup, &r.setup_error) {
        (Some(s), _) => {
            println!("setup (rims.setup/setup.toml)");
            println!(
                "  trolley    encoder {} counts/m; platform axes at ({}, {}) m and ({}, {}) m",
                s.encoder_counts_per_metre,
                s.platform_positions_m[0][0],
                s.platform_positions_m[0][1],
                s.platform_positions_m[1][0],
                s.platform_positions_m[1][1]
            );
            println!(
                "  platforms  {} steps per revolution",
                s.steps_per_revolution
            );
            for i in 0..2 {
                println!(
                    "  imu{}       lever arm {:?} m, gyro bias {:?} rad/s, accel bias {:?} m/s²",
                    i + 1,
                    s.lever_arms_m[i],
                    s.gyro_bias_rad_s[i],
                    s.accel_bias_m_s2[i]
                );
            }
            match s.initial_heading_deg {
                Some(h) => println!(
                    "  course     {} control points, initial heading {h}°",
                    s.control_points
                ),
                None => println!("  course     none"),
            }
            for w in &s.warnings {
                println!("  warning    {w}");
            }
        }
        (None, Some(e)) => println!("setup      INVALID: {e}"),
        (None, None) => println!("setup      none"),
    }
}
