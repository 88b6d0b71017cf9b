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

use std::fmt;
use std::process::ExitCode;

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

/// Print the error chain on one line to stderr and turn it into the exit code.
pub fn report(err: &anyhow::Error) -> ExitCode {
    let failure = err
        .chain()
        .find_map(|e| e.downcast_ref::<Tagged>())
        .map_or(Failure::Internal, |t| t.failure);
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
/// default text. `main` catches the unwinding and exits with code 1.
pub fn install_panic_hook() {
    std::panic::set_hook(Box::new(|info| {
        let what = info
            .payload()
            .downcast_ref::<&str>()
            .copied()
            .or_else(|| info.payload().downcast_ref::<String>().map(String::as_str))
            .unwrap_or("(no message)");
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
