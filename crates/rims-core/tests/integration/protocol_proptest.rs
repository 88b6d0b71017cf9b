//! Property tests over random and corrupted streams (the bounded CI counterpart of the
//! cargo-fuzz targets in `fuzz/`): no input panics, every valid frame is kept.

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

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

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
        let mut stream = Vec::new();
        let mut intact = Vec::new();
        // intact frames whose predecessor is intact too: see below
        let mut safe = Vec::new();
        let mut prev_corrupted = false;
        for (f, corruption) in &items {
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
                if !prev_corrupted {
                    safe.push(*f);
                }
            }
            prev_corrupted = corrupted;
            stream.extend_from_slice(&bytes);
        }
        let mut framer = WitmotionFramer::new();
        let mut got = Vec::new();
        framer.feed(&stream, |f| got.push(f));
        let corrupted = items.len() - intact.len();
        // With an 8-bit checksum, resyncing inside a corrupted frame (at a 0x55 of its
        // payload) can meet a checksum-valid window that runs into the next frame's header
        // (1 in 256): the framer then reports that window and loses the next frame. So every
        // intact frame after an intact one is recovered, in order, and at most one
        // spurious frame comes per corrupted frame.
        let mut rest = got.iter();
        for f in &safe {
            prop_assert!(rest.any(|g| g == f), "intact frame lost: {:?}", f);
        }
        prop_assert!(got.len() <= intact.len() + corrupted);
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
        let mut touched = vec![false; stream.len()];
        for (idx, v) in &hits {
            let i = idx.index(stream.len());
            if stream[i] != *v {
                stream[i] = *v;
                touched[i] = true;
            }
        }
        let expected: Vec<Message> = msgs
            .iter()
            .enumerate()
            .filter(|(k, _)| {
                let (s, e) = spans[*k];
                let own = touched[s..e].iter().any(|t| *t);
                let prev_delim = *k > 0 && touched[s - 1];
                !own && !prev_delim
            })
            .map(|(_, m)| *m)
            .collect();
        let (got, _) = decode_rims(&stream);
        prop_assert_eq!(got, expected);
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
