//! Golden byte logs (`tests/data/protocol/*.bin`) decoded by the framers must give exactly the
//! expected output (`*.expected.txt`). Both were written by `scripts/gen_protocol_golden.py`,
//! an independent Python implementation of `docs/protocol.md`; rerun it to regenerate.

use rims_core::protocol::framing::{FrameError, Message, RimsFramer, SeqEvent, SeqTracker};
use rims_core::protocol::mcu::Action;
use rims_core::protocol::witmotion::{WitmotionDecoder, WitmotionFramer};
use std::fmt::Write as _;

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/protocol/");

fn read(name: &str) -> Vec<u8> {
    std::fs::read(format!("{DIR}{name}")).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn compare(name: &str, actual: &str) {
    let expected = String::from_utf8(read(name)).unwrap();
    if actual != expected {
        for (i, (a, e)) in actual.lines().zip(expected.lines()).enumerate() {
            assert_eq!(a, e, "{name}: first difference at line {}", i + 1);
        }
        assert_eq!(
            actual.lines().count(),
            expected.lines().count(),
            "{name}: line count"
        );
        panic!("{name}: differs (line endings?)");
    }
}

fn floats<T: Copy + Into<f64>>(v: &[T]) -> String {
    v.iter()
        .map(|x| format!("{:.9}", (*x).into()))
        .collect::<Vec<_>>()
        .join(",")
}

#[test]
fn witmotion_golden() {
    let bytes = read("witmotion_stream.bin");
    // Frames come from a framer, samples from a decoder fed the same bytes; interleave them in
    // stream order by feeding both byte by byte.
    let mut framer = WitmotionFramer::new();
    let mut dec = WitmotionDecoder::default();
    let mut out = String::new();
    for &b in &bytes {
        if let Some(f) = framer.push(b) {
            let hex: Vec<String> = f.bytes.iter().map(|x| format!("{x:02x}")).collect();
            writeln!(out, "frame {}", hex.join(" ")).unwrap();
        }
        if let Some(s) = dec.push(b) {
            let t = s.device_time.map_or("none".to_string(), |t| {
                format!(
                    "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}",
                    t.year, t.month, t.day, t.hour, t.minute, t.second, t.millisecond
                )
            });
            writeln!(
                out,
                "sample accel_m_s2={} gyro_rad_s={} temperature_c={:.2} device_time={t}",
                floats(&s.accel_body_m_s2),
                floats(&s.gyro_body_rad_s),
                s.temperature_c
            )
            .unwrap();
        }
    }
    let st = dec.stats();
    assert_eq!(st.framer, framer.stats());
    let f = st.framer;
    writeln!(
        out,
        "stats frames={} checksum_errors={} unknown_types={} skipped_bytes={} resyncs={} samples={} unpaired_accel={} unpaired_rate={}",
        f.frames, f.checksum_errors, f.unknown_types, f.skipped_bytes, f.resyncs, st.samples, st.unpaired_accel, st.unpaired_rate
    )
    .unwrap();
    compare("witmotion_stream.expected.txt", &out);
}

fn error_name(e: &FrameError) -> &'static str {
    match e {
        FrameError::Cobs(_) => "cobs",
        FrameError::Oversize { .. } => "oversize",
        FrameError::TooShort { .. } => "too_short",
        FrameError::Crc { .. } => "crc",
        FrameError::Version { .. } => "version",
        FrameError::UnknownKind { .. } => "unknown_kind",
        FrameError::Length { .. } => "length",
        FrameError::NonFinite { .. } => "non_finite",
    }
}

fn describe(m: &Message) -> String {
    match m {
        Message::Imu(f) => format!(
            "imu seq={} t_us={} accel={} gyro={}",
            f.seq,
            f.t_device_us,
            floats(&f.accel_body_m_s2),
            floats(&f.gyro_body_rad_s)
        ),
        Message::Telemetry(t) => format!(
            "telemetry seq={} t_us={} encoder={} steps={},{} milli_steps_per_s={},{} status=0x{:04x} markers={} last_command_seq={}",
            t.seq, t.t_device_us, t.encoder_count, t.steps[0], t.steps[1], t.milli_steps_per_s[0],
            t.milli_steps_per_s[1], t.status.0, t.marker_count, t.last_command_seq
        ),
        Message::Command(c) => match c.action {
            Action::SetRates { milli_steps_per_s: r } => {
                format!("command seq={} set_rates {},{}", c.seq, r[0], r[1])
            }
            Action::Enable => format!("command seq={} enable", c.seq),
            Action::Disable => format!("command seq={} disable", c.seq),
            Action::Home => format!("command seq={} home", c.seq),
            Action::Heartbeat => format!("command seq={} heartbeat", c.seq),
        },
    }
}

fn rims_golden(stem: &str) {
    let bytes = read(&format!("{stem}.bin"));
    let mut rx = RimsFramer::new();
    let mut seq = SeqTracker::new();
    let mut out = String::new();
    for &b in &bytes {
        match rx.push(b) {
            None => {}
            Some(Err(e)) => writeln!(out, "error {}", error_name(&e)).unwrap(),
            Some(Ok(m)) => {
                writeln!(out, "{}", describe(&m)).unwrap();
                match seq.observe(m.seq()) {
                    SeqEvent::Gap { missing } => {
                        writeln!(out, "seq gap missing={missing}").unwrap()
                    }
                    SeqEvent::Duplicate => writeln!(out, "seq duplicate").unwrap(),
                    SeqEvent::Restart => writeln!(out, "seq restart").unwrap(),
                    SeqEvent::First | SeqEvent::InOrder => {}
                }
                // Our encoder reproduces the generator's bytes exactly.
                let wire = m.encode();
                let w = wire.as_bytes();
                assert!(
                    bytes.windows(w.len()).any(|x| x == w),
                    "{stem}: re-encoded {m:?} not found in the stream"
                );
            }
        }
    }
    let st = rx.stats();
    writeln!(
        out,
        "stats messages={} crc_errors={} cobs_errors={} oversize={} invalid={}",
        st.messages, st.crc_errors, st.cobs_errors, st.oversize, st.invalid
    )
    .unwrap();
    assert_eq!(st.bytes, bytes.len() as u64);
    compare(&format!("{stem}.expected.txt"), &out);
}

#[test]
fn rims_imu_golden() {
    rims_golden("rims_imu_stream");
}

#[test]
fn mcu_telemetry_golden() {
    rims_golden("mcu_telemetry_stream");
}

#[test]
fn mcu_commands_golden() {
    rims_golden("mcu_commands_stream");
}
