//! Decoding speed of the recording format (issue 3 target: ≥ 5 M IMU messages/s on one
//! core), at two levels:
//! - `cdr/decode_imu`: one `sensor_msgs/msg/Imu` CDR body → `ImuSample` (and the encoder);
//! - `reader/*`: a whole recording streamed from disk through `RecordingReader` (MCAP
//!   parsing, chunk decompression, CDR decoding), per compression.
//!
//! Run: `cargo bench --bench decode -- --measurement-time 3`

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use rims_core::sample::{ImuId, ImuSample};
use rims_core::time::TimestampNs;
use rims_record::{
    msg, Compression, ReadOptions, Record, RecordingReader, RecordingWriter, WriterOptions,
};
use std::hint::black_box;
use std::time::Duration;

const T0: u64 = 1_765_000_000_000_000_000;

fn sample(i: u64) -> ImuSample {
    let x = i as f64 * 1e-3;
    ImuSample {
        t: TimestampNs(T0 + i * 1_000_000),
        gyro_body_rad_s: [x.sin() * 1e-2, x.cos() * 1e-2, 5.5 + 1e-4 * x].into(),
        accel_body_m_s2: [0.1 * x.cos(), -0.05 * x.sin(), 9.80665 + 1e-3 * x].into(),
    }
}

fn cdr(c: &mut Criterion) {
    let n = 1024u64;
    let bodies: Vec<Vec<u8>> = (0..n)
        .map(|i| {
            let mut b = Vec::new();
            msg::encode_imu(&mut b, ImuId::Imu1, &sample(i));
            b
        })
        .collect();
    let samples: Vec<ImuSample> = (0..n).map(sample).collect();
    let mut g = c.benchmark_group("cdr");
    g.throughput(Throughput::Elements(n));
    g.bench_function("decode_imu", |b| {
        b.iter(|| {
            let mut acc = 0.0;
            for body in &bodies {
                let (s, _) = msg::decode_imu(black_box(body)).unwrap();
                acc += s.gyro_body_rad_s.z;
            }
            acc
        })
    });
    g.bench_function("encode_imu", |b| {
        let mut buf = Vec::with_capacity(512);
        b.iter(|| {
            let mut len = 0;
            for s in &samples {
                msg::encode_imu(&mut buf, ImuId::Imu2, black_box(s));
                len += buf.len();
            }
            len
        })
    });
    g.finish();
}

fn reader(c: &mut Criterion) {
    // Two IMUs at 1 kHz for 100 s: 200 000 messages.
    let n = 100_000u64;
    let dir = tempfile::tempdir().unwrap();
    let mut g = c.benchmark_group("reader");
    g.throughput(Throughput::Elements(2 * n));
    g.sample_size(10);
    for (name, compression) in [
        ("lz4", Compression::Lz4),
        ("zstd", Compression::Zstd),
        ("none", Compression::None),
    ] {
        let path = dir.path().join(format!("{name}.mcap"));
        let options = WriterOptions {
            compression,
            flush_on_wall_clock: false,
            ..WriterOptions::default()
        };
        let mut w = RecordingWriter::create(&path, "", options).unwrap();
        for i in 0..n {
            let s = sample(i);
            w.write_imu(ImuId::Imu1, &s, s.t).unwrap();
            w.write_imu(ImuId::Imu2, &s, s.t).unwrap();
        }
        w.finish().unwrap();
        g.bench_with_input(BenchmarkId::new("imu_file", name), &path, |b, path| {
            b.iter(|| {
                let r = RecordingReader::open_with(path, ReadOptions::lenient()).unwrap();
                let mut count = 0u64;
                for rec in r {
                    if let Record::Imu { sample, .. } = rec.unwrap() {
                        count += (sample.accel_body_m_s2.z > 0.0) as u64;
                    }
                }
                assert_eq!(count, 2 * n);
                count
            })
        });
    }
    g.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = cdr, reader
}
criterion_main!(benches);
