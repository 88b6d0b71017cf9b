//! `rims-cli analyze --batch DIR|FILES… --summary summary.csv [--report-dir DIR] [--jobs N]`:
//! a survey day's runs, analysed in parallel within a memory budget.
//!
//! * **Runs.** Every `.mcap` file given or found in a given folder (not recursively) is one
//!   part of a run. Parts are joined by the run record (`rims.run`: `run_id`, `part`); a file
//!   without one is joined with the other `<stem>_NNN.mcap` files of its stem (the writer's
//!   split names), else it is a run of its own. The parts of a run are merged in time order,
//!   exactly as `rims-cli analyze PART…` does.
//! * **Memory.** A run is budgeted at `BYTES_PER_EPOCH` per IMU1 epoch (from the files'
//!   summaries; from the file size where there is none) plus `BASE_BYTES`; runs start only
//!   while the budgets of the runs in flight fit into `--memory-mib` (default: half the
//!   available memory). A run larger than the whole budget runs alone.
//! * **Failures.** A run that cannot be analysed is a row of the summary with its error; the
//!   other runs go on. The exit status is 3 when any run failed.

use crate::commands::analyze::{self, write_output, Args};
use crate::exit::{fail, Failure};
use crate::report::{html::esc, Analysis, METHOD_ORDER};
use anyhow::Result;
use rims_record::run::{RunRecord, RUN_METADATA_NAME};
use rims_record::{ReadOptions, RecordingReader};
use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};

/// Peak memory of the offline analysis per IMU epoch (`rims-cli analyze` keeps about 200
/// bytes per epoch for the whole run, measured at 745 MiB for one hour at 1 kHz), with margin.
pub const BYTES_PER_EPOCH: u64 = 220;
/// Memory of one analysis besides its epochs (reader buffers, filters, report).
pub const BASE_BYTES: u64 = 64 << 20;
/// File bytes per IMU1 epoch assumed for a file without a summary (a recording holds at
/// least two IMU messages of some 40 compressed bytes per epoch): an over-estimate of the
/// epochs, so the budget errs on the safe side.
const FILE_BYTES_PER_EPOCH_GUESS: u64 = 40;

/// One run to analyse.
struct Run {
    name: String,
    files: Vec<PathBuf>,
    epochs: u64,
    /// Why the run cannot be analysed before even trying (a file that does not open).
    error: Option<String>,
}

/// The outcome of one run.
struct Row {
    run: String,
    files: Vec<PathBuf>,
    result: std::result::Result<(Analysis, Option<String>), String>,
}

/// Every `.mcap` among `inputs` (folders are listed, not recursed), sorted, without repeats.
fn collect_files(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let entries = std::fs::read_dir(p)
                .map_err(|e| fail(Failure::Input, format!("{}: {e}", p.display())))?;
            for e in entries.flatten() {
                let path = e.path();
                if path.is_file() && path.extension().is_some_and(|x| x == "mcap") {
                    files.push(path);
                }
            }
        } else if p.exists() {
            files.push(p.clone());
        } else {
            return Err(fail(
                Failure::Input,
                format!("{}: no such file or folder", p.display()),
            ));
        }
    }
    files.sort();
    files.dedup();
    if files.is_empty() {
        return Err(fail(Failure::Input, "--batch: no .mcap files found"));
    }
    Ok(files)
}

/// `run_name_000` → (`run_name`, 0).
fn split_name(stem: &str) -> Option<(&str, u32)> {
    let (base, idx) = stem.rsplit_once('_')?;
    if idx.len() != 3 || !idx.bytes().all(|b| b.is_ascii_digit()) || base.is_empty() {
        return None;
    }
    Some((base, idx.parse().ok()?))
}

/// What one file says about its run.
struct FileInfo {
    key: String,
    part: u32,
    epochs: u64,
    error: Option<String>,
}

fn file_info(path: &Path) -> FileInfo {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let by_name = split_name(&stem).map(|(b, i)| (b.to_string(), i));
    let fallback_key = by_name.as_ref().map_or(stem.clone(), |(b, _)| b.clone());
    let fallback_part = by_name.as_ref().map_or(0, |(_, i)| *i);
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    match RecordingReader::open_with(path, ReadOptions::lenient()) {
        Err(e) => FileInfo {
            key: format!("{fallback_key}\u{0}{}", path.display()),
            part: 0,
            epochs: 0,
            error: Some(format!("{}: {e}", path.display())),
        },
        Ok(r) => {
            let run = r
                .metadata_records()
                .iter()
                .rev()
                .find(|m| m.name == RUN_METADATA_NAME)
                .and_then(|m| RunRecord::from_metadata(&m.metadata).ok());
            let epochs = r
                .summary()
                .and_then(|s| {
                    s.per_topic
                        .iter()
                        .find(|(t, _)| t == rims_record::schema::TOPIC_IMU1)
                        .map(|(_, n)| *n)
                })
                .unwrap_or(bytes / FILE_BYTES_PER_EPOCH_GUESS);
            match run {
                Some(run) => FileInfo {
                    key: run.run_id,
                    part: run.part,
                    epochs,
                    error: None,
                },
                None => FileInfo {
                    key: fallback_key,
                    part: fallback_part,
                    epochs,
                    error: None,
                },
            }
        }
    }
}

/// Group the files into runs, in name order.
fn group(files: &[PathBuf]) -> Vec<Run> {
    let mut runs: BTreeMap<String, Vec<(u32, PathBuf, FileInfo)>> = BTreeMap::new();
    for f in files {
        let info = file_info(f);
        runs.entry(info.key.clone())
            .or_default()
            .push((info.part, f.clone(), info));
    }
    runs.into_iter()
        .map(|(key, mut parts)| {
            parts.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
            let name = key.split('\u{0}').next().unwrap_or_default().to_string();
            Run {
                name,
                epochs: parts.iter().map(|p| p.2.epochs).sum(),
                error: parts.iter().find_map(|p| p.2.error.clone()),
                files: parts.into_iter().map(|p| p.1).collect(),
            }
        })
        .collect()
}

/// Half of `MemAvailable` (Linux), else 2 GiB.
fn default_budget_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(2 << 30, |kib| kib * 1024 / 2)
}

/// Memory budget shared by the workers.
struct Budget {
    free: Mutex<u64>,
    freed: Condvar,
    total: u64,
}

impl Budget {
    fn take(&self, want: u64) -> u64 {
        let want = want.min(self.total);
        let mut free = self.free.lock().unwrap_or_else(|e| e.into_inner());
        while *free < want {
            free = self.freed.wait(free).unwrap_or_else(|e| e.into_inner());
        }
        *free -= want;
        want
    }

    fn give(&self, n: u64) {
        *self.free.lock().unwrap_or_else(|e| e.into_inner()) += n;
        self.freed.notify_all();
    }
}

/// A file name for a run's report (the run name with anything odd replaced).
fn report_name(run: &str) -> String {
    let clean: String = run
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("{clean}.html")
}

fn analyse_run(args: &Args, run: &Run) -> std::result::Result<(Analysis, Option<String>), String> {
    if let Some(e) = &run.error {
        return Err(e.clone());
    }
    let report = args
        .report_dir
        .as_ref()
        .map(|d| d.join(report_name(&run.name)));
    let one = Args {
        inputs: run.files.clone(),
        json: false,
        report: report.clone(),
        trajectory: None,
        quiet: true,
        batch: false,
        jobs: None,
        summary: None,
        report_dir: None,
        memory_mib: None,
        ..args.clone()
    };
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let analysis = analyze::analyze(&one)?;
        analyze::write_files(&one, &analysis)?;
        Ok::<_, anyhow::Error>(analysis)
    }));
    match outcome {
        Ok(Ok(a)) => Ok((a, report.map(|_| report_name(&run.name)))),
        Ok(Err(e)) => Err(e
            .chain()
            .map(|c| c.to_string())
            .collect::<Vec<_>>()
            .join(": ")),
        Err(_) => Err("internal error (a bug in rims-cli; see the message above)".into()),
    }
}

/// A CSV field, quoted when needed.
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn num(v: Option<f64>, digits: usize) -> String {
    v.filter(|x| x.is_finite())
        .map_or(String::new(), |x| format!("{x:.digits$}"))
}

/// Distance of a run: the largest travelled distance at a control point of any method.
fn distance_m(a: &Analysis) -> Option<f64> {
    a.methods
        .iter()
        .flat_map(|m| m.control_points.iter().map(|c| c.travelled_m))
        .fold(None, |acc: Option<f64>, d| {
            Some(acc.map_or(d, |x| x.max(d)))
        })
}

/// The summary's columns.
fn header() -> Vec<String> {
    let mut h: Vec<String> = ["run", "status", "files", "duration_s", "distance_m"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    for m in METHOD_ORDER {
        h.push(format!("{m}_mean_delta"));
        h.push(format!("{m}_heading_drift_deg_per_s"));
    }
    h.extend(["warnings", "error", "report"].map(String::from));
    h
}

fn cells(row: &Row) -> Vec<String> {
    let files = row
        .files
        .iter()
        .map(|f| f.display().to_string())
        .collect::<Vec<_>>()
        .join(" ");
    let mut c = vec![row.run.clone()];
    match &row.result {
        Ok((a, report)) => {
            c.push("ok".into());
            c.push(files);
            c.push(num(Some(a.recording.duration_s()), 3));
            c.push(num(distance_m(a), 3));
            for m in METHOD_ORDER {
                let r = a.methods.iter().find(|r| r.name == m);
                c.push(num(r.and_then(|r| r.mean_relative_position_difference), 6));
                c.push(num(r.and_then(|r| r.heading_drift_deg_per_s), 6));
            }
            c.push(a.warnings.join("; "));
            c.push(String::new());
            c.push(report.clone().unwrap_or_default());
        }
        Err(e) => {
            c.push("error".into());
            c.push(files);
            c.extend(std::iter::repeat_n(
                String::new(),
                2 + 2 * METHOD_ORDER.len(),
            ));
            c.push(String::new());
            c.push(e.clone());
            c.push(String::new());
        }
    }
    c
}

fn summary_csv(rows: &[Row]) -> String {
    let mut out = header().join(",");
    out.push('\n');
    for r in rows {
        let line: Vec<String> = cells(r).iter().map(|c| csv_field(c)).collect();
        out.push_str(&line.join(","));
        out.push('\n');
    }
    out
}

fn index_html(rows: &[Row]) -> String {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>RIMS runs</title>\
         <style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}\
         td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child,th:first-child{text-align:left}\
         .error{color:#b00}</style></head><body>\n<h1>RIMS runs</h1>\n<table>\n<tr>",
    );
    let head = header();
    for c in head.iter().filter(|c| *c != "report" && *c != "files") {
        h.push_str(&format!("<th>{}</th>", esc(c)));
    }
    h.push_str("</tr>\n");
    let report_col = head.iter().position(|c| c == "report").unwrap_or(0);
    let files_col = head.iter().position(|c| c == "files").unwrap_or(0);
    for r in rows {
        let cells = cells(r);
        let class = if r.result.is_err() {
            " class=\"error\""
        } else {
            ""
        };
        h.push_str(&format!("<tr{class}>"));
        for (i, c) in cells.iter().enumerate() {
            if i == report_col || i == files_col {
                continue;
            }
            if i == 0 && !cells[report_col].is_empty() {
                h.push_str(&format!(
                    "<td><a href=\"{}\">{}</a></td>",
                    esc(&cells[report_col]),
                    esc(c)
                ));
            } else {
                h.push_str(&format!("<td>{}</td>", esc(c)));
            }
        }
        h.push_str("</tr>\n");
    }
    h.push_str("</table>\n</body></html>\n");
    h
}

/// Run the batch.
pub fn run(args: &Args) -> Result<()> {
    let Some(summary_path) = &args.summary else {
        return Err(fail(Failure::Usage, "--batch needs --summary SUMMARY.csv"));
    };
    analyze::parse_methods(&args.methods)?;
    if let Some(dir) = &args.report_dir {
        std::fs::create_dir_all(dir)
            .map_err(|e| fail(Failure::Internal, format!("create {}: {e}", dir.display())))?;
    }
    let jobs = match args.jobs {
        Some(0) => return Err(fail(Failure::Usage, "--jobs must be at least 1")),
        Some(n) => n,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let total_budget = args
        .memory_mib
        .map_or_else(default_budget_bytes, |m| m << 20);
    let files = collect_files(&args.inputs)?;
    let runs = group(&files);
    let budget = Budget {
        free: Mutex::new(total_budget),
        freed: Condvar::new(),
        total: total_budget,
    };
    // Largest runs first: the small ones fill the gaps at the end.
    let mut order: Vec<usize> = (0..runs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(runs[i].epochs));
    let queue = Mutex::new(order.into_iter());
    let results: Mutex<Vec<Option<Row>>> = Mutex::new((0..runs.len()).map(|_| None).collect());
    let total_epochs: u64 = runs.iter().map(|r| r.epochs.max(1)).sum();
    let bar = (!args.quiet && std::io::stderr().is_terminal()).then(|| {
        let b = indicatif::ProgressBar::new(total_epochs);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} {msg} {bar:30} {percent:>3}% ETA {eta}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        b.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
        b.set_message(format!("0/{} runs", runs.len()));
        b.enable_steady_tick(std::time::Duration::from_millis(200));
        b
    });
    let done = Mutex::new(0usize);
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(runs.len()) {
            scope.spawn(|| loop {
                let next = queue.lock().unwrap_or_else(|e| e.into_inner()).next();
                let Some(i) = next else { break };
                let run = &runs[i];
                let want = run.epochs * BYTES_PER_EPOCH + BASE_BYTES;
                let taken = budget.take(want);
                let result = analyse_run(args, run);
                budget.give(taken);
                results.lock().unwrap_or_else(|e| e.into_inner())[i] = Some(Row {
                    run: run.name.clone(),
                    files: run.files.clone(),
                    result,
                });
                let mut d = done.lock().unwrap_or_else(|e| e.into_inner());
                *d += 1;
                if let Some(b) = &bar {
                    b.inc(run.epochs.max(1));
                    b.set_message(format!("{}/{} runs", *d, runs.len()));
                }
            });
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let rows: Vec<Row> = results
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .flatten()
        .collect();
    write_output(summary_path, summary_csv(&rows).as_bytes())?;
    if let Some(dir) = &args.report_dir {
        write_output(&dir.join("index.html"), index_html(&rows).as_bytes())?;
    }
    let failed: Vec<&Row> = rows.iter().filter(|r| r.result.is_err()).collect();
    for r in &failed {
        if let Err(e) = &r.result {
            eprintln!("rims-cli: run {}: {e}", r.run);
        }
    }
    eprintln!(
        "rims-cli: {} run(s) from {} file(s), {} failed; summary in {}",
        rows.len(),
        files.len(),
        failed.len(),
        summary_path.display()
    );
    if failed.is_empty() {
        Ok(())
    } else {
        Err(fail(
            Failure::Input,
            format!(
                "{} of {} runs could not be analysed (see {})",
                failed.len(),
                rows.len(),
                summary_path.display()
            ),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_names() {
        assert_eq!(split_name("day_001"), Some(("day", 1)));
        assert_eq!(
            split_name("rims-20261219-203000_012"),
            Some(("rims-20261219-203000", 12))
        );
        assert_eq!(split_name("day_01"), None);
        assert_eq!(split_name("_001"), None);
        assert_eq!(split_name("day"), None);
    }

    #[test]
    fn csv_quoting() {
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("say \"x\""), "\"say \"\"x\"\"\"");
        assert_eq!(csv_field("plain"), "plain");
    }
}
