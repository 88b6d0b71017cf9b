#!/usr/bin/env python3
"""A plain implementation of the paper's RIMS method, for comparison with `rims-cli analyze`.

Written from the paper (`../shared/seeds/000_0aced7afb1b7307c.txt`, section 3 and Fig. 4) and
the repository's documentation (`docs/recording-format.md` for the recording,
`docs/navigation.md` "Metrics" for the scores, `crates/rims-core/src/frames.rs` for the sign
conventions). It imports nothing of the repository: numpy, scipy and the `mcap` reader only, with
the CDR payloads decoded here by hand following the documented layout.

The method, done plainly (offline, one pass, no adaptive parts):

* SPSE: `true = matrix^-1 (raw - bias)` per sensor, from the setup embedded in the recording.
* Platform angle from the step counts, `theta_i = 2 pi steps_i / steps_per_revolution`; each
  IMU's horizontal specific force is turned into the trolley frame at its own sample instants
  (`f_trolley = Rz(theta_i) f_body`), then IMU2 and the encoder are interpolated linearly onto
  IMU1's instants.
* Rotation removal: one Butterworth band stop (order 2, edges 0.95 and 1.0526 times `f_rot`) at
  the median rotation rate of the run, applied forwards and backwards (zero phase).
* Turn rates: `omega_rot = (omega_z1 - omega_z2)/2` (eq. 4), `omega_motion = (omega_z1 +
  omega_z2)/2` (eq. 5); the single IMU's `omega_z1 - theta_1'` (its heading is `int omega_z1 dt
  - theta_1`, with the angle from the step counts). The gyro bias of each is its mean over the
  settled part of the initial static period only (no later update).
* Levelling: the mean band-stopped horizontal specific force over the same stretch (the
  gravity the platform tilt leaks), subtracted throughout.
* Mechanisation in the local level frame from the first marked control point and the setup's
  initial heading; the pair integrates the acceleration of the baseline's midpoint, the single
  IMU that of its platform axis, and the trolley origin is placed from it with the heading.
* ZUPT (paper Fig. 3): stops are where the encoder count does not change (within +-0.25 s) and
  the turn rate is below 0.01 rad/s (without an encoder: the band-stopped acceleration is also
  quiet); between the end of one stop `t0` and the start of the next `t1` the velocity error
  `e = v(t1)` is removed linearly, `dv(t) = e (t - t0)/(t1 - t0)`, and the position re-integrated.
* Encoder: count increments along the pair's heading (mid-interval).

Scores, as `docs/navigation.md` "Metrics" defines them: per control-point mark `delta =
|p_est - p_surveyed| / d_TT` (`d_TT` from the encoder when present, else the pair's path), mean
over CP2..CPn; heading drift = |least-squares slope| of the mean heading error while moving on
each straight part (heading change between its marks < 10 deg; on a part pushed backwards
against the chord's reverse) against the mean time since the start of motion, deg/s.

Usage: reference_paper.py RUN.mcap [--json] (prints one JSON object: per method the mean delta,
the heading drift and the per-mark errors).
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

# ---------------------------------------------------------------------------------------------
# Reading (docs/recording-format.md)
# ---------------------------------------------------------------------------------------------


def _header(buf):
    """(stamp_ns, offset after the header) of a CDR message; offsets count from byte 4."""
    sec, nsec, slen = struct.unpack_from("<iII", buf, 4)
    off = 16 + slen  # absolute offset after the frame_id string
    return sec * 1_000_000_000 + nsec, off


def _align(off, n):
    rel = off - 4
    return off + ((-rel) % n)


def _fixed(payloads, fmt_at):
    """Decode same-layout CDR payloads at once: (stamps ns, fields n x k) with `fmt_at(off)`
    giving (numpy dtype of the fields, their offset) from the offset after the header. Payloads
    of another length than the first (another frame_id) are decoded one by one."""
    if not payloads:
        return np.zeros(0, dtype=np.int64), None
    t0, off0 = _header(payloads[0])
    dt, off = fmt_at(off0)
    size = len(payloads[0])
    if all(len(b) == size for b in payloads):
        raw = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(payloads), size)
        sec = raw[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
        nsec = raw[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
        fields = raw[:, off:off + dt.itemsize].copy().view(dt)
        return sec * 1_000_000_000 + nsec, fields
    ts, rows = [], []
    for b in payloads:
        t, o = _header(b)
        d, o = fmt_at(o)
        ts.append(t)
        rows.append(np.frombuffer(b, dtype=d, count=1, offset=o))
    return np.array(ts, dtype=np.int64), np.concatenate(rows)


def read_recording(path):
    payloads = {}
    setup_text = None
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for rec in reader.iter_metadata():
            if rec.name == "rims.setup":
                setup_text = rec.metadata["setup.toml"]
        # file order: every stream is sorted by its stamps below
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            payloads.setdefault(channel.topic, []).append(msg.data)
    if setup_text is None:
        raise SystemExit(f"{path}: no rims.setup metadata")
    setup = tomllib.loads(setup_text)
    # orientation 4, covariance 9, angular_velocity 3, covariance 9, accel 3
    imu_dt = np.dtype([("v", "<f8", (28,))])
    out = dict(setup=setup)
    for i in (1, 2):
        t, v = _fixed(payloads.get(f"/imu{i}/data_raw", []), lambda o: (imu_dt, _align(o, 8)))
        rows = np.zeros((len(t), 7))
        if len(t):
            v = v["v"].reshape(len(t), 28)
            rows[:, 0] = t
            rows[:, 1:4] = v[:, 13:16]
            rows[:, 4:7] = v[:, 25:28]
        # sorted rows, as the tuples they are (stamp first, then the values)
        order = np.lexsort(rows.T[::-1])
        out[f"imu{i}"] = rows[order]
        out[f"imu{i}_t"] = np.sort(t)
    t, v = _fixed(payloads.get("/encoder", []), lambda o: (np.dtype("<i8"), _align(o, 8)))
    order = np.lexsort((v.reshape(-1) if len(t) else t, t))
    out["enc_t"] = t[order]
    out["enc"] = (v.reshape(-1)[order] if len(t) else np.zeros(0)).astype(np.float64)
    pl_dt = np.dtype([("r1", "<f8"), ("r2", "<f8"), ("s1", "<i8"), ("s2", "<i8")])
    t, v = _fixed(payloads.get("/platforms", []), lambda o: (pl_dt, _align(o, 8)))
    if len(t):
        v = v.reshape(-1)
        order = np.lexsort((v["s2"], v["s1"], v["r2"], v["r1"], t))
        out["plat_t"] = t[order]
        out["plat"] = np.stack([v["r1"], v["r2"], v["s1"], v["s2"]], axis=1).astype(np.float64)[order]
    else:
        out["plat_t"] = t
        out["plat"] = np.zeros((0, 4))
    marks = []
    for b in payloads.get("/control_point", []):
        t, off = _header(b)
        marks.append((t, struct.unpack_from("<I", b, _align(off, 4))[0]))
    out["marks"] = sorted(marks)
    return out


# ---------------------------------------------------------------------------------------------
# Processing
# ---------------------------------------------------------------------------------------------


def spse(rows, cal):
    """true = matrix^-1 (raw - bias) for gyro and accel of one IMU (rows: t, g3, a3)."""
    gm = np.array(cal.get("gyro_matrix", np.eye(3)), dtype=float)
    gb = np.array(cal.get("gyro_bias_rad_s", [0.0] * 3), dtype=float)
    am = np.array(cal.get("accel_matrix", np.eye(3)), dtype=float)
    ab = np.array(cal.get("accel_bias_m_s2", [0.0] * 3), dtype=float)
    g = np.linalg.solve(gm, (rows[:, 1:4] - gb).T).T
    a = np.linalg.solve(am, (rows[:, 4:7] - ab).T).T
    return g, a


def interp(t_to, t_from, v):
    """Linear interpolation of columns v (held flat outside), times in ns."""
    x = (t_from - t_from[0]).astype(np.float64)
    xt = (t_to - t_from[0]).astype(np.float64)
    if v.ndim == 1:
        return np.interp(xt, x, v)
    return np.stack([np.interp(xt, x, v[:, j]) for j in range(v.shape[1])], axis=1)


def moving_window_max_abs_diff(values, half):
    """max |values[k+j] - values[k]| over |j| <= half (edges clipped)."""
    n = len(values)
    out = np.zeros(n)
    for j in range(1, half + 1):
        d = np.abs(values[j:] - values[:-j])
        out[:-j] = np.maximum(out[:-j], d)
        out[j:] = np.maximum(out[j:], d)
    return out


def window_mean(x, half):
    c = np.concatenate([[0.0], np.cumsum(x)])
    n = len(x)
    lo = np.clip(np.arange(n) - half, 0, n)
    hi = np.clip(np.arange(n) + half + 1, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


def stop_intervals(flags):
    out = []
    k = 0
    n = len(flags)
    while k < n:
        if flags[k]:
            j = k
            while j < n and flags[j]:
                j += 1
            out.append((k, j - 1))
            k = j
        else:
            k += 1
    return out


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
    for (_, e0), (s1, _) in zip(stops[:-1], stops[1:]):
        seg = slice(e0, s1 + 1)
        w = v[seg] - v[e0]
        frac = (t_s[seg] - t_s[e0]) / (t_s[s1] - t_s[e0])
        vc[seg] = w - frac[:, None] * w[-1][None, :]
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


def heading_error_along(h, chord):
    e = (h - chord + math.pi) % (2 * math.pi) - math.pi
    if abs(e) > math.pi / 2:
        e = (e - math.pi + math.pi) % (2 * math.pi) - math.pi
    return e


def metrics(t_ns, x, y, psi, moving, travelled, mark_idx, cps, motion_start_ns):
    """The docs/navigation.md metrics of one trajectory."""
    used = [(i, cps[cid]) for i, cid in mark_idx if cid in cps]
    out = dict(control_points=[])
    deltas = []
    for k, (i, cp) in enumerate(used):
        err = math.hypot(x[i] - cp[0], y[i] - cp[1])
        d = travelled[i]
        rel = err / d if k > 0 and d > 1e-6 else None
        out["control_points"].append(dict(error_m=err, travelled_m=d, relative_position_difference=rel))
        if rel is not None:
            deltas.append(rel)
    out["mean_relative_position_difference"] = float(np.mean(deltas)) if deltas else None
    pts = []
    for (i0, c0), (i1, c1) in zip(used[:-1], used[1:]):
        sur = math.hypot(c1[0] - c0[0], c1[1] - c0[1])
        if sur < 1e-6 or i1 <= i0:
            continue
        if abs(psi[i1] - psi[i0]) >= math.radians(10.0):
            continue
        chord = math.atan2(c1[1] - c0[1], c1[0] - c0[0])
        sel = np.arange(i0, i1 + 1)
        sel = sel[moving[sel]]
        if len(sel) == 0:
            continue
        e = np.mean([heading_error_along(h, chord) for h in psi[sel]])
        tm = np.mean((t_ns[sel] - motion_start_ns) * 1e-9)
        pts.append((tm, math.degrees(e)))
    drift = None
    if len(pts) >= 2:
        tt = np.array([p[0] for p in pts])
        ee = np.array([p[1] for p in pts])
        stt = np.sum((tt - tt.mean()) ** 2)
        if stt > 0:
            drift = float(abs(np.sum((tt - tt.mean()) * (ee - ee.mean())) / stt))
    out["heading_drift_deg_per_s"] = drift
    return out


def process(rec):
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


def window_mean_2(x, half):
    return np.stack([window_mean(x[:, j], half) for j in range(x.shape[1])], axis=1)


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
