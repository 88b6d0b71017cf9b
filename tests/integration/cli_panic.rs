//! A panic anywhere in `rims-cli` is a bug: it exits with code 1 (not Rust's 101) and one
//! line on stderr that says so and where it happened. The trigger is the debug build's
//! `RIMS_CLI_DEBUG_PANIC` (a real `panic!` in `main`'s `run`; release builds ignore it, and
//! then the test checks that they do).
//!
//! A closed stdout pipe (`rims-cli ... | head -0`) is not a bug: `println!` panics there,
//! and the process exits quietly with 141 (what a shell reports for `SIGPIPE`). The pipe's
//! reading end is closed before the process starts, so the first write fails.

use crate::common;

use std::process::{Command, Output, Stdio};

const FILTER: [&str; 10] = [
    "filter", "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "0.8", "1.25",
];

/// `rims-cli filter ...` with `env` set and stdout into `stdout`.
fn filter(env: Option<(&str, &str)>, stdout: Stdio) -> Output {
    let mut cmd = Command::new(common::cli());
    cmd.args(FILTER)
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .env_remove("RIMS_CLI_DEBUG_PANIC")
        .stdout(stdout)
        .stderr(Stdio::piped());
    if let Some((k, v)) = env {
        cmd.env(k, v);
    }
    cmd.output().expect("run rims-cli")
}

#[test]
fn a_panic_exits_with_code_1_and_names_a_bug() {
    let out = filter(Some(("RIMS_CLI_DEBUG_PANIC", "1")), Stdio::null());
    let stderr = common::text(&out.stderr);
    if !cfg!(debug_assertions) {
        // release builds (the test's profile is the binary's) have no trigger
        assert_eq!(out.status.code(), Some(0), "{stderr}");
        assert!(stderr.is_empty(), "{stderr}");
        return;
    }
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with("rims-cli: internal error (a bug in rims-cli"),
        "{stderr}"
    );
    assert!(stderr.contains("panicked at "), "{stderr}");
    assert!(stderr.contains("RIMS_CLI_DEBUG_PANIC is set"), "{stderr}");
    assert!(
        !stderr.contains("RUST_BACKTRACE"),
        "Rust's default hook ran: {stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
}

#[test]
fn a_closed_stdout_pipe_exits_quietly_with_141() {
    let (reader, writer) = rustix::pipe::pipe().expect("pipe");
    drop(reader);
    let out = filter(None, Stdio::from(writer));
    let stderr = common::text(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{stderr}");
    assert!(stderr.is_empty(), "{stderr}");
}
