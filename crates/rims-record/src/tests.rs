//! Writer ↔ reader tests: round trip, tolerance to unfinished files, clear errors.

use crate::schema::*;
use crate::*;
use rims_core::sample::{ControlPointMark, EncoderSample, ImuId, ImuSample, PlatformSample};
use rims_core::time::TimestampNs;
use std::path::Path;
use std::time::Duration;

pub(crate) const SETUP: &str = rims_core::setup::EXAMPLE_SETUP_TOML;

const T0: u64 = 1_765_000_000_000_000_000;

fn imu(i: u64, which: ImuId) -> ImuSample {
    let x = i as f64;
    ImuSample {
        t: TimestampNs(T0 + i * 10_000_000),
        gyro_body_rad_s: [x * 1e-3, -x * 2e-3, 5.5 + which.index() as f64].into(),
        accel_body_m_s2: [0.1 * x.sin(), 0.2, 9.81].into(),
    }
}

/// Write `n` ticks of 100 Hz: both IMUs and platforms each tick, encoder every 10th, a control
/// point every 100th. Returns the expected records in order.
fn write_run(path: &Path, n: u64, options: WriterOptions) -> Vec<Record> {
    let mut w = RecordingWriter::create(path, SETUP, options).unwrap();
    let mut expected = Vec::new();
    for i in 0..n {
        let lt = TimestampNs(T0 + i * 10_000_000 + 500_000);
        for id in [ImuId::Imu1, ImuId::Imu2] {
            let s = imu(i, id);
            w.write_imu(id, &s, lt).unwrap();
            expected.push(Record::Imu {
                imu: id,
                sample: s,
                log_time: lt,
            });
        }
        let p = PlatformSample {
            t: TimestampNs(T0 + i * 10_000_000),
            commanded_rate_rad_s: [5.5, -5.5],
            steps: [i as i64 * 32, -(i as i64) * 32],
        };
        w.write_platforms(&p, lt).unwrap();
        expected.push(Record::Platforms {
            sample: p,
            log_time: lt,
        });
        if i % 10 == 0 {
            let e = EncoderSample {
                t: TimestampNs(T0 + i * 10_000_000),
                count: i as i64 * 7,
            };
            w.write_encoder(&e, lt).unwrap();
            expected.push(Record::Encoder {
                sample: e,
                log_time: lt,
            });
        }
        if i % 100 == 50 {
            let c = ControlPointMark {
                t: TimestampNs(T0 + i * 10_000_000),
                id: (i / 100) as u32 + 1,
            };
            w.write_control_point(&c, lt).unwrap();
            expected.push(Record::ControlPoint {
                sample: c,
                log_time: lt,
            });
        }
    }
    w.finish().unwrap();
    expected
}

fn read_all(path: &Path) -> (Vec<Record>, Vec<String>) {
    let mut r = RecordingReader::open(path).unwrap();
    let records: Vec<Record> = r.by_ref().map(|x| x.unwrap()).collect();
    (records, r.warnings())
}

#[test]
fn round_trip_every_channel_and_setup() {
    for compression in [Compression::Lz4, Compression::Zstd, Compression::None] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let options = WriterOptions {
            compression,
            ..WriterOptions::default()
        };
        let expected = write_run(&path, 300, options);
        let r = RecordingReader::open(&path).unwrap();
        assert_eq!(r.setup_toml(), Some(SETUP));
        let setup = r.setup().unwrap();
        assert_eq!(setup.setup.platforms.steps_per_revolution, 3200);
        let summary = r.summary().expect("finished file has a summary").clone();
        assert_eq!(summary.message_count, expected.len() as u64);
        let (records, warnings) = read_all(&path);
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(records, expected, "{compression:?}");
    }
}

#[test]
fn flush_interval_closes_chunks_by_log_time_and_file_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let options = WriterOptions {
        flush_interval: Duration::from_millis(500),
        flush_on_wall_clock: false,
        ..WriterOptions::default()
    };
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_run(&a, 300, options.clone());
    write_run(&b, 300, options);
    let r = RecordingReader::open(&a).unwrap();
    // 3 s of log time flushed every 0.5 s: at least 6 chunks.
    assert!(r.summary().unwrap().chunk_count >= 6, "{:?}", r.summary());
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
}

#[test]
fn reads_unfinished_file_without_summary_and_cut_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let options = WriterOptions {
        flush_interval: Duration::from_millis(200),
        flush_on_wall_clock: false,
        ..WriterOptions::default()
    };
    let expected = write_run(&path, 500, options);
    let full = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&full).unwrap().unwrap();

    // Simulate a power cut: everything after some byte is gone (no footer, no summary, the
    // last chunk cut in the middle).
    for keep in [full.len() * 3 / 5, full.len() / 3, full.len() - 50] {
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &full[..keep]).unwrap();
        let mut r = RecordingReader::open(&cut).unwrap();
        assert!(r.summary().is_none());
        assert_eq!(r.setup_toml(), Some(SETUP));
        let got: Vec<Record> = r.by_ref().map(|x| x.unwrap()).collect();
        assert!(!got.is_empty());
        assert!(got.len() < expected.len() || keep == full.len() - 50);
        assert_eq!(&got[..], &expected[..got.len()], "a prefix, in order");
        let warnings = r.warnings();
        assert_eq!(warnings.len(), 1, "{warnings:?}");
        assert!(warnings[0].contains("cut off"), "{warnings:?}");
        assert!(warnings[0].contains("bytes"), "{warnings:?}");
        // Every chunk that was complete before the cut is read in full.
        let complete_until = summary
            .chunk_indexes
            .iter()
            .filter(|c| c.chunk_start_offset + c.chunk_length <= keep as u64)
            .map(|c| c.message_end_time)
            .max()
            .unwrap();
        let must = expected
            .iter()
            .filter(|r| r.log_time().0 < complete_until)
            .count();
        assert!(got.len() >= must, "{} < {must} at keep={keep}", got.len());
    }
}

#[test]
fn clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    // Not MCAP.
    let p = dir.path().join("notes.mcap");
    std::fs::write(&p, "hello, this is text\n").unwrap();
    let e = RecordingReader::open(&p).err().unwrap();
    assert!(matches!(e, RecordError::NotMcap { .. }), "{e}");
    assert!(e.to_string().contains("not an MCAP recording"), "{e}");
    let empty = dir.path().join("empty.mcap");
    std::fs::write(&empty, "").unwrap();
    let e = RecordingReader::open(&empty).err().unwrap();
    assert!(e.to_string().contains("empty"), "{e}");
    let e = RecordingReader::open(&dir.path().join("absent.mcap"))
        .err()
        .unwrap();
    assert!(matches!(e, RecordError::Io { .. }), "{e}");

    // Wrong schema on a standard topic.
    let p = dir.path().join("wrong.mcap");
    let mut w = RecordingWriter::create(&p, SETUP, WriterOptions::default()).unwrap();
    let e = w
        .write_message(
            TOPIC_ENCODER,
            IMU_SCHEMA_NAME,
            IMU_SCHEMA,
            &[0, 1, 0, 0],
            TimestampNs(T0),
        )
        .unwrap_err();
    assert!(matches!(e, RecordError::InvalidRequest(_)), "{e}");
    w.finish().unwrap();
    let mut raw = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let sid = raw
        .add_schema("std_msgs/msg/String", SCHEMA_ENCODING, b"string data\n")
        .unwrap();
    raw.add_channel(sid, TOPIC_IMU1, MESSAGE_ENCODING, &Default::default())
        .unwrap();
    raw.finish().unwrap();
    std::fs::write(&p, raw.into_inner().into_inner()).unwrap();
    let e = RecordingReader::open(&p).err().unwrap();
    assert!(matches!(e, RecordError::WrongSchema { .. }), "{e}");
    assert!(e.to_string().contains("/imu1/data_raw"), "{e}");
    assert!(e.to_string().contains("std_msgs/msg/String"), "{e}");

    // Missing required channel (lenient reading still works).
    let p = dir.path().join("only_encoder.mcap");
    let mut raw = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let sid = raw
        .add_schema(
            ENCODER_SCHEMA_NAME,
            SCHEMA_ENCODING,
            ENCODER_SCHEMA.as_bytes(),
        )
        .unwrap();
    raw.add_channel(sid, TOPIC_ENCODER, MESSAGE_ENCODING, &Default::default())
        .unwrap();
    raw.finish().unwrap();
    std::fs::write(&p, raw.into_inner().into_inner()).unwrap();
    let e = RecordingReader::open(&p).err().unwrap();
    assert!(matches!(e, RecordError::MissingChannel { .. }), "{e}");
    assert!(e.to_string().contains("/imu1/data_raw"), "{e}");
    assert!(e.to_string().contains("/encoder"), "{e}");
    let r = RecordingReader::open_with(&p, ReadOptions::lenient()).unwrap();
    assert!(matches!(r.setup(), Err(RecordError::MissingSetup)));

    // Bad setup: the file reads, the setup names the missing key.
    let p = dir.path().join("bad_setup.mcap");
    let bad = SETUP.replace("steps_per_revolution = 3200", "");
    let w = RecordingWriter::create(&p, &bad, WriterOptions::default()).unwrap();
    w.finish().unwrap();
    let r = RecordingReader::open(&p).unwrap();
    let e = r.setup().unwrap_err();
    assert!(e.is_setup_error());
    assert!(e.to_string().contains("steps_per_revolution"), "{e}");
}

#[test]
fn missing_channel_without_summary_is_reported_at_the_end() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cut.mcap");
    let mut raw = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let sid = raw
        .add_schema(
            ENCODER_SCHEMA_NAME,
            SCHEMA_ENCODING,
            ENCODER_SCHEMA.as_bytes(),
        )
        .unwrap();
    let ch = raw
        .add_channel(sid, TOPIC_ENCODER, MESSAGE_ENCODING, &Default::default())
        .unwrap();
    let mut buf = Vec::new();
    crate::msg::encode_encoder(
        &mut buf,
        &EncoderSample {
            t: TimestampNs(T0),
            count: 5,
        },
    );
    raw.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: T0,
            publish_time: T0,
        },
        &buf,
    )
    .unwrap();
    raw.flush().unwrap();
    let bytes = raw.into_inner().into_inner();
    std::fs::write(&p, &bytes).unwrap();
    let mut r = RecordingReader::open(&p).unwrap();
    assert!(matches!(r.next(), Some(Ok(Record::Encoder { .. }))));
    let last = r.next().unwrap().unwrap_err();
    assert!(matches!(last, RecordError::MissingChannel { .. }), "{last}");
    assert!(r.next().is_none());
}

#[test]
fn extra_channels_and_raw_access() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pose.mcap");
    let mut w = RecordingWriter::create(&p, SETUP, WriterOptions::default()).unwrap();
    let mut buf = Vec::new();
    let pose = crate::msg::Pose::planar(1.0, 2.0, 0.3);
    crate::msg::encode_pose_stamped(&mut buf, TimestampNs(T0), NAV_FRAME_ID, &pose);
    for k in 0..3 {
        w.write_message(
            TOPIC_NAV_POSE,
            POSE_STAMPED_SCHEMA_NAME,
            POSE_STAMPED_SCHEMA,
            &buf,
            TimestampNs(T0 + k),
        )
        .unwrap();
    }
    let e = w
        .write_message(TOPIC_NAV_POSE, "x/msg/Y", "", &buf, TimestampNs(T0))
        .unwrap_err();
    assert!(e.to_string().contains("already carries"), "{e}");
    w.write_imu(ImuId::Imu2, &imu(1, ImuId::Imu2), TimestampNs(T0 + 9))
        .unwrap();
    w.finish().unwrap();
    let mut r = RecordingReader::open(&p).unwrap();
    let mut n = 0;
    while let Some(m) = r.next_raw() {
        let m = m.unwrap();
        if m.channel.topic == TOPIC_NAV_POSE {
            assert_eq!(m.channel.kind, ChannelKind::NavPose);
            let (_, frame, back) = crate::msg::decode_pose_stamped(m.data).unwrap();
            assert_eq!((frame, back), (NAV_FRAME_ID, pose));
            assert_eq!(m.sequence, n);
            n += 1;
        } else {
            assert!(matches!(m.decode().unwrap(), Record::Imu { .. }));
        }
    }
    assert_eq!(n, 3);
}

#[test]
fn split_by_duration_makes_complete_parts() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("run.mcap");
    let options = WriterOptions {
        split: Some(SplitOptions {
            max_duration: Some(Duration::from_secs(1)),
            max_bytes: None,
        }),
        ..WriterOptions::default()
    };
    let expected = write_run(&p, 350, options);
    let mut got = Vec::new();
    for i in 0..4 {
        let part = dir.path().join(format!("run_{i:03}.mcap"));
        let (records, warnings) = read_all(&part);
        assert!(warnings.is_empty());
        assert!(!records.is_empty());
        assert_eq!(
            RecordingReader::open(&part).unwrap().setup_toml(),
            Some(SETUP)
        );
        got.extend(records);
    }
    assert!(!dir.path().join("run_004.mcap").exists());
    assert_eq!(got, expected);
}

#[test]
fn power_cut_while_a_chunk_is_open_loses_at_most_the_flush_interval() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let options = WriterOptions {
        flush_interval: Duration::from_secs(1),
        flush_on_wall_clock: false,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, SETUP, options).unwrap();
    // 5.5 s at 1 kHz, two IMUs: the last flush was at 5 s, a chunk is open after it.
    let n = 5_500u64;
    for i in 0..n {
        let t = TimestampNs(T0 + i * 1_000_000);
        let s = ImuSample {
            t,
            gyro_body_rad_s: [0.0, 0.0, i as f64].into(),
            accel_body_m_s2: [0.0, 0.0, 9.81].into(),
        };
        w.write_imu(ImuId::Imu1, &s, t).unwrap();
        w.write_imu(ImuId::Imu2, &s, t).unwrap();
    }
    w.write_platforms(
        &PlatformSample {
            t: TimestampNs(T0),
            commanded_rate_rad_s: [1.0, -1.0],
            steps: [0, 0],
        },
        TimestampNs(T0 + n * 1_000_000),
    )
    .unwrap();
    // What is on disk now is what a power cut leaves (the open chunk has a placeholder
    // header and part of its data, or nothing).
    let on_disk = std::fs::read(&path).unwrap();
    w.finish().unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &on_disk).unwrap();
    let mut r = RecordingReader::open(&cut).unwrap();
    let got: Vec<Record> = r.by_ref().map(|x| x.unwrap()).collect();
    let last_t = got.iter().map(|r| r.log_time().0).max().unwrap();
    let lost_s = (T0 + (n - 1) * 1_000_000 - last_t) as f64 * 1e-9;
    assert!(lost_s <= 1.0, "lost {lost_s} s");
    assert!(got.len() >= 2 * 4_500, "{}", got.len());
    let warnings = r.warnings();
    eprintln!("{}", warnings[0]);
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(warnings[0].contains("cut off"), "{warnings:?}");
}

/// Every chunk of `bytes` has a message index the mcap crate's indexed reader accepts, and
/// the messages it indexes add up to the file's.
fn assert_every_chunk_indexed(bytes: &[u8]) -> usize {
    let summary = mcap::Summary::read(bytes).unwrap().expect("a summary");
    let mut n = 0;
    for (i, index) in summary.chunk_indexes.iter().enumerate() {
        let per_channel = summary
            .read_message_indexes(bytes, index)
            .unwrap_or_else(|e| panic!("chunk {i} of {}: {e}", summary.chunk_indexes.len()));
        let in_chunk: usize = per_channel.values().map(Vec::len).sum();
        assert!(in_chunk > 0, "chunk {i} has no message");
        n += in_chunk;
    }
    assert_eq!(n as u64, summary.stats.as_ref().unwrap().message_count);
    summary.chunk_indexes.len()
}

#[test]
fn metadata_and_flushes_before_the_first_message_make_no_chunk_without_messages() {
    // The daemon's pattern: a `rims.run` record and flushes before the first sample, an extra
    // channel later, metadata again at the end.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("daemon.mcap");
    let mut w = RecordingWriter::create(&path, SETUP, WriterOptions::default()).unwrap();
    let run = |complete: &str| {
        std::collections::BTreeMap::from([("complete".to_string(), complete.to_string())])
    };
    w.write_metadata(crate::run::RUN_METADATA_NAME, run("false"))
        .unwrap();
    w.sync().unwrap();
    w.sync().unwrap();
    // Flushed before any message: the setup and the run record are on disk, no chunk yet.
    let early = std::fs::read(&path).unwrap();
    assert!(early.windows(10).any(|x| x == b"rims.setup"));
    assert!(early.windows(8).any(|x| x == b"rims.run"));
    let mut pos = 8;
    while pos + 9 <= early.len() {
        assert_ne!(
            early[pos],
            mcap::records::op::CHUNK,
            "a chunk before any message"
        );
        pos += 9 + u64::from_le_bytes(early[pos + 1..pos + 9].try_into().unwrap()) as usize;
    }
    assert_eq!(pos, early.len());
    let mut buf = Vec::new();
    let pose = crate::msg::Pose::planar(1.0, 2.0, 0.3);
    crate::msg::encode_pose_stamped(&mut buf, TimestampNs(T0), NAV_FRAME_ID, &pose);
    for i in 0..400u64 {
        let t = TimestampNs(T0 + i * 10_000_000);
        w.write_imu(ImuId::Imu1, &imu(i, ImuId::Imu1), t).unwrap();
        if i % 100 == 99 {
            w.sync().unwrap();
            w.sync().unwrap(); // a second flush with nothing new
            w.write_metadata("note", run("x")).unwrap();
        }
        if i == 250 {
            let topic = TOPIC_NAV_POSE;
            w.write_message(
                topic,
                POSE_STAMPED_SCHEMA_NAME,
                POSE_STAMPED_SCHEMA,
                &buf,
                t,
            )
            .unwrap();
        }
    }
    w.write_metadata(crate::run::RUN_METADATA_NAME, run("true"))
        .unwrap();
    w.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(assert_every_chunk_indexed(&bytes) >= 4);
    // The run record precedes the first message: a reader sees it as soon as it is open.
    let r = RecordingReader::open(&path).unwrap();
    assert!(
        r.metadata_records()
            .iter()
            .any(|m| m.name == crate::run::RUN_METADATA_NAME),
        "{:?}",
        r.metadata_records()
    );
    let (records, warnings) = read_all(&path);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(records.len(), 401);

    // A recording without any message still lists every channel.
    let empty = dir.path().join("empty.mcap");
    let mut w = RecordingWriter::create(&empty, SETUP, WriterOptions::default()).unwrap();
    w.write_metadata(crate::run::RUN_METADATA_NAME, run("true"))
        .unwrap();
    w.finish().unwrap();
    let r = RecordingReader::open(&empty).unwrap();
    assert_eq!(r.channels().len(), 5);
    assert_eq!(r.summary().unwrap().message_count, 0);
}

#[test]
fn chunked_reader_forwards_and_backwards_equals_the_forward_reader() {
    for (compression, chunk_size_bytes) in [
        (Compression::Zstd, 4096),
        (Compression::Lz4, 16 * 1024),
        (Compression::None, 2048),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("run.mcap");
        let options = WriterOptions {
            compression,
            chunk_size_bytes,
            flush_on_wall_clock: false,
            ..WriterOptions::default()
        };
        let expected = write_run(&path, 600, options);
        let mut r = ChunkedReader::open(&path).unwrap();
        assert_eq!(r.setup_toml(), Some(SETUP));
        assert_eq!(r.channels().len(), 5);
        let n = r.chunks().len();
        assert!(n >= 8, "{compression:?}: {n} chunks");
        assert!(
            r.chunks()
                .windows(2)
                .all(|c| c[0].offset < c[1].offset
                    && c[0].message_end_time <= c[1].message_start_time)
        );
        let forward: Vec<Record> = r
            .chunks_forward()
            .flat_map(|c| c.unwrap().records)
            .collect();
        assert_eq!(forward, expected, "{compression:?}");
        let mut backward: Vec<Record> = r
            .chunks_backward()
            .flat_map(|c| c.unwrap().records)
            .collect();
        backward.reverse();
        assert_eq!(backward, expected, "{compression:?}");
        // one chunk at a time into a reused buffer
        let mut buf = Vec::new();
        r.read_chunk(n - 1, &mut buf).unwrap();
        assert_eq!(&buf[..], &expected[expected.len() - buf.len()..]);
        let e = r.read_chunk(n, &mut buf).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        assert!(r.warnings().is_empty() && r.decode_errors() == 0);
    }
}

#[test]
fn chunked_reader_skips_a_damaged_chunk_like_the_forward_reader() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let options = WriterOptions {
        chunk_size_bytes: 4096,
        flush_on_wall_clock: false,
        ..WriterOptions::default()
    };
    write_run(&path, 400, options);
    let mut bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let victim = &summary.chunk_indexes[summary.chunk_indexes.len() / 2];
    // a byte in the middle of the compressed data: the CRC of the content no longer matches
    let at =
        (victim.chunk_start_offset + victim.chunk_length - victim.compressed_size / 2) as usize;
    bytes[at] ^= 0x5a;
    std::fs::write(&path, &bytes).unwrap();
    let (forward, forward_warnings) = {
        let mut r = RecordingReader::open(&path).unwrap();
        let got: Vec<Record> = r.by_ref().map(|x| x.unwrap()).collect();
        (got, r.warnings())
    };
    assert_eq!(forward_warnings.len(), 1, "{forward_warnings:?}");
    let mut r = ChunkedReader::open(&path).unwrap();
    let mut backward: Vec<Record> = r
        .chunks_backward()
        .flat_map(|c| c.unwrap().records)
        .collect();
    backward.reverse();
    assert_eq!(backward, forward);
    assert_eq!(r.skipped_chunks().len(), 1);
    assert_eq!(r.warnings(), &forward_warnings[..]);
}
