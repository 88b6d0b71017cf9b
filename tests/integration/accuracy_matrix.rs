//! The CI subset of the accuracy matrix (`docs/accuracy.md`, issue 14).
//!
//! A few cells of `scripts/accuracy_matrix.py` — the paper scenario, platform-rate steps, the
//! HiPNUC CH104 noise replayed from `../shared/real-data/static`, and the combination
//! of independent gyro residuals with a swinging platform rate — at two seeds, without the
//! noise floor: the independent simulator writes each recording, `rims-cli analyze` (this
//! build) and the plain reference `scripts/reference_paper.py` process it, and the driver
//! scores the targets. The cells, seeds and the expected outcome of every check are in
//! `tests/integration/accuracy_subset.json`, which `docs/accuracy.md` also lists:
//!
//! * a check listed without `missed_measured` (or not listed) must meet its issue-14 target;
//! * a check with `missed_measured` misses its target today: its value must stay within
//!   `regression_factor` (1.25) times that measured value, and the assertion names the
//!   target it misses.
//!
//! The real-noise cell needs the static captures (`$RIMS_REAL_DATA`, else
//! `<repo>/../shared/real-data`): missing, the test fails under `CI=true` and is skipped with
//! a note elsewhere. Python is `common::python()`.

use crate::common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The real-data directory, or `None` (after a note) when it is missing outside CI.
fn real_data_dir() -> Option<PathBuf> {
    let root = std::env::var_os("RIMS_REAL_DATA").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/real-data"),
        PathBuf::from,
    );
    if root.join("static/hipnuc_ch104_static_100hz.mat").exists() {
        return Some(root);
    }
    assert!(
        !std::env::var("CI").is_ok_and(|v| v == "true"),
        "real data {} (static/hipnuc_ch104_static_100hz.mat) is missing (required under CI=true)",
        root.display()
    );
    eprintln!("note: {} is missing; test skipped", root.display());
    None
}

/// The expectation of one check: `None` = the target is met; `Some(v)` = missed today with
/// the measured value `v`.
fn expectation<'a>(spec: &'a Value, cell: &str, check: &Value) -> Option<&'a Value> {
    spec["checks"].as_array().unwrap().iter().find(|e| {
        e["cell"] == cell
            && e["method"] == check["method"]
            && e["metric"] == check["metric"]
            && e["what"] == check["what"]
    })
}

#[test]
fn accuracy_matrix_ci_subset_meets_or_holds_its_targets() {
    let Some(py) = common::python() else {
        return;
    };
    let Some(real) = real_data_dir() else {
        return;
    };
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let spec: Value = serde_json::from_str(
        &std::fs::read_to_string(repo.join("tests/integration/accuracy_subset.json")).unwrap(),
    )
    .unwrap();
    let cells: Vec<&str> = spec["cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let seeds: Vec<String> = spec["seeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap().to_string())
        .collect();
    let factor = spec["regression_factor"].as_f64().unwrap();
    assert!(factor > 1.0 && factor <= 1.3, "regression_factor {factor}");

    let work = Path::new(env!("CARGO_TARGET_TMPDIR")).join("accuracy-subset");
    let _ = std::fs::remove_dir_all(&work);
    std::fs::create_dir_all(&work).unwrap();
    let out_stem = work.join("subset");
    let out = Command::new(&py)
        .arg(repo.join("scripts/accuracy_matrix.py"))
        .args(["--cells", &cells.join(",")])
        .args(["--seeds", &seeds.join(",")])
        .args(["--no-build", "--no-floor", "--jobs", "2"])
        .arg("--rims-cli")
        .arg(common::cli())
        .arg("--work")
        .arg(&work)
        .arg("--out")
        .arg(&out_stem)
        .env("RIMS_REAL_DATA", &real)
        .output()
        .expect("run scripts/accuracy_matrix.py");
    assert!(
        out.status.success(),
        "accuracy_matrix.py failed ({:?}):\n{}",
        out.status,
        common::text(&out.stderr)
    );
    let result: Value =
        serde_json::from_str(&std::fs::read_to_string(work.join("subset.json")).unwrap()).unwrap();

    let mut failures = Vec::new();
    let mut n_checks = 0;
    for cell in result["cells"].as_array().unwrap() {
        let name = cell["name"].as_str().unwrap();
        let errors = cell["errors"].as_array().unwrap();
        assert!(errors.is_empty(), "cell {name}: {errors:?}");
        for check in cell["checks"].as_array().unwrap() {
            n_checks += 1;
            let text = check["check"].as_str().unwrap();
            let met = check["met"].as_bool().unwrap();
            let missed =
                expectation(&spec, name, check).and_then(|e| e["missed_measured"].as_f64());
            match missed {
                None if !met => failures.push(format!(
                    "{name} {}: issue-14 target missed: {text}",
                    check["method"]
                )),
                None => {}
                Some(measured) => {
                    let value = check["value"].as_f64().unwrap_or(f64::INFINITY);
                    let bound = factor * measured;
                    if value > bound {
                        failures.push(format!(
                            "{name} {}: {} {value:.4e} > regression bound {bound:.4e} \
                             ({factor} x {measured:.4e}); the issue-14 target it misses: {text}",
                            check["method"], check["metric"]
                        ));
                    }
                }
            }
        }
    }
    assert!(n_checks >= 4 * cells.len(), "only {n_checks} checks ran");
    assert!(
        failures.is_empty(),
        "accuracy-matrix CI subset ({} of {n_checks} checks failed; see docs/accuracy.md, \
         tests/integration/accuracy_subset.json):\n{}",
        failures.len(),
        failures.join("\n")
    );
}
