//! The framers, encoders and clock mappers never allocate per frame: `allocation_counter`
//! (a counting allocator, per thread) proves it.

use allocation_counter::measure;
use rims_core::clock::{ClockMapper, ReceiveTimeSmoother};
use rims_core::protocol::framing::{Message, RimsFramer, SeqTracker};
use rims_core::protocol::mcu::{Action, Command, Status, Telemetry};
use rims_core::protocol::rims_imu::ImuFrame;
use rims_core::protocol::witmotion::{kind, RawFrame, WitmotionDecoder};
use rims_core::time::TimestampNs;

#[test]
fn hot_paths_do_not_allocate() {
    // Build inputs first (these allocate).
    let mut wit = Vec::new();
    for k in 0..500i16 {
        wit.extend_from_slice(&RawFrame::from_words(kind::TIME, [0, 0, 0, k]).bytes);
        wit.extend_from_slice(&RawFrame::from_words(kind::ACCEL, [k, -k, 2048, 2500]).bytes);
        wit.extend_from_slice(&RawFrame::from_words(kind::RATE, [k, 1, 2, 0]).bytes);
        if k % 7 == 0 {
            wit.extend_from_slice(&[0x55, 0x61, 0x13, 0x55]);
        }
    }
    let mut wit_dec = WitmotionDecoder::default();
    let mut rims_rx = RimsFramer::new();
    let mut mcu_rx = RimsFramer::new();
    let mut seq = SeqTracker::new();
    let mut clock = ClockMapper::default();
    let mut smoother = ReceiveTimeSmoother::new(1000.0);
    let mut sink = 0.0f64;

    let info = measure(|| {
        wit_dec.feed(&wit, |s| sink += s.accel_body_m_s2[2]);
        for k in 0..20_000u32 {
            let host = TimestampNs(
                1_765_000_000_000_000_000 + k as u64 * 1_000_000 + (k as u64 * 7919) % 3_000_000,
            );
            let imu = ImuFrame {
                seq: k,
                t_device_us: k.wrapping_mul(1000),
                accel_body_m_s2: [0.0, 0.0, 9.81],
                gyro_body_rad_s: [0.0, 0.0, k as f32],
            };
            let wire = imu.encode();
            for &b in wire.as_bytes() {
                if let Some(Ok(Message::Imu(f))) = rims_rx.push(b) {
                    seq.observe(f.seq);
                    let t = clock.push_us32(f.t_device_us, host);
                    sink += f.to_imu_sample(t).gyro_body_rad_s.z;
                }
            }
            let tel = Telemetry {
                seq: k,
                t_device_us: k.wrapping_mul(1000),
                encoder_count: k as i32,
                steps: [k as i32, -(k as i32)],
                milli_steps_per_s: [1, -1],
                status: Status(Status::MOTORS_ENABLED),
                marker_count: 0,
                last_command_seq: 0,
            };
            let cmd = Command {
                seq: k,
                action: Action::SetRates {
                    milli_steps_per_s: [k as i32, -(k as i32)],
                },
            };
            for wire in [tel.encode(), cmd.encode()] {
                mcu_rx.feed(wire.as_bytes(), |m| sink += m.seq() as f64);
            }
            sink += smoother.push(host).0 as f64;
        }
    });
    assert!(sink.is_finite());
    assert_eq!(rims_rx.stats().messages, 20_000);
    assert_eq!(mcu_rx.stats().messages, 40_000);
    assert_eq!(wit_dec.stats().samples, 500);
    assert_eq!(info.count_total, 0, "allocations in the hot path");
}
