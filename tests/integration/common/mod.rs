//! Shared by the process-level tests: the workspace's binaries, built once per test binary.
//!
//! Every test builds them with the same command, `cargo build --workspace --bins` (the same
//! profile as the test), so the feature set is the same everywhere and, after the first test
//! binary (or `.ci/run`'s pre-build), the build is a no-op.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// Path of the workspace binary `name` (`rims-cli`, `rims-daemon`, `rims-emulator`) of this
/// build profile, building all workspace binaries first if needed.
pub fn bin(name: &str) -> PathBuf {
    static PROFILE_DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = PROFILE_DIR.get_or_init(|| {
        let exe = std::env::current_exe().expect("test executable path");
        let profile_dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target/<profile>")
            .to_path_buf();
        let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
        cmd.args(["build", "--quiet", "--workspace", "--bins"])
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        if profile_dir.ends_with("release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(status.success(), "cargo build --workspace --bins failed");
        profile_dir
    });
    dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX))
}

/// The `rims-cli` binary of this build.
#[allow(dead_code)] // not every test binary runs rims-cli
pub fn cli() -> PathBuf {
    bin("rims-cli")
}

/// Run `rims-cli ARGS...` to completion.
#[allow(dead_code)] // not every test binary runs rims-cli
pub fn run_cli(args: &[&str]) -> Output {
    Command::new(cli())
        .args(args)
        .output()
        .expect("run rims-cli")
}

/// A process's stdout or stderr as text (lossy UTF-8).
#[allow(dead_code)] // not every test binary reads process output
pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The Python interpreter with `mcap` and `mcap_ros2`, or `None` (skip) outside CI.
/// `$RIMS_PYTHON` if set; otherwise `python3`, then the repository's `.venv` (as `.ci/run`
/// creates it).
#[allow(dead_code)] // not every test binary talks to Python
pub fn python() -> Option<String> {
    let candidates = match std::env::var("RIMS_PYTHON") {
        Ok(py) => vec![py],
        Err(_) => vec![
            "python3".to_string(),
            concat!(env!("CARGO_MANIFEST_DIR"), "/.venv/bin/python").to_string(),
        ],
    };
    for py in &candidates {
        let ok = Command::new(py)
            .args(["-c", "import mcap, mcap_ros2.decoder, mcap_ros2.writer"])
            .output()
            .is_ok_and(|o| o.status.success());
        if ok {
            return Some(py.clone());
        }
    }
    let msg = format!(
        "Python interop side missing: none of {candidates:?} can import mcap and mcap_ros2 \
         (set RIMS_PYTHON to a venv with `pip install mcap mcap-ros2-support`)"
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("{msg}");
    }
    eprintln!("SKIPPED (not in CI): {msg}");
    None
}
