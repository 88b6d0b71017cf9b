//! Health counters shared between the threads, and the `/status` record that carries them
//! into the recording once per `health.status_interval_s`.
//!
//! Counters are atomics updated by the reader threads without locks or allocation; the
//! writer thread snapshots them.

use crate::stamp::ClockSnapshot;
use rims_core::time::TimestampNs;
use rims_record::cdr::Encoder;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;

/// Topic of the daemon's health record.
pub const STATUS_TOPIC: &str = "/status";
/// ROS 2 message name of the health record.
pub const STATUS_SCHEMA_NAME: &str = "rims_msgs/msg/DaemonStatus";
/// ROS 2 `.msg` text of the health record (one entry per port in the arrays, in the order
/// `imu1`, `imu2`, `mcu`). Counters are cumulative since the daemon started. The `clock_*`
/// arrays are each port's current device-clock→host mapping ([`ClockSnapshot`]):
/// `clock_source` `device`, `receive_time` or `none`; `clock_skew_ppm` (positive: device
/// clock slow); `clock_offset_ns` host time (ns since the UNIX epoch) minus the device's
/// clock reading (µs · 1000) at the last frame, 0 without a device clock;
/// `clock_envelope_us`, `clock_latency_mean_ms`, `clock_latency_max_ms` the fit's quality
/// ([`rims_core::clock::ClockQuality`]); NaN where not known yet.
pub const STATUS_SCHEMA_TEXT: &str = "\
builtin_interfaces/Time stamp
string state
string[] ports
bool[] connected
uint64[] frames
uint64[] checksum_errors
uint64[] resyncs
uint64[] sequence_gaps
uint64[] samples_lost
uint64[] queue_drops
uint64[] reconnects
float64[] last_frame_age_s
float64[] latency_p99_ms
float64 commanded_rate_rad_s
float64 measured_rate_rad_s
string[] faults
string[] events
string[] clock_source
float64[] clock_skew_ppm
int64[] clock_offset_ns
float64[] clock_envelope_us
float64[] clock_latency_mean_ms
float64[] clock_latency_max_ms
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

/// The three ports, in status order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortId {
    /// IMU1.
    Imu1,
    /// IMU2.
    Imu2,
    /// The MCU.
    Mcu,
}

impl PortId {
    /// All ports in status order.
    pub const ALL: [PortId; 3] = [PortId::Imu1, PortId::Imu2, PortId::Mcu];

    /// Index in status order.
    pub fn index(self) -> usize {
        self as usize
    }

    /// Name used in logs and the status record.
    pub fn name(self) -> &'static str {
        match self {
            PortId::Imu1 => "imu1",
            PortId::Imu2 => "imu2",
            PortId::Mcu => "mcu",
        }
    }
}

/// Latency histogram buckets: 10 µs wide, up to 20 ms (the last bucket holds the overflow).
const LATENCY_BUCKETS: usize = 2000;
const LATENCY_BUCKET_NS: u64 = 10_000;

/// Lock-free counters of one port.
pub struct PortStats {
    /// The port is open.
    pub connected: AtomicBool,
    /// Valid frames decoded.
    pub frames: AtomicU64,
    /// Frames with a bad checksum/CRC (dropped).
    pub checksum_errors: AtomicU64,
    /// Times the framer had to hunt for a frame start.
    pub resyncs: AtomicU64,
    /// Discontinuities in the device's sequence counter.
    pub sequence_gaps: AtomicU64,
    /// Samples missing according to the sequence counter.
    pub samples_lost: AtomicU64,
    /// Samples dropped because the writer queue was full.
    pub queue_drops: AtomicU64,
    /// Successful re-opens after the port was lost.
    pub reconnects: AtomicU64,
    /// Monotonic time (ns, [`crate::hostclock::monotonic_ns`]) of the last valid frame, 0 = never.
    pub last_frame_mono_ns: AtomicU64,
    latency: Box<[AtomicU64]>,
    clock: Mutex<ClockSnapshot>,
}

impl Default for PortStats {
    fn default() -> Self {
        Self {
            connected: AtomicBool::new(false),
            frames: AtomicU64::new(0),
            checksum_errors: AtomicU64::new(0),
            resyncs: AtomicU64::new(0),
            sequence_gaps: AtomicU64::new(0),
            samples_lost: AtomicU64::new(0),
            queue_drops: AtomicU64::new(0),
            reconnects: AtomicU64::new(0),
            last_frame_mono_ns: AtomicU64::new(0),
            latency: (0..LATENCY_BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            clock: Mutex::new(ClockSnapshot::default()),
        }
    }
}

impl PortStats {
    /// Record one received→queued latency.
    #[inline]
    pub fn record_latency_ns(&self, ns: u64) {
        let i = ((ns / LATENCY_BUCKET_NS) as usize).min(LATENCY_BUCKETS - 1);
        self.latency[i].fetch_add(1, Ordering::Relaxed);
    }

    /// Publish the port's clock mapping (reader thread). Never waits: should a reader of the
    /// snapshot hold the lock right now, this update is skipped (the next one comes soon).
    pub fn publish_clock(&self, c: ClockSnapshot) {
        if let Ok(mut g) = self.clock.try_lock() {
            *g = c;
        }
    }

    /// The port's clock mapping as last published.
    pub fn clock(&self) -> ClockSnapshot {
        *self.clock.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Latency quantile `q` (0..1) in milliseconds (upper edge of its bucket); 0 if empty.
    pub fn latency_quantile_ms(&self, q: f64) -> f64 {
        let counts: Vec<u64> = self
            .latency
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return 0.0;
        }
        let target = (q * total as f64).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (i, c) in counts.iter().enumerate() {
            acc += c;
            if acc >= target {
                return ((i as u64 + 1) * LATENCY_BUCKET_NS) as f64 * 1e-6;
            }
        }
        (LATENCY_BUCKETS as u64 * LATENCY_BUCKET_NS) as f64 * 1e-6
    }
}

/// Overall state of the daemon.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    /// Opening ports, homing, ramping up.
    Starting,
    /// All streams alive, platforms at rate.
    Ok,
    /// Recording, but something is wrong (see faults).
    Degraded,
    /// Ramping down and closing.
    Stopping,
}

impl RunState {
    /// Name in the status record.
    pub fn name(self) -> &'static str {
        match self {
            RunState::Starting => "starting",
            RunState::Ok => "ok",
            RunState::Degraded => "degraded",
            RunState::Stopping => "stopping",
        }
    }
}

/// Everything the threads share about health.
pub struct Health {
    /// Per-port counters, in [`PortId`] order.
    pub ports: [PortStats; 3],
    /// Commanded platform rate `ω_r` (IMU1's sign), rad/s, as `f64` bits.
    commanded_rate: AtomicU64,
    /// Measured `ω_rot = (ω_z1 − ω_z2)/2`, rad/s, as `f64` bits.
    measured_rate: AtomicU64,
    /// Current faults (replaced as a whole by the controller / writer).
    faults: Mutex<Vec<String>>,
    /// Events since the last status record (appended on rare occasions only).
    events: Mutex<Vec<String>>,
    /// Daemon is ramping down.
    pub stopping: AtomicBool,
    /// Daemon finished start-up (platforms at rate or given up waiting).
    pub started: AtomicBool,
}

impl Default for Health {
    fn default() -> Self {
        Self {
            ports: Default::default(),
            commanded_rate: AtomicU64::new(0f64.to_bits()),
            measured_rate: AtomicU64::new(0f64.to_bits()),
            faults: Mutex::new(Vec::new()),
            events: Mutex::new(Vec::new()),
            stopping: AtomicBool::new(false),
            started: AtomicBool::new(false),
        }
    }
}

impl Health {
    /// Counters of one port.
    pub fn port(&self, id: PortId) -> &PortStats {
        &self.ports[id.index()]
    }

    /// Set the commanded rate (rad/s).
    pub fn set_commanded_rate(&self, v: f64) {
        self.commanded_rate.store(v.to_bits(), Ordering::Relaxed);
    }

    /// Commanded rate (rad/s).
    pub fn commanded_rate(&self) -> f64 {
        f64::from_bits(self.commanded_rate.load(Ordering::Relaxed))
    }

    /// Set the measured rate (rad/s).
    pub fn set_measured_rate(&self, v: f64) {
        self.measured_rate.store(v.to_bits(), Ordering::Relaxed);
    }

    /// Measured rate (rad/s).
    pub fn measured_rate(&self) -> f64 {
        f64::from_bits(self.measured_rate.load(Ordering::Relaxed))
    }

    /// Set a named fault on or off (`key` is the fault's prefix, e.g. `"imu1 silent"`).
    pub fn set_fault(&self, key: &str, message: Option<String>) {
        let mut f = self.faults.lock().unwrap_or_else(|p| p.into_inner());
        let before = f.iter().position(|m| m.starts_with(key));
        match (before, message) {
            (Some(i), Some(m)) => f[i] = m,
            (None, Some(m)) => {
                tracing::warn!("fault: {m}");
                self.event(format!("fault: {m}"));
                f.push(m)
            }
            (Some(i), None) => {
                let m = f.remove(i);
                tracing::info!("cleared: {m}");
                self.event(format!("cleared: {m}"));
            }
            (None, None) => {}
        }
    }

    /// Current faults.
    pub fn faults(&self) -> Vec<String> {
        self.faults
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Note an event (reconnect, gap, stall...) for the next status record.
    pub fn event(&self, message: String) {
        let mut e = self.events.lock().unwrap_or_else(|p| p.into_inner());
        if e.len() < 256 {
            e.push(message);
        }
    }

    /// Take the events noted since the last call.
    pub fn take_events(&self) -> Vec<String> {
        std::mem::take(&mut *self.events.lock().unwrap_or_else(|p| p.into_inner()))
    }

    /// The overall state.
    pub fn state(&self) -> RunState {
        if self.stopping.load(Ordering::Relaxed) {
            RunState::Stopping
        } else if !self.started.load(Ordering::Relaxed) {
            RunState::Starting
        } else if self.faults.lock().map(|f| f.is_empty()).unwrap_or(false) {
            RunState::Ok
        } else {
            RunState::Degraded
        }
    }

    /// Encode a `/status` record (CDR) at `now` with `mono_now_ns` for frame ages.
    pub fn encode(&self, now: TimestampNs, mono_now_ns: u64, events: &[String], out: &mut Vec<u8>) {
        out.clear();
        let mut e = Encoder::new(out);
        e.time(now);
        e.string(self.state().name());
        e.u32(3);
        for p in PortId::ALL {
            e.string(p.name());
        }
        e.u32(3);
        for p in &self.ports {
            e.bool(p.connected.load(Ordering::Relaxed));
        }
        type Get = fn(&PortStats) -> &AtomicU64;
        let counters: [Get; 7] = [
            |p| &p.frames,
            |p| &p.checksum_errors,
            |p| &p.resyncs,
            |p| &p.sequence_gaps,
            |p| &p.samples_lost,
            |p| &p.queue_drops,
            |p| &p.reconnects,
        ];
        for get in counters {
            e.u32(3);
            for p in &self.ports {
                e.u64(get(p).load(Ordering::Relaxed));
            }
        }
        e.u32(3);
        for p in &self.ports {
            let last = p.last_frame_mono_ns.load(Ordering::Relaxed);
            let age = if last == 0 {
                -1.0
            } else {
                mono_now_ns.saturating_sub(last) as f64 * 1e-9
            };
            e.f64(age);
        }
        e.u32(3);
        for p in &self.ports {
            e.f64(p.latency_quantile_ms(0.99));
        }
        e.f64(self.commanded_rate());
        e.f64(self.measured_rate());
        let faults = self.faults();
        e.u32(faults.len() as u32);
        for f in &faults {
            e.string(f);
        }
        e.u32(events.len() as u32);
        for ev in events {
            e.string(ev);
        }
        let clocks = PortId::ALL.map(|p| self.port(p).clock());
        e.u32(3);
        for c in &clocks {
            e.string(c.source.map_or("none", |s| s.name()));
        }
        e.u32(3);
        for c in &clocks {
            e.f64(if c.source.is_some() {
                c.skew_ppm
            } else {
                f64::NAN
            });
        }
        e.u32(3);
        for c in &clocks {
            e.i64(clock_offset_ns(c).unwrap_or(0));
        }
        let q = |v: Option<f64>, scale: f64| v.map_or(f64::NAN, |x| x * scale);
        e.u32(3);
        for c in &clocks {
            e.f64(q(c.quality.envelope_ns, 1e-3));
        }
        e.u32(3);
        for c in &clocks {
            e.f64(q(c.quality.latency_mean_ns, 1e-6));
        }
        e.u32(3);
        for c in &clocks {
            e.f64(q(c.quality.latency_max_ns, 1e-6));
        }
    }
}

/// Host time (ns since the UNIX epoch) minus the device's clock reading (µs · 1000) at the
/// last frame: the offset of the mapping there; `None` without a device clock.
pub fn clock_offset_ns(c: &ClockSnapshot) -> Option<i64> {
    let us = c.device_time_us?;
    let host = crate::hostclock::to_host(c.stamp_mono_ns).0 as i64;
    Some(host - i64::from(us) * 1000)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_quantile() {
        let s = PortStats::default();
        for _ in 0..99 {
            s.record_latency_ns(15_000);
        }
        s.record_latency_ns(5_000_000);
        assert!((s.latency_quantile_ms(0.99) - 0.02).abs() < 1e-9);
        assert!((s.latency_quantile_ms(1.0) - 5.01).abs() < 1e-9);
    }

    #[test]
    fn faults_set_and_clear() {
        let h = Health::default();
        h.started.store(true, Ordering::Relaxed);
        assert_eq!(h.state(), RunState::Ok);
        h.set_fault("imu1 silent", Some("imu1 silent for 1.2 s".into()));
        assert_eq!(h.state(), RunState::Degraded);
        h.set_fault("imu1 silent", None);
        assert_eq!(h.state(), RunState::Ok);
        assert_eq!(h.take_events().len(), 2);
    }

    #[test]
    fn status_encodes() {
        let h = Health::default();
        h.port(PortId::Imu2).frames.fetch_add(7, Ordering::Relaxed);
        let mut buf = Vec::new();
        h.encode(TimestampNs(1_000_000_123), 5, &["x".into()], &mut buf);
        let mut d = rims_record::cdr::Decoder::new(&buf).unwrap();
        assert_eq!(d.time().unwrap(), TimestampNs(1_000_000_123));
        assert_eq!(d.string().unwrap(), "starting");
    }
}
