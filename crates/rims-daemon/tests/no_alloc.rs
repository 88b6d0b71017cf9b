//! The readers' per-frame path never allocates: framing, clock stamping, the health counters,
//! the latency histogram, the periodic clock publication for `status`, and the queue to the
//! writer. `allocation_counter` (a counting allocator, per thread) proves it.

use allocation_counter::measure;
use rims_core::protocol::rims_imu::ImuFrame;
use rims_core::sample::{ImuId, ImuSample};
use rims_core::time::TimestampNs;
use rims_daemon::acquisition::Msg;
use rims_daemon::config::Protocol;
use rims_daemon::framing::{DeviceFrame, Framer};
use rims_daemon::stamp::Stamper;
use rims_daemon::status::{Health, PortId};
use std::sync::atomic::Ordering;

#[test]
fn reader_path_does_not_allocate() {
    // Inputs and long-lived state first (these allocate).
    let mut bytes = Vec::new();
    for k in 0..5_000u32 {
        let s = ImuSample {
            t: TimestampNs(0),
            gyro_body_rad_s: nalgebra::Vector3::new(0.01, -0.02, 3.1),
            accel_body_m_s2: nalgebra::Vector3::new(0.1, 0.2, 9.81),
        };
        let f = ImuFrame::from_imu_sample(k, k.wrapping_mul(1000), &s).encode();
        bytes.extend_from_slice(f.as_bytes());
    }
    let health = Health::default();
    let stats = health.port(PortId::Imu1);
    let (tx, rx) = crossbeam_channel::bounded::<Msg>(8192);
    let mut framer = Framer::new(Protocol::Rims);
    let mut stamper = Stamper::new(1000.0);
    let mut frames = 0u64;

    let info = measure(|| {
        for (chunk_no, chunk) in bytes.chunks(97).enumerate() {
            let rx_mono = 1_000_000_000 + chunk_no as u64 * 2_000_000;
            framer.feed(chunk, |frame| {
                let DeviceFrame::Imu(f) = frame else {
                    return;
                };
                stats.frames.fetch_add(1, Ordering::Relaxed);
                stats.last_frame_mono_ns.store(rx_mono, Ordering::Relaxed);
                let t = TimestampNs(stamper.stamp(rx_mono, f.device_time_us));
                let msg = Msg::Imu {
                    imu: ImuId::Imu1,
                    sample: ImuSample {
                        t,
                        gyro_body_rad_s: f.gyro_body_rad_s.into(),
                        accel_body_m_s2: f.accel_body_m_s2.into(),
                    },
                };
                if tx.try_send(msg).is_ok() {
                    stats.record_latency_ns(7_000);
                }
                frames += 1;
            });
            if chunk_no % 100 == 0 {
                stats.publish_clock(stamper.snapshot());
            }
        }
    });
    assert_eq!(info.count_total, 0, "allocations on the reader path");
    assert_eq!(frames, 5_000);
    assert_eq!(rx.len(), 5_000);
    assert!(stats.clock().source.is_some());
}
