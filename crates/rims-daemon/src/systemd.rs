//! systemd integration (`Type=notify`): READY once the ports are open and the platforms are
//! at rate, watchdog pings from the writer loop, STOPPING on SIGTERM, STATUS lines. Outside
//! systemd (`NOTIFY_SOCKET` unset) every call is a no-op.

use sd_notify::NotifyState;
use std::time::{Duration, Instant};

/// Tell systemd the service is up.
pub fn ready(status: &str) {
    notify(&[NotifyState::Ready, NotifyState::Status(status)]);
}

/// Tell systemd the service is shutting down.
pub fn stopping(status: &str) {
    notify(&[NotifyState::Stopping, NotifyState::Status(status)]);
}

/// Update the one-line status shown by `systemctl status`.
pub fn status(status: &str) {
    notify(&[NotifyState::Status(status)]);
}

fn notify(states: &[NotifyState]) {
    if std::env::var_os("NOTIFY_SOCKET").is_none() {
        return;
    }
    if let Err(e) = sd_notify::notify(states) {
        tracing::debug!("sd_notify: {e}");
    }
}

/// Watchdog pinger: call [`Watchdog::tick`] from the writer loop; it pings at a quarter of
/// `WATCHDOG_USEC` (if systemd asked for a watchdog at all).
pub struct Watchdog {
    period: Option<Duration>,
    last: Instant,
}

impl Watchdog {
    /// Read the watchdog period from the environment.
    pub fn from_env() -> Self {
        let period = if std::env::var_os("NOTIFY_SOCKET").is_some() {
            sd_notify::watchdog_enabled().map(|d| d / 4)
        } else {
            None
        };
        if let Some(p) = period {
            tracing::info!("systemd watchdog: pinging every {:.3} s", p.as_secs_f64());
        }
        Self {
            period,
            last: Instant::now(),
        }
    }

    /// Ping if due.
    #[inline]
    pub fn tick(&mut self) {
        if let Some(p) = self.period {
            if self.last.elapsed() >= p {
                self.last = Instant::now();
                notify(&[NotifyState::Watchdog]);
            }
        }
    }
}
