#!/usr/bin/env python3
"""Regenerate crates/rims-core/tests/data/calib/imucal_ferraris_reference.json: the PyPI
`imucal` package's own Ferraris calibration of its example session (MIT licence, copied
to <repo>/../shared/real-data/rotating; see the repository's SOURCES.md).

imucal's model: acc = (K_a R_a)⁻¹ (raw − b_a); gyr = (K_g R_g)⁻¹ (raw − K_ga acc − b_g).
The JSON holds RIMS's convention `raw = matrix · true + bias`: matrix = K R, plus K_ga and
gravity as imucal used them. The Rust test (crates/rims-core/tests/integration/
calib_ferraris.rs) runs rims_core::calib::calibrate on the same recording and compares.

The session's own section list ends each rotation section while the device is still
settling (up to 0.06° of the turn about x lies after the listed end, 1.7e-4 of a turn):
imucal sums the rate over the listed samples only, so that part is lost to its gyro scale,
while RIMS integrates from rest to rest. The gyro matrix the test compares with is therefore
imucal's calibration with each rotation section widened to the whole turn, from the last
still sample before it to the first still one after it (still: the largest rate deviation
from imucal's static bias within 10 samples below 0.3 °/s, above the 0.06 °/s quantisation
noise); imucal's result on the list as shipped is kept as `gyro_matrix_listed_sections`.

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


STILL_DEG_S = 0.3
STILL_SAMPLES = 10


def whole_turn_sections(data, sections, bias_deg_s):
    """The section list with each rotation section widened to the whole turn: moved out to
    the nearest run of STILL_SAMPLES samples whose rate deviates from the static bias by
    less than STILL_DEG_S. Returns (sections, rotation angle added per turn in degrees)."""
    rate = np.abs(data[["gyr_x", "gyr_y", "gyr_z"]].to_numpy() - bias_deg_s).max(axis=1)
    gyr = data[["gyr_x", "gyr_y", "gyr_z"]].to_numpy() - bias_deg_s
    out = {k: dict(v) for k, v in sections.items()}
    added = {}
    for k in ("x_rot", "y_rot", "z_rot"):
        start, end = sections[k]["start"], sections[k]["end"]
        while rate[start - STILL_SAMPLES:start].max() >= STILL_DEG_S:
            start -= 1
        while rate[end:end + STILL_SAMPLES].max() >= STILL_DEG_S:
            end += 1
        out[k] = {"start": int(start), "end": int(end)}
        extra = (gyr[start:sections[k]["start"]].sum(axis=0) + gyr[sections[k]["end"]:end].sum(axis=0)) / RATE_HZ
        added[k] = extra.tolist()
    return out, added


def main():
    data = pd.read_csv(os.path.join(REAL, "imucal_example_ferraris_session.csv"), index_col=0)
    with open(os.path.join(REAL, "imucal_example_ferraris_session_list.json")) as f:
        sections = json.load(f)
    section_list = pd.DataFrame(sections).T
    regions = ferraris_regions_from_section_list(data, section_list)
    cal = FerrarisCalibration()
    listed = cal.compute(regions, RATE_HZ, from_acc_unit="m/s^2", from_gyr_unit="deg/s")
    whole, widened = whole_turn_sections(data, sections, listed.b_g)
    regions_whole = ferraris_regions_from_section_list(data, pd.DataFrame(whole).T)
    info = cal.compute(regions_whole, RATE_HZ, from_acc_unit="m/s^2", from_gyr_unit="deg/s")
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
        "rotation_sections_whole_turns": {k: whole[k] for k in ("x_rot", "y_rot", "z_rot")},
        "turn_outside_listed_sections_deg": widened,
        "gyro_matrix_listed_sections": (listed.K_g @ listed.R_g).tolist(),
    }
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
