//! Kalibr's noise parameters (what `rims-cli allan --kalibr` writes: `kalibr_noise` of
//! `fit_noise` on the overlapping Allan curves at `log_spaced_cluster_sizes(n, 10)`) on the
//! real ADIS16405 static capture (2.78 h at 100 Hz, an R `.rda` in
//! `../shared/real-data/static`), against the same fit on `allantools.oadev`'s curves of the
//! same data; both, and the curves themselves, within 1e-10 relative (measured 2.7e-11 for
//! the curves, 2.5e-12 for the Kalibr parameters: floating-point summation order). The `.rda` is read at test time by the PyPI
//! `rdata` package (and allantools run there too): nothing derived from the file is committed.
//! Under `CI=true` a missing file fails the test.

use crate::common;

use rims_core::allan::{
    fit_noise, kalibr_noise, log_spaced_cluster_sizes, AllanPoint, AllanWorkspace, NoiseFit,
};
use std::path::PathBuf;
use std::process::Command;

/// `<repo>/../shared/real-data/<rel>` (or under `$RIMS_REAL_DATA`); `None` with a note when
/// missing outside CI, a failure under `CI=true`.
fn real_data(rel: &str) -> Option<PathBuf> {
    let root = std::env::var_os("RIMS_REAL_DATA").map_or_else(
        || PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/real-data")),
        PathBuf::from,
    );
    let p = root.join(rel);
    if p.exists() {
        return Some(p);
    }
    assert!(
        !std::env::var("CI").is_ok_and(|v| v == "true"),
        "real data {} is missing (required under CI=true)",
        p.display()
    );
    eprintln!("note: {} is missing; test skipped", p.display());
    None
}

/// Reads the `.rda`, writes the six SI columns (gyro rad/s, accel m/s², as
/// `scripts/independent_sim.py` converts them) as little-endian f64 to `OUT/axes.f64`, and
/// prints allantools' overlapping ADEV at the cluster sizes of
/// `rims_core::allan::log_spaced_cluster_sizes(n, 10)`.
const SCRIPT: &str = r#"
import json, sys, warnings
import numpy as np
import rdata, allantools
path, out = sys.argv[1], sys.argv[2]
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    d = rdata.read_rda(path)
x = np.asarray(next(iter(d.values())), dtype=float)
cols = np.column_stack([np.radians(x[:, 0:3]), x[:, 3:6] * 9.80665])
np.ascontiguousarray(cols.T).astype("<f8").tofile(out + "/axes.f64")
n, rate = cols.shape[0], 100.0
mmax, ms, i = (n - 1) // 2, [], 0
while True:
    m = int(round(10 ** (i / 10)))
    if m > mmax:
        break
    if not ms or ms[-1] != m:
        ms.append(m)
    i += 1
res = {"n": n, "rate_hz": rate, "cluster_sizes": ms, "adev": [],
       "allantools": allantools.__version__}
for k in range(6):
    t2, ad, _, _ = allantools.oadev(cols[:, k], rate=rate, data_type="freq",
                                    taus=np.array(ms, dtype=float) / rate)
    if [int(round(t * rate)) for t in t2] != ms:
        sys.exit("allantools used other cluster sizes")
    res["adev"].append([float(v) for v in ad])
print(json.dumps(res))
"#;

#[test]
fn adis16405_kalibr_matches_allantools() {
    let Some(rda) = real_data("static/imudata_adis_16405_imu1.rda") else {
        return;
    };
    let Some(py) = common::python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(&py)
        .arg("-c")
        .arg(SCRIPT)
        .arg(&rda)
        .arg(dir.path())
        .output()
        .expect("run python");
    assert!(out.status.success(), "{}", common::text(&out.stderr));
    let reference: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let n = reference["n"].as_u64().unwrap() as usize;
    let rate = reference["rate_hz"].as_f64().unwrap();
    assert_eq!(n, 1_000_000, "the capture is 1 000 000 samples");
    let sizes = log_spaced_cluster_sizes(n, 10);
    let theirs_sizes: Vec<usize> = reference["cluster_sizes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(sizes, theirs_sizes, "same cluster sizes as the CLI");
    let bytes = std::fs::read(dir.path().join("axes.f64")).unwrap();
    assert_eq!(bytes.len(), 6 * n * 8);
    let column = |k: usize| {
        bytes[k * n * 8..(k + 1) * n * 8]
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
    };
    let mut ws = AllanWorkspace::with_capacity(n);
    let mut ours: Vec<(Vec<AllanPoint>, NoiseFit)> = Vec::new();
    let mut theirs: Vec<(Vec<AllanPoint>, NoiseFit)> = Vec::new();
    let mut worst_curve = 0.0f64;
    for k in 0..6 {
        let mut curve = Vec::new();
        ws.overlapping_adev(column(k), rate, &sizes, &mut curve)
            .unwrap();
        let r: Vec<AllanPoint> = curve
            .iter()
            .zip(reference["adev"][k].as_array().unwrap())
            .map(|(p, q)| AllanPoint {
                adev: q.as_f64().unwrap(),
                ..*p
            })
            .collect();
        for (p, q) in curve.iter().zip(&r) {
            let rel = (p.adev - q.adev).abs() / q.adev;
            assert!(
                rel < 1e-10,
                "axis {k} τ {} s: ours {} allantools {}",
                p.tau_s,
                p.adev,
                q.adev
            );
            worst_curve = worst_curve.max(rel);
        }
        let (fo, fr) = (fit_noise(&curve), fit_noise(&r));
        ours.push((curve, fo));
        theirs.push((r, fr));
    }
    let mut worst = 0.0f64;
    for (name, triad) in [("gyro", 0..3), ("accel", 3..6)] {
        let pick = |v: &[(Vec<AllanPoint>, NoiseFit)]| {
            let axes: Vec<_> = v[triad.clone()]
                .iter()
                .map(|(c, f)| (c.as_slice(), f))
                .collect();
            kalibr_noise(&axes).expect("Kalibr parameters")
        };
        let (a, b) = (pick(&ours), pick(&theirs));
        eprintln!("ADIS16405 {name}: ours {a:?}\n  allantools {b:?}");
        assert_eq!(a.random_walk_bound_axes, b.random_walk_bound_axes);
        for (x, y) in [
            (a.noise_density, b.noise_density),
            (a.random_walk, b.random_walk),
        ] {
            assert!(x > 0.0 && y > 0.0);
            let rel = (x - y).abs() / y;
            assert!(rel < 1e-10, "{name}: ours {x} allantools {y}");
            worst = worst.max(rel);
        }
    }
    eprintln!(
        "ADIS16405 (allantools {}): curves within {worst_curve:.2e}, Kalibr parameters within {worst:.2e} relative",
        reference["allantools"]
    );
}
