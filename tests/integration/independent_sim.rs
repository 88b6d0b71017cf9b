//! The navigation pipeline on recordings of an independent simulator.
//!
//! `scripts/independent_sim.py` writes a RIMS recording from the documentation alone
//! (`docs/recording-format.md`, the setup format, the sign conventions of
//! `crates/rims-core/src/frames.rs`), with its own physics and its own CDR serialiser, not from
//! `rims-sim`: a trolley on a planar course (straight legs, left and right arcs, stops on
//! control points), two counter-rotating IMUs at ±baseline/2 with lever arms, gravity, tilt,
//! Earth rate, calibrated and residual errors, white noise and a rotation-correlated z-gyro error
//! of opposite sign on the two IMUs (the paper's dynamic error that the pair cancels), IMU2
//! sampled at an offset. It also writes the truth and the noise floor of the metrics (a Monte
//! Carlo of a reference estimator that suffers only the injected white noise).
//!
//! This test runs it, analyses the recording with `rims-cli analyze --json --trajectory`, and
//! checks against the truth: every method runs; `rims_pair`'s heading drift, mean δ and final
//! error within [`FLOOR_FACTOR`] times the noise floor of what the same run gives with ideal
//! sensors (`--ideal`, itself within the issue-4 target); the pair beats the single IMU on heading, and the
//! single IMU shows the injected rotation-correlated error; every trajectory follows the course;
//! the signs (a left turn increases the heading, north is +y, the start heading is the setup's).
//!
//! With ideal sensors every method's heading at every mark must be the truth's. Round 2 adds
//! rigs and courses the first cases did not reach: IMU1 turning clockwise, platforms homed at
//! non-zero angles, heading 200°, UTM-like coordinates and a 10× calibrated static model (SPSE
//! convention); 400 Hz with IMU2 at 40 % of the interval and a 200 ppm clock skew, 4 Hz
//! rotation, unequal lever arms and a baseline off the trolley origin in x and y; a closed loop
//! marked on CP1 again with 2 s stops. Three cases exposed pipeline bugs, now fixed and
//! checked here: a trolley pushed backwards (the heading-drift metric compared the part with
//! its chord direction), platform-rate steps (rims_single paired the step rate with the
//! instantaneous gyro), and an initial static period without settled samples (rims_single
//! was never aligned).
//!
//! The seeds are fixed (the same recording every run); `RIMS_ISIM_SEED_OFFSET=n` adds `n` to
//! each, to run the same checks on other noise realisations.
//!
//! The interpreter is `common::python()`: `$RIMS_PYTHON`, or the venv of
//! `scripts/requirements-test.txt` that it bootstraps into `target/py-venv`; a test FAILS if
//! it cannot, and is skipped (counted, with a note) only under `RIMS_SKIP_PYTHON=1`.

use crate::common;

use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

/// "A few times the noise floor": `rims_pair`'s heading drift, mean δ and final position error
/// may exceed their values with ideal sensors by this multiple of the rms of the reference
/// estimator's (noise-only) error.
const FLOOR_FACTOR: f64 = 4.0;

/// Every method must follow the course within this fraction of the distance travelled plus
/// [`COURSE_OFFSET_M`] (at the marks, along the whole trajectory and leg by leg): a bound for
/// sign and physics errors, which make errors of the order of the distance itself, not an
/// accuracy target (the paper's ZUPT baseline lost up to 0.7 m per leg).
const COURSE_FRACTION: f64 = 0.02;
/// See [`COURSE_FRACTION`], m.
const COURSE_OFFSET_M: f64 = 0.1;

/// The issue-4 target for `rims_pair`'s mean δ (the paper's RIMS result, 9 mm per m).
const ISSUE_PAIR_DELTA: f64 = 0.009;

/// A method's trajectory: `(t_ns, x_m, y_m, heading_rad unwrapped)`.
type Trajectory = Vec<(i64, f64, f64, f64)>;

struct Run {
    truth: Value,
    analysis: Value,
    trajectories: BTreeMap<String, Trajectory>,
    /// The analysis (same options) of the same run simulated `--ideal`: no noise and no
    /// residual errors, i.e. the method's own (algorithmic) error on this course.
    ideal: Value,
    /// The trajectories of the `--ideal` analysis.
    ideal_trajectories: BTreeMap<String, Trajectory>,
}

/// The tests' Python (with numpy), or `None` under the deliberate opt-out: see
/// [`common::python`].
fn python_with_numpy() -> Option<String> {
    common::python()
}

/// The simulator's `--seed` for a test's base seed (plus `$RIMS_ISIM_SEED_OFFSET`).
fn seed(base: u64) -> String {
    let offset: u64 = std::env::var("RIMS_ISIM_SEED_OFFSET")
        .ok()
        .map(|v| v.parse().expect("RIMS_ISIM_SEED_OFFSET: an integer"))
        .unwrap_or(0);
    (base + offset).to_string()
}

/// Run the simulator into `dir` with `args`; returns the truth.
fn simulate(py: &str, dir: &Path, args: &[&str]) -> Value {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/independent_sim.py");
    let out = Command::new(py)
        .arg(&script)
        .arg(dir)
        .args(["--floor-runs", "2000"])
        .args(args)
        .output()
        .expect("run scripts/independent_sim.py");
    assert!(
        out.status.success(),
        "independent_sim.py {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap()
}

/// `rims-cli analyze --json --trajectory` with `extra` options on `dir/run.mcap`.
fn analyze(dir: &Path, extra: &[&str], traj_csv: &Path) -> Value {
    let out = Command::new(common::bin("rims-cli"))
        .arg("analyze")
        .arg(dir.join("run.mcap"))
        .args(["--json", "--quiet", "--trajectory"])
        .arg(traj_csv)
        .args(extra)
        .output()
        .expect("run rims-cli analyze");
    assert!(
        out.status.success(),
        "rims-cli analyze {extra:?} failed ({:?}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("analyze --json output")
}

/// Simulate with `args` (and once more with `--ideal`), then analyse both with each entry of
/// `analyze_args` (one [`Run`] per entry).
fn run(py: &str, dir: &Path, args: &[&str], analyze_args: &[&[&str]]) -> Vec<Run> {
    let truth = simulate(py, dir, args);
    let ideal_dir = dir.join("ideal");
    let ideal_args: Vec<&str> = args.iter().copied().chain(["--ideal"]).collect();
    simulate(py, &ideal_dir, &ideal_args);
    let mut runs = Vec::new();
    for (k, extra) in analyze_args.iter().enumerate() {
        let traj_csv = dir.join(format!("trajectory{k}.csv"));
        let analysis = analyze(dir, extra, &traj_csv);
        let ideal_csv = ideal_dir.join(format!("trajectory{k}.csv"));
        let ideal = analyze(&ideal_dir, extra, &ideal_csv);
        runs.push(Run {
            truth: truth.clone(),
            analysis,
            trajectories: read_trajectories(&traj_csv),
            ideal,
            ideal_trajectories: read_trajectories(&ideal_csv),
        });
    }
    runs
}

fn read_trajectories(path: &Path) -> BTreeMap<String, Trajectory> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("method,t_ns,x_m,y_m,heading_rad"));
    let mut out: BTreeMap<String, Trajectory> = BTreeMap::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 5, "{line}");
        let traj = out.entry(f[0].to_string()).or_default();
        let mut heading: f64 = f[4].parse().unwrap();
        if let Some(&(_, _, _, prev)) = traj.last() {
            heading = prev + wrap_pi(heading - prev);
        }
        traj.push((
            f[1].parse().unwrap(),
            f[2].parse().unwrap(),
            f[3].parse().unwrap(),
            heading,
        ));
    }
    out
}

fn wrap_pi(a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a - tau * (a / tau).round()
}

/// Linear interpolation of a trajectory at `t_ns`.
fn at(traj: &Trajectory, t_ns: i64) -> (f64, f64, f64) {
    let k = traj.partition_point(|p| p.0 <= t_ns);
    assert!(k > 0 && k < traj.len(), "t = {t_ns} outside the trajectory");
    let (a, b) = (traj[k - 1], traj[k]);
    let w = (t_ns - a.0) as f64 / (b.0 - a.0) as f64;
    (
        a.1 + w * (b.1 - a.1),
        a.2 + w * (b.2 - a.2),
        a.3 + w * (b.3 - a.3),
    )
}

fn f(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

fn method<'a>(analysis: &'a Value, name: &str) -> &'a Value {
    analysis["methods"]
        .as_array()
        .unwrap()
        .iter()
        .find(|m| m["name"] == name)
        .unwrap_or_else(|| panic!("method {name} missing: {}", analysis["skipped_methods"]))
}

/// Which checks a run gets beyond the common ones.
struct Checks<'a> {
    /// Methods whose positions are not checked (a known, reported bug, or physics that makes
    /// them leave the course); their headings, turns and metrics still are.
    no_position: &'a [&'a str],
    /// Whether the platform rate is constant after the spin-up. Then the single IMU's heading
    /// drift must show the injected rotation-correlated error and exceed the pair's; with a
    /// changing rate that error (`κ·θ̇`) moves the single IMU off the course instead, and the
    /// pair must beat it on mean δ.
    constant_rate: bool,
    /// `analyze --causal`: the single IMU is aligned causally (forward only), so its drift is
    /// only compared with the pair's, not with the predicted rotation-correlated error.
    causal: bool,
}

/// The checks shared by every run.
fn check(run: &Run, label: &str, checks: &Checks) {
    let (truth, analysis) = (&run.truth, &run.analysis);
    let position = |name: &str| !checks.no_position.contains(&name);
    let names = ["zupt", "rims_single", "rims_pair", "encoder", "fused"];
    // --- the recording as analyze read it
    let rec = &analysis["recording"];
    let rate = f(&truth["args"]["rate_hz"]);
    assert!(
        (f(&rec["imu_rate_hz"]) - rate).abs() < 1e-6,
        "{label}: {rec}"
    );
    let n = truth["imu_samples"].as_u64().unwrap();
    assert_eq!(rec["imu_messages"]["imu1"].as_u64(), Some(n), "{label}");
    assert_eq!(rec["imu_messages"]["imu2"].as_u64(), Some(n), "{label}");
    // the marks, in time order (a closed course marks CP1 again at its end)
    let cps = truth["control_points"].as_array().unwrap();
    assert_eq!(
        rec["control_point_marks"].as_u64(),
        Some(cps.len() as u64),
        "{label}"
    );
    assert_eq!(rec["control_points_source"], "setup", "{label}");
    assert_eq!(
        analysis["skipped_methods"].as_array().map(Vec::len),
        Some(0),
        "{label}: {}",
        analysis["skipped_methods"]
    );
    let got: Vec<&str> = analysis["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap())
        .collect();
    assert_eq!(got, names, "{label}");
    for w in analysis["warnings"].as_array().unwrap() {
        eprintln!("{label}: analyze warning: {w}");
    }

    // --- the table, next to the truth's noise floor
    let floor = &truth["noise_floor"]["rims_pair"];
    let floor_drift = f(&floor["heading_drift_deg_per_s"]["rms"]);
    let floor_delta = f(&floor["mean_relative_position_difference"]["rms"]);
    let floor_final = f(&floor["final_position_error_m"]["rms"]);
    eprintln!(
        "{label}: noise floor (rms) drift {floor_drift:.5} °/s, mean δ {floor_delta:.5}, final Δp {floor_final:.4} m; \
         single IMU's rotation-correlated error alone: drift {:.5} °/s",
        f(&truth["single_imu_kappa_heading_drift_deg_per_s"])
    );
    for name in names {
        let m = method(analysis, name);
        eprintln!(
            "{label}: {name:12} mean δ {:.5}  heading drift {:.5} °/s  max Δp {:.4} m",
            f(&m["mean_relative_position_difference"]),
            f(&m["heading_drift_deg_per_s"]),
            f(&m["max_position_error_m"]),
        );
    }

    // --- rims_pair: its own error with ideal sensors (the method's, e.g. the band stop
    // taking part of the trolley's starts and stops), within the issue-4 target; with the
    // injected errors at most that plus FLOOR_FACTOR × the noise floor
    let pair = method(analysis, "rims_pair");
    let ideal = method(&run.ideal, "rims_pair");
    let ideal_delta = f(&ideal["mean_relative_position_difference"]);
    let ideal_drift = f(&ideal["heading_drift_deg_per_s"]);
    let ideal_final = f(&ideal["control_points"].as_array().unwrap().last().unwrap()["error_m"]);
    eprintln!(
        "{label}: rims_pair with ideal sensors: mean δ {ideal_delta:.5}, drift {ideal_drift:.5} °/s, \
         final Δp {ideal_final:.4} m"
    );
    assert!(
        ideal_delta <= ISSUE_PAIR_DELTA,
        "{label}: rims_pair mean δ with ideal sensors {ideal_delta} > the issue-4 target {ISSUE_PAIR_DELTA}"
    );
    let drift = f(&pair["heading_drift_deg_per_s"]);
    assert!(
        drift <= ideal_drift + FLOOR_FACTOR * floor_drift,
        "{label}: rims_pair heading drift {drift} °/s > ideal {ideal_drift} + {FLOOR_FACTOR} × \
         noise floor {floor_drift}"
    );
    let delta = f(&pair["mean_relative_position_difference"]);
    assert!(
        delta <= ideal_delta + FLOOR_FACTOR * floor_delta,
        "{label}: rims_pair mean δ {delta} > ideal {ideal_delta} + {FLOOR_FACTOR} × noise floor \
         {floor_delta}"
    );
    let last_error = f(&pair["control_points"].as_array().unwrap().last().unwrap()["error_m"]);
    assert!(
        last_error <= ideal_final + FLOOR_FACTOR * floor_final,
        "{label}: rims_pair final Δp {last_error} m > ideal {ideal_final} + {FLOOR_FACTOR} × noise \
         floor {floor_final}"
    );

    // --- the pair beats the single IMU, which does see the rotation-correlated error
    let single = method(analysis, "rims_single");
    if checks.constant_rate {
        let single_drift = f(&single["heading_drift_deg_per_s"]);
        let kappa_drift = f(&truth["single_imu_kappa_heading_drift_deg_per_s"]);
        assert!(
            drift < single_drift,
            "{label}: the pair ({drift} °/s) does not beat the single IMU ({single_drift} °/s)"
        );
        if !checks.causal {
            let single_floor =
                f(&truth["noise_floor"]["rims_single"]["heading_drift_deg_per_s"]["rms"]);
            assert!(
                (single_drift - kappa_drift).abs() <= FLOOR_FACTOR * single_floor,
                "{label}: rims_single drift {single_drift} °/s, but the rotation-correlated z-gyro \
                 error gives {kappa_drift} °/s (± {FLOOR_FACTOR} × noise floor {single_floor}): \
                 is the single IMU's rate ω_z,1 − θ̇_1 wrong?"
            );
        }
    } else {
        let single_delta = f(&single["mean_relative_position_difference"]);
        assert!(
            delta < single_delta,
            "{label}: the pair (mean δ {delta}) does not beat the single IMU ({single_delta})"
        );
    }

    // --- metrics against the truth: the control points, Δp and d_TT at every mark
    let surveyed = analysis["control_points"].as_array().unwrap();
    let mut ids: Vec<u64> = cps.iter().map(|c| c["id"].as_u64().unwrap()).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(surveyed.len(), ids.len(), "{label}");
    for s in surveyed {
        let c = cps
            .iter()
            .find(|c| c["id"] == s["id"])
            .unwrap_or_else(|| panic!("{label}: surveyed {s} is not one of the truth's"));
        assert!(
            (f(&s["x_m"]) - f(&c["x"])).abs() < 1e-9,
            "{label}: {s} vs {c}"
        );
        assert!(
            (f(&s["y_m"]) - f(&c["y"])).abs() < 1e-9,
            "{label}: {s} vs {c}"
        );
    }
    let legs = truth["legs"].as_array().unwrap();
    let travelled_truth: Vec<f64> = std::iter::once(0.0)
        .chain(legs.iter().map(|l| f(&l["dist_end_m"])))
        .collect();
    let total = *travelled_truth.last().unwrap();
    for name in names {
        let marks = method(analysis, name)["control_points"].as_array().unwrap();
        assert_eq!(marks.len(), cps.len(), "{label} {name}");
        for (k, (m, c)) in marks.iter().zip(cps).enumerate() {
            assert_eq!(m["id"], c["id"], "{label} {name}");
            assert_eq!(
                m["t_ns"].as_i64(),
                c["t_mark_ns"].as_i64(),
                "{label} {name}"
            );
            let dp = (f(&m["x_m"]) - f(&c["x"])).hypot(f(&m["y_m"]) - f(&c["y"]));
            assert!(
                (dp - f(&m["error_m"])).abs() < 1e-6,
                "{label} {name}: error_m {} but the position is {dp} m from CP{}",
                m["error_m"],
                c["id"]
            );
            let d = f(&m["travelled_m"]);
            assert!(
                (d - travelled_truth[k]).abs() <= 0.002 * travelled_truth[k] + 0.01,
                "{label} {name}: travelled {d} m at CP{}, truth {}",
                c["id"],
                travelled_truth[k]
            );
            // follows the course
            if position(name) {
                assert!(
                    dp <= COURSE_OFFSET_M + COURSE_FRACTION * travelled_truth[k],
                    "{label} {name}: {dp} m from CP{} after {} m",
                    c["id"],
                    travelled_truth[k]
                );
            }
        }
    }

    // --- the metrics recomputed here from the trajectories and the truth's legs: mean δ over
    // CP2…CPn, and the heading drift (issue 4: per straight part the mean heading error while
    // moving against the surveyed direction, |least-squares slope| against time)
    let t_motion = truth["t0_ns"].as_i64().unwrap() as f64 * 1e-9 + f(&truth["static_end_s"]);
    for name in names {
        let m = method(analysis, name);
        let marks = m["control_points"].as_array().unwrap();
        let mean: f64 = marks[1..]
            .iter()
            .map(|c| f(&c["error_m"]) / f(&c["travelled_m"]))
            .sum::<f64>()
            / (marks.len() - 1) as f64;
        let reported = f(&m["mean_relative_position_difference"]);
        assert!(
            (mean - reported).abs() <= 1e-9 + 1e-6 * reported,
            "{label} {name}: mean δ {reported}, recomputed from its marks {mean}"
        );
        let traj = &run.trajectories[name];
        let (mut ts, mut es) = (Vec::new(), Vec::new());
        for leg in legs.iter().filter(|l| l["kind"] == "line") {
            let (t0, t1) = (
                leg["t_start_ns"].as_i64().unwrap(),
                leg["t_end_ns"].as_i64().unwrap(),
            );
            // the trolley's heading on a straight: the chord's direction, or its opposite when
            // it was pushed backwards
            let backwards = leg["direction"].as_f64() == Some(-1.0);
            let dir = (f(&leg["y1"]) - f(&leg["y0"])).atan2(f(&leg["x1"]) - f(&leg["x0"]))
                + if backwards { std::f64::consts::PI } else { 0.0 };
            let part: Vec<_> = traj.iter().filter(|p| p.0 >= t0 && p.0 <= t1).collect();
            let k = part.len() as f64;
            es.push(part.iter().map(|p| wrap_pi(p.3 - dir)).sum::<f64>() / k);
            ts.push(
                part.iter()
                    .map(|p| p.0 as f64 * 1e-9 - t_motion)
                    .sum::<f64>()
                    / k,
            );
        }
        let (tm, em) = (
            ts.iter().sum::<f64>() / ts.len() as f64,
            es.iter().sum::<f64>() / es.len() as f64,
        );
        let slope = ts
            .iter()
            .zip(&es)
            .map(|(t, e)| (t - tm) * (e - em))
            .sum::<f64>()
            / ts.iter().map(|t| (t - tm).powi(2)).sum::<f64>();
        let mine = slope.abs().to_degrees();
        let reported = f(&m["heading_drift_deg_per_s"]);
        assert!(
            (mine - reported).abs() <= 0.05 * reported + 1e-5,
            "{label} {name}: heading drift {reported} °/s, recomputed from the trajectory and the \
             truth's straight legs {mine} °/s"
        );
    }

    // --- with ideal sensors every method's heading at every mark is the truth's (the trolley
    // stands there; the headings' algorithmic error is thousandths of a degree). Under a
    // changing platform rate rims_single is exempt until its step-rate timing is fixed (see
    // `pipeline_on_an_independent_simulator_rate_steps`).
    check_ideal_headings(run, label, |name| {
        name != "rims_single" || checks.constant_rate
    });

    // --- trajectories: signs and shape, leg by leg (up to the last mark)
    let heading0 = f(&truth["args"]["heading0_deg"]).to_radians();
    let t_first = cps[0]["t_mark_ns"].as_i64().unwrap();
    for name in names {
        let traj = &run.trajectories[name];
        let (_, _, h0) = at(traj, t_first);
        assert!(
            wrap_pi(h0 - heading0).abs() < 0.5f64.to_radians(),
            "{label} {name}: heading at CP1 {:.3}°, setup says {:.3}° (ccw from east)",
            h0.to_degrees(),
            heading0.to_degrees()
        );
        for leg in legs {
            let t0 = leg["t_start_ns"].as_i64().unwrap();
            let t1 = leg["t_end_ns"].as_i64().unwrap();
            let (x0, y0, h0) = at(traj, t0);
            let (x1, y1, h1) = at(traj, t1);
            let turn_truth = f(&leg["turn_deg"]);
            let turn = (h1 - h0).to_degrees();
            let what = format!(
                "{label} {name}: leg CP{}→CP{} ({} {}, {turn_truth:.1}°)",
                leg["from_cp"], leg["to_cp"], leg["kind"], leg["turn"]
            );
            // 1° (the heading's noise floor is hundredths of a degree); 5° where positions are
            // not checked (the single IMU under a rate change drifts by degrees per leg)
            let tolerance = if position(name) { 1.0 } else { 5.0 };
            assert!(
                (turn - turn_truth).abs() < tolerance,
                "{what}: heading changed by {turn:.3}° (a left turn must increase it, frames.rs)"
            );
            let (dx, dy) = (x1 - x0, y1 - y0);
            let (tx, ty) = (f(&leg["x1"]) - f(&leg["x0"]), f(&leg["y1"]) - f(&leg["y0"]));
            let chord = tx.hypot(ty);
            // the leg's displacement vector (a sign error in x, y or the heading makes it wrong
            // by about the chord itself)
            let miss = (dx - tx).hypot(dy - ty);
            if position(name) {
                assert!(
                    miss <= COURSE_FRACTION * chord + COURSE_OFFSET_M,
                    "{what}: moved ({dx:.3}, {dy:.3}) m, truth ({tx:.3}, {ty:.3}) m (x east, y north)"
                );
            }
        }
        // the whole trajectory until the last mark
        if position(name) {
            let tr = &truth["trajectory"];
            let t_last = cps.last().unwrap()["t_mark_ns"].as_i64().unwrap();
            let mut worst = (0.0, 0.0, 0);
            for (k, t) in tr["t_ns"].as_array().unwrap().iter().enumerate() {
                let t = t.as_i64().unwrap();
                if t < t_first || t > t_last {
                    continue;
                }
                let (x, y, _) = at(traj, t);
                let e = (x - f(&tr["x_m"][k])).hypot(y - f(&tr["y_m"][k]));
                if e > worst.0 {
                    worst = (e, f(&tr["dist_m"][k]), t);
                }
            }
            assert!(
                worst.0 <= COURSE_OFFSET_M + COURSE_FRACTION * worst.1.max(0.0),
                "{label} {name}: {} m off the true trajectory after {} m (t = {} ns); total {total} m",
                worst.0,
                worst.1,
                worst.2
            );
        }
    }
}

/// Largest heading error of a method with ideal sensors at the marks, °.
const IDEAL_HEADING_DEG: f64 = 0.05;

/// The truth's heading at `t_ns` (nearest sample of its 10 Hz trajectory; used at the marks,
/// where the trolley stands).
fn truth_heading(truth: &Value, t_ns: i64) -> f64 {
    let tr = &truth["trajectory"];
    let ts = tr["t_ns"].as_array().unwrap();
    let k = ts.partition_point(|t| t.as_i64().unwrap() < t_ns);
    let k = if k == ts.len()
        || (k > 0 && t_ns - ts[k - 1].as_i64().unwrap() < ts[k].as_i64().unwrap() - t_ns)
    {
        k - 1
    } else {
        k
    };
    f(&tr["heading_rad"][k])
}

/// With ideal sensors, the heading of every method selected by `which` at every mark within
/// [`IDEAL_HEADING_DEG`] of the truth.
fn check_ideal_headings(run: &Run, label: &str, which: impl Fn(&str) -> bool) {
    let cps = run.truth["control_points"].as_array().unwrap();
    for (name, traj) in &run.ideal_trajectories {
        if !which(name) {
            continue;
        }
        for c in cps {
            let t = c["t_mark_ns"].as_i64().unwrap();
            let (_, _, h) = at(traj, t);
            let e = wrap_pi(h - truth_heading(&run.truth, t)).to_degrees();
            assert!(
                e.abs() <= IDEAL_HEADING_DEG,
                "{label} {name} (ideal sensors): heading {e:.4}° off the truth at CP{}",
                c["id"]
            );
        }
    }
}

/// `analyze` warned with a message containing every one of `needles`.
fn assert_warned(run: &Run, needles: &[&str]) {
    let warnings = &run.analysis["warnings"];
    let warned = warnings.as_array().unwrap().iter().any(|w| {
        w.as_str()
            .is_some_and(|w| needles.iter().all(|n| w.contains(n)))
    });
    assert!(warned, "no warning with {needles:?}: {warnings}");
}

#[test]
fn pipeline_on_an_independent_simulator_default_course() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // 100 Hz, 1 Hz rotation, initial heading north; the course starts with 8 m north.
    // Reprocessing (default) and causal (what the daemon computes live).
    let runs = run(
        &py,
        dir.path(),
        &["--seed", &seed(1)],
        &[&[], &["--causal"]],
    );
    assert_eq!(
        runs[0].analysis["recording"]["processing"],
        "zero-phase+smoother"
    );
    assert_eq!(runs[1].analysis["recording"]["processing"], "causal");
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    let causal = Checks {
        causal: true,
        ..all
    };
    check(&runs[1], "default causal", &causal);
    check(&runs[0], "default", &all);
    let run = &runs[0];
    // north is +y: the first leg (heading 90°, 8 m) in every method
    let legs = run.truth["legs"].as_array().unwrap();
    assert_eq!(run.truth["args"]["heading0_deg"].as_f64(), Some(90.0));
    let first = &legs[0];
    assert_eq!(first["kind"], "line");
    for (name, traj) in &run.trajectories {
        let (x0, y0, _) = at(traj, first["t_start_ns"].as_i64().unwrap());
        let (x1, y1, _) = at(traj, first["t_end_ns"].as_i64().unwrap());
        assert!(
            (y1 - y0 - 8.0).abs() < 0.1 && (x1 - x0).abs() < 0.1,
            "{name}: 8 m north moved by ({}, {}) m (x east, y north)",
            x1 - x0,
            y1 - y0
        );
    }
    // the second leg is a left turn (+90°), the fourth a right turn (−90°)
    assert_eq!(legs[1]["turn"], "left");
    assert_eq!(legs[3]["turn"], "right");
}

#[test]
fn pipeline_on_an_independent_simulator_other_rig() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // 200 Hz, 2 Hz rotation, heading 30° south of east, a 135° left turn, ramps 3 s; the
    // baseline's midpoint 0.15 m ahead of the trolley origin (the control-point reference)
    let course =
        r#"[["line", 6], ["arc", [1.2, 135]], ["line", 5], ["arc", [1.8, -60]], ["line", 7]]"#;
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(2),
            "--rate-hz",
            "200",
            "--rot-hz",
            "2",
            "--heading0-deg",
            "-30",
            "--ramp-s",
            "3",
            "--platform-x-m",
            "0.15",
            "--course",
            course,
        ],
        &[&[]],
    );
    // every method, fused too, navigates the trolley origin (the fused filter used to
    // integrate the midpoint's acceleration: ≈ 0.15 m · |Rz(Δψ) − I| after each turn)
    let checks = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "other rig", &checks);
}

#[test]
fn pipeline_on_an_independent_simulator_rate_change() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // the paper's weak point: the rotation rate changing by ±35 % (period 45 s: never steady
    // for the rate-steadiness detector) while moving
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(3),
            "--rate-change",
            "0.35",
            "--rate-change-period-s",
            "45",
        ],
        &[&[]],
    );
    // rims_single: the common κ·θ̇ z-gyro error (κ = 1e-3) follows the ±35 % rate change and
    // turns the single IMU off the course (physics; the pair cancels it).
    eprintln!("rate change: position checks skipped for rims_single (physics)");
    let checks = Checks {
        no_position: &["rims_single"],
        constant_rate: false,
        causal: false,
    };
    check(&runs[0], "rate change", &checks);
    // fused keeps its accelerometer-bias states under a rate that is never steady (it used to
    // reset them every epoch: 37 mm/m on this seed): within the issue-4 target and no worse
    // than the pair
    let a = &runs[0].analysis;
    let fused = f(&method(a, "fused")["mean_relative_position_difference"]);
    let pair = f(&method(a, "rims_pair")["mean_relative_position_difference"]);
    assert!(
        fused <= 0.003 && fused <= pair,
        "rate change: fused mean δ {fused}, rims_pair {pair}"
    );
}

#[test]
fn pipeline_on_an_independent_simulator_encoder_gap() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // a 1 s gap in /encoder while moving: the held count must not make a false stop (it did:
    // zupt, rims_single and rims_pair ≈ 300 mm/m), nor a false encoder standstill for fused
    let runs = run(
        &py,
        dir.path(),
        &["--seed", &seed(4), "--gap", "/encoder:30:1"],
        &[&[], &["--causal"]],
    );
    // encoder: the gap is bridged (nav::encoder; it used to stand still during the gap and
    // jump by the missing distance after it, ≈ 0.5 m off the true trajectory meanwhile), so
    // its positions are checked like every other method's
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "encoder gap", &all);
    check(
        &runs[1],
        "encoder gap causal",
        &Checks {
            causal: true,
            ..all
        },
    );
}

#[test]
fn pipeline_on_an_independent_simulator_platforms_gap() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // a 1 s gap in /platforms while moving: the step-derived angles are extrapolated (frozen
    // angles made the single IMU's heading rate ω_z,1 − 0: rims_single ≈ 1900 mm/m), and the
    // gap is reported with its length
    let runs = run(
        &py,
        dir.path(),
        &["--seed", &seed(5), "--gap", "/platforms:30:1"],
        &[&[], &["--causal"]],
    );
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "platforms gap", &all);
    check(
        &runs[1],
        "platforms gap causal",
        &Checks {
            causal: true,
            ..all
        },
    );
    assert_warned(&runs[0], &["gap(s) in /platforms (longest 1.0"]);
}

#[test]
fn pipeline_on_an_independent_simulator_reversed_rotation_far_grid() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // IMU1 turning clockwise and IMU2 counter-clockwise (the commanded rates and steps say so),
    // the platforms homed at 37° and −123° (steps ≠ 0 at the start), heading 200° (third
    // quadrant), UTM-like coordinates (x = 500 km, y = 5400 km: no precision loss), and a
    // calibrated static model ten times the usual one (misalignments 4–20 mrad, scale errors up
    // to 3.5 %, biases up to 1.2 m/s²: SPSE must be true = M⁻¹·(raw − bias) to stay at the
    // noise floor)
    let course =
        r#"[["line", 6], ["arc", [1.5, 90]], ["line", 4], ["arc", [1.5, -90]], ["line", 5]]"#;
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(6),
            "--reverse-rotation",
            "--theta0-deg",
            "37,-123",
            "--heading0-deg",
            "200",
            "--start-x",
            "500000",
            "--start-y",
            "5400000",
            "--cal-gain",
            "10",
            "--course",
            course,
        ],
        &[&[], &["--causal"]],
    );
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "reversed rotation", &all);
    check(
        &runs[1],
        "reversed rotation causal",
        &Checks {
            causal: true,
            ..all
        },
    );
}

#[test]
fn pipeline_on_an_independent_simulator_fast_rotation_and_sampling() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // 400 Hz with IMU2 sampled 1 ms (40 % of the interval) after IMU1 and its clock 200 ppm
    // slow (the offset drifts by 28 µs over the run), 4 Hz rotation, lever arms of different
    // sizes (36 mm and 2 mm), the baseline's midpoint 0.1 m behind and 0.07 m left of the
    // trolley origin, a 120° right turn
    let course =
        r#"[["line", 6], ["arc", [1.2, -120]], ["line", 5], ["arc", [1.5, 60]], ["line", 4]]"#;
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(7),
            "--rate-hz",
            "400",
            "--imu2-offset-ms",
            "1.0",
            "--imu2-skew-ppm",
            "200",
            "--rot-hz",
            "4",
            "--lever1",
            "[0.03, -0.02, 0.01]",
            "--lever2",
            "[0.002, 0.001, 0.0]",
            "--platform-x-m",
            "-0.1",
            "--platform-y-m",
            "0.07",
            "--course",
            course,
        ],
        &[&[], &["--causal"]],
    );
    // rims_single: the rotation-correlated z-gyro error grows with the rate (κ drift 8e-5 ×
    // 25 rad/s = 2 mrad/s over the run, ≈ 5°): it leaves the course (physics; the pair cancels
    // it); its heading drift is still checked against that error
    eprintln!("fast: position checks skipped for rims_single (physics at 4 Hz)");
    let all = Checks {
        no_position: &["rims_single"],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "fast", &all);
    check(
        &runs[1],
        "fast causal",
        &Checks {
            causal: true,
            ..all
        },
    );
}

#[test]
fn pipeline_on_an_independent_simulator_closed_loop_short_stops() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // a closed loop of four left turns back onto CP1, marked as CP1 again (no new id), stops
    // of only 2 s on the way and a long one (30 s) at the end
    let course = r#"[["line", 5], ["arc", [1, 90]], ["line", 3], ["arc", [1, 90]], ["line", 5], ["arc", [1, 90]], ["line", 3], ["arc", [1, 90]]]"#;
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(8),
            "--heading0-deg",
            "0",
            "--close-on-cp1",
            "--stop-s",
            "2",
            "--final-s",
            "30",
            "--course",
            course,
        ],
        &[&[], &["--causal"]],
    );
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "closed loop", &all);
    // causal zupt: its live trajectory is corrected only at the next stop, and with 2 s stops
    // the level is measured over about one rotation period (the rotating residual biases do
    // not average out): 0.1–0.2 m off per 5 m leg before the correction (its marks are checked)
    eprintln!("closed loop causal: position checks skipped for zupt (uncorrected between stops)");
    check(
        &runs[1],
        "closed loop causal",
        &Checks {
            causal: true,
            no_position: &["zupt"],
            ..all
        },
    );
    // the last mark is CP1 again: the loop's closure error is the final Δp
    let marks = method(&runs[0].analysis, "rims_pair")["control_points"]
        .as_array()
        .unwrap();
    assert_eq!(marks.first().unwrap()["id"], 1);
    assert_eq!(marks.last().unwrap()["id"], 1);
}

#[test]
fn pipeline_on_an_independent_simulator_pushed_backwards() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // the trolley pushed backwards for a straight and for an arc (negative encoder counts)
    let course =
        r#"[["line", 6], ["back", 3], ["arc", [1.5, 90]], ["backarc", [1.5, -90]], ["line", 4]]"#;
    let runs = run(
        &py,
        dir.path(),
        &["--seed", &seed(9), "--course", course],
        &[&[], &["--causal"]],
    );
    // with ideal sensors the headings are exact, so is the drift metric
    for (k, r) in runs.iter().enumerate() {
        for name in ["zupt", "rims_single", "rims_pair", "encoder", "fused"] {
            let d = f(&method(&r.ideal, name)["heading_drift_deg_per_s"]);
            assert!(
                d < 1e-3,
                "pushed backwards ({k}): {name} heading drift {d} °/s with ideal sensors"
            );
        }
    }
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "pushed backwards", &all);
    check(
        &runs[1],
        "pushed backwards causal",
        &Checks {
            causal: true,
            ..all
        },
    );
}

#[test]
fn pipeline_on_an_independent_simulator_rate_steps() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // the platform rate stepped while moving: 1 → 1.5 Hz in 1 s at 30 s, → 0.7 Hz in 2 s at 60 s;
    // 51200 microsteps per revolution, so that the steps' ±½-step rounding (which changes with
    // the rate: up to 0.11° at 3200 steps) stays far below the heading bound
    let runs = run(
        &py,
        dir.path(),
        &[
            "--seed",
            &seed(10),
            "--steps-per-rev",
            "51200",
            "--rate-step",
            "30:1.5:1",
            "--rate-step",
            "60:0.7:2",
        ],
        &[&[], &["--causal"]],
    );
    // with ideal sensors rims_single's heading must be exact too (it was 0.9° off after the
    // first step: +Δω·dt/2)
    check_ideal_headings(&runs[0], "rate steps", |name| name == "rims_single");
    check_ideal_headings(&runs[1], "rate steps causal", |name| name == "rims_single");
    // rims_single's positions: the common κ·θ̇ z-gyro error follows the rate steps (physics)
    let all = Checks {
        no_position: &["rims_single"],
        constant_rate: false,
        causal: false,
    };
    check(&runs[0], "rate steps", &all);
    check(
        &runs[1],
        "rate steps causal",
        &Checks {
            causal: true,
            ..all
        },
    );
}

#[test]
fn pipeline_on_an_independent_simulator_short_initial_static() {
    let Some(py) = python_with_numpy() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // the static period ends 6 s after the spin-up (the rate is only 'settled' ≈ 3 s after it
    // is steady plus 3 periods): rims_single must then be aligned at the next stop, not carry
    // the whole κ·ω_r z-gyro error
    let mut runs = run(
        &py,
        dir.path(),
        &["--seed", &seed(11), "--static-s", "11"],
        &[&[]],
    );
    // rims_single is aligned at CP2 (the first stop with settled samples), so the
    // rotation-correlated error it shows is the one accumulated from there on
    let truth = &mut runs[0].truth;
    let at_cp2 = truth["single_imu_kappa_heading_drift_deg_per_s_aligned_at_stop"][1].clone();
    assert!(at_cp2.is_number(), "{at_cp2}");
    truth["single_imu_kappa_heading_drift_deg_per_s"] = at_cp2;
    let all = Checks {
        no_position: &[],
        constant_rate: true,
        causal: false,
    };
    check(&runs[0], "short static", &all);
    // and the user is told why the first leg went unaligned
    assert_warned(&runs[0], &["initial static period", "settled"]);
}
