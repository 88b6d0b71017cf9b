//! Property tests over random and corrupted streams (the bounded CI counterpart of the
//! cargo-fuzz targets in `fuzz/`): no input panics, every valid frame is kept. 256 cases per
//! property; `PROPTEST_CASES=5000` runs more. Failing cases are saved to, and replayed first
//! from, `crates/rims-core/tests/proptest-regressions/protocol_proptest.txt`.

use proptest::prelude::*;
use rims_core::clock::{ClockMapper, ReceiveTimeSmoother};
use rims_core::protocol::cobs;
use rims_core::protocol::framing::{Message, RimsFramer};
use rims_core::protocol::mcu::{Action, Command, Status, Telemetry};
use rims_core::protocol::rims_imu::ImuFrame;
use rims_core::protocol::witmotion::{self, RawFrame, WitmotionDecoder, WitmotionFramer};
use rims_core::time::TimestampNs;

fn finite_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        -1e6f32..1e6f32,
        Just(0.0f32),
        Just(-0.0f32),
        Just(f32::MAX),
        Just(f32::MIN_POSITIVE)
    ]
}

fn action() -> impl Strategy<Value = Action> {
    prop_oneof![
        any::<[i32; 2]>().prop_map(|r| Action::SetRates {
            milli_steps_per_s: r
        }),
        Just(Action::Enable),
        Just(Action::Disable),
        Just(Action::Home),
        Just(Action::Heartbeat),
    ]
}

fn message() -> impl Strategy<Value = Message> {
    prop_oneof![
        (
            any::<u32>(),
            any::<u32>(),
            prop::array::uniform3(finite_f32()),
            prop::array::uniform3(finite_f32())
        )
            .prop_map(|(seq, t, a, g)| Message::Imu(ImuFrame {
                seq,
                t_device_us: t,
                accel_body_m_s2: a,
                gyro_body_rad_s: g
            })),
        (
            any::<(u32, u32, i32, [i32; 2], [i32; 2])>(),
            any::<(u16, u16, u32)>()
        )
            .prop_map(|((seq, t, e, s, r), (st, mk, lc))| {
                Message::Telemetry(Telemetry {
                    seq,
                    t_device_us: t,
                    encoder_count: e,
                    steps: s,
                    milli_steps_per_s: r,
                    status: Status(st),
                    marker_count: mk,
                    last_command_seq: lc,
                })
            }),
        (any::<u32>(), action())
            .prop_map(|(seq, action)| Message::Command(Command { seq, action })),
    ]
}

fn wit_frame(no_55_in_data: bool) -> impl Strategy<Value = RawFrame> {
    let byte = if no_55_in_data {
        any::<u8>().prop_filter("no 0x55", |b| *b != 0x55).boxed()
    } else {
        any::<u8>().boxed()
    };
    (
        witmotion::kind::FIRST..=witmotion::kind::LAST,
        prop::array::uniform8(byte),
    )
        .prop_filter("no 0x55 checksum", move |(k, d)| {
            !no_55_in_data || RawFrame::new(*k, *d).bytes[10] != 0x55
        })
        .prop_map(|(k, d)| RawFrame::new(k, d))
}

fn decode_rims(bytes: &[u8]) -> (Vec<Message>, RimsFramer) {
    let mut rx = RimsFramer::new();
    let mut out = Vec::new();
    for &b in bytes {
        if let Some(Ok(m)) = rx.push(b) {
            out.push(m);
        }
    }
    (out, rx)
}

/// Overwrite `stream[i] = v` for each hit, in order. Returns which bytes differ from what was
/// sent: a later hit may write a byte's sent value back, and then nothing was corrupted there.
fn corrupt(stream: &mut [u8], hits: &[(usize, u8)]) -> Vec<bool> {
    let sent = stream.to_vec();
    for &(i, v) in hits {
        stream[i] = v;
    }
    sent.iter()
        .zip(stream.iter())
        .map(|(a, b)| a != b)
        .collect()
}

/// The exact outcome of corrupting a stream of RIMS frames (`spans[k]` = bytes of `msgs[k]`,
/// delimiter included), checked at every delimiter of the received `stream`:
/// * a frame that arrives exactly as sent, delimiter included, right after a delimiter is
///   decoded as sent. That preceding delimiter is the sent one, untouched: a segment that
///   starts where a frame was sent follows a `0x00` that was sent there. A frame after a
///   damaged delimiter merges with the one before it and is lost with it;
/// * every other delimited run is rejected, unless it is, byte for byte, the wire encoding
///   of a valid message: a corruption that forged a frame, which no receiver can tell from a
///   sent one (CRC-16 lets about one random forgery in 65 536 through);
/// * empty runs and the bytes after the last delimiter yield nothing.
fn check_rims_corruption(
    msgs: &[Message],
    spans: &[(usize, usize)],
    stream: &[u8],
    touched: &[bool],
) -> Result<(), TestCaseError> {
    let mut rx = RimsFramer::new();
    let mut start = 0;
    for (i, &b) in stream.iter().enumerate() {
        let result = rx.push(b);
        if b != 0 || start == i {
            prop_assert!(
                result.is_none(),
                "no delimiter or empty frame at {}: {:?}",
                i,
                result
            );
            start += usize::from(b == 0);
            continue;
        }
        let sent = spans
            .iter()
            .position(|&(s, e)| s == start && e == i + 1)
            .filter(|_| !touched[start..=i].contains(&true));
        match (sent, result) {
            (Some(k), result) => {
                prop_assert_eq!(result, Some(Ok(msgs[k])), "intact frame {} at {}", k, start)
            }
            (None, Some(Ok(m))) => {
                let wire = m.encode();
                prop_assert_eq!(
                    wire.as_bytes(),
                    &stream[start..=i],
                    "a damaged run at {} decoded without being a valid frame",
                    start
                )
            }
            (None, _) => {}
        }
        start = i + 1;
    }
    Ok(())
}

/// Sends the WitMotion frames `items` back to back, each with its optional `(index, value)`
/// overwrite (never `0x55`), and checks that only corrupted frames and frames a checksum-valid
/// window can reach (see the comments) are lost.
fn check_witmotion_corruption(
    items: &[(RawFrame, Option<(usize, u8)>)],
) -> Result<(), TestCaseError> {
    let mut stream = Vec::new();
    let mut intact = Vec::new();
    // intact frames no checksum-valid window can end in: see below
    let mut safe = Vec::new();
    let mut at_risk = false;
    for (f, corruption) in items {
        let mut bytes = f.bytes;
        let corrupted = match corruption {
            Some((i, v)) if bytes[*i] != *v => {
                bytes[*i] = *v;
                true
            }
            _ => false,
        };
        if !corrupted {
            intact.push(*f);
            if !at_risk {
                safe.push(*f);
            }
        }
        // Off frame starts, the only 0x55 bytes are type bytes 0x55 (data, checksums and
        // corruptions have none). The framer resyncs at one when the frame's own header
        // did not start a frame (corrupted, or eaten by a window from the frame before).
        at_risk = (corrupted || at_risk) && bytes[1] == 0x55;
        stream.extend_from_slice(&bytes);
    }
    let mut framer = WitmotionFramer::new();
    let mut got = Vec::new();
    framer.feed(&stream, |f| got.push(f));
    let corrupted = items.len() - intact.len();
    // With an 8-bit checksum, resyncing at such a type byte can meet a checksum-valid
    // window that runs into the next frame's header (1 in 256, a valid frame to any
    // receiver): the framer then reports that window and loses the next frame, whose own
    // type byte may start the next window. So every safe intact frame is recovered, in
    // order, and each spurious window costs one sent frame.
    let mut rest = got.iter();
    for f in &safe {
        prop_assert!(rest.any(|g| g == f), "intact frame lost: {:?}", f);
    }
    prop_assert!(got.len() <= intact.len() + corrupted);
    Ok(())
}

proptest! {
    #[test]
    fn witmotion_random_bytes_never_panic_and_conserve_bytes(
        bytes in prop::collection::vec(prop_oneof![Just(0x55u8), 0x50u8..=0x5F, any::<u8>()], 0..3000)
    ) {
        let mut f = WitmotionFramer::new();
        let mut frames = 0u64;
        for &b in &bytes {
            if let Some(fr) = f.push(b) {
                prop_assert_eq!(fr.bytes[0], 0x55);
                prop_assert_eq!(witmotion::checksum(&fr.bytes), fr.bytes[10]);
                frames += 1;
            }
        }
        let st = f.stats();
        prop_assert_eq!(st.frames, frames);
        prop_assert_eq!(st.bytes, bytes.len() as u64);
        // Every byte is in a frame, skipped, or still pending.
        prop_assert_eq!(st.frames * 11 + st.skipped_bytes + f.pending() as u64, st.bytes);
        let mut d = WitmotionDecoder::default();
        let mut samples = 0u64;
        d.feed(&bytes, |s| {
            assert!(s.accel_body_m_s2.iter().chain(s.gyro_body_rad_s.iter()).all(|v| v.is_finite()));
            samples += 1;
        });
        prop_assert!(samples * 2 <= frames);
    }

    #[test]
    fn witmotion_keeps_every_frame_between_garbage(
        items in prop::collection::vec(
            (wit_frame(false), prop::collection::vec(any::<u8>().prop_filter("no 0x55", |b| *b != 0x55), 0..20)),
            1..60)
    ) {
        let mut stream = Vec::new();
        for (f, garbage) in &items {
            stream.extend_from_slice(garbage);
            stream.extend_from_slice(&f.bytes);
        }
        let mut framer = WitmotionFramer::new();
        let mut got = Vec::new();
        framer.feed(&stream, |f| got.push(f));
        let sent: Vec<RawFrame> = items.iter().map(|(f, _)| *f).collect();
        prop_assert_eq!(got, sent);
        let garbage: usize = items.iter().map(|(_, g)| g.len()).sum();
        prop_assert_eq!(framer.stats().skipped_bytes, garbage as u64);
    }

    #[test]
    fn witmotion_corrupted_frames_cost_only_themselves(
        items in prop::collection::vec(
            (wit_frame(true), prop::option::weighted(0.3, (0usize..11, any::<u8>().prop_filter("no 0x55", |b| *b != 0x55)))),
            1..60)
    ) {
        check_witmotion_corruption(&items)?;
    }

    #[test]
    fn rims_random_bytes_never_panic(bytes in prop::collection::vec(prop_oneof![Just(0u8), any::<u8>()], 0..3000)) {
        let (msgs, rx) = decode_rims(&bytes);
        let st = rx.stats();
        prop_assert_eq!(st.bytes, bytes.len() as u64);
        prop_assert_eq!(st.messages, msgs.len() as u64);
        let zeros = bytes.iter().filter(|b| **b == 0).count() as u64;
        prop_assert!(st.messages + st.errors() <= zeros);
        for m in msgs {
            let w = m.encode();
            prop_assert!(bytes.windows(w.as_bytes().len()).any(|x| x == w.as_bytes()));
        }
    }

    #[test]
    fn rims_round_trip_with_delimited_garbage(
        items in prop::collection::vec((message(), prop::collection::vec(any::<u8>(), 0..80)), 1..40)
    ) {
        let mut stream = Vec::new();
        for (m, garbage) in &items {
            stream.extend_from_slice(garbage);
            stream.push(0);
            stream.extend_from_slice(m.encode().as_bytes());
        }
        let (got, _) = decode_rims(&stream);
        let sent: Vec<Message> = items.iter().map(|(m, _)| *m).collect();
        prop_assert_eq!(got, sent);
    }

    #[test]
    fn rims_corruption_costs_only_the_touched_frames(
        msgs in prop::collection::vec(message(), 1..40),
        hits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..8)
    ) {
        let mut stream = Vec::new();
        let mut spans = Vec::new(); // (start, end incl. delimiter)
        for m in &msgs {
            let start = stream.len();
            stream.extend_from_slice(m.encode().as_bytes());
            spans.push((start, stream.len()));
        }
        let hits: Vec<(usize, u8)> = hits.iter().map(|(i, v)| (i.index(stream.len()), *v)).collect();
        let touched = corrupt(&mut stream, &hits);
        check_rims_corruption(&msgs, &spans, &stream, &touched)?;
    }

    #[test]
    fn cobs_round_trips(data in prop::collection::vec(any::<u8>(), 0..700)) {
        let mut enc = vec![0u8; cobs::max_encoded_len(data.len())];
        let n = cobs::encode(&data, &mut enc).unwrap();
        prop_assert!(!enc[..n].contains(&0));
        let mut buf = enc[..n].to_vec();
        let m = cobs::decode_in_place(&mut buf).unwrap();
        prop_assert_eq!(&buf[..m], &data[..]);
    }

    #[test]
    fn cobs_decode_never_panics(mut data in prop::collection::vec(any::<u8>(), 0..300)) {
        if let Ok(n) = cobs::decode_in_place(&mut data) {
            prop_assert!(n <= data.len());
        }
    }

    #[test]
    fn clock_never_panics_and_never_stamps_after_receipt(
        pts in prop::collection::vec((any::<u32>(), prop_oneof![any::<u64>(), 0u64..1000, Just(u64::MAX)]), 1..500),
        rate in prop_oneof![Just(f64::NAN), Just(0.0), Just(-5.0), 1.0f64..2000.0, Just(f64::INFINITY)]
    ) {
        let mut m = ClockMapper::default();
        let mut s = ReceiveTimeSmoother::new(rate);
        for (d, h) in pts {
            let t = m.push_us32(d, TimestampNs(h));
            prop_assert!(t.0 <= h);
            let _ = m.map_us32(d.wrapping_add(1000));
            let _ = m.estimate();
            let u = s.push(TimestampNs(h));
            prop_assert!(u.0 <= h);
        }
    }
}

/// The saved proptest case, reduced by hand: a byte hit twice, the second time with the value
/// it was sent with, is not corrupted, and its frame is decoded; the frame before it, really
/// corrupted, is the only loss.
#[test]
fn rims_byte_written_back_to_its_sent_value_costs_nothing() {
    let zero = Message::Imu(ImuFrame {
        seq: 0,
        t_device_us: 0,
        accel_body_m_s2: [0.0; 3],
        gyro_body_rad_s: [0.0; 3],
    });
    let max = Message::Imu(ImuFrame {
        seq: 1004279010,
        t_device_us: 1721299916,
        accel_body_m_s2: [0.0, 872656.8, f32::MAX],
        gyro_body_rad_s: [600059.8, f32::MAX, 0.0],
    });
    let msgs = [zero, max];
    let mut stream = Vec::new();
    let mut spans = Vec::new();
    for m in &msgs {
        let start = stream.len();
        stream.extend_from_slice(m.encode().as_bytes());
        spans.push((start, stream.len()));
    }
    let ff = spans[1].0
        + stream[spans[1].0..]
            .iter()
            .position(|b| *b == 0xFF)
            .unwrap();
    let hits = [(5, 0x42), (ff, 199), (ff, 0xFF)];
    let touched = corrupt(&mut stream, &hits);
    assert_eq!(
        (0..touched.len())
            .filter(|i| touched[*i])
            .collect::<Vec<_>>(),
        vec![5],
        "only the first frame's byte 5 differs from what was sent"
    );
    check_rims_corruption(&msgs, &spans, &stream, &touched).unwrap();
    assert_eq!(decode_rims(&stream).0, vec![max]);
}

/// Why an intact WitMotion frame after an intact one can still be lost: two frames of type
/// `0x55` after a corrupted one chain two checksum-valid windows (valid frames to any
/// receiver), and the second window eats the header of the frame after them.
#[test]
fn witmotion_type_0x55_frames_chain_windows_past_an_intact_frame() {
    let a = RawFrame::new(0x55, [0x51, 0, 0, 0, 0, 0, 0, 0]);
    let b = RawFrame::new(0x55, [0x50, 0xDB, 0, 0, 0, 0, 0, 0]);
    let c = RawFrame::new(0x51, [1, 2, 3, 4, 5, 6, 7, 8]);
    let d = RawFrame::new(0x52, [8, 7, 6, 5, 4, 3, 2, 1]);
    // Window a[1..] + b[0] sums to 2·a[10] − 0x55 + δ; δ = 0xB4 makes it 0x55 = b[0].
    assert_eq!((a.bytes[10], b.bytes[10]), (0xFB, 0xD5));
    let items = [(a, Some((3, 0xB4))), (b, None), (c, None), (d, None)];
    check_witmotion_corruption(&items).unwrap();
    let mut a_sent = a.bytes;
    a_sent[3] = 0xB4;
    let stream: Vec<u8> = [a_sent, b.bytes, c.bytes, d.bytes].concat();
    let mut got = Vec::new();
    WitmotionFramer::new().feed(&stream, |f| got.push(f.bytes));
    let window = |x: &[u8; 11], next: u8| {
        let mut w = [0u8; 11];
        w[..10].copy_from_slice(&x[1..]);
        w[10] = next;
        w
    };
    assert_eq!(
        got,
        vec![window(&a_sent, 0x55), window(&b.bytes, 0x55), d.bytes],
        "c, intact after intact b, is lost"
    );
}
