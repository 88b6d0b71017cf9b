//! The host clock of the daemon: one monotonic base mapped once to UNIX time at start-up, so
//! recording timestamps never jump when NTP steps the wall clock, and the wall clock's
//! trustworthiness at that moment ([`ClockState`]).
//!
//! A Raspberry Pi has no real-time clock: it boots with the time it saved at shutdown (or
//! 1970), and in the field no time service may ever answer. The daemon never waits for one.
//! It reads the kernel's NTP state once at start ([`ClockState::at_start`]): when the clock is
//! not synchronised, or earlier than the build of this binary, `status` and the log say so,
//! files are named from the persistent run counter ([`crate::recorder`]) instead of a date,
//! and the state goes into the run record. Stamps stay on the start-up mapping for the whole
//! run: a later step of the wall clock (NTP arriving late) moves neither `header.stamp` nor
//! `log_time` within a file.

use rims_core::time::TimestampNs;
use serde::Serialize;
use std::sync::OnceLock;
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// Where the mapping reads its two clocks (the system, or a test's fake).
pub trait ClockSource {
    /// A monotonic reading, ns (never steps; its zero is arbitrary).
    fn monotonic_ns(&self) -> u64;
    /// The wall clock, ns since the UNIX epoch (may step at any time).
    fn wall_ns(&self) -> u64;
}

/// The system's clocks: `CLOCK_MONOTONIC` ([`Instant`]) and `CLOCK_REALTIME`.
#[derive(Debug)]
pub struct SystemClock {
    origin: Instant,
}

impl Default for SystemClock {
    fn default() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl ClockSource for SystemClock {
    fn monotonic_ns(&self) -> u64 {
        self.origin.elapsed().as_nanos() as u64
    }
    fn wall_ns(&self) -> u64 {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0)
    }
}

/// A monotonic clock mapped once to UNIX time.
#[derive(Debug)]
pub struct HostClock<S> {
    source: S,
    /// Monotonic reading at the base.
    mono_base_ns: u64,
    /// UNIX time of monotonic reading `mono_base_ns - 1`.
    unix_base_ns: u64,
}

impl<S: ClockSource> HostClock<S> {
    /// Map `source`'s monotonic clock to its wall clock as it reads now.
    pub fn new(source: S) -> Self {
        let mono_base_ns = source.monotonic_ns();
        let unix_base_ns = source.wall_ns();
        Self {
            source,
            mono_base_ns,
            unix_base_ns,
        }
    }

    /// Nanoseconds since the base (monotonic, starts at 1 so 0 means "never").
    #[inline]
    pub fn monotonic_ns(&self) -> u64 {
        self.source.monotonic_ns().saturating_sub(self.mono_base_ns) + 1
    }

    /// Host time on the recording's clock for a monotonic reading.
    #[inline]
    pub fn to_host(&self, mono_ns: u64) -> TimestampNs {
        TimestampNs(self.unix_base_ns + mono_ns)
    }

    /// Host time now on the recording's clock.
    #[inline]
    pub fn now(&self) -> TimestampNs {
        self.to_host(self.monotonic_ns())
    }

    /// How far the wall clock has moved away from the recording's clock since the base, ns
    /// (positive: the wall clock is ahead; a step by NTP shows up here, not in the stamps).
    pub fn wall_offset_ns(&self) -> i64 {
        let wall = self.source.wall_ns() as i128;
        (wall - self.now().0 as i128).clamp(i64::MIN as i128, i64::MAX as i128) as i64
    }
}

fn global() -> &'static HostClock<SystemClock> {
    static CLOCK: OnceLock<HostClock<SystemClock>> = OnceLock::new();
    CLOCK.get_or_init(|| HostClock::new(SystemClock::default()))
}

/// Nanoseconds since the daemon's clock base (monotonic, starts near 1 so 0 means "never").
#[inline]
pub fn monotonic_ns() -> u64 {
    global().monotonic_ns()
}

/// Host time on the recording's clock for a monotonic reading.
#[inline]
pub fn to_host(mono_ns: u64) -> TimestampNs {
    global().to_host(mono_ns)
}

/// Host time now on the recording's clock.
#[inline]
pub fn now() -> TimestampNs {
    global().now()
}

/// How far the system's wall clock has moved from the recording's clock since start, ns.
pub fn wall_offset_ns() -> i64 {
    global().wall_offset_ns()
}

/// The kernel's view of the wall clock's discipline (`adjtimex(2)` with no modes set: a
/// read that needs no privilege).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct KernelClock {
    /// `STA_UNSYNC` is clear: a time service (NTP, PTP, GPS) disciplines the clock.
    pub synchronized: bool,
    /// The kernel's maximum error bound, µs (grows by 500 ppm while nothing disciplines it;
    /// 16 s sets `STA_UNSYNC`).
    pub max_error_us: i64,
    /// The kernel's estimated error, µs.
    pub est_error_us: i64,
}

/// Read the kernel clock state; `None` when the call is refused (e.g. by a seccomp filter
/// such as systemd's `ProtectClock=`).
pub fn kernel_clock() -> Option<KernelClock> {
    kernel::read()
}

#[allow(unsafe_code)]
mod kernel {
    use super::KernelClock;

    /// `adjtimex` with `modes = 0` only reads. No crate wraps it safely (rustix and nix do
    /// not have it), so this is the daemon's one direct libc call for the clock.
    pub(super) fn read() -> Option<KernelClock> {
        // SAFETY: `timex` is a plain C struct for which all-zero bytes are a valid value
        // (modes = 0: change nothing).
        let mut tx: libc::timex = unsafe { std::mem::zeroed() };
        // SAFETY: `tx` is a valid, exclusively borrowed `timex` for the duration of the
        // call; with `modes == 0` the kernel only writes the current state into it.
        let state = unsafe { libc::adjtimex(&mut tx) };
        if state < 0 {
            return None;
        }
        Some(KernelClock {
            synchronized: state != libc::TIME_ERROR && tx.status & libc::STA_UNSYNC == 0,
            max_error_us: tx.maxerror as i64,
            est_error_us: tx.esterror as i64,
        })
    }
}

/// UNIX time (s) no later than the build of this binary: `SOURCE_DATE_EPOCH` when the build
/// set it, else the time the build script ran. A wall clock before it is certainly wrong.
pub const BUILD_UNIX_S: u64 = match u64::from_str_radix(env!("RIMS_BUILD_UNIX_S"), 10) {
    Ok(s) => s,
    Err(_) => 0,
};

/// Whether the wall clock can name files and be believed, as judged at start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockTrust {
    /// Synchronised by a time service and not before the build date.
    Synchronized,
    /// The kernel says no time service disciplines the clock (`STA_UNSYNC`): it is whatever
    /// the machine booted with.
    Unsynchronized,
    /// Earlier than the build of this binary: certainly wrong.
    BeforeBuild,
    /// The kernel's state could not be read; after the build date, but unverified.
    Unknown,
}

impl ClockTrust {
    /// Name in `status`, the log and the run record.
    pub fn name(self) -> &'static str {
        match self {
            ClockTrust::Synchronized => "synchronized",
            ClockTrust::Unsynchronized => "unsynchronized",
            ClockTrust::BeforeBuild => "before_build",
            ClockTrust::Unknown => "unknown",
        }
    }
}

/// The wall clock's state at start, recorded in the run record and shown by `status`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ClockState {
    /// The verdict.
    pub trust: ClockTrust,
    /// The wall clock when it was read, ns since the UNIX epoch (the recording's time base).
    pub wall_ns: u64,
    /// [`BUILD_UNIX_S`].
    pub build_unix_s: u64,
    /// The kernel's state, when it could be read.
    pub kernel: Option<KernelClock>,
}

impl ClockState {
    /// Judge a wall-clock reading from the kernel's state and the build date.
    pub fn judge(wall_ns: u64, kernel: Option<KernelClock>, build_unix_s: u64) -> ClockState {
        let trust = if wall_ns / 1_000_000_000 < build_unix_s {
            ClockTrust::BeforeBuild
        } else {
            match kernel {
                Some(k) if k.synchronized => ClockTrust::Synchronized,
                Some(_) => ClockTrust::Unsynchronized,
                None => ClockTrust::Unknown,
            }
        };
        ClockState {
            trust,
            wall_ns,
            build_unix_s,
            kernel,
        }
    }

    /// The system clock's state as the daemon found it at start (read once, at the same
    /// moment as the recording's clock base; never waits).
    pub fn at_start() -> ClockState {
        static STATE: OnceLock<ClockState> = OnceLock::new();
        *STATE.get_or_init(|| {
            let wall_ns = global().to_host(0).0;
            ClockState::judge(wall_ns, kernel_clock(), BUILD_UNIX_S)
        })
    }

    /// Whether file names and the run record may use the date.
    pub fn dates_trusted(&self) -> bool {
        self.trust == ClockTrust::Synchronized
    }

    /// One line for the log and `status`.
    pub fn describe(&self) -> String {
        match self.trust {
            ClockTrust::Synchronized => "system clock synchronized".into(),
            ClockTrust::Unsynchronized => format!(
                "system clock NOT synchronized (no time service has set it; max error {}): dates may be wrong, files are named by run number",
                self.kernel.map_or("unknown".into(), |k| format!("{:.1} s", k.max_error_us as f64 * 1e-6))
            ),
            ClockTrust::BeforeBuild => format!(
                "system clock is before this build ({} s < {} s since 1970): dates are wrong, files are named by run number",
                self.wall_ns / 1_000_000_000,
                self.build_unix_s
            ),
            ClockTrust::Unknown => {
                "system clock state unknown (adjtimex refused): dates unverified, files are named by run number".into()
            }
        }
    }

    /// The state as JSON (for `status` and the run record).
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).unwrap_or_default();
        v["wall_offset_ns"] = serde_json::json!(wall_offset_ns());
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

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

    /// A clock whose wall time the test steps.
    struct Fake {
        mono: Cell<u64>,
        wall_minus_mono: Cell<i64>,
    }

    impl ClockSource for &Fake {
        fn monotonic_ns(&self) -> u64 {
            self.mono.get()
        }
        fn wall_ns(&self) -> u64 {
            (self.mono.get() as i64 + self.wall_minus_mono.get()) as u64
        }
    }

    /// NTP arriving late steps the wall clock by an hour, forward and back: the host stamps
    /// of a 1 kHz stream (through the daemon's [`crate::stamp::Stamper`], as `header.stamp`
    /// is made) keep their 1 ms spacing and never run backwards; the step shows up only in
    /// [`HostClock::wall_offset_ns`].
    #[test]
    fn wall_clock_steps_do_not_move_stamps() {
        let fake = Fake {
            mono: Cell::new(77_000_000_000),
            wall_minus_mono: Cell::new(1_700_000_000_000_000_000),
        };
        let clock = HostClock::new(&fake);
        let t0 = clock.now().0;
        let mut stamper = crate::stamp::Stamper::new(1000.0);
        let mut last = None::<u64>;
        let mut worst_spacing_error = 0u64;
        for k in 0..30_000u64 {
            match k {
                10_000 => fake
                    .wall_minus_mono
                    .set(fake.wall_minus_mono.get() + 3_600_000_000_000),
                20_000 => fake
                    .wall_minus_mono
                    .set(fake.wall_minus_mono.get() - 7_200_000_000_000),
                _ => {}
            }
            fake.mono.set(77_000_000_000 + k * 1_000_000 + 200_000);
            let stamp = clock.to_host(stamper.stamp(clock.monotonic_ns(), Some((k * 1000) as u32)));
            if let Some(prev) = last {
                assert!(stamp.0 > prev, "stamp ran backwards at sample {k}");
                worst_spacing_error = worst_spacing_error.max((stamp.0 - prev).abs_diff(1_000_000));
            }
            last = Some(stamp.0);
        }
        assert!(worst_spacing_error < 50_000, "{worst_spacing_error} ns");
        let end = clock.now().0;
        assert!((end - t0).abs_diff(30_000 * 1_000_000) < 1_000_000);
        assert!((clock.wall_offset_ns() + 3_600_000_000_000).abs() <= 1);
    }

    #[test]
    fn trust_is_judged_from_kernel_state_and_build_date() {
        let build = 1_780_000_000;
        let synced = KernelClock {
            synchronized: true,
            max_error_us: 20_000,
            est_error_us: 1_000,
        };
        let free = KernelClock {
            synchronized: false,
            max_error_us: 16_000_000,
            est_error_us: 16_000_000,
        };
        let after = (build + 86_400) * 1_000_000_000;
        let before = (build - 86_400) * 1_000_000_000;
        let judge = |w, k| ClockState::judge(w, k, build).trust;
        assert_eq!(judge(after, Some(synced)), ClockTrust::Synchronized);
        assert_eq!(judge(after, Some(free)), ClockTrust::Unsynchronized);
        assert_eq!(judge(after, None), ClockTrust::Unknown);
        // A clock before the build is wrong whatever the kernel thinks of it.
        assert_eq!(judge(before, Some(synced)), ClockTrust::BeforeBuild);
        assert_eq!(judge(0, None), ClockTrust::BeforeBuild);
        assert!(ClockState::judge(after, Some(synced), build).dates_trusted());
        for (w, k) in [(after, Some(free)), (after, None), (before, Some(synced))] {
            let s = ClockState::judge(w, k, build);
            assert!(!s.dates_trusted());
            assert!(s.describe().contains("run number"), "{}", s.describe());
        }
        let j = serde_json::to_value(ClockState::judge(after, Some(free), build)).unwrap();
        assert_eq!(j["trust"], "unsynchronized");
        assert_eq!(j["kernel"]["synchronized"], false);
    }

    /// The real kernel answers (outside a seccomp filter) and the build date is plausible.
    #[test]
    fn kernel_state_is_readable() {
        const { assert!(BUILD_UNIX_S > 1_700_000_000) };
        let k = kernel_clock().expect("adjtimex(modes=0) needs no privilege");
        assert!(k.max_error_us >= 0, "{k:?}");
        let s = ClockState::at_start();
        assert_ne!(s.trust, ClockTrust::BeforeBuild, "{s:?}");
    }
}
