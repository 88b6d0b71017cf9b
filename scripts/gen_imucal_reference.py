#!/usr/bin/env python3
"""Regenerate crates/rims-core/tests/data/calib/imucal_ferraris_reference.json: the PyPI
`imucal` package's own Ferraris calibration of its example session (MIT licence, copied
to <repo>/../shared/real-data/rotating; see the repository's SOURCES.md).

imucal's model: acc = (K_a R_a)⁻¹ (raw − b_a); gyr = (K_g R_g)⁻¹ (raw − K_ga acc − b_g).
The JSON holds RIMS's convention `raw = matrix · true + bias`: matrix = K R, plus K_ga and
gravity as imucal used them. The Rust test (crates/rims-core/tests/integration/
calib_ferraris.rs) runs rims_core::calib::calibrate on the same recording and compares.

Usage (a throwaway venv; nothing is installed into the project):
    python3 -m venv /tmp/calenv && /tmp/calenv/bin/pip install imucal
    /tmp/calenv/bin/python scripts/gen_imucal_reference.py
(RIMS_REAL_DATA overrides the location of real-data/.)
"""
import json
import os

import imucal
import numpy as np
import pandas as pd
from imucal import FerrarisCalibration, ferraris_regions_from_section_list

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
REAL = os.path.join(
    os.environ.get("RIMS_REAL_DATA", os.path.join(os.path.dirname(REPO), "shared", "real-data")),
    "rotating",
)
OUT = os.path.join(REPO, "crates", "rims-core", "tests", "data", "calib", "imucal_ferraris_reference.json")
RATE_HZ = 102.4


def main():
    data = pd.read_csv(os.path.join(REAL, "imucal_example_ferraris_session.csv"), index_col=0)
    with open(os.path.join(REAL, "imucal_example_ferraris_session_list.json")) as f:
        sections = json.load(f)
    section_list = pd.DataFrame(sections).T
    regions = ferraris_regions_from_section_list(data, section_list)
    cal = FerrarisCalibration()
    info = cal.compute(regions, RATE_HZ, from_acc_unit="m/s^2", from_gyr_unit="deg/s")
    deg = np.pi / 180.0
    acc_m = info.K_a @ info.R_a
    gyr_m = info.K_g @ info.R_g
    out = {
        "source": "imucal %s FerrarisCalibration on example_data/example_ferraris_session" % imucal.__version__,
        "sampling_rate_hz": RATE_HZ,
        "gravity_m_s2": float(cal.grav),
        "accel_matrix": acc_m.tolist(),
        "accel_bias_m_s2": info.b_a.tolist(),
        "gyro_matrix": gyr_m.tolist(),
        # imucal works in the input's unit (deg/s): its bias is converted here.
        "gyro_bias_rad_s": (info.b_g * deg).tolist(),
        "gyro_g_sensitivity_rad_s_per_m_s2": (info.K_ga * deg).tolist(),
    }
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
