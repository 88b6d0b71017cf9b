//! Every hex example in `docs/protocol.md` is what the Rust encoders produce (and decode).

use rims_core::protocol::cobs;
use rims_core::protocol::framing::{Message, RimsFramer};
use rims_core::protocol::mcu::{Action, Command, Status, Telemetry};
use rims_core::protocol::rims_imu::ImuFrame;
use rims_core::protocol::witmotion::{kind, RawFrame, WitFrame, WitTime, WitmotionScale};

const DOC: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/protocol.md");

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02x}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn doc() -> String {
    std::fs::read_to_string(DOC).expect("docs/protocol.md")
}

fn check_message(doc: &str, m: Message) {
    let wire = m.encode();
    let w = wire.as_bytes();
    let mut packet = w[..w.len() - 1].to_vec();
    let n = cobs::decode_in_place(&mut packet).unwrap();
    let p = &packet[..n];
    assert!(
        doc.contains(&format!("packet: {}", hex(p))),
        "packet of {m:?} not in docs: {}",
        hex(p)
    );
    assert!(
        doc.contains(&format!("wire:   {}", hex(w))),
        "wire of {m:?} not in docs: {}",
        hex(w)
    );
    let mut rx = RimsFramer::new();
    let mut got = Vec::new();
    rx.feed(w, |x| got.push(x));
    assert_eq!(got, vec![m]);
}

#[test]
fn project_frame_examples_match_the_encoders() {
    let doc = doc();
    check_message(
        &doc,
        Message::Imu(ImuFrame {
            seq: 1,
            t_device_us: 1_000_000,
            accel_body_m_s2: [0.0, 0.0, 9.80665],
            gyro_body_rad_s: [0.0, 0.0, 0.5],
        }),
    );
    check_message(
        &doc,
        Message::Telemetry(Telemetry {
            seq: 42,
            t_device_us: 2_000_000,
            encoder_count: 1234,
            steps: [3200, -3200],
            milli_steps_per_s: [1_600_000, -1_600_000],
            status: Status(Status::MOTORS_ENABLED | Status::HOMED | Status::AT_RATE),
            marker_count: 1,
            last_command_seq: 7,
        }),
    );
    for (seq, action) in [
        (
            7,
            Action::SetRates {
                milli_steps_per_s: [1_600_000, -1_600_000],
            },
        ),
        (1, Action::Enable),
        (9, Action::Disable),
        (2, Action::Home),
        (8, Action::Heartbeat),
    ] {
        check_message(&doc, Message::Command(Command { seq, action }));
    }
    assert!(doc.contains("CRC(`\"123456789\"`) = `0x29B1`"));
}

#[test]
fn witmotion_examples_match_the_decoder() {
    let doc = doc();
    let scale = WitmotionScale::default();
    let close = |a: f64, b: f64| (a - b).abs() < 5e-7;

    let a = RawFrame::from_words(kind::ACCEL, [-245, 64, 2042, 2535]);
    assert!(doc.contains(&hex(&a.bytes)));
    let WitFrame::Accel {
        accel_m_s2,
        temperature_c,
    } = a.decode(&scale)
    else {
        panic!()
    };
    assert!(
        close(accel_m_s2[0], -1.173159)
            && close(accel_m_s2[1], 0.306458)
            && close(accel_m_s2[2], 9.777920)
    );
    assert!(close(temperature_c, 25.35));

    let r = RawFrame::from_words(kind::RATE, [18, -5, 1638, 2535]);
    assert!(doc.contains(&hex(&r.bytes)));
    let WitFrame::Rate { rate_rad_s } = r.decode(&scale) else {
        panic!()
    };
    let deg: Vec<f64> = rate_rad_s.iter().map(|w| w.to_degrees()).collect();
    assert!(close(deg[0], 1.098633) && close(deg[1], -0.305176) && close(deg[2], 99.975586));

    let mut data = [0x1a, 0x0c, 0x0e, 0x01, 0x02, 0x03, 0, 0];
    data[6..].copy_from_slice(&456u16.to_le_bytes());
    let t = RawFrame::new(kind::TIME, data);
    assert!(doc.contains(&hex(&t.bytes)));
    assert_eq!(
        t.decode(&scale),
        WitFrame::Time(WitTime {
            year: 2026,
            month: 12,
            day: 14,
            hour: 1,
            minute: 2,
            second: 3,
            millisecond: 456
        })
    );

    let g = RawFrame::from_words(kind::ANGLE, [182, -91, 16384, 0x4A2B]);
    assert!(doc.contains(&hex(&g.bytes)));
    let WitFrame::Angle { angle_rad, .. } = g.decode(&scale) else {
        panic!()
    };
    assert!(
        close(angle_rad[0].to_degrees(), 0.999756) && close(angle_rad[1].to_degrees(), -0.499878)
    );
    assert!(close(angle_rad[2].to_degrees(), 90.0));
}
