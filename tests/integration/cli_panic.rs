//! A panic anywhere in `rims-cli` is a bug: it exits with code 1 (not Rust's 101) and one
//! line on stderr that says so and where it happened.
//!
//! The trigger is a real one: `println!` panics when stdout is a pipe whose reading end is
//! closed (`rims-cli filter ... | head -0`), and `filter` prints its table with `println!`.
//! The pipe's reading end is closed before the process starts, so the first write fails.

use crate::common;

use std::process::{Command, Stdio};

#[test]
fn a_panic_exits_with_code_1_and_names_a_bug() {
    let (reader, writer) = rustix::pipe::pipe().expect("pipe");
    drop(reader);
    let out = Command::new(common::cli())
        .args([
            "filter", "--type", "bandstop", "--order", "4", "--fs", "100", "--band", "0.8", "1.25",
        ])
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .stdout(Stdio::from(writer))
        .stderr(Stdio::piped())
        .output()
        .expect("run rims-cli");
    let stderr = common::text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.starts_with("rims-cli: internal error (a bug in rims-cli"),
        "{stderr}"
    );
    assert!(stderr.contains("panicked at "), "{stderr}");
    assert!(stderr.contains("Broken pipe"), "{stderr}");
    assert!(
        !stderr.contains("RUST_BACKTRACE"),
        "Rust's default hook ran: {stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
}
