//! `rims-cli recover`: recordings cut at many offsets (inside the header, at and inside chunks,
//! inside message indexes and the summary), with a garbage tail, without a summary, with a
//! damaged chunk, and snapshots taken while the writer was still writing (a power cut inside
//! a chunk). Each output must be a complete, indexed MCAP that the strict readers (the mcap
//! crate's `MessageStream` and `Summary`, our reader, the Python `mcap` seeking reader) read
//! without a warning, holding exactly the messages of the readable prefix of the original
//! (channel, sequence, times and bytes), with the setup and run metadata.

use crate::common::{self, run_cli, text};
use rims_core::sample::{EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;
use rims_record::recover::recover;
use rims_record::run::{encode_note, Note, RunRecord, NOTE_SCHEMA, NOTE_SCHEMA_NAME, TOPIC_NOTE};
use rims_record::{Compression, ReadOptions, RecordingReader, RecordingWriter, WriterOptions};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

const T0: u64 = 1_797_000_000_000_000_000;

/// One message as stored: topic, sequence, log time, publish time, bytes.
type Msg = (String, u32, u64, u64, Vec<u8>);

/// Every message of a complete file, in file order, through the strict linear reader.
fn strict_messages(bytes: &[u8]) -> Vec<Msg> {
    mcap::MessageStream::new(bytes)
        .expect("strict reader opens")
        .map(|m| {
            let m = m.expect("strict reader reads every message");
            (
                m.channel.topic.clone(),
                m.sequence,
                m.log_time,
                m.publish_time,
                m.data.into_owned(),
            )
        })
        .collect()
}

/// Messages of the original's chunks that end at or before `cut`.
fn complete_chunk_messages(bytes: &[u8], cut: u64) -> usize {
    let summary = mcap::Summary::read(bytes)
        .unwrap()
        .expect("original has a summary");
    summary
        .chunk_indexes
        .iter()
        .filter(|c| c.chunk_start_offset + c.chunk_length <= cut)
        .map(|c| summary.stream_chunk(bytes, c).unwrap().count())
        .sum()
}

/// Check that `fixed` is complete and indexed, and return its messages.
fn check_indexed(fixed: &Path) -> Vec<Msg> {
    let bytes = std::fs::read(fixed).unwrap();
    let msgs = strict_messages(&bytes);
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("recovered file has a summary");
    let stats = summary.stats.as_ref().expect("statistics");
    assert_eq!(
        stats.message_count,
        msgs.len() as u64,
        "{}",
        fixed.display()
    );
    let mut indexed = 0;
    for c in &summary.chunk_indexes {
        if c.message_index_offsets.is_empty() {
            // A chunk of schema and channel records only (a file without messages).
            assert_eq!(summary.stream_chunk(&bytes, c).unwrap().count(), 0);
            continue;
        }
        let idx = summary.read_message_indexes(&bytes, c).unwrap();
        indexed += idx.values().map(Vec::len).sum::<usize>();
    }
    assert_eq!(indexed, msgs.len(), "message indexes cover every message");
    let names: Vec<String> = summary
        .metadata_indexes
        .iter()
        .map(|m| mcap::read::metadata(&bytes, m).unwrap().name)
        .collect();
    assert!(names.iter().any(|n| n == "rims.setup"), "{names:?}");
    // Our reader: finished file, no warning.
    let mut r = RecordingReader::open_with(fixed, ReadOptions::lenient()).unwrap();
    assert!(r.summary().is_some());
    assert!(r.setup_toml().is_some());
    let n = r.by_ref().count();
    assert_eq!(n, msgs.len());
    assert!(r.warnings().is_empty(), "{:?}", r.warnings());
    msgs
}

/// A daemon-like recording through `RecordingWriter`: two IMUs at 200 Hz, platforms and
/// encoder at 100 Hz, notes on `/note`, the run record. Returns the path and, when
/// `snapshots` is given, copies of the file taken while writing (after that many messages).
fn daemon_like(
    dir: &Path,
    name: &str,
    compression: Compression,
    chunk_size_bytes: u64,
    flush_interval: Duration,
    steps: u64,
    snapshots: &[usize],
) -> (PathBuf, Vec<Vec<u8>>) {
    let path = dir.join(name);
    let mut w = RecordingWriter::create(
        &path,
        rims_core::setup::EXAMPLE_SETUP_TOML,
        WriterOptions {
            compression,
            chunk_size_bytes,
            flush_interval,
            flush_on_wall_clock: false,
            split: None,
        },
    )
    .unwrap();
    let run = RunRecord {
        run_id: "rims-20261219-203000".into(),
        part: 0,
        run_started_ns: T0,
        clock: "synchronized".into(),
        notes: vec![],
        complete: false,
    };
    w.write_metadata(rims_record::run::RUN_METADATA_NAME, run.to_metadata())
        .unwrap();
    let mut taken = Vec::new();
    let mut written = 0usize;
    let mut buf = Vec::new();
    for i in 0..steps {
        let t = TimestampNs(T0 + i * 5_000_000);
        for imu in [ImuId::Imu1, ImuId::Imu2] {
            let x = i as f64;
            let s = ImuSample {
                t,
                gyro_body_rad_s: [1e-3 * x.sin(), 2e-3 * x.cos(), 5.5].into(),
                accel_body_m_s2: [0.01 * (0.1 * x).sin(), -0.02, 9.81 + 1e-4 * x.cos()].into(),
            };
            w.write_imu(imu, &s, TimestampNs(t.0 + 700_000)).unwrap();
            written += 1;
        }
        if i % 2 == 0 {
            let p = PlatformSample {
                t,
                commanded_rate_rad_s: [5.5, -5.5],
                steps: [i as i64 * 14, -(i as i64) * 14],
            };
            w.write_platforms(&p, TimestampNs(t.0 + 800_000)).unwrap();
            let e = EncoderSample {
                t,
                count: i as i64 * 3,
            };
            w.write_encoder(&e, TimestampNs(t.0 + 900_000)).unwrap();
            written += 2;
        }
        if i % 1000 == 300 {
            encode_note(
                &mut buf,
                &Note {
                    t,
                    text: format!("CP{} reached", i / 1000),
                },
            );
            w.write_message(TOPIC_NOTE, NOTE_SCHEMA_NAME, NOTE_SCHEMA, &buf, t)
                .unwrap();
            written += 1;
        }
        if snapshots.get(taken.len()).is_some_and(|&n| written >= n) {
            taken.push(std::fs::read(&path).unwrap());
        }
    }
    w.finish().unwrap();
    (path, taken)
}

/// Offsets to cut a finished file at: inside the header region, at, just after and inside
/// every chunk (header, middle, end), inside the message indexes, at and inside the summary,
/// one byte short of the end.
fn cut_offsets(bytes: &[u8]) -> Vec<u64> {
    let summary = mcap::Summary::read(bytes).unwrap().unwrap();
    let footer = mcap::read::footer(bytes).unwrap();
    let mut cuts = vec![20, summary.chunk_indexes[0].chunk_start_offset];
    // The first, a middle and the last chunk (all of them would make the test slow).
    let n = summary.chunk_indexes.len();
    let mut picked = vec![0, n / 2, n - 1];
    picked.dedup();
    for c in picked.into_iter().map(|i| &summary.chunk_indexes[i]) {
        let start = c.chunk_start_offset;
        let end = start + c.chunk_length;
        cuts.extend([
            start + 1,
            start + 30,
            start + c.chunk_length / 2,
            end - 1,
            end,
            end + 7,
        ]);
    }
    cuts.extend([
        footer.summary_start,
        footer.summary_start + 50,
        bytes.len() as u64 - 1,
    ]);
    cuts.sort_unstable();
    cuts.dedup();
    cuts
}

#[test]
fn recovers_every_readable_message_of_files_cut_anywhere() {
    let dir = tempfile::tempdir().unwrap();
    // A simulator recording (zstd) and daemon-like ones with each compression.
    let sim = dir.path().join("sim.mcap");
    let out = run_cli(&[
        "simulate",
        "--seed",
        "4",
        "--duration",
        "12",
        "--rate",
        "200",
        "--compression",
        "zstd",
        "-q",
        "-o",
        sim.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let mut originals = vec![sim];
    for (name, c) in [
        ("lz4.mcap", Compression::Lz4),
        ("none.mcap", Compression::None),
    ] {
        originals.push(
            daemon_like(
                dir.path(),
                name,
                c,
                256 * 1024,
                Duration::from_secs(2),
                3000,
                &[],
            )
            .0,
        );
    }
    let mut python_files = Vec::new();
    let mut cuts_done = 0;
    for orig in &originals {
        let bytes = std::fs::read(orig).unwrap();
        let all = strict_messages(&bytes);
        for (k, cut) in cut_offsets(&bytes).into_iter().enumerate() {
            let cut_path = dir.path().join("cut.mcap");
            std::fs::write(&cut_path, &bytes[..cut as usize]).unwrap();
            let fixed = dir.path().join(format!(
                "{}-{k}.fixed.mcap",
                orig.file_stem().unwrap().to_string_lossy()
            ));
            let report = recover(&cut_path, &fixed).unwrap();
            let got = if cut < 200 {
                // Cut before the setup: an empty but valid file.
                assert_eq!(report.messages, 0);
                continue;
            } else {
                check_indexed(&fixed)
            };
            let complete = complete_chunk_messages(&bytes, cut);
            assert!(
                got.len() >= complete && got.len() <= all.len(),
                "{} cut at {cut}: {} messages, {complete} in complete chunks",
                orig.display(),
                got.len()
            );
            assert!(got == all[..got.len()], "cut at {cut}: not the prefix");
            assert_eq!(report.messages as usize, got.len());
            if cut >= mcap::read::footer(&bytes).unwrap().summary_start {
                assert_eq!(got.len(), all.len(), "cut in the summary loses nothing");
            }
            cuts_done += 1;
            if k % 5 == 1 && !got.is_empty() {
                python_files.push((fixed, got));
            }
        }
    }
    assert!(cuts_done >= 40, "{cuts_done} cuts");
    python_check(&python_files);
}

#[test]
fn salvages_the_start_of_the_chunk_being_written_at_a_power_cut() {
    let dir = tempfile::tempdir().unwrap();
    for (name, c) in [
        ("zstd.mcap", Compression::Zstd),
        ("lz4.mcap", Compression::Lz4),
        ("none.mcap", Compression::None),
    ] {
        // Large chunks, rare flushes: the snapshots end inside a chunk still being written
        // (once the writer's buffer has passed part of it to the file).
        let (full, snaps) = daemon_like(
            dir.path(),
            name,
            c,
            8 << 20,
            Duration::from_secs(60),
            6000,
            &[4000, 9000, 15000],
        );
        let all = strict_messages(&std::fs::read(&full).unwrap());
        assert_eq!(snaps.len(), 3);
        let mut salvaged = 0;
        for (k, snap) in snaps.iter().enumerate() {
            let cut = dir.path().join(format!("{name}.{k}.cut"));
            std::fs::write(&cut, snap).unwrap();
            let fixed = dir.path().join(format!("{name}.{k}.fixed.mcap"));
            let report = recover(&cut, &fixed).unwrap();
            assert_eq!(
                report.unreadable_tail,
                "a chunk that was still being written"
            );
            let got = check_indexed(&fixed);
            assert!(
                got == all[..got.len()],
                "{name} snapshot {k}: not the prefix"
            );
            salvaged += report.salvaged_from_cut_chunk;
            // The run record and the note channel come through.
            let r = RecordingReader::open_with(&fixed, ReadOptions::lenient()).unwrap();
            if got.iter().any(|m| m.0 == TOPIC_NOTE) {
                assert!(r.channels().iter().any(|c| c.topic == TOPIC_NOTE));
            }
            let bytes = std::fs::read(&fixed).unwrap();
            let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
            assert!(summary
                .metadata_indexes
                .iter()
                .any(|m| m.name == rims_record::run::RUN_METADATA_NAME));
        }
        // Nothing but the one open chunk is written, so all data comes from salvage (the
        // BufWriter holds the last 256 KiB, which a power cut loses too).
        assert!(salvaged > 1000, "{name}: only {salvaged} messages salvaged");
    }
}

#[test]
fn garbage_tail_missing_summary_and_damaged_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let (orig, _) = daemon_like(
        dir.path(),
        "run.mcap",
        Compression::Zstd,
        256 * 1024,
        Duration::from_secs(2),
        3000,
        &[],
    );
    let bytes = std::fs::read(&orig).unwrap();
    let all = strict_messages(&bytes);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let footer = mcap::read::footer(&bytes).unwrap();
    let c2 = &summary.chunk_indexes[2];
    let c2_end = (c2.chunk_start_offset + c2.chunk_length) as usize;

    // Garbage after the third chunk (its message indexes overwritten), in one case starting
    // like a chunk record.
    for (k, first) in [0x5au8, 0x06].into_iter().enumerate() {
        let mut g = bytes[..c2_end].to_vec();
        let mut x = 0x9e37_79b9_u32;
        g.push(first);
        for _ in 0..4096 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            g.push(x as u8);
        }
        let cut = dir.path().join(format!("garbage{k}.mcap"));
        std::fs::write(&cut, &g).unwrap();
        let fixed = dir.path().join(format!("garbage{k}.fixed.mcap"));
        recover(&cut, &fixed).unwrap();
        let got = check_indexed(&fixed);
        assert_eq!(got.len(), complete_chunk_messages(&bytes, c2_end as u64));
        assert!(got == all[..got.len()]);
    }

    // No summary (the data section ends cleanly): nothing lost, through the CLI.
    let nosum = dir.path().join("nosummary.mcap");
    std::fs::write(&nosum, &bytes[..footer.summary_start as usize]).unwrap();
    let info = run_cli(&["info", nosum.to_str().unwrap()]);
    assert!(
        text(&info.stdout).contains("rims-cli recover"),
        "info suggests recover: {}",
        text(&info.stdout)
    );
    let fixed = dir.path().join("nosummary.fixed.mcap");
    let out = run_cli(&[
        "recover",
        nosum.to_str().unwrap(),
        "-o",
        fixed.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["messages"], all.len() as u64);
    assert_eq!(v["unreadable_tail_bytes"], 0);
    assert!(check_indexed(&fixed) == all);
    let text_out = run_cli(&[
        "recover",
        nosum.to_str().unwrap(),
        "-o",
        fixed.to_str().unwrap(),
    ]);
    assert!(text(&text_out.stdout).contains("/imu1/data_raw"));

    // A damaged chunk in a finished file: the summary says exactly what was lost.
    let mut d = bytes.clone();
    let mid = (c2.chunk_start_offset + c2.chunk_length / 2) as usize;
    d[mid] ^= 0xff;
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &d).unwrap();
    let fixed = dir.path().join("damaged.fixed.mcap");
    let out = run_cli(&[
        "recover",
        damaged.to_str().unwrap(),
        "-o",
        fixed.to_str().unwrap(),
        "--json",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let in_c2: Vec<Msg> = summary
        .stream_chunk(&bytes, c2)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                m.sequence,
                m.log_time,
                m.publish_time,
                m.data.into_owned(),
            )
        })
        .collect();
    assert_eq!(v["known_lost_messages"], in_c2.len() as u64);
    let imu1_lost = in_c2.iter().filter(|m| m.0 == "/imu1/data_raw").count() as u64;
    let ch = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["topic"] == "/imu1/data_raw")
        .unwrap();
    assert_eq!(ch["lost"], imu1_lost);
    assert_eq!(v["skipped_chunks"].as_array().unwrap().len(), 1);
    assert_eq!(
        v["skipped_chunks"][0]["message_start_time_ns"],
        c2.message_start_time
    );
    let got = check_indexed(&fixed);
    let expected: Vec<Msg> = all.iter().filter(|m| !in_c2.contains(m)).cloned().collect();
    assert!(got == expected);

    // Bad uses: output = input, not MCAP, missing file.
    let same = run_cli(&[
        "recover",
        orig.to_str().unwrap(),
        "-o",
        orig.to_str().unwrap(),
    ]);
    assert_eq!(same.status.code(), Some(2), "{}", text(&same.stderr));
    let notmcap = dir.path().join("x.mcap");
    std::fs::write(&notmcap, b"hello world, not a recording").unwrap();
    let o = dir.path().join("o.mcap");
    let bad = run_cli(&[
        "recover",
        notmcap.to_str().unwrap(),
        "-o",
        o.to_str().unwrap(),
    ]);
    assert_eq!(bad.status.code(), Some(3), "{}", text(&bad.stderr));
    assert!(
        text(&bad.stderr).contains("not an MCAP"),
        "{}",
        text(&bad.stderr)
    );
    assert!(!o.exists(), "no output on failure");
    let missing = run_cli(&["recover", "/nonexistent.mcap", "-o", o.to_str().unwrap()]);
    assert_eq!(missing.status.code(), Some(3));
}

/// The Python `mcap` seeking reader reads the recovered files through their indexes and
/// finds the same messages.
fn python_check(files: &[(PathBuf, Vec<Msg>)]) {
    let Some(py) = common::python() else { return };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/interop/read_indexed.py");
    let out = Command::new(py)
        .arg(script)
        .args(files.iter().map(|f| &f.0))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", text(&out.stderr));
    let lines: Vec<serde_json::Value> = text(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), files.len());
    assert!(files.len() >= 6, "{} files for Python", files.len());
    for ((path, msgs), v) in files.iter().zip(&lines) {
        assert_eq!(v["has_summary"], true, "{}", path.display());
        assert_eq!(v["message_count"], msgs.len() as u64);
        assert_eq!(v["indexed_messages"], msgs.len() as u64);
        assert_eq!(v["chunks_with_message_indexes"], v["chunks"]);
        assert!(v["metadata"]
            .as_array()
            .unwrap()
            .iter()
            .any(|n| n == "rims.setup"));
        let got = v["messages"].as_array().unwrap();
        assert_eq!(got.len(), msgs.len());
        for (g, m) in got.iter().zip(msgs) {
            assert_eq!(g[0], m.0.as_str());
            assert_eq!(g[1], m.1);
            assert_eq!(g[2], m.2);
            assert_eq!(g[3], m.3);
            assert_eq!(g[4], crc32fast::hash(&m.4));
        }
    }
}
