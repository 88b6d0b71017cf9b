//! Acquisition: one reader thread per serial port. Each thread reads bytes, runs the port's
//! sans-IO framer from `rims-core`, stamps the frames on the host clock, and queues them on a
//! bounded channel to the single writer thread. Nothing on this path allocates per sample:
//! the read buffer is a stack array, frames and messages are `Copy`, and a full queue drops
//! (and counts) a sample instead of growing (`crates/rims-daemon/tests/no_alloc.rs` proves it
//! with a counting allocator). Each reader also publishes its port's clock mapping
//! ([`crate::stamp::ClockSnapshot`]) for `status` every [`CLOCK_PUBLISH_PERIOD_NS`].
//!
//! A port that fails (unplugged, hung up) is closed and re-opened every
//! [`RECONNECT_PERIOD`] until it comes back; the gap is noted in the status record.

use crate::config::{PortConfig, Protocol};
use crate::framing::{self, DeviceFrame, McuCommand, McuTelemetry};
use crate::hostclock;
use crate::stamp::Stamper;
use crate::status::{Health, PortId};
use crossbeam_channel::{Sender, TrySendError};
use rims_core::sample::{ImuId, ImuSample};
use rims_core::time::TimestampNs;
use serialport::{ClearBuffer, SerialPort};
use std::io::ErrorKind;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How often a lost port is retried.
pub const RECONNECT_PERIOD: Duration = Duration::from_millis(100);
/// Read timeout of a port (bounds how quickly a reader notices a stop request).
pub const READ_TIMEOUT: Duration = Duration::from_millis(20);
/// Pause after a short read, so that one wake-up collects a few frames.
pub const READ_BATCH_PAUSE: Duration = Duration::from_millis(2);
/// How often a reader publishes its port's clock mapping for `status` (reader time).
pub const CLOCK_PUBLISH_PERIOD_NS: u64 = 250_000_000;
/// Capacity of the queue from the readers to the writer (about 1.3 s of all three streams
/// at 1 kHz).
pub const QUEUE_CAPACITY: usize = 4096;

/// What a reader sends to the writer.
#[derive(Clone, Copy, Debug)]
pub enum Msg {
    /// One IMU sample, stamped on the host clock.
    Imu {
        /// Which IMU.
        imu: ImuId,
        /// The sample (raw, body frame).
        sample: ImuSample,
    },
    /// One MCU telemetry frame.
    Mcu {
        /// Host time of the frame.
        t: TimestampNs,
        /// The telemetry.
        telemetry: McuTelemetry,
    },
    /// A port went away or came back.
    Link {
        /// Which port.
        port: PortId,
        /// `true` when (re)opened.
        up: bool,
        /// Host time of the change.
        t: TimestampNs,
    },
}

/// Open a serial port as configured.
pub fn open_port(cfg: &PortConfig) -> Result<Box<dyn SerialPort>, serialport::Error> {
    let path = cfg.path.to_string_lossy();
    let port = serialport::new(path, cfg.baud)
        .timeout(READ_TIMEOUT)
        .open()?;
    // Stale bytes from before we opened the port are not worth decoding.
    let _ = port.clear(ClearBuffer::Input);
    Ok(port)
}

/// The MCU's write side, shared between its reader (which replaces it on reconnect) and the
/// platform controller (which sends commands).
pub struct McuLink {
    port: Mutex<Option<Box<dyn SerialPort>>>,
    seq: AtomicU32,
    steps_per_revolution: u32,
}

impl McuLink {
    /// A link (not yet connected) for platforms with `steps_per_revolution`.
    pub fn new(steps_per_revolution: u32) -> Self {
        Self {
            port: Mutex::new(None),
            seq: AtomicU32::new(0),
            steps_per_revolution,
        }
    }

    /// Sequence number of the last command sent.
    pub fn last_seq(&self) -> u32 {
        self.seq.load(Ordering::Relaxed)
    }

    /// Send one command; `false` if the port is currently not open or the write failed.
    pub fn send(&self, cmd: McuCommand) -> bool {
        let mut buf = [0u8; framing::MAX_COMMAND_LEN];
        let mut guard = self.port.lock().unwrap_or_else(|p| p.into_inner());
        let seq = self.seq.fetch_add(1, Ordering::Relaxed).wrapping_add(1);
        let n = framing::encode_command(&cmd, seq, self.steps_per_revolution, &mut buf);
        match guard.as_mut() {
            Some(port) => match port.write_all(&buf[..n]) {
                Ok(()) => true,
                Err(e) => {
                    tracing::debug!("mcu: command {cmd:?} not sent: {e}");
                    false
                }
            },
            None => false,
        }
    }

    fn replace(&self, port: Option<Box<dyn SerialPort>>) {
        *self.port.lock().unwrap_or_else(|p| p.into_inner()) = port;
    }
}

/// Everything a reader thread needs.
pub struct Reader {
    /// Which port.
    pub id: PortId,
    /// Its configuration.
    pub cfg: PortConfig,
    /// Queue to the writer.
    pub tx: Sender<Msg>,
    /// Shared counters.
    pub health: Arc<Health>,
    /// Set to make the thread return.
    pub stop: Arc<AtomicBool>,
    /// For the MCU: where to publish the write side of the port.
    pub mcu_link: Option<Arc<McuLink>>,
}

impl Reader {
    /// Run until `stop` is set, starting from an already opened port.
    pub fn run(self, port: Box<dyn SerialPort>) {
        let stats = self.health.port(self.id);
        let mut framer = framing::Framer::new(self.cfg.protocol);
        let mut stamper = Stamper::new(self.cfg.rate_hz);
        let mut last_seq: Option<u32> = None;
        let mut clock_due = 0u64;
        let mut buf = [0u8; 4096];
        let mut port = Some(port);
        self.publish(port.as_deref(), stats);
        while !self.stop.load(Ordering::Relaxed) {
            let Some(p) = port.as_mut() else {
                std::thread::sleep(RECONNECT_PERIOD);
                if let Ok(p) = open_port(&self.cfg) {
                    stats.reconnects.fetch_add(1, Ordering::Relaxed);
                    let lost = stats.last_frame_mono_ns.load(Ordering::Relaxed);
                    let gap_s = if lost == 0 {
                        0.0
                    } else {
                        (hostclock::monotonic_ns().saturating_sub(lost)) as f64 * 1e-9
                    };
                    tracing::info!("{}: reconnected, gap {gap_s:.3} s", self.id.name());
                    self.health.event(format!(
                        "{}: reconnected, gap of {gap_s:.3} s in the stream",
                        self.id.name()
                    ));
                    framer.clear();
                    stamper.reset();
                    stats.publish_clock(stamper.snapshot());
                    last_seq = None;
                    self.publish(Some(p.as_ref()), stats);
                    port = Some(p);
                }
                continue;
            };
            match p.read(&mut buf) {
                Ok(0) => {}
                Ok(n) => {
                    let rx_mono = hostclock::monotonic_ns();
                    let before = framer.stats();
                    framer.feed(&buf[..n], |frame| {
                        self.on_frame(frame, rx_mono, &mut stamper, &mut last_seq)
                    });
                    if rx_mono >= clock_due {
                        clock_due = rx_mono + CLOCK_PUBLISH_PERIOD_NS;
                        stats.publish_clock(stamper.snapshot());
                    }
                    let after = framer.stats();
                    stats.checksum_errors.fetch_add(
                        after.checksum_errors - before.checksum_errors,
                        Ordering::Relaxed,
                    );
                    stats
                        .resyncs
                        .fetch_add(after.resyncs - before.resyncs, Ordering::Relaxed);
                    // A short read means the port is idle between frames: wait for a few
                    // more to arrive instead of waking up for every one. Bytes wait in the
                    // kernel's buffer meanwhile (read returns them all at once).
                    if n < buf.len() / 4 {
                        std::thread::sleep(READ_BATCH_PAUSE);
                    }
                }
                Err(e) if e.kind() == ErrorKind::TimedOut || e.kind() == ErrorKind::Interrupted => {
                }
                Err(e) => {
                    tracing::warn!("{}: port lost: {e}", self.id.name());
                    self.health
                        .event(format!("{}: port lost ({e})", self.id.name()));
                    port = None;
                    self.publish(None, stats);
                }
            }
        }
        if let Some(link) = &self.mcu_link {
            link.replace(None);
        }
    }

    fn publish(&self, port: Option<&dyn SerialPort>, stats: &crate::status::PortStats) {
        let up = port.is_some();
        stats.connected.store(up, Ordering::Relaxed);
        if let Some(link) = &self.mcu_link {
            link.replace(port.and_then(|p| p.try_clone().ok()));
        }
        let _ = self.tx.try_send(Msg::Link {
            port: self.id,
            up,
            t: hostclock::now(),
        });
    }

    #[inline]
    fn on_frame(
        &self,
        frame: DeviceFrame,
        rx_mono: u64,
        stamper: &mut Stamper,
        last_seq: &mut Option<u32>,
    ) {
        let stats = self.health.port(self.id);
        stats.frames.fetch_add(1, Ordering::Relaxed);
        stats.last_frame_mono_ns.store(rx_mono, Ordering::Relaxed);
        let (seq, device_us) = match &frame {
            DeviceFrame::Imu(f) => (f.seq, f.device_time_us),
            DeviceFrame::Mcu(m) => (m.seq, Some(m.device_time_us)),
        };
        if let Some(seq) = seq {
            if let Some(prev) = *last_seq {
                let step = seq.wrapping_sub(prev);
                if step != 1 {
                    stats.sequence_gaps.fetch_add(1, Ordering::Relaxed);
                    if step > 1 && step < 1 << 20 {
                        stats
                            .samples_lost
                            .fetch_add(u64::from(step - 1), Ordering::Relaxed);
                    }
                }
            }
            *last_seq = Some(seq);
        }
        let t = hostclock::to_host(stamper.stamp(rx_mono, device_us));
        let msg = match frame {
            DeviceFrame::Imu(f) => {
                let imu = match self.id {
                    PortId::Imu2 => ImuId::Imu2,
                    _ => ImuId::Imu1,
                };
                Msg::Imu {
                    imu,
                    sample: ImuSample {
                        t,
                        gyro_body_rad_s: f.gyro_body_rad_s.into(),
                        accel_body_m_s2: f.accel_body_m_s2.into(),
                    },
                }
            }
            DeviceFrame::Mcu(m) => Msg::Mcu { t, telemetry: m },
        };
        match self.tx.try_send(msg) {
            Ok(()) => {
                let queued = hostclock::monotonic_ns();
                stats.record_latency_ns(queued.saturating_sub(rx_mono));
            }
            Err(TrySendError::Full(_)) => {
                stats.queue_drops.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => {}
        }
    }
}

/// Which protocols a port may speak (checked by the configuration already).
pub fn protocol_fits(id: PortId, p: Protocol) -> bool {
    matches!(
        (id, p),
        (PortId::Mcu, Protocol::Mcu)
            | (
                PortId::Imu1 | PortId::Imu2,
                Protocol::Witmotion | Protocol::Rims
            )
    )
}
