//! The hot paths do not allocate: CDR encode/decode of IMU messages into reused buffers, and
//! the reader's per-message path (only per-chunk buffer growth is allowed). Proved with
//! `allocation_counter` (a counting allocator, per thread).

use allocation_counter::measure;
use rims_core::sample::{ImuId, ImuSample};
use rims_core::time::TimestampNs;
use rims_record::{msg, ReadOptions, Record, RecordingReader, RecordingWriter, WriterOptions};

fn sample(i: u64) -> ImuSample {
    let x = i as f64;
    ImuSample {
        t: TimestampNs(1_765_000_000_000_000_000 + i * 1_000_000),
        gyro_body_rad_s: [x * 1e-6, -x * 1e-6, 5.5].into(),
        accel_body_m_s2: [0.0, 0.1, 9.81].into(),
    }
}

#[test]
fn cdr_imu_encode_decode_allocate_nothing() {
    let mut buf = Vec::with_capacity(512);
    let mut acc = 0.0;
    let info = measure(|| {
        for i in 0..10_000 {
            msg::encode_imu(&mut buf, ImuId::Imu1, &sample(i));
            let (s, frame) = msg::decode_imu(&buf).unwrap();
            acc += s.gyro_body_rad_s.x + frame.len() as f64;
        }
    });
    assert_eq!(info.count_total, 0);
    assert!(acc > 0.0);
}

#[test]
fn writer_and_reader_per_message_paths_do_not_allocate() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let n = 40_000u64;
    let options = WriterOptions {
        flush_on_wall_clock: false,
        ..WriterOptions::default()
    };
    let mut w = RecordingWriter::create(&path, "", options).unwrap();
    let writer_allocs = measure(|| {
        for i in 0..n {
            let s = sample(i);
            w.write_imu(ImuId::Imu1, &s, s.t).unwrap();
            w.write_imu(ImuId::Imu2, &s, s.t).unwrap();
        }
    })
    .count_total;
    w.finish().unwrap();
    let chunks = RecordingReader::open_with(&path, ReadOptions::lenient())
        .unwrap()
        .summary()
        .unwrap()
        .chunk_count as u64;
    let mut r = RecordingReader::open_with(&path, ReadOptions::lenient()).unwrap();
    let mut count = 0u64;
    let used = measure(|| {
        for rec in r.by_ref() {
            if let Record::Imu { sample, .. } = rec.unwrap() {
                count += (sample.accel_body_m_s2.z > 0.0) as u64;
            }
        }
    })
    .count_total;
    eprintln!("writer: {writer_allocs} allocations, reader: {used}, {chunks} chunks");
    assert_eq!(count, 2 * n);
    // The writer's only growth is the mcap crate's per-chunk message index (amortised).
    assert!(
        writer_allocs <= 100 * chunks + 64,
        "writer: {writer_allocs} allocations for {} messages in {chunks} chunks",
        2 * n
    );
    // A few buffer (re)allocations per chunk at most, never per message.
    assert!(
        used <= 8 * chunks + 16,
        "{used} allocations for {} messages in {chunks} chunks",
        2 * n
    );
}
