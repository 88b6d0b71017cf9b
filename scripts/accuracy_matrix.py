#!/usr/bin/env python3
"""The accuracy matrix: every scenario cell of the independent simulator, processed by
`rims-cli analyze` (release build), by the plain reference (`scripts/reference_paper.py`) and,
for the noise floor, by `rims-cli analyze` on the same cell simulated `--ideal`.

One command regenerates `docs/accuracy.md` (the table) and `docs/accuracy.json` (the numbers):

    scripts/accuracy_matrix.py                # all cells, three seeds, both cores
    scripts/accuracy_matrix.py --cells paper,swing_35_80 --seeds 1   # a subset

Cells: the paper scenario (the simulator's defaults), one factor changed at a time around it,
and combinations (the situations of issue 14's table among them). Every metric is the mean over
the seeds. Targets (issue 14), per cell on the seed means, for `rims_pair`, `rims_single` and
`encoder` against their plain counterparts: delta <= max(1.1 plain, plain + 0.0002) and drift
<= max(1.1 plain, plain + 0.0002 deg/s); `fused` within the same bounds of the best plain method
and <= 1.1x the best of `rims_single`, `rims_pair`, `encoder`; `rims_pair` drift <= 0.0015 deg/s
wherever the plain pair gets <= 0.001 deg/s. `zupt` has no target here.

Needs the Python packages of scripts/requirements-test.txt; the real-noise cells need the static
captures (`$RIMS_REAL_DATA`, default `<repo>/../shared/real-data`).
"""

import argparse
import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SIM = os.path.join(REPO, "scripts", "independent_sim.py")
REF = os.path.join(REPO, "scripts", "reference_paper.py")

# Independent per-IMU calibration residuals of a well calibrated pair: scale 1e-4, misalignment
# 1e-4 rad, gyro bias 2e-4 rad/s, accelerometer scale and misalignment 3e-4, bias 0.01 m/s^2.
RESID = ["--resid-gyro-scale", "1e-4", "--resid-gyro-misalign", "1e-4", "--resid-gyro-bias", "2e-4",
         "--resid-accel-scale", "3e-4", "--resid-accel-misalign", "3e-4", "--resid-accel-bias", "0.01"]
# a WitMotion-class MEMS IMU: 10x the default white noise, with bias instability
WITMOTION = ["--noise-scale", "10", "--gyro-bias-instability", "1e-4", "--accel-bias-instability", "2e-3"]

# (name, what changes, simulator arguments)
CELLS = [
    ("paper", "the paper scenario (simulator defaults: 1 Hz, default course, default noise)", []),
    # calibration residuals
    ("resid_indep", "independent per-IMU calibration residuals (scale, misalignment, bias)", RESID),
    ("resid_gyro_scale_3e-4", "independent gyro scale residuals, std 3e-4", ["--resid-gyro-scale", "3e-4"]),
    # platform rate
    ("rate_steps", "rotation rate stepped to 1.3 Hz at 50 s and to 0.8 Hz at 95 s (3 s ramps)",
     ["--rate-step", "50:1.3:3", "--rate-step", "95:0.8:3"]),
    ("swing_10_60", "rate swinging +-10 %, 60 s period", ["--rate-change", "0.1", "--rate-change-period-s", "60"]),
    ("swing_25_120", "rate swinging +-25 %, 120 s period", ["--rate-change", "0.25", "--rate-change-period-s", "120"]),
    ("swing_35_80", "rate swinging +-35 %, 80 s period", ["--rate-change", "0.35", "--rate-change-period-s", "80"]),
    ("swing_40_30", "rate swinging +-40 %, 30 s period", ["--rate-change", "0.4", "--rate-change-period-s", "30"]),
    ("wander_15", "rate wandering slowly (rms 15 %, periods 40-160 s)",
     ["--rate-wander", "0.15", "--rate-wander-period-s", "40"]),
    # noise
    ("noise_5x", "white noise 5x the default", ["--noise-scale", "5"]),
    ("noise_witmotion", "WitMotion class: 10x white noise, bias instability", WITMOTION),
    ("bias_instability", "default noise plus bias instability (gyro 2e-5 rad/s, accel 5e-4 m/s^2, 300 s)",
     ["--gyro-bias-instability", "2e-5", "--accel-bias-instability", "5e-4"]),
    ("real_hipnuc", "noise replayed from the HiPNUC CH104 static capture (0.01 deg/s quantisation)", ["--noise", "hipnuc"]),
    ("real_adis", "noise replayed from the ADIS16405 static capture", ["--noise", "adis"]),
    ("real_psins", "noise replayed from the PSINS laser-gyro static capture", ["--noise", "psins"]),
    ("noise_keys_none", "default noise, no noise densities in the setup", ["--noise-keys", "none"]),
    # rotation rate
    ("rot_0.25", "rotation at 0.25 Hz", ["--rot-hz", "0.25"]),
    ("rot_0.5", "rotation at 0.5 Hz", ["--rot-hz", "0.5"]),
    ("rot_2", "rotation at 2 Hz", ["--rot-hz", "2"]),
    ("rot_4", "rotation at 4 Hz", ["--rot-hz", "4"]),
    ("reverse_rotation", "IMU1 turning clockwise", ["--reverse-rotation"]),
    # courses
    ("course_rectangle", "the paper's rectangle (9 control points)", ["--course-preset", "rectangle"]),
    ("course_straight", "one long straight line (60 m, stops every 15 m)", ["--course-preset", "straight"]),
    ("course_loop", "a closed loop marked on CP1 again", ["--course-preset", "loop"]),
    ("course_figure8", "a figure-eight through its centre", ["--course-preset", "figure8"]),
    ("course_backwards", "the default course pushed backwards", ["--course-preset", "backwards"]),
    # rig and operation
    ("tilt_5mrad", "platform tilt 5 / -3 mrad", ["--tilt-roll-mrad", "5", "--tilt-pitch-mrad", "-3"]),
    ("kappa_drift_4e-4", "the rotation-correlated z-gyro error drifting 5x faster", ["--kappa-drift", "4e-4"]),
    ("encoder_scale_2e-3", "encoder scale error 2e-3", ["--encoder-scale-error", "2e-3"]),
    ("short_stops", "2 s stops", ["--stop-s", "2"]),
    ("speed_1", "cruise at 1 m/s", ["--speed", "1.0"]),
    ("speed_0.25", "cruise at 0.25 m/s", ["--speed", "0.25"]),
    ("static_40", "a 40 s initial static period", ["--static-s", "40"]),
    ("homed_heading_200", "platforms homed at 37 / -121 deg, initial heading 200 deg",
     ["--theta0-deg", "37,-121", "--heading0-deg", "200"]),
    ("baseline_1m", "a 1 m baseline", ["--baseline-m", "1.0"]),
    # combinations
    ("combo_resid_swing", "issue table: independent gyro residuals (scale 1e-4) + rate swinging +-35 %, 80 s",
     ["--resid-gyro-scale", "1e-4", "--resid-gyro-misalign", "5e-5", "--rate-change", "0.35",
      "--rate-change-period-s", "80"]),
    ("combo_hipnuc_resid", "HiPNUC noise + independent residuals", ["--noise", "hipnuc"] + RESID),
    ("combo_adis_resid", "ADIS16405 noise + independent residuals", ["--noise", "adis"] + RESID),
    ("combo_witmotion_rect_swing", "WitMotion class on the rectangle, rate swinging +-20 %, 60 s",
     WITMOTION + ["--course-preset", "rectangle", "--rate-change", "0.2", "--rate-change-period-s", "60"]),
    ("combo_rect_2hz", "the rectangle at 2 Hz", ["--course-preset", "rectangle", "--rot-hz", "2"]),
    ("combo_psins_wander_fig8", "PSINS noise, rate wandering, figure-eight",
     ["--noise", "psins", "--rate-wander", "0.15", "--rate-wander-period-s", "40", "--course-preset", "figure8"]),
    ("combo_resid_steps_back", "independent residuals, rate steps, pushed backwards",
     RESID + ["--rate-step", "50:1.3:3", "--rate-step", "95:0.8:3", "--course-preset", "backwards"]),
]

RIMS_METHODS = ["zupt", "rims_single", "rims_pair", "encoder", "fused"]
PLAIN_METHODS = ["rims_single", "rims_pair", "encoder"]


def run(cmd, **kw):
    p = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-2000:]}")
    return p.stdout


def metrics_of(doc, names):
    out = {}
    for m in doc.get("methods", []):
        if m["name"] in names:
            out[m["name"]] = dict(delta=m.get("mean_relative_position_difference"),
                                  drift=m.get("heading_drift_deg_per_s"))
    return out


def job(args):
    name, sim_args, seed, work, py, cli, floor = args
    d = os.path.join(work, f"{name}", f"seed{seed}")
    di = os.path.join(d, "ideal")
    t0 = time.time()
    res = dict(cell=name, seed=seed)
    try:
        base = [py, SIM, "--seed", str(seed), "--floor-runs", "100"] + sim_args
        run(base[:2] + [d] + base[2:])
        res["rims"] = metrics_of(json.loads(run([cli, "analyze", os.path.join(d, "run.mcap"), "--json", "--quiet"])),
                                 RIMS_METHODS)
        if floor:
            run(base[:2] + [di] + base[2:] + ["--ideal"])
            res["floor"] = metrics_of(json.loads(run([cli, "analyze", os.path.join(di, "run.mcap"), "--json", "--quiet"])),
                                      RIMS_METHODS)
        res["plain"] = metrics_of(json.loads(run([py, REF, os.path.join(d, "run.mcap")])), PLAIN_METHODS)
    except Exception as e:  # recorded in the table, never hidden
        res["error"] = str(e)
    res["seconds"] = time.time() - t0
    return res


def mean(vals):
    v = [x for x in vals if x is not None]
    if not v or len(v) < len(vals):
        return None
    return sum(v) / len(v)


def bound(plain):
    return None if plain is None else max(1.1 * plain, plain + 0.0002)


def evaluate(cell):
    """Seed means per source and method, and the target checks: dicts with the method, the
    metric (`delta` / `drift`), what the limit is (`what`), the value, the limit, `met` and a
    readable `check` text."""
    m = {}
    for src in ("rims", "plain", "floor"):
        names = RIMS_METHODS if src != "plain" else PLAIN_METHODS
        m[src] = {}
        for meth in names:
            m[src][meth] = {k: mean([r.get(src, {}).get(meth, {}).get(k) for r in cell["runs"]]) for k in ("delta", "drift")}
    checks = []

    def chk(meth, key, val, lim, what):
        if val is None or lim is None:
            text, met = f"{key} {what}: not computable", False
        else:
            text, met = f"{key} {val:.4g} <= {lim:.4g} ({what})", val <= lim
        checks.append(dict(method=meth, metric=key, what=what, value=val, limit=lim, met=met, check=text))

    for meth in PLAIN_METHODS:
        for key in ("delta", "drift"):
            chk(meth, key, m["rims"][meth][key], bound(m["plain"][meth][key]), "plain")
    pair_plain_drift = m["plain"]["rims_pair"]["drift"]
    if pair_plain_drift is not None and pair_plain_drift <= 0.001:
        chk("rims_pair", "drift", m["rims"]["rims_pair"]["drift"], 0.0015, "absolute, plain <= 0.001")
    for key in ("delta", "drift"):
        plains = [m["plain"][x][key] for x in PLAIN_METHODS if m["plain"][x][key] is not None]
        rims = [m["rims"][x][key] for x in PLAIN_METHODS if m["rims"][x][key] is not None]
        chk("fused", key, m["rims"]["fused"][key], bound(min(plains)) if plains else None, "best plain")
        chk("fused", key, m["rims"]["fused"][key], 1.1 * min(rims) if rims else None, "1.1x best RIMS")
    return m, checks


def fmt(v, digits=4):
    return "–" if v is None else f"{v:.{digits}f}"


def write_table(cells, path_md, path_json, meta):
    rows = []
    summary = []
    out_cells = []
    for c in cells:
        m, checks = evaluate(c)
        missed = [c["check"] for c in checks if not c["met"]]
        errors = [r["error"] for r in c["runs"] if "error" in r]
        out_cells.append(dict(name=c["name"], description=c["description"], sim_args=c["sim_args"],
                              seeds=[r["seed"] for r in c["runs"]], means=m,
                              checks=checks,
                              runs=c["runs"], errors=errors))
        summary.append((c["name"], len(missed) == 0 and not errors, missed, errors))
        for meth in RIMS_METHODS:
            r, p, f = m["rims"][meth], m["plain"].get(meth, {}), m["floor"][meth]
            mine = [(c["check"], c["met"]) for c in checks if c["method"] == meth]
            if meth == "zupt":
                verdict = "guard only"
            elif not mine:
                verdict = "–"
            else:
                bad = [t for t, ok in mine if not ok]
                verdict = "met" if not bad else "MISSED: " + "; ".join(bad)
            rows.append(f"| {c['name']} | {meth} | {fmt(r['delta'])} | {fmt(p.get('delta'))} | {fmt(f['delta'])} | "
                        f"{fmt(r['drift'])} | {fmt(p.get('drift'))} | {fmt(f['drift'])} | {verdict} |")
    n_ok = sum(1 for s in summary if s[1])
    lines = [
        "# Accuracy matrix",
        "",
        "Generated by `scripts/accuracy_matrix.py` (do not edit by hand). Each cell is a scenario of the",
        "independent simulator (`scripts/independent_sim.py`, written from the documentation, not from",
        "`rims-sim`), run with the seeds listed, and processed three ways: **RIMS** = `rims-cli analyze",
        "--json` (release build, default offline processing); **plain** = `scripts/reference_paper.py`, the",
        "paper's method done plainly (fixed Butterworth band stop at the median rotation rate,",
        "`(ω1 + ω2)/2` with the initial static period's gyro bias, linear ZUPT velocity correction, the",
        "encoder along the pair's heading); **floor** = `rims-cli analyze` on the same cell simulated",
        "`--ideal` (no noise, no residual errors: the method's own error on that course and rate).",
        "δ = mean relative position difference at the control points, drift = heading drift in °/s, both",
        "as `docs/navigation.md` (Metrics) defines them, means over the seeds.",
        "",
        "Targets (issue 14), on the seed means: `rims_pair`, `rims_single`, `encoder` against their plain",
        "counterparts δ ≤ max(1.1 × plain, plain + 0.0002) and drift ≤ max(1.1 × plain, plain + 0.0002 °/s);",
        "`fused` within the same bounds of the best plain method and ≤ 1.1 × the best of `rims_single`,",
        "`rims_pair`, `encoder`; `rims_pair` drift ≤ 0.0015 °/s wherever the plain pair gets ≤ 0.001 °/s.",
        "`zupt` (no rotation benefit) has no target here.",
        "",
        f"Seeds: {meta['seeds']}. Run: {meta['date']}, {meta['elapsed_min']:.1f} min on {meta['jobs']} processes; "
        f"code: `{meta['commit']}`.",
        "",
        f"**{n_ok} of {len(summary)} cells meet every target.**",
        "",
        "| cell | all targets met |",
        "|---|---|",
    ]
    for name, ok, missed, errors in summary:
        lines.append(f"| {name} | {'yes' if ok else ('ERROR' if errors else 'no (' + str(len(missed)) + ' missed)')} |")
    lines += ["", "## Cells", "", "| cell | scenario | simulator arguments |", "|---|---|---|"]
    for c in cells:
        lines.append(f"| {c['name']} | {c['description']} | `{' '.join(c['sim_args']) or '(defaults)'}` |")
    lines += [
        "",
        "## Results",
        "",
        "| cell | method | δ RIMS | δ plain | δ floor | drift RIMS | drift plain | drift floor | targets |",
        "|---|---|---|---|---|---|---|---|---|",
    ] + rows
    lines += ci_subset_section()
    errs = [(s[0], s[3]) for s in summary if s[3]]
    if errs:
        lines += ["", "## Errors", ""]
        for name, e in errs:
            for x in e:
                lines.append(f"* {name}: `{x.splitlines()[0][:300]}`")
    lines.append("")
    with open(path_md, "w") as fh:
        fh.write("\n".join(lines))
    with open(path_json, "w") as fh:
        json.dump(dict(meta=meta, cells=out_cells), fh, indent=1)
    return n_ok, len(summary)


SUBSET = os.path.join(REPO, "tests", "integration", "accuracy_subset.json")


def ci_subset_section():
    """docs/accuracy.md's account of the CI subset (tests/integration/accuracy_matrix.rs), from
    the expectations file the test reads."""
    try:
        with open(SUBSET) as fh:
            spec = json.load(fh)
    except FileNotFoundError:
        return []
    f = spec["regression_factor"]
    out = [
        "",
        "## CI subset",
        "",
        f"`cargo test --test integration accuracy_matrix` runs the cells {', '.join(spec['cells'])} at seeds "
        f"{spec['seeds']} without the noise floor (`tests/integration/accuracy_subset.json`, with the test build's "
        "`rims-cli`). Every check meets its target there except these, which miss it today and are held to "
        f"{f} × the value measured then (a regression fails the test):",
        "",
        "| cell | method | missed target | measured | regression bound |",
        "|---|---|---|---|---|",
    ]
    for e in spec["checks"]:
        if "missed_measured" in e:
            m = e["missed_measured"]
            out.append(f"| {e['cell']} | {e['method']} | {e['metric']} ({e['what']}) | {m:.4g} | {f * m:.4g} |")
    return out


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cells", default=None, help="comma-separated cell names (default: all)")
    p.add_argument("--seeds", default="1,2,3")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    p.add_argument("--work", default=os.path.join(REPO, "target", "accuracy-matrix"))
    p.add_argument("--python", default=sys.executable)
    p.add_argument("--rims-cli", default=os.path.join(REPO, "target", "release", "rims-cli"))
    p.add_argument("--no-build", action="store_true", help="do not run `cargo build --release -p rims-cli` first")
    p.add_argument("--out", default=os.path.join(REPO, "docs", "accuracy"),
                   help="output stem: STEM.md and STEM.json (default docs/accuracy)")
    p.add_argument("--list", action="store_true", help="list the cells and exit")
    p.add_argument("--no-floor", action="store_true",
                   help="skip the noise floor (the --ideal recordings and their analysis)")
    a = p.parse_args(argv)
    if a.list:
        for name, desc, args in CELLS:
            print(f"{name:28s} {desc}  [{' '.join(args)}]")
        return 0
    cells = CELLS
    if a.cells:
        want = a.cells.split(",")
        unknown = [w for w in want if w not in {c[0] for c in CELLS}]
        if unknown:
            raise SystemExit(f"unknown cells: {unknown} (see --list)")
        cells = [c for c in CELLS if c[0] in want]
    seeds = [int(s) for s in a.seeds.split(",")]
    if not a.no_build:
        subprocess.run(["cargo", "build", "--release", "-p", "rims-cli"], cwd=REPO, check=True)
    if not os.path.exists(a.rims_cli):
        raise SystemExit(f"{a.rims_cli} not found (build it: cargo build --release -p rims-cli)")
    commit = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=REPO, capture_output=True,
                            text=True).stdout.strip()
    t0 = time.time()
    jobs = [(name, args, s, a.work, a.python, a.rims_cli, not a.no_floor) for name, _, args in cells for s in seeds]
    results = {}
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for r in ex.map(job, jobs):
            results.setdefault(r["cell"], []).append(r)
            status = "error" if "error" in r else "ok"
            print(f"{r['cell']} seed {r['seed']}: {status} ({r['seconds']:.0f} s)", file=sys.stderr, flush=True)
    meta = dict(seeds=seeds, jobs=a.jobs, elapsed_min=(time.time() - t0) / 60.0, commit=commit,
                date=time.strftime("%Y-%m-%d", time.gmtime()))
    table = [dict(name=n, description=d, sim_args=ar, runs=results[n]) for n, d, ar in cells]
    n_ok, n = write_table(table, a.out + ".md", a.out + ".json", meta)
    print(f"{n_ok} of {n} cells meet every target; wrote {a.out}.md and {a.out}.json "
          f"({meta['elapsed_min']:.1f} min)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
