//! Shared by the process-level tests: the workspace's binaries, built once per test binary.
//!
//! Every test builds them with the same command, `cargo build --workspace --bins --examples`
//! (the same profile as the test), so the feature set is the same everywhere and, after the
//! first test binary (or `.ci/run`'s pre-build), the build is a no-op. `--examples` makes
//! cargo resolve features with the dev-dependencies, as `cargo test --workspace` does: the
//! libraries the tests were built with are reused, and only the binaries the test build did
//! not make (`rims-cli`, `rims-bridge`) are compiled. Without it the dev-dependencies' extra
//! features (e.g. serde's `alloc`) give every workspace library a second build.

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
        cmd.args(["build", "--quiet", "--workspace", "--bins", "--examples"])
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        if profile_dir.ends_with("release") {
            cmd.arg("--release");
        }
        let status = cmd.status().expect("run cargo build");
        assert!(
            status.success(),
            "cargo build --workspace --bins --examples failed"
        );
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

/// The Python interpreter of the tests' checks against independent implementations (the
/// `mcap` / `mcap_ros2` interop, the independent simulator, ...), with every package of
/// `scripts/requirements-test.txt`.
///
/// * `$RIMS_PYTHON` if set (an interpreter you provide; nothing is installed into it);
/// * otherwise the venv `target/py-venv`, which `scripts/py-venv` creates on first use (once
///   per process here, under a file lock across processes) and re-creates when the list
///   changes. If it cannot, the calling test FAILS with the script's message, which says
///   what is missing.
///
/// `None` only for the deliberate opt-out `RIMS_SKIP_PYTHON=1` (refused under `CI=true`): the
/// calling check is then skipped, and every skip prints one line, with the running count,
/// to the terminal (not to the captured test output).
#[allow(dead_code)] // not every test binary talks to Python
pub fn python() -> Option<String> {
    if std::env::var_os("RIMS_SKIP_PYTHON").is_some_and(|v| v == "1") {
        assert!(
            !std::env::var("CI").is_ok_and(|v| v == "true"),
            "RIMS_SKIP_PYTHON=1 is not allowed under CI=true: CI runs every Python check"
        );
        record_python_skip();
        return None;
    }
    static PYTHON: OnceLock<Result<String, String>> = OnceLock::new();
    match PYTHON.get_or_init(find_or_bootstrap_python) {
        Ok(py) => Some(py.clone()),
        Err(msg) => panic!("{msg}"),
    }
}

/// `$RIMS_PYTHON`, or the venv that `scripts/py-venv` keeps in `target/py-venv`.
fn find_or_bootstrap_python() -> Result<String, String> {
    if let Ok(py) = std::env::var("RIMS_PYTHON") {
        return match Command::new(&py).args(["-c", ""]).status() {
            Ok(s) if s.success() => Ok(py),
            Ok(s) => Err(format!("RIMS_PYTHON={py} does not run ({s})")),
            Err(e) => Err(format!("RIMS_PYTHON={py} cannot be started: {e}")),
        };
    }
    // The integration tests' scratch folder is `<target dir>/tmp`.
    let target = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("CARGO_TARGET_TMPDIR is <target>/tmp");
    let venv = target.join("py-venv");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/py-venv");
    // stderr goes to the terminal: the first run shows what it installs.
    let out = Command::new("bash")
        .arg(&script)
        .arg(&venv)
        .stderr(std::process::Stdio::inherit())
        .output()
        .map_err(|e| format!("cannot run bash {}: {e}", script.display()))?;
    if !out.status.success() {
        return Err(format!(
            "the Python checks need the venv of scripts/requirements-test.txt and \
             `scripts/py-venv {}` failed ({}); its last line above says what is missing \
             (RIMS_SKIP_PYTHON=1 skips these checks deliberately)",
            venv.display(),
            out.status
        ));
    }
    let py = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if py.is_empty() {
        return Err(format!(
            "scripts/py-venv {} printed no interpreter",
            venv.display()
        ));
    }
    Ok(py)
}

/// Count one deliberately skipped Python check and say so on the terminal.
fn record_python_skip() {
    use std::io::Write;
    use std::sync::atomic::{AtomicUsize, Ordering};
    static SKIPPED: AtomicUsize = AtomicUsize::new(0);
    let n = SKIPPED.fetch_add(1, Ordering::SeqCst) + 1;
    let thread = std::thread::current();
    let test = thread.name().unwrap_or("a test");
    // Written to the process's stderr directly: `eprintln!` would be captured by the
    // test harness and shown only for failing tests.
    let _ = writeln!(
        std::io::stderr().lock(),
        "RIMS_SKIP_PYTHON=1: skipped the Python check of {test} ({n} Python check{} skipped \
         so far by this test binary)",
        if n == 1 { "" } else { "s" }
    );
}

/// The default scenario with the slow sensor dynamics (bias random walk, warm-up drift,
/// scale random walk, rotation-correlated z scale) switched off and no Earth rate: what is
/// left is the static error model to recover, white noise and quantisation.
pub fn static_errors_scenario() -> rims_sim::Scenario {
    let mut s = rims_sim::Scenario::default();
    s.earth.enabled = false;
    let g = &mut s.errors.gyro;
    g.bias_random_walk_deg_s_sqrt_s = 0.0;
    g.warmup_bias_deg_s = 0.0;
    g.scale_random_walk_sqrt_s = 0.0;
    g.rotation_scale_z = 0.0;
    let a = &mut s.errors.accel;
    a.bias_random_walk_ug_sqrt_s = 0.0;
    a.warmup_bias_mg = 0.0;
    a.scale_random_walk_sqrt_s = 0.0;
    s
}
