#!/usr/bin/env python3
"""PROTOTYPE, not the plain reference: scripts/reference_paper.py with experimental knobs
(environment variables) used to diagnose issue 14 on independent-simulator recordings.

* GROW_S=s       grow every detected stop by s seconds at both ends (negative: shrink)
* ZMEAN=1        ZUPT anchors: the mean mechanised velocity over each stop instead of the
                 velocity at the stop's boundary sample; ZMEAN=2: a line fitted over the stop,
                 evaluated at the boundary
* LEVEL=m        the level: static (the initial static period's, held; default), linear
                 (each stop's mean, linear between the stops' middles), prev (each segment
                 the previous stop's), segconst (each segment the mean of its two stops')
* JOINT=1        no band stop: per IMU, the trolley-frame horizontal specific force at each
                 stop is fitted as L + Rz(theta_i) b (level L, body-frame bias b, four
                 unknowns, TRIM_S seconds trimmed from each stop end), interpolated between
                 stops (BINTERP=linear, or =static: the initial static period's, held) and
                 subtracted; ALSO_BS=1 applies the band stop afterwards as well

Usage: reference_knobs.py RUN.mcap (prints reference_paper.py's JSON).
"""


import argparse
import json
import math
import struct
import sys
import tomllib

import numpy as np
from mcap.reader import make_reader
from scipy.signal import butter, sosfiltfilt

import os
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from reference_paper import (  # noqa: E402  the plain reference's reading, SPSE, stop detection and metrics
    _header,
    _align,
    _fixed,
    read_recording,
    spse,
    interp,
    moving_window_max_abs_diff,
    window_mean,
    stop_intervals,
    heading_error_along,
    metrics,
    window_mean_2,
)

# ---------------------------------------------------------------------------------------------
# Reading (docs/recording-format.md)
# ---------------------------------------------------------------------------------------------


# ---------------------------------------------------------------------------------------------
# Processing
# ---------------------------------------------------------------------------------------------


def mechanise(t_s, acc_nav, stops, p0):
    """Trapezoidal velocity and position from rest at p0, with the paper's linear ZUPT
    correction between consecutive stops (index intervals); velocity is zero during stops."""
    n = len(t_s)
    dt = np.diff(t_s)
    v = np.zeros((n, 2))
    for k in range(1, n):
        v[k] = v[k - 1] + 0.5 * (acc_nav[k] + acc_nav[k - 1]) * dt[k - 1]
    stopped = np.zeros(n, dtype=bool)
    for a, b in stops:
        stopped[a:b + 1] = True
    # ZUPT: in each motion interval (end of a stop i0, start of the next i1) the velocity
    # integrated from zero at i0 is corrected by a line through zero at i0 and v(i1) at i1
    vc = np.zeros((n, 2))
    import os
    zmean = os.environ.get("ZMEAN") == "1"
    for (s0, e0), (s1, e1) in zip(stops[:-1], stops[1:]):
        seg = slice(e0, s1 + 1)
        if os.environ.get("ZMEAN") == "2":
            def at(a, b, i):
                tt = t_s[a:b + 1]
                A = np.stack([tt - t_s[i], np.ones_like(tt)], axis=1)
                return np.linalg.lstsq(A, v[a:b + 1], rcond=None)[0][1]
            v0 = at(s0, e0, e0)
            v1 = at(s1, e1, s1)
        elif zmean:
            v0 = v[s0:e0 + 1].mean(axis=0)
            v1 = v[s1:e1 + 1].mean(axis=0)
        else:
            v0, v1 = v[e0], v[s1]
        w = v[seg] - v0
        frac = (t_s[seg] - t_s[e0]) / (t_s[s1] - t_s[e0])
        vc[seg] = w - frac[:, None] * (v1 - v0)[None, :]
    if stops:
        # after the last stop (if the run ends moving): uncorrected
        e_last = stops[-1][1]
        vc[e_last:] = v[e_last:] - v[e_last]
        vc[:stops[0][0] + 1] = 0.0
    vc[stopped] = 0.0
    p = np.zeros((n, 2))
    p[0] = p0
    for k in range(1, n):
        p[k] = p[k - 1] + 0.5 * (vc[k] + vc[k - 1]) * dt[k - 1]
    return p, vc


def process(rec):
    import os
    setup = rec["setup"]
    spr = float(setup["platforms"]["steps_per_revolution"])
    pos = np.array(setup["trolley"]["platform_positions_m"], dtype=float)
    t_ns = rec["imu1_t"]
    t_s = (t_ns - t_ns[0]) * 1e-9
    n = len(t_ns)
    dt_med = float(np.median(np.diff(t_s)))
    fs = 1.0 / dt_med

    g1, a1 = spse(rec["imu1"], setup["imu1"])
    g2, a2 = spse(rec["imu2"], setup["imu2"])
    # the known lever arms (setup): a sensor at r from its platform axis, the body turning at
    # omega_z, feels omega_z' J r - omega_z^2 r (centripetal and tangential), removed here
    for g, a, t_own, key in ((g1, a1, rec["imu1_t"], "imu1"), (g2, a2, rec["imu2_t"], "imu2")):
        r = np.array(setup[key].get("lever_arm_m", [0.0, 0.0, 0.0]), dtype=float)
        ts = (t_own - t_own[0]) * 1e-9
        wz = g[:, 2]
        wdot = np.gradient(window_mean(wz, max(1, int(round(0.05 * fs)))), ts)
        a[:, 0] -= -wdot * r[1] - wz**2 * r[0]
        a[:, 1] -= wdot * r[0] - wz**2 * r[1]
    # platform angles at each IMU's own instants, body -> trolley there
    steps = rec["plat"][:, 2:4]
    th1 = 2 * math.pi * interp(rec["imu1_t"], rec["plat_t"], steps[:, 0]) / spr
    th2_own = 2 * math.pi * interp(rec["imu2_t"], rec["plat_t"], steps[:, 1]) / spr
    c1, s1 = np.cos(th1), np.sin(th1)
    f1 = np.stack([c1 * a1[:, 0] - s1 * a1[:, 1], s1 * a1[:, 0] + c1 * a1[:, 1]], axis=1)
    c2, s2 = np.cos(th2_own), np.sin(th2_own)
    f2_own = np.stack([c2 * a2[:, 0] - s2 * a2[:, 1], s2 * a2[:, 0] + c2 * a2[:, 1]], axis=1)
    f2 = interp(t_ns, rec["imu2_t"], f2_own)
    wz1 = g1[:, 2]
    wz2 = interp(t_ns, rec["imu2_t"], g2[:, 2])

    omega_rot = 0.5 * (wz1 - wz2)  # eq. 4
    omega_motion = 0.5 * (wz1 + wz2)  # eq. 5 (omega_z1 - omega_rot)

    # the fixed band stop at the run's median rotation rate
    f_rot = float(np.median(np.abs(omega_rot))) / (2 * math.pi)
    sos = butter(2, [0.95 * f_rot, 1.0526 * f_rot], btype="bandstop", fs=fs, output="sos")
    f_pair = sosfiltfilt(sos, 0.5 * (f1 + f2), axis=0)
    f_single = sosfiltfilt(sos, f1, axis=0)

    # encoder on IMU1's instants
    has_enc = len(rec["enc"]) > 1
    cpm = float(setup["trolley"].get("encoder_counts_per_metre", 0.0) or 0.0)
    enc_m = interp(t_ns, rec["enc_t"], rec["enc"]) / cpm if has_enc and cpm > 0 else None

    # stop detection (the paper's ZUPT needs the stops; the rule is stated in the docstring)
    half = max(1, int(round(0.25 * fs)))
    rate_w = window_mean(omega_motion - np.median(omega_motion[: int(2 * fs)]), half)
    # ^ bias of the first seconds as a provisional reference for the turn-rate test
    if enc_m is not None:
        still = moving_window_max_abs_diff(enc_m, half) < 0.5 / cpm
    else:
        acc_dev = np.hypot(*(f_pair - window_mean_2(f_pair, half)).T)
        still = window_mean(acc_dev, half) < 0.05
    stopped = still & (np.abs(rate_w) < 0.01)
    stops = [s for s in stop_intervals(stopped) if t_s[s[1]] - t_s[s[0]] >= 0.3]
    import os
    grow = int(round(float(os.environ.get("GROW_S", "0")) * fs))
    stops = [(max(0, a - (grow if a > 0 else 0)), min(n - 1, b + (grow if b < n - 1 else 0))) for a, b in stops]
    if not stops or stops[0][0] != 0:
        raise SystemExit("the recording does not start at rest")
    stopped = np.zeros(n, dtype=bool)
    for a, b in stops:
        stopped[a:b + 1] = True
    moving = ~stopped
    motion_start_ns = t_ns[stops[0][1]]

    # settled part of the initial static period: the rotation rate within 1 % of its value at
    # the end of that period
    i_end = stops[0][1]
    w_end = np.mean(np.abs(omega_rot[max(0, i_end - int(fs)):i_end + 1]))
    settled = np.where(np.abs(np.abs(window_mean(omega_rot, half)) - w_end) < 0.01 * w_end)[0]
    settled = settled[settled <= i_end]
    first = settled[0] if len(settled) else 0
    # skip the first second after settling (the band stop's own transient)
    first = min(first + int(fs), i_end - int(fs))
    st = slice(first, i_end + 1)
    b_pair = float(np.mean(omega_motion[st]))
    level_pair = np.mean(f_pair[st], axis=0)
    level_single = np.mean(f_single[st], axis=0)
    lv_mode = os.environ.get("LEVEL", "static")
    if lv_mode != "static":
        # per-stop levels (the initial static period's settled stretch, then each whole stop)
        def per_stop(f):
            mids, lv = [], []
            for k_, (a_, b_) in enumerate(stops):
                sl = st if k_ == 0 else slice(a_, b_ + 1)
                mids.append(t_s[(a_ + b_) // 2])
                lv.append(np.mean(f[sl], axis=0))
            mids, lv = np.array(mids), np.array(lv)
            if lv_mode == "linear":
                return np.stack([np.interp(t_s, mids, lv[:, j]) for j in range(2)], axis=1)
            out = np.tile(lv[0], (n, 1))
            for k_ in range(len(stops) - 1):
                seg = slice(stops[k_][0], stops[k_ + 1][0])
                out[seg] = lv[k_] if lv_mode == "prev" else 0.5 * (lv[k_] + lv[k_ + 1])
            out[stops[-1][0]:] = lv[-1]
            return out
        level_pair = per_stop(f_pair)
        level_single = per_stop(f_single)
    if os.environ.get("JOINT") == "1":
        th2 = 2 * math.pi * interp(t_ns, rec["plat_t"], steps[:, 1]) / spr
        trim = int(round(float(os.environ.get("TRIM_S", "0.3")) * fs))
        interp_b = os.environ.get("BINTERP", "linear")
        fixed = []
        for fi, thi in ((f1, th1), (f2, th2)):
            c, s_ = np.cos(thi), np.sin(thi)
            mids, pars = [], []
            for k_, (a_, b_) in enumerate(stops):
                lo = (first if k_ == 0 else a_ + trim)
                hi = b_ - trim
                if hi - lo < int(fs):
                    continue
                sl = slice(lo, hi + 1)
                nn = hi + 1 - lo
                A = np.zeros((2 * nn, 4))
                A[0::2, 0] = 1; A[1::2, 1] = 1
                A[0::2, 2] = c[sl]; A[0::2, 3] = -s_[sl]
                A[1::2, 2] = s_[sl]; A[1::2, 3] = c[sl]
                y = np.empty(2 * nn); y[0::2] = fi[sl, 0]; y[1::2] = fi[sl, 1]
                x = np.linalg.lstsq(A, y, rcond=None)[0]
                mids.append(t_s[(lo + hi) // 2]); pars.append(x)
            mids = np.array(mids); pars = np.array(pars)
            if interp_b == "linear":
                P = np.stack([np.interp(t_s, mids, pars[:, j]) for j in range(4)], axis=1)
            else:  # the initial static period's
                P = np.tile(pars[0], (n, 1))
            rb = np.stack([c * P[:, 2] - s_ * P[:, 3], s_ * P[:, 2] + c * P[:, 3]], axis=1)
            fixed.append(fi - P[:, 0:2] - rb)
        f_pair = 0.5 * (fixed[0] + fixed[1])
        f_single = fixed[0]
        if os.environ.get("ALSO_BS") == "1":
            f_pair = sosfiltfilt(sos, f_pair, axis=0)
            f_single = sosfiltfilt(sos, f_single, axis=0)
        level_pair = np.zeros(2)
        level_single = np.zeros(2)

    # headings
    psi0 = math.radians(float(setup["course"]["initial_heading_deg"]))
    dts = np.diff(t_s)
    w = omega_motion - b_pair
    psi_pair = psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * dts)])
    # single: heading = int omega_z1 dt - theta_1 (+ its own static bias)
    int_w1 = np.concatenate([[0.0], np.cumsum(0.5 * (wz1[1:] + wz1[:-1]) * dts)])
    h_single_raw = int_w1 - (th1 - th1[0])
    # its bias: slope of the raw heading over the settled static stretch
    A = np.stack([t_s[st], np.ones(len(t_s[st]))], axis=1)
    b_single = float(np.linalg.lstsq(A, h_single_raw[st], rcond=None)[0][0])
    psi_single = psi0 + h_single_raw - b_single * t_s
    psi_single -= psi_single[i_end] - psi0  # aligned at the end of the static period
    psi_pair -= psi_pair[i_end] - psi0

    cps = {int(c["id"]): (float(c["x"]), float(c["y"])) for c in setup["course"]["control_points"]}
    mark_idx = []
    for tm, cid in rec["marks"]:
        i = int(np.searchsorted(t_ns, tm))
        if i >= n:
            i = n - 1
        elif i > 0 and (tm - t_ns[i - 1]) <= (t_ns[i] - tm):
            i -= 1
        mark_idx.append((i, cid))
    start_id = next((cid for _, cid in mark_idx if cid in cps), None)
    if start_id is None:
        start_id = int(setup["course"]["control_points"][0]["id"])
    p_start = np.array(cps[start_id])

    def rot(psi, v):
        c, s = np.cos(psi), np.sin(psi)
        return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]], axis=1)

    def offset(psi, pt):
        return rot(psi, np.tile(pt, (len(psi), 1)))

    out = {}
    mid = 0.5 * (pos[0] + pos[1])
    results = {}
    # rims_pair: the midpoint's acceleration
    acc_nav = rot(psi_pair, f_pair - level_pair)
    pm0 = p_start + offset(psi_pair[:1], mid)[0]
    pm, _ = mechanise(t_s, acc_nav, stops, pm0)
    p = pm - offset(psi_pair, mid)
    results["rims_pair"] = (p, psi_pair)
    # rims_single: IMU1's own platform axis
    acc_nav = rot(psi_single, f_single - level_single)
    pp0 = p_start + offset(psi_single[:1], pos[0])[0]
    pp, _ = mechanise(t_s, acc_nav, stops, pp0)
    results["rims_single"] = (pp - offset(psi_single, pos[0]), psi_single)
    if enc_m is not None:
        d = np.diff(enc_m)
        hm = 0.5 * (psi_pair[1:] + psi_pair[:-1])
        pe = np.zeros((n, 2))
        pe[0] = p_start
        pe[1:] = p_start + np.cumsum(np.stack([d * np.cos(hm), d * np.sin(hm)], axis=1), axis=0)
        results["encoder"] = (pe, psi_pair)
        travelled = np.concatenate([[0.0], np.cumsum(np.abs(d))])
    else:
        pp_ = results["rims_pair"][0]
        travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pp_, axis=0).T))])
    for name, (p, psi) in results.items():
        m = metrics(t_ns, p[:, 0], p[:, 1], psi, moving, travelled, mark_idx, cps, motion_start_ns)
        m["name"] = name
        out[name] = m
    return dict(
        generator="scripts/reference_paper.py",
        f_rot_hz=f_rot,
        pair_gyro_bias_rad_s=b_pair,
        single_gyro_bias_rad_s=b_single,
        stops=len(stops),
        methods=[out[k] for k in ("rims_single", "rims_pair", "encoder") if k in out],
    )


def main(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("recording", help="a RIMS recording (.mcap) with the rims.setup metadata")
    a = p.parse_args(argv)
    rec = read_recording(a.recording)
    res = process(rec)
    json.dump(res, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main(sys.argv[1:])
