//! `rims-cli demo` end to end: the README's first command.

use crate::common;

use std::path::PathBuf;
use std::process::Command;

/// The `rims-cli` binary of this build.
fn cli() -> PathBuf {
    common::bin("rims-cli")
}

#[test]
fn demo_writes_the_folder_and_prints_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("rims-demo");
    let out = Command::new(cli())
        .args(["demo", "--out", out_dir.to_str().unwrap()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout: {stdout}\nstderr: {stderr}");
    for f in ["run.mcap", "truth.csv", "report.html", "analysis.json"] {
        let p = out_dir.join(f);
        assert!(p.is_file(), "{f} missing");
        assert!(std::fs::metadata(&p).unwrap().len() > 100, "{f} is empty");
    }
    for name in ["zupt", "rims_single", "rims_pair", "encoder", "fused"] {
        assert!(stdout.contains(name), "{name} missing from\n{stdout}");
    }
    assert!(stdout.contains("report.html"), "{stdout}");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("analysis.json")).unwrap()).unwrap();
    assert_eq!(
        v["methods"].as_array().unwrap().len(),
        5,
        "{}",
        v["skipped_methods"]
    );
    let truth = std::fs::read_to_string(out_dir.join("truth.csv")).unwrap();
    assert!(truth.starts_with("t_ns,x_m,y_m,heading_rad,distance_m,speed_m_s\n"));
    assert!(truth.lines().count() > 1000);
    // The recording is a recording: analyze reads it back.
    let again = Command::new(cli())
        .args([
            "analyze",
            out_dir.join("run.mcap").to_str().unwrap(),
            "--json",
        ])
        .output()
        .unwrap();
    assert!(again.status.success());
    let w: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(w["methods"], v["methods"]);
}
