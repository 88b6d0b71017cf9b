//! `rims-cli analyze --batch`: a folder of runs, one unsplit, the same run split cleanly in
//! two parts joined by the run record, and again joined by the `<stem>_NNN` names, plus a
//! file that is not a recording. The joined runs give exactly the unsplit run's numbers, the
//! bad file is a row with its error without stopping the batch, the exit status says a run
//! failed, each run has its report and the index links them; `--jobs 1` and `--jobs 2` give
//! the same summary.

use crate::common::{run_cli, text};
use rims_core::time::TimestampNs;
use rims_record::run::{RunRecord, RUN_METADATA_NAME};
use rims_record::{ReadOptions, RecordingReader, RecordingWriter, WriterOptions};
use std::path::Path;

/// Copy `src` into two files split at log time `t_split` (every message before it in the
/// first), each with a run record `run_id` (part 0 and 1) unless `run_id` is `None`.
fn split(src: &Path, t_split: u64, parts: [&Path; 2], run_id: Option<&str>) {
    let mut r = RecordingReader::open_with(src, ReadOptions::lenient()).unwrap();
    let setup = r.setup_toml().unwrap().to_string();
    let mut writers: Vec<RecordingWriter<_>> = parts
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut w = RecordingWriter::create(p, &setup, WriterOptions::default()).unwrap();
            if let Some(id) = run_id {
                let run = RunRecord {
                    run_id: id.into(),
                    part: i as u32,
                    run_started_ns: 0,
                    clock: "synchronized".into(),
                    notes: vec![],
                    complete: false,
                };
                w.write_metadata(RUN_METADATA_NAME, run.to_metadata())
                    .unwrap();
            }
            w
        })
        .collect();
    while let Some(m) = r.next_raw() {
        let m = m.unwrap();
        let w = &mut writers[usize::from(m.log_time.0 >= t_split)];
        w.write_message(
            &m.channel.topic,
            &m.channel.schema_name,
            &m.channel.schema_text,
            m.data,
            TimestampNs(m.log_time.0),
        )
        .unwrap();
    }
    for w in writers {
        w.finish().unwrap();
    }
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    // The fields compared here hold no commas or quotes.
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split(',').map(String::from).collect())
        .collect()
}

#[test]
fn batch_joins_split_runs_to_the_unsplit_result_and_reports_bad_files() {
    let dir = tempfile::tempdir().unwrap();
    let runs = dir.path().join("day");
    std::fs::create_dir(&runs).unwrap();
    let whole = runs.join("a-whole.mcap");
    let out = run_cli(&[
        "simulate",
        "--seed",
        "2",
        "--rate",
        "50",
        "-q",
        "-o",
        whole.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let s = RecordingReader::open(&whole)
        .unwrap()
        .summary()
        .cloned()
        .unwrap();
    let mid = (s.message_start_time.0 + s.message_end_time.0) / 2;
    split(
        &whole,
        mid,
        [&runs.join("b-morning.mcap"), &runs.join("b-later.mcap")],
        Some("b-run"),
    );
    split(
        &whole,
        mid,
        [&runs.join("c_000.mcap"), &runs.join("c_001.mcap")],
        None,
    );
    std::fs::write(runs.join("d-bad.mcap"), b"this is not a recording").unwrap();
    std::fs::write(runs.join("notes.txt"), b"ignored: not .mcap").unwrap();

    let mut summaries = Vec::new();
    for jobs in ["1", "2"] {
        let summary = dir.path().join(format!("summary{jobs}.csv"));
        let reports = dir.path().join(format!("reports{jobs}"));
        let out = run_cli(&[
            "analyze",
            "--batch",
            runs.to_str().unwrap(),
            "--jobs",
            jobs,
            "--summary",
            summary.to_str().unwrap(),
            "--report-dir",
            reports.to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
        assert!(
            text(&out.stderr).contains("1 of 4 runs"),
            "{}",
            text(&out.stderr)
        );
        let rows = csv_rows(&summary);
        let h = &rows[0];
        let col = |name: &str| h.iter().position(|c| c == name).unwrap();
        let names: Vec<&str> = rows[1..].iter().map(|r| r[0].as_str()).collect();
        assert_eq!(names, ["a-whole", "b-run", "c", "d-bad"]);
        let by = |name: &str| rows.iter().find(|r| r[0] == name).unwrap();
        assert_eq!(by("d-bad")[col("status")], "error");
        assert!(
            by("d-bad")[col("error")].contains("not an MCAP"),
            "{:?}",
            by("d-bad")
        );
        assert_eq!(by("b-run")[col("files")].split(' ').count(), 2);
        // The numbers: duration, distance, every method's δ and heading drift.
        let numbers = |r: &Vec<String>| r[col("duration_s")..col("warnings")].to_vec();
        let a = numbers(by("a-whole"));
        assert!(a.iter().all(|c| !c.is_empty()), "{a:?}");
        assert_eq!(numbers(by("b-run")), a, "joined by the run record");
        assert_eq!(numbers(by("c")), a, "joined by the names");
        for r in ["a-whole", "b-run", "c"] {
            assert_eq!(by(r)[col("status")], "ok");
            let report = reports.join(&by(r)[col("report")]);
            assert!(report.is_file(), "{}", report.display());
        }
        let index = std::fs::read_to_string(reports.join("index.html")).unwrap();
        for link in ["a-whole.html", "b-run.html", "c.html"] {
            assert!(index.contains(&format!("href=\"{link}\"")), "{index}");
        }
        assert!(index.contains("not an MCAP"));
        summaries.push(std::fs::read_to_string(&summary).unwrap());
    }
    assert_eq!(
        summaries[0], summaries[1],
        "--jobs 1 and 2 give the same summary"
    );

    // Usage: --batch needs --summary; --jobs 0.
    let out = run_cli(&["analyze", "--batch", runs.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let s = dir.path().join("s.csv");
    let out = run_cli(&[
        "analyze",
        "--batch",
        runs.to_str().unwrap(),
        "--jobs",
        "0",
        "--summary",
        s.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
}
