//! Process-level tests of `rims-cli analyze`: outputs, determinism, joining split runs and
//! every bad-input case of issue 5 (clear message, documented exit code, never a panic).

use crate::common;

use common::{run_cli, text};
use rims_record::{RecordingWriter, WriterOptions};
use rims_sim::{Scenario, SimEvent, Simulator};
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

/// `rims-cli analyze ARGS...`
fn run(args: &[&str]) -> Output {
    run_cli(&[&["analyze"], args].concat())
}

/// What to leave out of or change in a simulated recording.
#[derive(Clone, Copy, Default)]
struct Mods {
    no_encoder: bool,
    no_imu1: bool,
    no_imu2: bool,
    no_course: bool,
    /// Drop IMU2 samples between these times (s since the start).
    imu2_gap_s: Option<(f64, f64)>,
    /// Split into two files at this time (s since the start).
    split_at_s: Option<f64>,
}

/// Simulate the default paper scenario into `dir`, returning the file(s) written.
fn simulate(dir: &Path, name: &str, mods: Mods) -> Vec<PathBuf> {
    let scenario = Scenario::default();
    let mut sim = Simulator::new(&scenario, 7).unwrap();
    let mut setup = sim.setup();
    if mods.no_course {
        setup.course = None;
    }
    let toml = setup.to_toml_string();
    let start = sim.start_time();
    let paths: Vec<PathBuf> = match mods.split_at_s {
        Some(_) => vec![
            dir.join(format!("{name}.part1.mcap")),
            dir.join(format!("{name}.part2.mcap")),
        ],
        None => vec![dir.join(format!("{name}.mcap"))],
    };
    let mut writers: Vec<_> = paths
        .iter()
        .map(|p| RecordingWriter::create(p, &toml, WriterOptions::default()).unwrap())
        .collect();
    for ev in sim.by_ref() {
        let rel = ev.t().seconds_since(start);
        let w = match mods.split_at_s {
            Some(s) if rel >= s => &mut writers[1],
            _ => &mut writers[0],
        };
        match ev {
            SimEvent::Imu(imu, s) => {
                if imu == rims_core::sample::ImuId::Imu1 && mods.no_imu1 {
                    continue;
                }
                if imu == rims_core::sample::ImuId::Imu2 {
                    if mods.no_imu2 {
                        continue;
                    }
                    if let Some((a, b)) = mods.imu2_gap_s {
                        if rel >= a && rel < b {
                            continue;
                        }
                    }
                }
                w.write_imu(imu, &s, s.t).unwrap()
            }
            SimEvent::Encoder(s) if !mods.no_encoder => w.write_encoder(&s, s.t).unwrap(),
            SimEvent::Platforms(s) => w.write_platforms(&s, s.t).unwrap(),
            SimEvent::ControlPoint(s) => w.write_control_point(&s, s.t).unwrap(),
            _ => {}
        }
    }
    for w in writers {
        w.finish().unwrap();
    }
    paths
}

/// One plain recording shared by the tests of this binary.
fn plain() -> &'static (tempfile::TempDir, PathBuf) {
    static PLAIN: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    PLAIN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = simulate(dir.path(), "run", Mods::default()).remove(0);
        (dir, path)
    })
}

fn json_of(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "exit {:?}\nstderr: {}",
        out.status.code(),
        text(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&out.stdout)))
}

fn method<'a>(v: &'a serde_json::Value, name: &str) -> Option<&'a serde_json::Value> {
    v["methods"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
}

#[test]
fn table_json_and_trajectory_of_all_methods() {
    let (dir, run_path) = plain();
    let traj = dir.path().join("traj_all.csv");
    let out = run(&[run_path.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let table = text(&out.stdout);
    for name in ["zupt", "rims_single", "rims_pair", "encoder", "fused"] {
        assert!(table.contains(name), "{name} missing from\n{table}");
    }
    assert!(table.contains("mean δ (mm/m)"), "{table}");
    assert!(table.contains("Per control point"), "{table}");

    let out = run(&[
        run_path.to_str().unwrap(),
        "--json",
        "--trajectory",
        traj.to_str().unwrap(),
    ]);
    let v = json_of(&out);
    assert_eq!(v["schema_version"], 1);
    assert!(v["recording"]["imu_messages"]["imu1"].as_u64().unwrap() > 1000);
    assert!(v["warnings"].is_array());
    let pair = method(&v, "rims_pair").expect("rims_pair ran");
    assert!(pair["mean_relative_position_difference"].as_f64().unwrap() > 0.0);
    assert!(pair["heading_drift_deg_per_s"].is_number());
    assert!(pair["max_position_error_m"].as_f64().unwrap() > 0.0);
    let cps = pair["control_points"].as_array().unwrap();
    assert!(cps.len() >= 4, "{cps:?}");
    for key in [
        "id",
        "error_m",
        "travelled_m",
        "relative_position_difference",
    ] {
        assert!(cps[1].get(key).is_some(), "{key} missing in {}", cps[1]);
    }

    let csv = std::fs::read_to_string(&traj).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("method,t_ns,x_m,y_m,heading_rad"));
    let mut per_method = std::collections::BTreeMap::<String, Vec<u64>>::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 5, "{line}");
        for x in &f[2..] {
            assert!(x.parse::<f64>().unwrap().is_finite(), "{line}");
        }
        per_method
            .entry(f[0].to_string())
            .or_default()
            .push(f[1].parse().unwrap());
    }
    assert_eq!(per_method.len(), 5, "{:?}", per_method.keys());
    let start = v["recording"]["start_ns"].as_u64().unwrap();
    let end = v["recording"]["end_ns"].as_u64().unwrap();
    for (name, t) in &per_method {
        assert!(
            t.windows(2).all(|w| w[0] < w[1]),
            "{name} not in time order"
        );
        // At least 10 Hz, on the recording's clock.
        let span_s = (t[t.len() - 1] - t[0]) as f64 * 1e-9;
        assert!(
            t.len() as f64 >= 10.0 * span_s * 0.99,
            "{name}: {} rows over {span_s} s",
            t.len()
        );
        assert!(t[0] >= start - 1_000_000_000 && t[t.len() - 1] <= end + 1_000_000_000);
    }
}

#[test]
fn same_recording_twice_gives_identical_bytes() {
    let (dir, run_path) = plain();
    let mut outs = Vec::new();
    for k in 0..2 {
        let report = dir.path().join(format!("det{k}.html"));
        let traj = dir.path().join(format!("det{k}.csv"));
        let out = run(&[
            run_path.to_str().unwrap(),
            "--json",
            "--report",
            report.to_str().unwrap(),
            "--trajectory",
            traj.to_str().unwrap(),
        ]);
        assert!(out.status.success(), "{}", text(&out.stderr));
        outs.push((
            out.stdout,
            std::fs::read(&report).unwrap(),
            std::fs::read(&traj).unwrap(),
        ));
    }
    assert!(outs[0].0 == outs[1].0, "JSON differs");
    assert!(outs[0].1 == outs[1].1, "report differs");
    assert!(outs[0].2 == outs[1].2, "trajectory differs");
}

#[test]
fn methods_subset_and_unknown_method() {
    let (_dir, run_path) = plain();
    let v = json_of(&run(&[
        run_path.to_str().unwrap(),
        "--json",
        "--methods",
        "rims_pair,zupt",
    ]));
    let names: Vec<&str> = v["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["zupt", "rims_pair"]);

    let out = run(&[run_path.to_str().unwrap(), "--methods", "zupt,magic"]);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("unknown method `magic`"));
}

#[test]
fn split_run_is_joined_in_time_order() {
    let dir = tempfile::tempdir().unwrap();
    let parts = simulate(
        dir.path(),
        "split",
        Mods {
            split_at_s: Some(90.0),
            ..Mods::default()
        },
    );
    let (_d, whole) = plain();
    // Given in reverse order on purpose.
    let joined = json_of(&run(&[
        parts[1].to_str().unwrap(),
        parts[0].to_str().unwrap(),
        "--json",
    ]));
    let single = json_of(&run(&[whole.to_str().unwrap(), "--json"]));
    assert_eq!(
        joined["recording"]["files"][0].as_str().unwrap(),
        parts[0].to_str().unwrap()
    );
    assert_eq!(joined["methods"], single["methods"]);
    assert_eq!(
        joined["recording"]["imu_messages"],
        single["recording"]["imu_messages"]
    );
}

#[test]
fn not_mcap_is_input_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("notes.mcap");
    std::fs::write(&p, "these are my field notes, not a recording\n").unwrap();
    let out = run(&[p.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("not an MCAP recording"), "{err}");
    assert!(err.contains("notes.mcap"), "{err}");
    assert!(!err.contains("panicked"), "{err}");

    let out = run(&[dir.path().join("absent.mcap").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3));
    assert!(text(&out.stderr).contains("no such file"));
}

#[test]
fn truncated_recording_is_analysed_with_a_warning() {
    let (_d, whole) = plain();
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(whole).unwrap();
    let p = dir.path().join("cut.mcap");
    std::fs::write(&p, &bytes[..bytes.len() * 6 / 10]).unwrap();
    let out = run(&[p.to_str().unwrap(), "--json"]);
    let v = json_of(&out);
    let warnings = v["warnings"].to_string();
    assert!(
        warnings.contains("byte") || warnings.contains("truncat"),
        "no truncation warning in {warnings}"
    );
    assert!(
        text(&out.stderr).contains("warning"),
        "{}",
        text(&out.stderr)
    );
    assert!(method(&v, "rims_pair").is_some());
    let full = json_of(&run(&[whole.to_str().unwrap(), "--json"]));
    assert!(
        v["recording"]["imu_messages"]["imu1"].as_u64().unwrap()
            < full["recording"]["imu_messages"]["imu1"].as_u64().unwrap()
    );
}

#[test]
fn missing_channels_skip_the_methods_that_need_them() {
    let dir = tempfile::tempdir().unwrap();
    let p = simulate(
        dir.path(),
        "noenc",
        Mods {
            no_encoder: true,
            ..Mods::default()
        },
    )
    .remove(0);
    let v = json_of(&run(&[p.to_str().unwrap(), "--json"]));
    let skipped = v["skipped_methods"].as_array().unwrap();
    let enc = skipped
        .iter()
        .find(|s| s["name"] == "encoder")
        .expect("encoder skipped");
    assert!(enc["reason"].as_str().unwrap().contains("encoder"), "{enc}");
    assert!(method(&v, "rims_pair").is_some());
    assert!(method(&v, "zupt").is_some());

    let p = simulate(
        dir.path(),
        "noimu2",
        Mods {
            no_imu2: true,
            ..Mods::default()
        },
    )
    .remove(0);
    let out = run(&[p.to_str().unwrap(), "--json"]);
    let v = json_of(&out);
    let skipped: Vec<&str> = v["skipped_methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert!(skipped.contains(&"rims_pair"), "{skipped:?}");
    assert!(method(&v, "rims_single").is_some(), "{}", v["methods"]);

    // Without IMU1 nothing can run: a clear input error.
    let p = simulate(
        dir.path(),
        "noimu1",
        Mods {
            no_imu1: true,
            ..Mods::default()
        },
    )
    .remove(0);
    let out = run(&[p.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(3), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("/imu1/data_raw"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn causal_processing_is_labelled_and_differs_from_reprocessing() {
    let (_d, whole) = plain();
    let causal = json_of(&run(&[whole.to_str().unwrap(), "--json", "--causal"]));
    let offline = json_of(&run(&[whole.to_str().unwrap(), "--json"]));
    assert_eq!(causal["recording"]["processing"], "causal");
    assert_eq!(offline["recording"]["processing"], "zero-phase+smoother");
    assert!(method(&causal, "rims_pair").is_some());
    assert_ne!(causal["methods"], offline["methods"]);
}

#[test]
fn no_control_points_still_gives_trajectories() {
    let dir = tempfile::tempdir().unwrap();
    let p = simulate(
        dir.path(),
        "nocourse",
        Mods {
            no_course: true,
            ..Mods::default()
        },
    )
    .remove(0);
    let traj = dir.path().join("t.csv");
    let out = run(&[
        p.to_str().unwrap(),
        "--json",
        "--trajectory",
        traj.to_str().unwrap(),
    ]);
    let v = json_of(&out);
    let pair = method(&v, "rims_pair").unwrap();
    assert!(pair["mean_relative_position_difference"].is_null());
    assert!(
        pair["notes"].to_string().contains("control point"),
        "{}",
        pair["notes"]
    );
    let rows = std::fs::read_to_string(&traj).unwrap().lines().count();
    assert!(rows > 100, "{rows}");

    // The same recording with control points from a CSV gets its metrics back.
    let cps = dir.path().join("cps.csv");
    let setup = Simulator::new(&Scenario::default(), 7).unwrap().setup();
    let mut csv = String::from("id,x,y\n");
    for c in &setup.course.unwrap().control_points {
        csv.push_str(&format!("{},{},{}\n", c.id, c.x, c.y));
    }
    std::fs::write(&cps, csv).unwrap();
    let v = json_of(&run(&[
        p.to_str().unwrap(),
        "--json",
        "--control-points",
        cps.to_str().unwrap(),
    ]));
    assert!(method(&v, "rims_pair").unwrap()["mean_relative_position_difference"].is_number());

    std::fs::write(&cps, "id,x,y\n1,0,zero\n").unwrap();
    let out = run(&[
        p.to_str().unwrap(),
        "--control-points",
        cps.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(4));
    assert!(
        text(&out.stderr).contains("line 2"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn bad_setup_toml_names_line_column_and_key() {
    let (_d, whole) = plain();
    let dir = tempfile::tempdir().unwrap();
    let good = Simulator::new(&Scenario::default(), 7)
        .unwrap()
        .setup()
        .to_toml_string();
    let bad = dir.path().join("syntax.toml");
    std::fs::write(&bad, good.replacen(" = ", " = = ", 1)).unwrap();
    let out = run(&[whole.to_str().unwrap(), "--setup", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(4), "{}", text(&out.stderr));
    let err = text(&out.stderr);
    assert!(err.contains("line") && err.contains("column"), "{err}");
    assert!(err.contains("syntax.toml"), "{err}");

    let missing = dir.path().join("missing.toml");
    let without: String = good
        .lines()
        .filter(|l| !l.starts_with("steps_per_revolution"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(&missing, without).unwrap();
    let out = run(&[
        whole.to_str().unwrap(),
        "--setup",
        missing.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(4));
    assert!(
        text(&out.stderr).contains("steps_per_revolution"),
        "{}",
        text(&out.stderr)
    );

    // A good override is used and reported as the source.
    let ok = dir.path().join("ok.toml");
    std::fs::write(&ok, &good).unwrap();
    let v = json_of(&run(&[
        whole.to_str().unwrap(),
        "--json",
        "--setup",
        ok.to_str().unwrap(),
    ]));
    assert_eq!(v["recording"]["setup_source"], ok.to_str().unwrap());
}

#[test]
fn gap_in_one_imu_stream_is_reported() {
    let dir = tempfile::tempdir().unwrap();
    let p = simulate(
        dir.path(),
        "gap",
        Mods {
            imu2_gap_s: Some((60.0, 61.5)),
            ..Mods::default()
        },
    )
    .remove(0);
    let out = run(&[p.to_str().unwrap(), "--json"]);
    let v = json_of(&out);
    let w = v["warnings"].to_string();
    assert!(w.contains("gap of 1.5"), "{w}");
    assert!(w.contains("/imu2/data_raw"), "{w}");
    assert!(method(&v, "rims_pair").is_some());
}

#[test]
fn unwritable_output_is_a_clear_error() {
    let (_d, whole) = plain();
    let out = run(&[
        whole.to_str().unwrap(),
        "--report",
        "/nonexistent-dir/r.html",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("/nonexistent-dir"),
        "{}",
        text(&out.stderr)
    );
}
