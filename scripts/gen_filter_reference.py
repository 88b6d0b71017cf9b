#!/usr/bin/env python3
"""Regenerate the scipy reference set for rims-core's Butterworth design and response.

    python3 -m venv /tmp/scipyenv && /tmp/scipyenv/bin/pip install scipy numpy
    /tmp/scipyenv/bin/python scripts/gen_filter_reference.py

writes crates/rims-core/tests/data/filter/butter_reference.json, read by
crates/rims-core/tests/integration/filter_scipy_reference.rs (the tests need no Python).

Coverage: every type, orders 1..=8 (odd and even), sample rates 50-2000 Hz, edges from
0.05 Hz up to 0.45*fs; for each design the sos array of
scipy.signal.butter(order, edges, btype, fs=fs, output='sos') and the complex response of
scipy.signal.sosfreqz at frequencies away from the filter's zeros. Deterministic (fixed seed).
"""
import json
import pathlib

import numpy as np
import scipy
import scipy.signal as sig

OUT = pathlib.Path(__file__).resolve().parent.parent / "crates/rims-core/tests/data/filter/butter_reference.json"
RATES = [50.0, 100.0, 200.0, 500.0, 1000.0, 2000.0]


def cases():
    rng = np.random.default_rng(20261214)
    out = []
    for btype in ["lowpass", "highpass", "bandpass", "bandstop"]:
        for order in range(1, 9):
            # Extremes first: lowest edge at the highest rate, highest edge at the lowest.
            fixed = []
            if btype in ("lowpass", "highpass"):
                fixed = [(2000.0, [0.05]), (50.0, [0.45 * 50.0]), (100.0, [25.0 * 0.5])]
            else:
                fixed = [(2000.0, [0.05, 0.0625]), (50.0, [0.05, 0.45 * 50.0]),
                         (100.0, [0.8, 1.25]), (1000.0, [0.45 * 1000.0 * 0.5, 0.45 * 1000.0])]
            for fs, edges in fixed:
                out.append((btype, order, fs, edges))
            for _ in range(3):
                fs = float(rng.choice(RATES))
                lo, hi = np.log(0.05), np.log(0.45 * fs)
                if btype in ("lowpass", "highpass"):
                    edges = [float(np.exp(rng.uniform(lo, hi)))]
                else:
                    a, b = sorted(np.exp(rng.uniform(lo, hi, size=2)))
                    if b / a < 1.01:
                        b = min(a * 1.5, 0.45 * fs)
                    edges = [float(a), float(b)]
                out.append((btype, order, fs, edges))
    return out


def response_freqs(fs, edges, btype):
    f = list(np.geomspace(0.01, 0.49 * fs, 9)) + list(edges)
    f += [e * 0.9 for e in edges] + [min(e * 1.1, 0.49 * fs) for e in edges]
    if btype == "bandstop":
        # stay off the notch centre (a zero: relative comparison meaningless there)
        w = 4 * np.tan(np.pi * np.array(edges) / fs)
        centre = fs / np.pi * np.arctan(np.sqrt(w[0] * w[1]) / 4)
        f = [x for x in f if abs(x - centre) > 1e-3 * centre]
    return sorted(set(float(x) for x in f))


def main():
    entries = []
    for btype, order, fs, edges in cases():
        wn = edges[0] if len(edges) == 1 else edges
        sos = sig.butter(order, wn, btype, fs=fs, output="sos")
        hz = response_freqs(fs, edges, btype)
        _, h = sig.sosfreqz(sos, worN=np.array(hz), fs=fs)
        entries.append({
            "btype": btype, "order": order, "fs": fs, "edges": edges,
            "sos": [[float(c) for c in row] for row in sos],
            "response": [{"hz": f, "re": float(x.real), "im": float(x.imag),
                          "db": float(20 * np.log10(abs(x))),
                          "phase_deg": float(np.degrees(np.angle(x)))} for f, x in zip(hz, h)],
        })
    OUT.parent.mkdir(parents=True, exist_ok=True)
    doc = {"generator": "scripts/gen_filter_reference.py", "scipy": scipy.__version__,
           "numpy": np.__version__, "cases": entries}
    OUT.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {len(entries)} cases to {OUT}")


if __name__ == "__main__":
    main()
