//! The one place that maps an outcome to a process exit code.
//!
//! | code | meaning |
//! |---|---|
//! | 0 | success |
//! | 1 | internal or I/O failure not covered below (e.g. cannot write an output file); also a panic, which is a bug of `rims-cli` and says so |
//! | 2 | bad command-line usage or argument values (also clap's own usage errors) |
//! | 3 | an input file cannot be read or is not a valid recording (not MCAP, wrong schema, missing required channel) |
//! | 4 | a setup or scenario file is invalid (syntax error, missing key, unusable value) |
//! | 5 | the data cannot support the request (e.g. calibration positions do not span 3D) |
//! | 6 | the daemon cannot be reached or refused the request (`status`, `mark`) |
//! | 141 | stdout's reader went away (`rims-cli analyze x.mcap \| head -1`): the process stops quietly, with the status a shell gives a process ended by `SIGPIPE` (128 + 13), so that `set -o pipefail` still sees the output was cut; partial output files are removed as on any failure |

use std::fmt;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};

/// The exit status when stdout's reader has gone away (a closed pipe): 128 + `SIGPIPE`.
pub const BROKEN_PIPE_CODE: u8 = 141;

/// Set by the panic hook when the panic is `print!`'s failure on a closed stdout pipe.
static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Whether a panic (already caught) was `print!` failing on a closed stdout pipe, not a bug.
pub fn stdout_closed() -> bool {
    STDOUT_CLOSED.load(Ordering::Relaxed)
}

/// Whether a panic message is the standard library's `print!` failing on a closed pipe.
fn is_stdout_broken_pipe(message: &str) -> bool {
    message.starts_with("failed printing to stdout") && message.contains("Broken pipe")
}

/// Whether an untagged error comes from writing into a closed pipe (stdout's reader went
/// away): an [`std::io::ErrorKind::BrokenPipe`] anywhere in its chain.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// Categories of failure, each with its exit code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// Code 1.
    Internal,
    /// Code 2.
    Usage,
    /// Code 3.
    Input,
    /// Code 4.
    Setup,
    /// Code 5.
    Data,
    /// Code 6.
    Daemon,
}

impl Failure {
    /// The process exit code.
    pub fn code(self) -> u8 {
        match self {
            Failure::Internal => 1,
            Failure::Usage => 2,
            Failure::Input => 3,
            Failure::Setup => 4,
            Failure::Data => 5,
            Failure::Daemon => 6,
        }
    }
}

/// An error tagged with its [`Failure`] category. Attach it with [`fail`] or
/// [`WithFailure::failure`]; untagged errors exit with code 1.
#[derive(Debug)]
pub struct Tagged {
    /// The category.
    pub failure: Failure,
    /// The message.
    pub message: String,
}

impl fmt::Display for Tagged {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Tagged {}

/// Build a tagged error.
pub fn fail(failure: Failure, message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(Tagged {
        failure,
        message: message.into(),
    })
}

/// Tag any error result with a failure category, keeping its message.
pub trait WithFailure<T> {
    /// Tag the error with `failure`.
    fn failure(self, failure: Failure) -> anyhow::Result<T>;
}

impl<T, E: fmt::Display> WithFailure<T> for Result<T, E> {
    fn failure(self, failure: Failure) -> anyhow::Result<T> {
        self.map_err(|e| fail(failure, e.to_string()))
    }
}

/// Print the error chain on one line to stderr and turn it into the exit code; an untagged
/// broken pipe (stdout's reader went away) exits quietly with [`BROKEN_PIPE_CODE`].
pub fn report(err: &anyhow::Error) -> ExitCode {
    let tagged = err.chain().find_map(|e| e.downcast_ref::<Tagged>());
    if tagged.is_none() && is_broken_pipe(err) {
        return ExitCode::from(BROKEN_PIPE_CODE);
    }
    let failure = tagged.map_or(Failure::Internal, |t| t.failure);
    let mut line = String::new();
    for (i, cause) in err.chain().enumerate() {
        if i > 0 {
            line.push_str(": ");
        }
        line.push_str(&cause.to_string());
    }
    eprintln!("rims-cli: error: {line}");
    ExitCode::from(failure.code())
}

/// Make every panic, on any thread, print one line that names it a bug of `rims-cli` (with
/// where it happened, and a backtrace when `RUST_BACKTRACE` asks for one) instead of Rust's
/// default text. `main` catches the unwinding and exits with code 1. The one panic that is
/// not a bug, `print!` on a closed stdout pipe, prints nothing and sets [`stdout_closed`]
/// (`main` exits with [`BROKEN_PIPE_CODE`]).
pub fn install_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let what = info
            .payload()
            .downcast_ref::<&str>()
            .copied()
            .or_else(|| info.payload().downcast_ref::<String>().map(String::as_str))
            .unwrap_or("(no message)");
        if is_stdout_broken_pipe(what) {
            STDOUT_CLOSED.store(true, Ordering::Relaxed);
            return;
        }
        let place = info
            .location()
            .map_or_else(String::new, |l| format!(" at {}:{}", l.file(), l.line()));
        eprintln!(
            "rims-cli: internal error (a bug in rims-cli; please report it with the command \
             line): panicked{place}: {what}"
        );
        let trace = std::backtrace::Backtrace::capture();
        if trace.status() == std::backtrace::BacktraceStatus::Captured {
            eprintln!("{trace}");
        }
    }));
}
