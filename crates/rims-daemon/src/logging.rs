//! Where the daemon's log goes: the systemd journal when systemd connected stderr to it
//! (`JOURNAL_STREAM` names stderr's device and inode), so every event keeps its priority
//! (`journalctl -u rims-daemon -p warning` shows warnings and errors); plain text on stderr
//! anywhere else. `RIMS_LOG` filters (`tracing_subscriber::EnvFilter` syntax, default `info`).
//!
//! Priorities in the journal (`tracing-journald`'s mapping): error 3 (err), warn 4
//! (warning), info 5 (notice), debug 6 (info), trace 7 (debug).

use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::EnvFilter;

/// Where the log goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sink {
    /// The systemd journal's native protocol (structured, with priorities).
    Journal,
    /// Text lines on stderr.
    Stderr,
}

/// `JOURNAL_STREAM` (`"DEVICE:INODE"`, decimal) as systemd sets it for a service whose
/// stdout/stderr go to the journal.
pub fn parse_journal_stream(value: &str) -> Option<(u64, u64)> {
    let (dev, ino) = value.trim().split_once(':')?;
    Some((dev.parse().ok()?, ino.parse().ok()?))
}

/// Choose the sink: the journal only if `JOURNAL_STREAM` is set *and* names the stream
/// stderr really is (`stderr_dev_ino`), as `sd_journal_stream_fd(3)` advises — a child
/// whose stderr was redirected must not log to the journal behind the redirection.
pub fn choose(journal_stream: Option<&str>, stderr_dev_ino: Option<(u64, u64)>) -> Sink {
    match (
        journal_stream.and_then(parse_journal_stream),
        stderr_dev_ino,
    ) {
        (Some(named), Some(actual)) if named == actual => Sink::Journal,
        _ => Sink::Stderr,
    }
}

/// Device and inode of this process's stderr.
pub fn stderr_dev_ino() -> Option<(u64, u64)> {
    let st = rustix::fs::fstat(std::io::stderr()).ok()?;
    Some((st.st_dev as u64, st.st_ino as u64))
}

/// Install the global subscriber for the environment the process runs in; returns the sink
/// chosen. If the journal was chosen but its socket refuses, the log goes to stderr (which
/// systemd also reads) and says so.
pub fn init() -> Sink {
    let filter = || EnvFilter::try_from_env("RIMS_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let stream = std::env::var("JOURNAL_STREAM").ok();
    let mut journal_error = None;
    if choose(stream.as_deref(), stderr_dev_ino()) == Sink::Journal {
        match tracing_journald::layer() {
            Ok(layer) => {
                tracing_subscriber::registry()
                    .with(filter())
                    .with(layer.with_syslog_identifier("rims-daemon".into()))
                    .init();
                return Sink::Journal;
            }
            Err(e) => journal_error = Some(e),
        }
    }
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(filter())
        .init();
    if let Some(e) = journal_error {
        tracing::warn!("JOURNAL_STREAM is set but the journal refused ({e}); logging to stderr");
    }
    Sink::Stderr
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journal_only_when_stderr_is_the_named_stream() {
        assert_eq!(parse_journal_stream("8:12345"), Some((8, 12345)));
        assert_eq!(parse_journal_stream(" 0:1\n"), Some((0, 1)));
        for bad in ["", "8", "8:", ":1", "a:b", "8:1:2"] {
            assert_eq!(parse_journal_stream(bad), None, "{bad:?}");
        }
        let here = Some((8, 12345));
        assert_eq!(choose(Some("8:12345"), here), Sink::Journal);
        // Not under systemd, or stderr redirected elsewhere, or unknown: stderr.
        assert_eq!(choose(None, here), Sink::Stderr);
        assert_eq!(choose(Some("8:999"), here), Sink::Stderr);
        assert_eq!(choose(Some("8:12345"), None), Sink::Stderr);
        assert_eq!(choose(Some("garbage"), here), Sink::Stderr);
        // The real stderr has a device and inode to compare.
        assert!(stderr_dev_ino().is_some());
    }
}
