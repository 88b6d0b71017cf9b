#!/usr/bin/env python3
"""Regenerate the Allan deviation reference numbers in crates/rims-core/tests/data/allan/.

The reference is the independent implementation `allantools.oadev` (PyPI `allantools`,
data_type="freq") run on the real static recordings in <repo>/../shared/real-data/static.
The Rust tests (crates/rims-core/tests/integration/allan_reference.rs) read the same files, compute the
overlapping Allan deviation at the same cluster sizes and must agree within 1 %.

Usage (a throwaway venv; nothing is installed into the project):
    python3 -m venv /tmp/allanenv && /tmp/allanenv/bin/pip install allantools numpy
    /tmp/allanenv/bin/python scripts/gen_allan_reference.py

Units are converted to SI exactly as the Rust test helpers do: gyro rad/s, accel m/s²
(1 g = 9.80665 m/s², 1° = π/180 rad, 1″ = π/648000 rad).
"""
import gzip
import json
import math
import os
import sys

import allantools
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REAL = os.path.join(os.path.dirname(REPO), "shared", "real-data", "static")
OUT = os.path.join(REPO, "crates", "rims-core", "tests", "data", "allan")
G = 9.80665
DEG = math.pi / 180.0
ARCSEC = math.pi / 648000.0
POINTS_PER_DECADE = 10


def cluster_sizes(n):
    """Same rule as rims_core::allan::log_spaced_cluster_sizes."""
    mmax = (n - 1) // 2
    out, i = [], 0
    while True:
        m = int(round(10 ** (i / POINTS_PER_DECADE)))
        if m > mmax:
            break
        if not out or out[-1] != m:
            out.append(m)
        i += 1
    return out


def load_hipnuc():
    path = os.path.join(REAL, "hipnuc_ch104_static_100hz.csv.gz")
    with gzip.open(path, "rt") as f:
        rows = [l for l in f if l and l[0] not in "#t"]
    a = np.array([[float(v) for v in r.split(",")] for r in rows])
    axes = {
        "gyro_x_rad_s": a[:, 4] * DEG,
        "gyro_y_rad_s": a[:, 5] * DEG,
        "gyro_z_rad_s": a[:, 6] * DEG,
        "accel_x_m_s2": a[:, 1] * G,
        "accel_y_m_s2": a[:, 2] * G,
        "accel_z_m_s2": a[:, 3] * G,
    }
    return "hipnuc_ch104_static_100hz.csv.gz", 100.0, axes


def load_psins():
    path = os.path.join(REAL, "psins_lasergyro.imu")
    with open(path) as f:
        lines = [l for l in f if l.strip() and not l.startswith("%")]
    params = [float(v) for v in lines[1].split()]
    scale = [float(v) for v in lines[2].split()]
    dt = params[4] * 1e-3
    a = np.array([[float(v) for v in l.split()] for l in lines[3:]])
    axes = {}
    for i, n in enumerate("xyz"):
        axes[f"gyro_{n}_rad_s"] = a[:, i] * scale[i] * ARCSEC / dt
    for i, n in enumerate("xyz"):
        axes[f"accel_{n}_m_s2"] = a[:, 3 + i] * scale[3 + i] * 1e-6 * G / dt
    return "psins_lasergyro.imu", 1.0 / dt, axes


def main():
    os.makedirs(OUT, exist_ok=True)
    for name, rate, axes in (load_hipnuc(), load_psins()):
        n = len(next(iter(axes.values())))
        ms = cluster_sizes(n)
        doc = {
            "source": name,
            "generator": "scripts/gen_allan_reference.py",
            "reference": f"allantools {allantools.__version__} oadev(data_type='freq')",
            "sample_rate_hz": rate,
            "n_samples": n,
            "cluster_sizes": ms,
            "axes": {},
        }
        for axis, y in axes.items():
            taus = np.array(ms, dtype=float) / rate
            t2, ad, _, _ = allantools.oadev(y, rate=rate, data_type="freq", taus=taus)
            m_used = [int(round(t * rate)) for t in t2]
            if m_used != ms:
                sys.exit(f"{name} {axis}: allantools used other cluster sizes")
            doc["axes"][axis] = {
                "mean": float(np.mean(y)),
                "adev": [float(v) for v in ad],
            }
        stem = os.path.splitext(name.replace(".csv.gz", ""))[0]
        out = os.path.join(OUT, f"{stem}.oadev.json")
        with open(out, "w") as f:
            json.dump(doc, f, indent=1)
            f.write("\n")
        print(f"wrote {out}: {len(ms)} cluster times x {len(axes)} axes, N = {n}")


if __name__ == "__main__":
    main()
