//! The host clock of the daemon: one monotonic base mapped once to UNIX time at start-up, so
//! recording timestamps never jump when NTP steps the wall clock.

use rims_core::time::TimestampNs;
use std::sync::OnceLock;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

fn base() -> &'static (Instant, u64) {
    static BASE: OnceLock<(Instant, u64)> = OnceLock::new();
    BASE.get_or_init(|| {
        let unix_ns = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        (Instant::now(), unix_ns)
    })
}

/// Nanoseconds since the daemon's clock base (monotonic, starts near 1 so 0 means "never").
#[inline]
pub fn monotonic_ns() -> u64 {
    base().0.elapsed().as_nanos() as u64 + 1
}

/// Host time on the recording's clock for a monotonic reading.
#[inline]
pub fn to_host(mono_ns: u64) -> TimestampNs {
    TimestampNs(base().1 + mono_ns)
}

/// Host time now on the recording's clock.
#[inline]
pub fn now() -> TimestampNs {
    to_host(monotonic_ns())
}

/// Whether the host clock was synchronised (NTP, PTP, GNSS) when asked: what the `clock`
/// field of the `rims.run` record says about the absolute time of a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ClockState {
    /// The kernel says the clock is synchronised.
    Synchronised,
    /// The kernel says the clock is not synchronised (absolute times may be off).
    Unsynchronised,
    /// Not known (the kernel's status could not be read).
    Unknown,
}

impl ClockState {
    /// The name written to `rims.run` and shown in `status`.
    pub fn name(self) -> &'static str {
        match self {
            ClockState::Synchronised => "synchronised",
            ClockState::Unsynchronised => "unsynchronised",
            ClockState::Unknown => "unknown",
        }
    }
}

/// The host clock's synchronisation state now, from `systemd-timesyncd`'s flag file
/// `/run/systemd/timesync/synchronized` (present once it has synchronised the clock):
/// `Synchronised` when present, `Unknown` otherwise (another time daemon, or none).
pub fn clock_state() -> ClockState {
    if std::path::Path::new("/run/systemd/timesync/synchronized").exists() {
        ClockState::Synchronised
    } else {
        ClockState::Unknown
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_mapped() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(b >= a && a >= 1);
        assert!(to_host(b) >= to_host(a));
        let wall = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        assert!(now().0.abs_diff(wall) < 1_000_000_000);
    }
}
