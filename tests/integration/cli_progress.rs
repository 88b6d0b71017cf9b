//! Progress of the long reading commands (`info`, `export`, `allan`, `calibrate`, as
//! `analyze`): shown on a terminal for a large recording (run under a pseudo-terminal with
//! util-linux `script`), never with `--quiet`, never when stderr is not a terminal.

use crate::common::{cli, run_cli, text};
use std::process::Command;

/// Run `rims-cli ARGS` with stdin, stdout and stderr on a pseudo-terminal; returns what the
/// terminal showed.
fn on_terminal(args: &[&str]) -> String {
    let line = std::iter::once(cli().display().to_string())
        .chain(args.iter().map(|a| a.to_string()))
        .collect::<Vec<_>>()
        .join(" ");
    let out = Command::new("script")
        .args(["-qec", &line, "/dev/null"])
        .output()
        .expect("run `script` (util-linux): the pseudo-terminal of this test");
    text(&out.stdout)
}

#[test]
fn long_reads_show_progress_on_a_terminal_only() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.mcap");
    // Above the 32 MiB threshold.
    let out = run_cli(&[
        "simulate",
        "--seed",
        "9",
        "--duration",
        "1000",
        "--rate",
        "200",
        "-q",
        "-o",
        big.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(std::fs::metadata(&big).unwrap().len() > 32 << 20);
    let b = big.to_str().unwrap();
    let csv = dir.path().join("e.csv");
    let toml = dir.path().join("imu.toml");
    let commands: [Vec<&str>; 4] = [
        vec!["info", b],
        vec!["export", b, "-t", "/encoder", "-o", csv.to_str().unwrap()],
        vec!["allan", b, "--imu", "1"],
        vec!["calibrate", b, "--imu", "1", "-o", toml.to_str().unwrap()],
    ];
    for args in &commands {
        let shown = on_terminal(args);
        assert!(
            shown.contains("reading") && shown.contains("messages"),
            "{args:?}: {shown}"
        );
        let mut quiet = args.clone();
        quiet.push("-q");
        assert!(!on_terminal(&quiet).contains("reading"), "{args:?} -q");
        let piped = run_cli(args);
        assert!(!text(&piped.stderr).contains("reading"), "{args:?} piped");
    }
}
