#!/usr/bin/env python3
"""Prototype of the pair's turn-rate error model on independent-simulator recordings.

Models of the pair's heading-rate error e = omega_motion - psi_dot (at rest: psi_dot = 0):
  A  plain: b = mean over the settled initial static period, held (the paper's method)
  B  RIMS today: b + c*w_rot with c fitted only when the settled static samples span > 0.5 rad/s
     of rate (never, in practice), b re-measured at every stop from its settled samples
     (rate steady >= max(2 s, 3 periods)), causal: held until the next stop
  C  joint: e = b_j + k*w_rot over ALL stationary samples (every stop, at whatever rate,
     spin-up included), one k for the run (prior sigma_k), b_j per stop; b linear between stops
  D  = C but b held constant from the initial static period (k from everything)
Heading error vs truth -> the drift metric of independent_sim (same definition as analyze).
"""
import json
import os
import math
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import independent_sim as isim  # noqa: E402
import reference_paper as ref  # noqa: E402


def load(d):
    rec = ref.read_recording(f"{d}/run.mcap")
    truth = json.load(open(f"{d}/truth.json"))
    setup = rec["setup"]
    g1, _ = ref.spse(rec["imu1"], setup["imu1"])
    g2, _ = ref.spse(rec["imu2"], setup["imu2"])
    t1 = rec["imu1_t"]
    g2i = ref.interp(t1, rec["imu2_t"], g2)
    t = (t1 - truth["t0_ns"]) * 1e-9
    wm = 0.5 * (g1[:, 2] + g2i[:, 2])
    wr = 0.5 * (g1[:, 2] - g2i[:, 2])
    tt = np.array(truth["trajectory"]["t_ns"]) - truth["t0_ns"]
    psi_true = np.interp(t, tt * 1e-9, np.unwrap(truth["trajectory"]["heading_rad"]))
    return t, wm, wr, psi_true, truth


def stationary_mask(t, truth, trim=0.5, spin=True):
    m = np.zeros(len(t), bool)
    for k, s in enumerate(truth["stops"]):
        lo = s["t_start_s"] + trim
        if k == 0 and not spin:
            lo = truth["settled_static_s"]
        m |= (t >= lo) & (t <= s["t_end_s"] - trim)
    return m


def one_pole(x, t, tau):
    from scipy.signal import lfilter
    dt = np.median(np.diff(t))
    a = 1.0 - math.exp(-dt / tau)
    y, _ = lfilter([a], [1.0, -(1.0 - a)], x[1:], zi=[(1.0 - a) * x[0]])
    return np.concatenate([[x[0]], y])


def steady_mask(t, wr, truth, settle_s=2.0, periods=3.0):
    """frontend's `settled`: fast (0.05 s) and slow (1 s) one-poles of w_rot agree within
    1 % + 0.005 rad/s for >= max(settle_s, periods / f_rot)."""
    fast = one_pole(wr, t, 0.05)
    slow = one_pole(wr, t, 1.0)
    ok = np.abs(fast - slow) < 0.01 * np.abs(slow) + 0.005
    dt = np.diff(t, prepend=t[0])
    steady = np.zeros_like(t)
    run = 0.0
    for i in range(len(t)):
        run = run + dt[i] if ok[i] else 0.0
        steady[i] = run
    w = np.abs(fast)
    return (steady >= settle_s) & ((w <= 1e-3 * 2 * math.pi) | (steady * w >= periods * 2 * math.pi))


def integrate(t, rate, psi0):
    dt = np.diff(t)
    return psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])


def stop_groups(t, truth, mask):
    out = []
    for s in truth["stops"]:
        sel = mask & (t >= s["t_start_s"]) & (t <= s["t_end_s"])
        if sel.any():
            out.append(sel)
    return out


def evaluate(t, est_err, wm, psi_true, truth):
    psi = integrate(t, wm - est_err, psi_true[0])
    e = psi - psi_true
    return isim.drift_metric(t, e, truth["legs"], truth["static_end_s"]), e


def model_A(t, wm, wr, truth):
    sel = (t >= truth["static_end_s"] - truth["settled_static_s"]) & (t <= truth["static_end_s"])
    return np.full_like(t, wm[sel].mean())


def model_B(t, wm, wr, truth):
    st = stationary_mask(t, truth) & steady_mask(t, wr, truth)
    err = np.zeros_like(t)
    b = None
    groups = stop_groups(t, truth, st)
    ends = [t[g].max() for g in groups]
    bs = [wm[g].mean() for g in groups]
    for k, (te, bk) in enumerate(zip(ends, bs)):
        nxt = ends[k + 1] if k + 1 < len(ends) else np.inf
        err[(t >= te) & (t < nxt)] = bk
    err[t < ends[0]] = bs[0]
    return err


def fit_joint(t, wm, wr, truth, mask, sigma_k=3e-4, linear_b=True):
    groups = stop_groups(t, truth, mask)
    n = len(groups)
    rows, ys = [], []
    for j, g in enumerate(groups):
        A = np.zeros((g.sum(), n + 1))
        A[:, j] = 1.0
        A[:, n] = wr[g]
        rows.append(A)
        ys.append(wm[g])
    A = np.vstack(rows)
    y = np.concatenate(ys)
    sig = np.std(np.diff(wm[groups[0]])) / math.sqrt(2)  # per-sample white noise
    # prior k ~ N(0, sigma_k)
    A = np.vstack([A / sig, np.eye(1, n + 1, n) / sigma_k])
    y = np.concatenate([y / sig, [0.0]])
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    bj, k = x[:n], x[n]
    tj = np.array([t[g].mean() for g in groups])
    if linear_b:
        b = np.interp(t, tj, bj)
    else:
        b = np.full_like(t, bj[0])
    return b + k * wr, k, bj


def main(dirs):
    for d in dirs:
        t, wm, wr, psi_true, truth = load(d)
        r = truth["residuals"]
        s1, s2 = r[0]["gyro_matrix"][2][2] - 1, r[1]["gyro_matrix"][2][2] - 1
        # pair error from z scales: wm = psi' (1+(s1+s2)/2) + theta' (s1-s2)/2, theta'=+w for IMU1
        k_true = 0.5 * (s1 - s2)
        res = {}
        res["A plain"] = evaluate(t, model_A(t, wm, wr, truth), wm, psi_true, truth)[0]
        res["B rims"] = evaluate(t, model_B(t, wm, wr, truth), wm, psi_true, truth)[0]
        allst = stationary_mask(t, truth)
        err_c, k, _ = fit_joint(t, wm, wr, truth, allst)
        res["C joint all-stationary"] = evaluate(t, err_c, wm, psi_true, truth)[0]
        err_d, _, _ = fit_joint(t, wm, wr, truth, allst, linear_b=False)
        res["D joint, b held"] = evaluate(t, err_d, wm, psi_true, truth)[0]
        st = allst & steady_mask(t, wr, truth)
        err_e, ke, _ = fit_joint(t, wm, wr, truth, st)
        res["E joint settled-only"] = evaluate(t, err_e, wm, psi_true, truth)[0]
        st_frac = [float(np.mean(steady_mask(t, wr, truth)[g])) for g in stop_groups(t, truth, allst)]
        print("   settled fraction of each stop:", " ".join(f"{x:.2f}" for x in st_frac))
        print(f"{d}: k_true {k_true:.3e} k_fit(all) {k:.3e} k_fit(settled) {ke:.3e}")
        for name, v in res.items():
            print(f"   {name:26s} drift {v:.5f} deg/s")


if __name__ == "__main__":
    main(sys.argv[1:])


def rims_heading_error(d, t, psi_true, method="rims_pair"):
    import csv
    ts, hs = [], []
    with open(f"{d}/traj.csv") as fh:
        for row in csv.DictReader(fh):
            if row["method"] == method:
                ts.append(int(row["t_ns"]))
                hs.append(float(row["heading_rad"]))
    truth = json.load(open(f"{d}/truth.json"))
    tr = (np.array(ts) - truth["t0_ns"]) * 1e-9
    h = np.interp(t, tr, np.unwrap(hs))
    return h - psi_true
