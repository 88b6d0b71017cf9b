#!/usr/bin/env python3
"""An independent RIMS simulator: writes a recording (`run.mcap`) and its truth (`truth.json`)
from the documentation alone.

It is written from `docs/recording-format.md` (channels, schemas, CDR layout, the `rims.setup`
metadata), the setup format (`crates/rims-core/src/setup.rs`) and the sign conventions of
`crates/rims-core/src/frames.rs`, and deliberately NOT from the Rust simulator (`rims-sim`), so
that a recording of it checks the pipeline's physics and signs, not a shared mistake. The CDR
is serialised here by hand following the documented layout (checked at start-up against the
byte table of the documentation), the MCAP container is the `mcap` library's.

Physics (frames.rs conventions: nav x east, y north, z up; trolley x forward, y left, z up;
heading psi counter-clockwise from east, nav_from_trolley = Rz(psi); platform angle theta_i
counter-clockwise from trolley x to body x, trolley_from_body = Rz(theta_i); IMU1 turns at
+w_r, IMU2 at -w_r; specific force f = a - g, +g on z at rest):

* Trolley on a planar course: straight legs and circular arcs (left or right), driven forwards
  or pushed backwards ("back", "backarc": trolley -x, negative encoder counts), stopping at
  every junction; the trolley frame's origin is the point that stands on a control point.
  Speed profile per segment: raised-cosine ramps (continuous acceleration), cruise. A closed
  course may be marked on CP1 again at its end (--close-on-cp1).
* Platforms at `platform_positions_m` (here (x_off, y_off + b/2) for IMU1, (x_off, y_off - b/2)
  for IMU2), spun up from rest during the initial static period (raised-cosine rate ramp),
  optionally with a sinusoidal rate change afterwards and raised-cosine rate steps; IMU1 at
  +w_r and IMU2 at -w_r, or reversed (--reverse-rotation); initial angles theta0_i (steps
  since homing); steps = round(theta * steps_per_rev / 2 pi).
* Sensor point: p + Rz(psi) (P_i + Rz(theta_i) r_i). Its acceleration in the level trolley
  frame, exactly: Rz(-psi) p'' + q'' + 2 psi' J q' + psi'' J q - psi'^2 q, with
  q = P_i + Rz(theta_i) r_i, q' = theta' J Rz(theta) r, q'' = theta'' J Rz(theta) r
  - theta'^2 Rz(theta) r, J = rotation by +90 deg (centripetal, tangential and Coriolis terms
  of both the platform rotation and the trolley's turning). Checked against a numerical second
  derivative of the sensor position at start-up.
* Gravity g on nav +z in the specific force; a constant tilt of the platform axes relative to
  the level trolley frame (roll, pitch); Earth rate Omega (0, cos lat, sin lat) in nav.
* Gyro: Rz(-theta) [R_tilt^T (Rz(-psi) Omega + psi' z)] + theta' z.
* Errors (after the calibrated model): constant residual biases (accelerometer, gyro), white
  noise (densities written into the setup), and a rotation-correlated z-gyro error
  kappa(t) * theta_i' that is common to both sensors, so of opposite sign on the two
  counter-rotating IMUs (the dynamic error the pair cancels, paper section 3);
  then the calibrated static model raw = matrix * true + bias (the setup's SPSE).
* Scenario knobs (all off by default; each drawn from its own seeded stream, so the default
  recording does not change): independent per-IMU calibration residuals after the calibrated
  model (gyro and accelerometer scale, misalignment, bias; never mirrored between the IMUs;
  `--resid-*`); a slow wander of the platform rate (six sinusoids starting at zero,
  `--rate-wander`); Gauss-Markov bias instability (`--*-bias-instability`, `--bias-tau-s`);
  the white noise scaled (`--noise-scale`, e.g. 10 for a WitMotion-class MEMS) or replaced by
  the residual of a real static capture (`--noise hipnuc|adis|psins`: the capture minus its
  mean per axis, at its own 100 Hz, one stretch per IMU from disjoint halves of the capture,
  read at run time from `$RIMS_REAL_DATA` or `<repo>/../shared/real-data` and never stored;
  the HiPNUC CH104 and ADIS16405 outputs then quantised at the device's resolution, 0.01 and
  0.05 deg/s, 1 and 3.33 mg); the noise keys written into the setup (`--noise-keys`: the
  Gaussian densities, the replayed stretches' Allan deviation at 1 s, or none); named courses
  (`--course-preset rectangle|straight|loop|figure8|backwards`).
* Encoder: floor(distance * counts_per_metre * (1 + scale_error)), positive forward.
* IMU2 sampled at an offset from IMU1 (its interval optionally skewed by some ppm); platforms
  and encoder at their own instants;
  log_time = stamp + a per-stream latency; control-point marks in the middle of each stop.

truth.json: the parameters, the control points with their mark times, the legs (times,
lengths, signed turn), the true trajectory of the trolley origin at 10 Hz, and the noise
floor of the metrics (Monte Carlo of a reference estimator, see `noise_floor`).

Usage: independent_sim.py OUT_DIR [--seed N] [--rate-hz F] [--rot-hz F] ... (see --help).
Needs numpy and mcap (`pip install numpy mcap`); scipy for bias instability and the HiPNUC
capture, rdata for the ADIS16405 capture (scripts/requirements-test.txt lists them all).
"""

import argparse
import json
import math
import os
import struct
import sys

import numpy as np
from mcap.writer import CompressionType, Writer

T0_NS = 1_765_432_100_000_000_000  # recording clock: ns since the UNIX epoch
OMEGA_EARTH = 7.292115e-5  # rad/s

# ---------------------------------------------------------------------------------------------
# CDR, as docs/recording-format.md "CDR layout" describes it
# ---------------------------------------------------------------------------------------------


class Cdr:
    """Little-endian plain CDR: 4-byte encapsulation header 00 01 00 00, every primitive
    aligned to its own size counted from the first byte after the header."""

    def __init__(self):
        self.buf = bytearray(b"\x00\x01\x00\x00")

    def _align(self, n):
        self.buf += b"\x00" * ((-(len(self.buf) - 4)) % n)

    def i32(self, v):
        self._align(4)
        self.buf += struct.pack("<i", v)

    def u32(self, v):
        self._align(4)
        self.buf += struct.pack("<I", v)

    def i64(self, v):
        self._align(8)
        self.buf += struct.pack("<q", v)

    def f64(self, v):
        self._align(8)
        self.buf += struct.pack("<d", v)

    def f64s(self, vs):
        """Consecutive f64s: aligned once (each one ends on an 8-byte boundary), packed in
        one call."""
        self._align(8)
        self.buf += struct.pack(f"<{len(vs)}d", *vs)

    def string(self, s):
        b = s.encode() + b"\x00"
        self.u32(len(b))  # length includes the terminating NUL
        self.buf += b

    def header(self, t_ns, frame_id):
        self.i32(t_ns // 1_000_000_000)
        self.u32(t_ns % 1_000_000_000)
        self.string(frame_id)


def cdr_imu(t_ns, frame_id, gyro, accel):
    c = Cdr()
    c.header(t_ns, frame_id)
    c.f64s(
        (0.0,) * 4  # orientation: all zero, no estimate
        + (-1.0,)  # orientation_covariance[0] = -1
        + (0.0,) * 8
        + tuple(float(v) for v in gyro)
        + (0.0,) * 9  # angular_velocity_covariance
        + tuple(float(v) for v in accel)
        + (0.0,) * 9  # linear_acceleration_covariance
    )
    return bytes(c.buf)


def cdr_encoder(t_ns, count):
    c = Cdr()
    c.header(t_ns, "trolley")
    c.i64(int(count))
    return bytes(c.buf)


def cdr_platforms(t_ns, rate1, rate2, steps1, steps2):
    c = Cdr()
    c.header(t_ns, "trolley")
    c.f64(float(rate1))
    c.f64(float(rate2))
    c.i64(int(steps1))
    c.i64(int(steps2))
    return bytes(c.buf)


def cdr_control_point(t_ns, cp_id):
    c = Cdr()
    c.header(t_ns, "trolley")
    c.u32(int(cp_id))
    return bytes(c.buf)


def _cdr_batch(t_ns, frame_id, f64_cols, i64_cols=None):
    """Many messages of one fixed layout at once: header (stamp of `t_ns`, `frame_id`), then
    `f64_cols` (n x k float64, already in message order, zeros included) and `i64_cols`
    (n x m int64) — the same bytes as the `Cdr` writer (checked by `check_cdr_batch`), as a
    list of `bytes`. The first primitive after the header string is 8-byte aligned."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    n = len(t_ns)
    name = frame_id.encode() + b"\x00"
    head = 12 + len(name)  # sec, nanosec, length, string (offsets counted after the 4 encapsulation bytes)
    body0 = head + (-head) % 8
    k = f64_cols.shape[1]
    m = 0 if i64_cols is None else i64_cols.shape[1]
    size = 4 + body0 + 8 * (k + m)
    out = np.zeros((n, size), dtype=np.uint8)
    out[:, 0:4] = np.frombuffer(b"\x00\x01\x00\x00", dtype=np.uint8)
    out[:, 4:8] = (t_ns // 1_000_000_000).astype("<i4").view(np.uint8).reshape(n, 4)
    out[:, 8:12] = (t_ns % 1_000_000_000).astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 12:16] = np.frombuffer(struct.pack("<I", len(name)), dtype=np.uint8)
    out[:, 16:16 + len(name)] = np.frombuffer(name, dtype=np.uint8)
    o = 4 + body0
    out[:, o:o + 8 * k] = np.ascontiguousarray(f64_cols, dtype="<f8").view(np.uint8).reshape(n, 8 * k)
    if m:
        o += 8 * k
        out[:, o:o + 8 * m] = np.ascontiguousarray(i64_cols, dtype="<i8").view(np.uint8).reshape(n, 8 * m)
    flat = out.tobytes()
    return [flat[j * size:(j + 1) * size] for j in range(n)]


def cdr_imu_batch(t_ns, frame_id, gyro, accel):
    """`cdr_imu` for n samples at once (gyro, accel: n x 3)."""
    n = len(t_ns)
    cols = np.zeros((n, 37))
    cols[:, 4] = -1.0  # orientation_covariance[0] = -1
    cols[:, 13:16] = gyro
    cols[:, 25:28] = accel
    return _cdr_batch(t_ns, frame_id, cols)


def cdr_platforms_batch(t_ns, rate1, rate2, steps1, steps2):
    """`cdr_platforms` for n samples at once."""
    return _cdr_batch(t_ns, "trolley", np.stack([rate1, rate2], axis=1), np.stack([steps1, steps2], axis=1))


def cdr_encoder_batch(t_ns, count):
    """`cdr_encoder` for n samples at once."""
    return _cdr_batch(t_ns, "trolley", np.zeros((len(t_ns), 0)), np.asarray(count, dtype=np.int64)[:, None])


def check_cdr_batch():
    """The batch serialisers give the `Cdr` writer's bytes."""
    rng = np.random.default_rng(0)
    t = np.array([1_765_000_000 * 1_000_000_000 + 10_000_000, 1_765_000_123 * 1_000_000_000 + 999_999_999])
    g, f = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    r, st = rng.normal(size=(2, 2)), np.array([[12345, -7], [-(2**40), 2**40]])
    imu = cdr_imu_batch(t, "imu2", g, f)
    pl = cdr_platforms_batch(t, r[:, 0], r[:, 1], st[:, 0], st[:, 1])
    en = cdr_encoder_batch(t, st[:, 0])
    for j in range(2):
        assert imu[j] == cdr_imu(int(t[j]), "imu2", g[j], f[j])
        assert pl[j] == cdr_platforms(int(t[j]), r[j, 0], r[j, 1], st[j, 0], st[j, 1])
        assert en[j] == cdr_encoder(int(t[j]), st[j, 0])


def check_cdr_against_docs():
    """The byte table of docs/recording-format.md (one /imu1/data_raw message)."""
    b = cdr_imu(1_765_000_000 * 1_000_000_000 + 10_000_000, "imu1", (0.01, -0.02, 5.5), (0.1, -0.2, 9.81))
    assert len(b) == 324, len(b)
    assert b[0:4] == bytes.fromhex("00010000")
    assert b[4:8] == bytes.fromhex("40c33369")
    assert b[8:12] == bytes.fromhex("80969800")
    assert b[12:16] == bytes.fromhex("05000000")
    assert b[16:21] == b"imu1\x00"
    assert b[0x3C:0x44] == bytes.fromhex("000000000000f0bf")
    assert b[0x84:0x8C] == bytes.fromhex("7b14ae47e17a843f")
    assert b[0x94:0x9C] == bytes.fromhex("0000000000001640")
    assert b[0xF4:0xFC] == bytes.fromhex("1f85eb51b89e2340")


SEP = "=" * 80 + "\n"
HEADER_DEPS = (
    SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
SCHEMAS = {
    "sensor_msgs/msg/Imu": (
        "std_msgs/Header header\n"
        "geometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance # Row major about x, y, z axes\n"
        "geometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance # Row major about x, y, z axes\n"
        "geometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance # Row major x, y z\n"
        + HEADER_DEPS
        + SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
        + SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    ),
    "rims_msgs/msg/EncoderCount": "std_msgs/Header header\nint64 count\n" + HEADER_DEPS,
    "rims_msgs/msg/PlatformState": (
        "std_msgs/Header header\nfloat64 commanded_rate_1\nfloat64 commanded_rate_2\n"
        "int64 steps_1\nint64 steps_2\n" + HEADER_DEPS
    ),
    "rims_msgs/msg/ControlPoint": "std_msgs/Header header\nuint32 id\n" + HEADER_DEPS,
}

# ---------------------------------------------------------------------------------------------
# Course and motion
# ---------------------------------------------------------------------------------------------

# The default course: (kind, length_m or (radius_m, turn_deg)); positive turn = left
# (counter-clockwise, heading increasing). Every junction is a stop on a control point.
DEFAULT_COURSE = [
    ("line", 8.0),
    ("arc", (1.5, 90.0)),
    ("line", 6.0),
    ("arc", (1.5, -90.0)),
    ("line", 5.0),
    ("arc", (2.0, -90.0)),
    ("line", 4.0),
]

# Named courses (--course): each junction is a stop on a control point.
COURSE_PRESETS = {
    # the paper's: a rectangle of straight lines joined by arcs, control points where the lines
    # meet the arcs (9 with the closing one)
    "rectangle": ([("line", 10.0), ("arc", (1.5, 90.0)), ("line", 6.0), ("arc", (1.5, 90.0)),
                   ("line", 10.0), ("arc", (1.5, 90.0)), ("line", 6.0), ("arc", (1.5, 90.0))], False),
    # one long straight line, stopping every 15 m
    "straight": ([("line", 15.0), ("line", 15.0), ("line", 15.0), ("line", 15.0)], False),
    # a closed loop marked on CP1 again at its end
    "loop": ([("line", 8.0), ("arc", (2.0, 180.0)), ("line", 8.0), ("arc", (2.0, 180.0))], True),
    # a figure-eight through its centre: r, 270 deg left, 2r, 270 deg right, r (r = 3 m)
    "figure8": ([("line", 3.0), ("arc", (3.0, 270.0)), ("line", 6.0), ("arc", (3.0, -270.0)),
                 ("line", 3.0)], True),
    # the default course pushed backwards throughout (trolley -x first)
    "backwards": ([("back", 8.0), ("backarc", (1.5, 90.0)), ("back", 6.0), ("backarc", (1.5, -90.0)),
                   ("back", 5.0), ("backarc", (2.0, -90.0)), ("back", 4.0)], False),
}


def ramp_profile(length, v_max, t_ramp):
    """Raised-cosine speed ramps: returns (duration, v_cruise, t_ramp)."""
    if length <= v_max * t_ramp:
        return 2.0 * t_ramp, length / t_ramp, t_ramp
    return 2.0 * t_ramp + (length - v_max * t_ramp) / v_max, v_max, t_ramp


def profile_eval(tau, dur, v, tr):
    """s, s', s'' at times tau (array) since the start of a segment."""
    tau = np.clip(tau, 0.0, dur)
    s = np.empty_like(tau)
    sd = np.empty_like(tau)
    sdd = np.empty_like(tau)
    up = tau < tr
    down = tau > dur - tr
    mid = ~(up | down)
    k = math.pi / tr
    u = tau[up]
    s[up] = 0.5 * v * (u - np.sin(k * u) / k)
    sd[up] = 0.5 * v * (1.0 - np.cos(k * u))
    sdd[up] = 0.5 * v * k * np.sin(k * u)
    s_ramp = 0.5 * v * tr
    s[mid] = s_ramp + v * (tau[mid] - tr)
    sd[mid] = v
    sdd[mid] = 0.0
    u = dur - tau[down]  # time left
    length = 2.0 * s_ramp + v * (dur - 2.0 * tr)
    s[down] = length - 0.5 * v * (u - np.sin(k * u) / k)
    sd[down] = 0.5 * v * (1.0 - np.cos(k * u))
    sdd[down] = -0.5 * v * k * np.sin(k * u)
    return s, sd, sdd


class Course:
    """Segments laid out in time: initial static, then per segment: motion, stop."""

    def __init__(self, segments, start_xy, heading0, v_max, t_ramp, t_static, t_stop, t_final):
        self.segs = []
        t = t_static
        x, y, psi = start_xy[0], start_xy[1], heading0
        dist = 0.0
        self.stops = [(0.0, t_static)]  # (start, end) of every stop
        odo = 0.0
        for kind, par in segments:
            # "back" / "backarc": the trolley pushed backwards (trolley -x), heading kept /
            # changed by the arc's turn; s below is the signed distance along trolley +x
            direction = -1.0 if kind in ("back", "backarc") else 1.0
            if kind in ("line", "back"):
                length = float(par)
                kappa = 0.0
                turn = 0.0
            elif kind in ("arc", "backarc"):
                radius, turn_deg = par
                turn = math.radians(turn_deg)
                length = abs(turn) * radius
                # heading change = kappa * signed distance = turn
                kappa = turn / (direction * length)
            else:
                raise ValueError(f"unknown segment kind {kind!r}")
            dur, v, tr = ramp_profile(length, v_max, t_ramp)
            seg = dict(kind="line" if kappa == 0.0 else "arc", t0=t, dur=dur, v=v, tr=tr, length=length,
                       kappa=kappa, x0=x, y0=y, psi0=psi, dist0=dist, odo0=odo, turn=turn,
                       direction=direction)
            self.segs.append(seg)
            x, y, psi = self._pose_at(seg, direction * length)
            odo += direction * length
            seg["x1"], seg["y1"], seg["psi1"] = x, y, psi
            dist += length
            t += dur
            t_end_stop = t + (t_final if len(self.segs) == len(segments) else t_stop)
            self.stops.append((t, t_end_stop))
            t = t_end_stop
        self.duration = t
        self.distance = dist

    @staticmethod
    def _pose_at(seg, s):
        k = seg["kappa"]
        psi0 = seg["psi0"]
        if k == 0.0:
            return seg["x0"] + s * math.cos(psi0), seg["y0"] + s * math.sin(psi0), psi0
        psi = psi0 + k * s
        # centre of the arc: to the left for a left turn (k > 0), to the right otherwise
        cx = seg["x0"] - math.sin(psi0) / k
        cy = seg["y0"] + math.cos(psi0) / k
        return cx + math.sin(psi) / k, cy - math.cos(psi) / k, psi

    def state(self, t):
        """Vectorised truth at times t (s): x, y, psi, psi', psi'', acc_x, acc_y (nav), dist (path
        length), odo (signed distance along trolley +x, what the encoder counts), speed (signed)."""
        n = len(t)
        x = np.full(n, self.segs[0]["x0"])
        y = np.full(n, self.segs[0]["y0"])
        psi = np.full(n, self.segs[0]["psi0"])
        psid = np.zeros(n)
        psidd = np.zeros(n)
        ax = np.zeros(n)
        ay = np.zeros(n)
        dist = np.zeros(n)
        odo = np.zeros(n)
        speed = np.zeros(n)
        for seg in self.segs:
            after = t >= seg["t0"]
            # at rest after the segment: its end pose
            done = t >= seg["t0"] + seg["dur"]
            x[done], y[done], psi[done] = seg["x1"], seg["y1"], seg["psi1"]
            dist[done] = seg["dist0"] + seg["length"]
            odo[done] = seg["odo0"] + seg["direction"] * seg["length"]
            m = after & ~done
            if not m.any():
                continue
            s, sd, sdd = profile_eval(t[m] - seg["t0"], seg["dur"], seg["v"], seg["tr"])
            dist[m] = seg["dist0"] + s
            s, sd, sdd = seg["direction"] * s, seg["direction"] * sd, seg["direction"] * sdd
            odo[m] = seg["odo0"] + s
            speed[m] = sd
            k = seg["kappa"]
            p0 = seg["psi0"]
            if k == 0.0:
                c, sn = math.cos(p0), math.sin(p0)
                x[m] = seg["x0"] + s * c
                y[m] = seg["y0"] + s * sn
                psi[m] = p0
                ax[m] = sdd * c
                ay[m] = sdd * sn
            else:
                ps = p0 + k * s
                cx = seg["x0"] - math.sin(p0) / k
                cy = seg["y0"] + math.cos(p0) / k
                x[m] = cx + np.sin(ps) / k
                y[m] = cy - np.cos(ps) / k
                psi[m] = ps
                psid[m] = k * sd
                psidd[m] = k * sdd
                c, sn = np.cos(ps), np.sin(ps)
                # p'' = s'' t + s' psi' n, t = (cos, sin), n = (-sin, cos)
                ax[m] = sdd * c - sd * psid[m] * sn
                ay[m] = sdd * sn + sd * psid[m] * c
        return dict(x=x, y=y, psi=psi, psid=psid, psidd=psidd, ax=ax, ay=ay, dist=dist, odo=odo, speed=speed)


class PlatformRate:
    """w_r(t) of IMU1 (IMU2 turns at -w_r): 0 until t_on, raised-cosine spin-up over t_spin to
    w0, then w0 (1 + A sin(2 pi (t - t_mod) / P)) from t_mod on, plus raised-cosine steps
    `steps` = [(t_start, new_rate_rad_s, ramp_s)] (each from the rate the previous steps
    reached). theta, theta', theta'' in closed form (a sum of raised-cosine steps)."""

    def __init__(self, w0, t_on, t_spin, amp, period, t_mod, steps=(), wander=()):
        self.w0, self.amp, self.period, self.t_mod = w0, amp, period, t_mod
        # slow wander from t_mod on: w0 * sum a (sin(W v + phi) - sin(phi)), v = t - t_mod
        self.wander = list(wander)
        self.ramps = [(t_on, w0, t_spin)]  # (start, rate change, duration)
        level = w0
        for t_s, w_new, r_s in steps:
            self.ramps.append((t_s, w_new - level, r_s))
            level = w_new

    def eval(self, t):
        th = np.zeros_like(t)
        w = np.zeros_like(t)
        wd = np.zeros_like(t)
        for t_s, dw, r_s in self.ramps:
            u = np.clip(t - t_s, 0.0, None)
            k = math.pi / r_s
            in_ramp = u < r_s
            um = np.minimum(u, r_s)
            th += dw * np.where(in_ramp, 0.5 * (u - np.sin(k * um) / k), 0.5 * r_s + (u - r_s))
            w += dw * np.where(in_ramp, 0.5 * (1.0 - np.cos(k * um)), 1.0)
            wd += dw * np.where(in_ramp & (u > 0.0), 0.5 * k * np.sin(k * um), 0.0)
        if self.amp != 0.0:
            w0 = self.w0
            v = np.clip(t - self.t_mod, 0.0, None)
            om = 2.0 * math.pi / self.period
            th = th + w0 * self.amp * (1.0 - np.cos(om * v)) / om
            w = w + w0 * self.amp * np.sin(om * v)
            wd = wd + np.where(v > 0.0, w0 * self.amp * om * np.cos(om * v), 0.0)
        v = np.clip(t - self.t_mod, 0.0, None)
        for amp, om, phi in self.wander:
            c = self.w0 * amp
            th = th + c * ((math.cos(phi) - np.cos(om * v + phi)) / om - v * math.sin(phi))
            w = w + c * (np.sin(om * v + phi) - math.sin(phi))
            wd = wd + np.where(v > 0.0, c * om * np.cos(om * v + phi), 0.0)
        return th, w, wd


# ---------------------------------------------------------------------------------------------
# Sensors
# ---------------------------------------------------------------------------------------------


def rot_z_apply(angle, vx, vy):
    c, s = np.cos(angle), np.sin(angle)
    return c * vx - s * vy, s * vx + c * vy


def tilt_matrix(roll, pitch):
    """trolley(level)_from_platform-frame rotation: Rx(roll) Ry(pitch)."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rx @ ry


def sensor_truth(tr, theta, thetad, thetadd, plat_xy, lever, g, tilt, omega_nav):
    """True specific force and angular rate in the body frame of one IMU (arrays n x 3)."""
    rx, ry = rot_z_apply(theta, lever[0], lever[1])  # Rz(theta) r
    jx, jy = -ry, rx  # J Rz(theta) r
    qx, qy = plat_xy[0] + rx, plat_xy[1] + ry
    qdx, qdy = thetad * jx, thetad * jy
    qddx = thetadd * jx - thetad**2 * rx
    qddy = thetadd * jy - thetad**2 * ry
    # trolley acceleration in the trolley frame: Rz(-psi) p''
    atx, aty = rot_z_apply(-tr["psi"], tr["ax"], tr["ay"])
    w, wd = tr["psid"], tr["psidd"]
    ax = atx + qddx + 2.0 * w * (-qdy) + wd * (-qy) - w**2 * qx
    ay = aty + qddy + 2.0 * w * qdx + wd * qx - w**2 * qy
    f_level = np.stack([ax, ay, np.full_like(ax, g)], axis=1)
    f_plat = f_level @ tilt  # rows: R_tilt^T f
    ex, ey = rot_z_apply(-tr["psi"], omega_nav[0], omega_nav[1])
    om_level = np.stack([ex, ey, np.full_like(ex, omega_nav[2]) + w], axis=1)
    om_plat = om_level @ tilt
    om_plat[:, 2] += thetad
    fbx, fby = rot_z_apply(-theta, f_plat[:, 0], f_plat[:, 1])
    obx, oby = rot_z_apply(-theta, om_plat[:, 0], om_plat[:, 1])
    return (np.stack([fbx, fby, f_plat[:, 2]], axis=1), np.stack([obx, oby, om_plat[:, 2]], axis=1))


def check_kinematics(course, rate, plat_xy, lever, sense, theta0):
    """The analytic sensor acceleration against a numerical second derivative of the sensor
    position (level, no gravity, no Earth rate)."""
    t = np.linspace(course.stops[0][1] - 1.0, course.duration - 1.0, 3001)
    h = 1e-4

    def pos(tt, sign):
        tr = course.state(tt)
        th, _, _ = rate.eval(tt)
        th = theta0 + sign * th
        rx, ry = rot_z_apply(th, lever[0], lever[1])
        qx, qy = rot_z_apply(tr["psi"], plat_xy[0] + rx, plat_xy[1] + ry)
        return tr["x"] + qx, tr["y"] + qy, tr["psi"] + th

    for sign in (sense,):
        xm, ym, _ = pos(t - h, sign)
        x0, y0, phi = pos(t, sign)
        xp, yp, _ = pos(t + h, sign)
        ax_num = (xp - 2 * x0 + xm) / h**2
        ay_num = (yp - 2 * y0 + ym) / h**2
        tr = course.state(t)
        th, w, wd = rate.eval(t)
        f, _ = sensor_truth(tr, theta0 + sign * th, sign * w, sign * wd, plat_xy, lever, 0.0, np.eye(3), (0.0, 0.0, 0.0))
        # body -> nav: Rz(psi + theta)
        ax_an, ay_an = rot_z_apply(phi, f[:, 0], f[:, 1])
        err = max(np.abs(ax_an - ax_num).max(), np.abs(ay_an - ay_num).max())
        assert err < 2e-4, f"kinematics check failed: {err} m/s^2"


# ---------------------------------------------------------------------------------------------
# Real sensor noise, replayed from static captures (read at run time, never stored)
# ---------------------------------------------------------------------------------------------

G0 = 9.80665
ARCSEC = math.pi / 648000.0

# name -> (file under the real-data directory, reader, output quantisation (gyro rad/s,
# accel m/s^2) of the device, or None where the capture is of increments)
def _read_hipnuc(path):
    from scipy.io import loadmat

    m = loadmat(path)
    return np.radians(np.asarray(m["gyroReading"], dtype=float)), np.asarray(m["accReading"], dtype=float) * G0


def _read_adis(path):
    import warnings

    import rdata

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = rdata.read_rda(path)
    x = np.asarray(next(iter(d.values())), dtype=float)
    return np.radians(x[:, 0:3]), x[:, 3:6] * G0


def _read_psins(path):
    with open(path) as fh:
        lines = [ln for ln in fh if ln.strip() and not ln.startswith("%")]
    par = [float(v) for v in lines[2].split()]
    dt = float(lines[1].split()[4]) * 1e-3
    g = float(lines[1].split()[5])
    x = np.loadtxt(lines[3:])
    gyro = x[:, 0:3] * np.array(par[0:3]) * ARCSEC / dt
    accel = x[:, 3:6] * np.array(par[3:6]) * 1e-6 * g / dt
    return gyro, accel


REPLAY_SOURCES = {
    "hipnuc": ("static/hipnuc_ch104_static_100hz.mat", _read_hipnuc, (math.radians(0.01), 0.001 * G0)),
    "adis": ("static/imudata_adis_16405_imu1.rda", _read_adis, (math.radians(0.05), 0.00333 * G0)),
    "psins": ("static/psins_lasergyro.imu", _read_psins, None),
}


def default_real_data_dir():
    env = os.environ.get("RIMS_REAL_DATA")
    if env:
        return env
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "shared", "real-data")


def adev_1s(x, fs):
    """Allan deviation at tau = 1 s of the columns of x (non-overlapping clusters)."""
    m = int(round(fs))
    k = len(x) // m
    c = x[: k * m].reshape(k, m, -1).mean(axis=1)
    return np.sqrt(0.5 * np.mean(np.diff(c, axis=0) ** 2, axis=0))


def replay_noise(name, real_data_dir, n, rate_hz, rng):
    """Two stretches (one per IMU, from disjoint halves of the capture, seeded starts) of n
    samples of a real static capture's residual (the capture minus its mean per axis), at the
    capture's own 100 Hz. Returns [(gyro n x 3, accel n x 3)] * 2, the quantisation and the
    white-noise densities measured on the stretches (Allan deviation at 1 s, rms over axes)."""
    rel, reader, quant = REPLAY_SOURCES[name]
    path = os.path.join(real_data_dir, rel)
    if not os.path.exists(path):
        raise SystemExit(f"--noise {name}: {path} is missing (set RIMS_REAL_DATA to the real-data directory)")
    if abs(rate_hz - 100.0) > 1e-9:
        raise SystemExit(f"--noise {name}: the capture is at 100 Hz; use --rate-hz 100")
    gyro, accel = reader(path)
    gyro = gyro - gyro.mean(axis=0)
    accel = accel - accel.mean(axis=0)
    total = len(gyro)
    half = total // 2
    if n > half:
        raise SystemExit(f"--noise {name}: the run needs {n} samples per IMU, the capture has {total}")
    out = []
    dens = []
    for i in range(2):
        start = i * half + int(rng.integers(0, half - n + 1))
        g, a = gyro[start:start + n].copy(), accel[start:start + n].copy()
        out.append((g, a))
        dens.append((float(np.sqrt(np.mean(adev_1s(g, rate_hz) ** 2))),
                     float(np.sqrt(np.mean(adev_1s(a[:, 0:2], rate_hz) ** 2)))))
    return out, quant, dens


def gauss_markov(rng, n, dt, sigma, tau, cols=3):
    """First-order Gauss-Markov processes (stationary, std sigma, correlation time tau)."""
    if sigma <= 0.0:
        return np.zeros((n, cols))
    from scipy.signal import lfilter

    phi = math.exp(-dt / tau)
    q = sigma * math.sqrt(1.0 - phi * phi)
    e = rng.normal(0.0, 1.0, (n, cols)) * q
    e[0] = rng.normal(0.0, sigma, cols)
    return lfilter([1.0], [1.0, -phi], e, axis=0, zi=np.zeros((1, cols)))[0]


def residual_matrix(rng, scale, misalign):
    """I + E: per-axis scale residuals N(0, scale) on the diagonal, small-angle
    misalignment/non-orthogonality N(0, misalign) off it (six independent terms)."""
    e = np.diag(rng.normal(0.0, scale, 3)) if scale > 0 else np.zeros((3, 3))
    if misalign > 0:
        off = rng.normal(0.0, misalign, (3, 3))
        np.fill_diagonal(off, 0.0)
        e += off
    return np.eye(3) + e


# ---------------------------------------------------------------------------------------------
# Noise floor of the metrics (reference estimator, Monte Carlo)
# ---------------------------------------------------------------------------------------------


def drift_metric(t, e_psi, legs, t_start):
    """The issue-4 heading-drift metric of heading errors e_psi (rad, shape (..., len(t))):
    mean error over each straight leg while moving, |least-squares slope| against the time since
    the start of motion, deg/s (None with fewer than two straight legs)."""
    straight = [lg for lg in legs if lg["kind"] == "line"]
    if len(straight) < 2:
        return None
    means, times = [], []
    for lg in straight:
        m = (t >= lg["t_start_s"]) & (t <= lg["t_end_s"])
        means.append(e_psi[..., m].mean(axis=-1))
        times.append(0.5 * (lg["t_start_s"] + lg["t_end_s"]) - t_start)
    tt = np.array(times)
    A = np.stack([tt, np.ones_like(tt)], axis=1)
    y = np.stack(means, axis=0)
    coef = np.linalg.lstsq(A, y.reshape(len(tt), -1), rcond=None)[0]
    return np.degrees(np.abs(coef[0])).reshape(y.shape[1:])


def noise_floor(course, legs, n_g_pair, n_a_pair, t_settled, runs, rng):
    """Errors of a reference estimator that only suffers the injected white noise: the pair's
    z-gyro bias is the mean over `t_settled` seconds of the initial static period (no later
    ZARU), heading = integrated pair turn rate; along-track position per leg with a ZUPT at both
    ends (velocity error = Brownian bridge). Returns, for the issue-4 metrics (heading drift,
    mean delta, final position error), the rms and the 99th percentile over `runs`."""
    t_start = course.stops[0][1]
    dt = 0.1
    t = np.arange(t_start, course.duration + dt, dt)
    tr = course.state(t)
    nt = len(t)
    b_err = rng.normal(0.0, n_g_pair / math.sqrt(t_settled), runs)
    walk = np.cumsum(rng.normal(0.0, n_g_pair * math.sqrt(dt), (runs, nt)), axis=1)
    e_psi = walk + b_err[:, None] * (t - t_start)[None, :]
    drift = drift_metric(t, e_psi, legs, t_start)
    # position: cross-track from heading error, along-track from the ZUPT bridge per leg
    speed = np.zeros(nt)
    speed[1:] = np.diff(tr["odo"]) / dt  # signed: backwards is -
    vx = speed * np.cos(tr["psi"])
    vy = speed * np.sin(tr["psi"])
    # small heading error e: velocity error = e * J v
    ex = np.cumsum(-e_psi * vy[None, :] * dt, axis=1)
    ey = np.cumsum(e_psi * vx[None, :] * dt, axis=1)
    deltas = []
    along_x = np.zeros(runs)
    along_y = np.zeros(runs)
    final_err = None
    for lg in legs:
        T = lg["t_end_s"] - lg["t_start_s"]
        a = rng.normal(0.0, n_a_pair * math.sqrt(T**3 / 12.0), runs)
        direction = math.atan2(lg["y1"] - lg["y0"], lg["x1"] - lg["x0"])
        along_x += a * math.cos(direction)
        along_y += a * math.sin(direction)
        k = min(np.searchsorted(t, lg["t_end_s"]), nt - 1)
        err = np.hypot(ex[:, k] + along_x, ey[:, k] + along_y)
        deltas.append(err / lg["dist_end_m"])
        final_err = err
    mean_delta = np.mean(np.stack(deltas, axis=0), axis=0)

    def stats(v):
        if v is None:
            return None
        return {"rms": float(np.sqrt(np.mean(v**2))), "p99": float(np.percentile(v, 99.0))}

    return {
        "heading_drift_deg_per_s": stats(drift),
        "mean_relative_position_difference": stats(mean_delta),
        "final_position_error_m": stats(final_err),
    }


# ---------------------------------------------------------------------------------------------
# Setup TOML
# ---------------------------------------------------------------------------------------------


def toml_vec(v):
    return "[" + ", ".join(repr(float(x)) for x in v) + "]"


def toml_mat(m):
    return "[" + ", ".join(toml_vec(r) for r in m) + "]"


def setup_toml(a, plat, imus, cps):
    lines = [
        "# written by scripts/independent_sim.py",
        "[trolley]",
        f"encoder_counts_per_metre = {a.encoder_cpm!r}",
        f"platform_positions_m = [{toml_vec(plat[0])}, {toml_vec(plat[1])}]",
        "[platforms]",
        f"steps_per_revolution = {a.steps_per_rev}",
    ]
    for name, imu in zip(("imu1", "imu2"), imus):
        lines += [
            f"[{name}]",
            f"lever_arm_m = {toml_vec(imu['lever'])}",
            f"gyro_bias_rad_s = {toml_vec(imu['gyro_bias_cal'])}",
            f"gyro_matrix = {toml_mat(imu['gyro_matrix'])}",
            f"accel_bias_m_s2 = {toml_vec(imu['accel_bias_cal'])}",
            f"accel_matrix = {toml_mat(imu['accel_matrix'])}",
        ]
        gn, an = imu.get("noise", (a.gyro_noise, a.accel_noise))
        if gn > 0.0:
            lines.append(f"gyro_noise_density_rad_s_sqrt_hz = {gn!r}")
        if an > 0.0:
            lines.append(f"accel_noise_density_m_s2_sqrt_hz = {an!r}")
    lines += ["[course]", f"initial_heading_deg = {a.heading0_deg!r}", "control_points = ["]
    lines += [f"  {{ id = {c['id']}, x = {c['x']!r}, y = {c['y']!r} }}," for c in cps]
    lines += ["]", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------------


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out_dir", help="directory for run.mcap and truth.json")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--rate-hz", type=float, default=100.0, help="IMU sample rate")
    p.add_argument("--imu2-offset-ms", type=float, default=3.7, help="IMU2 sampled this much after IMU1")
    p.add_argument("--platform-rate-hz", type=float, default=50.0, help="/platforms message rate")
    p.add_argument("--platform-offset-ms", type=float, default=1.1, help="/platforms sampled this much after IMU1")
    p.add_argument("--encoder-rate-hz", type=float, default=50.0, help="/encoder message rate")
    p.add_argument("--rot-hz", type=float, default=1.0, help="platform rotation frequency f_rot")
    p.add_argument("--rate-change", type=float, default=0.0, help="relative amplitude of a sinusoidal rotation-rate change after the static period (0.35 = +-35 %%)")
    p.add_argument("--rate-change-period-s", type=float, default=60.0)
    p.add_argument("--steps-per-rev", type=int, default=3200)
    p.add_argument("--baseline-m", type=float, default=0.5, help="distance between the platform axes")
    p.add_argument("--platform-x-m", type=float, default=0.0, help="platform axes ahead of the trolley origin (the control-point reference point)")
    p.add_argument("--heading0-deg", type=float, default=90.0, help="initial heading, ccw from east (90 = north)")
    p.add_argument("--start-x", type=float, default=100.0)
    p.add_argument("--start-y", type=float, default=200.0)
    p.add_argument("--speed", type=float, default=0.5, help="cruise speed, m/s")
    p.add_argument("--ramp-s", type=float, default=2.0, help="start/stop ramp duration, s")
    p.add_argument("--static-s", type=float, default=20.0, help="initial static period (includes the spin-up)")
    p.add_argument("--stop-s", type=float, default=6.0, help="stop at each control point")
    p.add_argument("--final-s", type=float, default=8.0)
    p.add_argument("--spin-on-s", type=float, default=1.0)
    p.add_argument("--spin-up-s", type=float, default=4.0)
    p.add_argument("--gyro-noise", type=float, default=8.7e-5, help="gyro white noise, rad/s/sqrt(Hz) (0.3 deg/sqrt(h))")
    p.add_argument("--accel-noise", type=float, default=1.0e-3, help="accelerometer white noise, m/s^2/sqrt(Hz) (100 ug/sqrt(Hz))")
    p.add_argument("--kappa-mean", type=float, default=1.0e-3, help="rotation-correlated z-gyro error kappa: mean")
    p.add_argument("--kappa-drift", type=float, default=8.0e-5, help="kappa: change over the run (linear warm-up)")
    p.add_argument("--encoder-cpm", type=float, default=6366.2, help="encoder counts per metre (setup)")
    p.add_argument("--encoder-scale-error", type=float, default=3e-4, help="true/setup counts-per-metre - 1")
    p.add_argument("--tilt-roll-mrad", type=float, default=1.0)
    p.add_argument("--tilt-pitch-mrad", type=float, default=-0.6)
    p.add_argument("--latitude-deg", type=float, default=48.15)
    p.add_argument("--gravity", type=float, default=9.8086)
    p.add_argument("--ideal", action="store_true", help="no noise, no biases, no kappa, no tilt, no encoder scale error")
    p.add_argument("--course", default=None, help="JSON list of segments, e.g. '[[\"line\", 8], [\"arc\", [1.5, 90]]]' (turn > 0: left)")
    p.add_argument("--gap", action="append", default=[], metavar="TOPIC:START_S:LEN_S",
                   help="drop the messages of TOPIC stamped in [START_S, START_S + LEN_S) (repeatable)")
    p.add_argument("--floor-runs", type=int, default=4000, help="Monte Carlo runs for the noise floor")
    p.add_argument("--reverse-rotation", action="store_true",
                   help="IMU1 turns clockwise (-w_r), IMU2 counter-clockwise (the commanded rates and steps say so)")
    p.add_argument("--theta0-deg", default="0,0", help="platform angles at the start (steps since homing), IMU1,IMU2")
    p.add_argument("--rate-step", action="append", default=[], metavar="T_S:F_HZ:RAMP_S",
                   help="a raised-cosine change of the rotation rate to F_HZ starting at T_S over RAMP_S (repeatable)")
    p.add_argument("--imu2-skew-ppm", type=float, default=0.0, help="IMU2's sample interval is (1 + skew) times IMU1's")
    p.add_argument("--platform-y-m", type=float, default=0.0, help="the baseline's midpoint left of the trolley origin")
    p.add_argument("--lever1", default="[0.011, 0.004, 0.002]", help="IMU1 lever arm (body frame, m), JSON")
    p.add_argument("--lever2", default="[-0.009, 0.006, -0.001]", help="IMU2 lever arm (body frame, m), JSON")
    p.add_argument("--cal-gain", type=float, default=1.0,
                   help="scale the calibrated static model's deviation from identity (matrices - I, biases)")
    p.add_argument("--close-on-cp1", action="store_true",
                   help="the course returns to its start and the last stop is marked as CP1 again (no new id)")
    p.add_argument("--course-preset", choices=sorted(COURSE_PRESETS), default=None,
                   help="a named course (closed ones are marked on CP1 again at the end); overrides --course")
    p.add_argument("--rate-wander", type=float, default=0.0,
                   help="rms relative size of a slow random wander of the rotation rate after the static period")
    p.add_argument("--rate-wander-period-s", type=float, default=60.0,
                   help="the wander's shortest period (six sinusoids starting at zero after the static period, "
                        "periods of 1-4 times this, random signs)")
    g = p.add_argument_group("calibration residuals (independent per IMU, never mirrored; drawn from the seed)")
    g.add_argument("--resid-gyro-scale", type=float, default=0.0, help="std of each gyro axis' scale residual")
    g.add_argument("--resid-gyro-z-scale", default=None, metavar="S1,S2",
                   help="the z-gyro scale residuals of IMU1 and IMU2, exactly (replaces the drawn ones)")
    g.add_argument("--resid-gyro-misalign", type=float, default=0.0, help="std of the gyro misalignment terms, rad")
    g.add_argument("--resid-gyro-bias", type=float, default=0.0, help="std of an extra constant gyro bias, rad/s")
    g.add_argument("--resid-accel-scale", type=float, default=0.0, help="std of each accelerometer axis' scale residual")
    g.add_argument("--resid-accel-misalign", type=float, default=0.0, help="std of the accelerometer misalignment terms, rad")
    g.add_argument("--resid-accel-bias", type=float, default=0.0, help="std of an extra constant accelerometer bias, m/s^2")
    g = p.add_argument_group("sensor noise")
    g.add_argument("--noise", choices=["gauss"] + sorted(REPLAY_SOURCES), default="gauss",
                   help="white Gaussian noise at --gyro-noise/--accel-noise, or the residual of a real static "
                        "capture (hipnuc: HiPNUC CH104, adis: ADIS16405, psins: PSINS laser gyro) replayed at its "
                        "own 100 Hz, a different stretch per IMU, with the device's output quantisation")
    g.add_argument("--noise-scale", type=float, default=1.0, help="multiply the Gaussian noise densities")
    g.add_argument("--gyro-bias-instability", type=float, default=0.0,
                   help="std of a Gauss-Markov gyro bias (per axis and IMU), rad/s")
    g.add_argument("--accel-bias-instability", type=float, default=0.0,
                   help="std of a Gauss-Markov accelerometer bias (per axis and IMU), m/s^2")
    g.add_argument("--bias-tau-s", type=float, default=300.0, help="correlation time of those biases, s")
    g.add_argument("--noise-keys", choices=["auto", "nominal", "measured", "none"], default="auto",
                   help="noise densities written into the setup: the Gaussian ones (nominal), the replayed "
                        "stretches' Allan deviation at 1 s (measured), or none; auto = nominal for gauss, "
                        "measured for a replay")
    g.add_argument("--real-data", default=None,
                   help="the real-data directory (default $RIMS_REAL_DATA, else <repo>/../shared/real-data)")
    a = p.parse_args(argv)
    a.gyro_noise *= a.noise_scale
    a.accel_noise *= a.noise_scale
    if a.ideal:
        a.noise = "gauss"
        a.gyro_bias_instability = a.accel_bias_instability = 0.0
        a.resid_gyro_scale = a.resid_gyro_misalign = a.resid_gyro_bias = 0.0
        a.resid_accel_scale = a.resid_accel_misalign = a.resid_accel_bias = 0.0
        a.resid_gyro_z_scale = None
        a.gyro_noise = a.accel_noise = a.kappa_mean = a.kappa_drift = 0.0
        a.encoder_scale_error = a.tilt_roll_mrad = a.tilt_pitch_mrad = 0.0
    return a


def main(argv):
    a = parse_args(argv)
    rng = np.random.default_rng(a.seed)
    os.makedirs(a.out_dir, exist_ok=True)
    check_cdr_against_docs()
    check_cdr_batch()

    if a.course_preset is not None:
        segments, closed = COURSE_PRESETS[a.course_preset]
        a.close_on_cp1 = a.close_on_cp1 or closed
    else:
        segments = DEFAULT_COURSE if a.course is None else [tuple(s) for s in json.loads(a.course)]
    course = Course(segments, (a.start_x, a.start_y), math.radians(a.heading0_deg), a.speed, a.ramp_s,
                    a.static_s, a.stop_s, a.final_s)
    w0 = 2.0 * math.pi * a.rot_hz
    steps_r = [tuple(float(v) for v in st.split(":")) for st in a.rate_step]
    wander = []
    if a.rate_wander > 0.0:
        # six components, periods 1-4x the shortest, random phases, rms a.rate_wander overall
        rng_w = np.random.default_rng([a.seed, 11])
        per = a.rate_wander_period_s * rng_w.uniform(1.0, 4.0, 6)
        amp = rng_w.uniform(0.5, 1.0, 6)
        amp *= a.rate_wander * math.sqrt(2.0) / math.sqrt(np.sum(amp**2))
        # each starts at zero with a random sign (phase 0 or pi): no step, no mean offset
        wander = [(float(am), 2.0 * math.pi / float(pr), float(ph))
                  for am, pr, ph in zip(amp, per, math.pi * rng_w.integers(0, 2, 6))]
    rate = PlatformRate(w0, a.spin_on_s, a.spin_up_s, a.rate_change, a.rate_change_period_s, a.static_s,
                        [(t_s, 2.0 * math.pi * f_hz, r_s) for t_s, f_hz, r_s in steps_r], wander)
    plat = [(a.platform_x_m, a.platform_y_m + 0.5 * a.baseline_m), (a.platform_x_m, a.platform_y_m - 0.5 * a.baseline_m)]
    # rotation sense of each platform (+1: counter-clockwise about +z) and initial angles
    senses = (-1.0, 1.0) if a.reverse_rotation else (1.0, -1.0)
    theta0 = [math.radians(float(v)) for v in a.theta0_deg.split(",")]
    ideal = a.ideal

    def calib(scale_z, gb, ab):
        # calibrated static model (SPSE, in the setup): raw = matrix true + bias
        gm = np.array([[1.0005, 0.0004, -0.0002], [-0.0003, 0.9994, 0.0005], [0.0002, -0.0004, scale_z]])
        am = np.array([[0.998, 0.002, 0.001], [-0.0015, 1.003, -0.002], [0.001, 0.0005, 1.001]])
        k = a.cal_gain
        gm = np.eye(3) + k * (gm - np.eye(3))
        am = np.eye(3) + k * (am - np.eye(3))
        return dict(gyro_matrix=gm, gyro_bias_cal=k * np.array(gb), accel_matrix=am, accel_bias_cal=k * np.array(ab))

    imus = [
        dict(lever=np.array(json.loads(a.lever1), dtype=float), **calib(1.003, [0.002, -0.001, 0.0035], [0.08, -0.05, 0.12])),
        dict(lever=np.array(json.loads(a.lever2), dtype=float), **calib(0.9965, [-0.0015, 0.0025, -0.004], [-0.06, 0.09, -0.1])),
    ]
    # residual (uncalibrated) constant errors, in the "true" domain
    resid = [
        dict(gyro=np.array([3e-4, -2e-4, 6e-4]), accel=np.array([0.025, -0.018, 0.03])),
        dict(gyro=np.array([-2e-4, 4e-4, -2.5e-4]), accel=np.array([-0.02, 0.022, -0.02])),
    ]
    if ideal:
        for r in resid:
            r["gyro"][:] = 0.0
            r["accel"][:] = 0.0

    # independent calibration residuals (own random stream: the default recording is unchanged)
    rng_cal = np.random.default_rng([a.seed, 13])
    for r in resid:
        r["gyro_m"] = residual_matrix(rng_cal, a.resid_gyro_scale, a.resid_gyro_misalign)
        r["accel_m"] = residual_matrix(rng_cal, a.resid_accel_scale, a.resid_accel_misalign)
        r["gyro"] = r["gyro"] + (rng_cal.normal(0.0, a.resid_gyro_bias, 3) if a.resid_gyro_bias > 0 else 0.0)
        r["accel"] = r["accel"] + (rng_cal.normal(0.0, a.resid_accel_bias, 3) if a.resid_accel_bias > 0 else 0.0)
    if a.resid_gyro_z_scale is not None:
        for r, v in zip(resid, a.resid_gyro_z_scale.split(",")):
            r["gyro_m"][2, 2] = 1.0 + float(v)

    # control points: the start and the end of every segment
    cps = [dict(id=1, x=course.segs[0]["x0"], y=course.segs[0]["y0"])]
    for i, seg in enumerate(course.segs):
        cps.append(dict(id=i + 2, x=seg["x1"], y=seg["y1"]))
    if a.close_on_cp1:
        end = cps[-1]
        miss = math.hypot(end["x"] - cps[0]["x"], end["y"] - cps[0]["y"])
        assert miss < 1e-6, f"--close-on-cp1: the course ends {miss} m from its start"
        cps[-1] = dict(cps[0])  # the last stop is marked as CP1 again
    mark_times = [0.5 * (s0 + s1) if k else 0.5 * (a.spin_on_s + a.spin_up_s + s1) for k, (s0, s1) in enumerate(course.stops)]

    # (the same course from (0, 0): finite differences stay exact in large grid coordinates)
    course_local = Course(segments, (0.0, 0.0), math.radians(a.heading0_deg), a.speed, a.ramp_s,
                          a.static_s, a.stop_s, a.final_s)
    for i in range(2):
        check_kinematics(course_local, rate, plat[i], imus[i]["lever"], senses[i], theta0[i])

    dt = 1.0 / a.rate_hz
    n = int(course.duration * a.rate_hz)
    tilt = tilt_matrix(a.tilt_roll_mrad * 1e-3, a.tilt_pitch_mrad * 1e-3)
    lat = math.radians(a.latitude_deg)
    omega_nav = (0.0, OMEGA_EARTH * math.cos(lat), OMEGA_EARTH * math.sin(lat))
    t_run = course.duration

    replay, quant, replay_dens = None, None, None
    if a.noise != "gauss":
        replay, quant, replay_dens = replay_noise(a.noise, a.real_data or default_real_data_dir(), n, a.rate_hz,
                                                  np.random.default_rng([a.seed, 17]))
    rng_bi = np.random.default_rng([a.seed, 19])
    noise_keys = a.noise_keys
    if noise_keys == "auto":
        noise_keys = "nominal" if a.noise == "gauss" else "measured"
    for i in range(2):
        if noise_keys == "nominal":
            imus[i]["noise"] = (a.gyro_noise, a.accel_noise)
        elif noise_keys == "measured":
            imus[i]["noise"] = replay_dens[i] if replay_dens is not None else (a.gyro_noise, a.accel_noise)
        else:
            imus[i]["noise"] = (0.0, 0.0)

    messages = []  # (log_time, topic, stamp, payload)
    for i, sign in enumerate(senses):
        if i == 0:
            ns = np.arange(n, dtype=np.int64) * round(dt * 1e9)
        else:
            ns = np.round(np.arange(n) * (dt * 1e9 * (1.0 + a.imu2_skew_ppm * 1e-6))).astype(np.int64)
            ns += round(a.imu2_offset_ms * 1e6)
        t = ns.astype(float) * 1e-9
        tr = course.state(t)
        th, w, wd = rate.eval(t)
        f, om = sensor_truth(tr, theta0[i] + sign * th, sign * w, sign * wd, plat[i], imus[i]["lever"], a.gravity, tilt, omega_nav)
        kappa = a.kappa_mean + a.kappa_drift * t / t_run
        om[:, 2] += kappa * sign * w  # rotation-correlated: opposite sign on the two IMUs
        om = om @ resid[i]["gyro_m"].T  # scale and misalignment residuals (identity by default)
        f = f @ resid[i]["accel_m"].T
        om += resid[i]["gyro"][None, :]
        f += resid[i]["accel"][None, :]
        if replay is None:
            om += rng.normal(0.0, a.gyro_noise * math.sqrt(a.rate_hz), om.shape)
            f += rng.normal(0.0, a.accel_noise * math.sqrt(a.rate_hz), f.shape)
        else:
            om += replay[i][0]
            f += replay[i][1]
        om += gauss_markov(rng_bi, n, dt, a.gyro_bias_instability, a.bias_tau_s)
        f += gauss_markov(rng_bi, n, dt, a.accel_bias_instability, a.bias_tau_s)
        raw_om = om @ imus[i]["gyro_matrix"].T + imus[i]["gyro_bias_cal"][None, :]
        raw_f = f @ imus[i]["accel_matrix"].T + imus[i]["accel_bias_cal"][None, :]
        if quant is not None:  # the device's output resolution
            raw_om = np.round(raw_om / quant[0]) * quant[0]
            raw_f = np.round(raw_f / quant[1]) * quant[1]
        topic = f"/imu{i + 1}/data_raw"
        frame = f"imu{i + 1}"
        lat_ns = 2_000_000
        stamps = T0_NS + ns
        for stamp, payload in zip(stamps.tolist(), cdr_imu_batch(stamps, frame, raw_om, raw_f)):
            messages.append((stamp + lat_ns, topic, stamp, payload))

    # platforms: own instants (offset --platform-offset-ms)
    npl = int(course.duration * a.platform_rate_hz)
    ns = np.arange(npl, dtype=np.int64) * round(1e9 / a.platform_rate_hz) + round(a.platform_offset_ms * 1e6)
    th, w, _ = rate.eval(ns.astype(float) * 1e-9)
    steps1 = np.round((theta0[0] + senses[0] * th) * a.steps_per_rev / (2.0 * math.pi)).astype(np.int64)
    steps2 = np.round((theta0[1] + senses[1] * th) * a.steps_per_rev / (2.0 * math.pi)).astype(np.int64)
    stamps = T0_NS + ns
    for stamp, payload in zip(stamps.tolist(), cdr_platforms_batch(stamps, senses[0] * w, senses[1] * w, steps1, steps2)):
        messages.append((stamp + 800_000, "/platforms", stamp, payload))

    # encoder: own instants, offset 2.3 ms
    nen = int(course.duration * a.encoder_rate_hz)
    ns = np.arange(nen, dtype=np.int64) * round(1e9 / a.encoder_rate_hz) + 2_300_000
    dist = course.state(ns.astype(float) * 1e-9)["odo"]
    counts = np.floor(dist * a.encoder_cpm * (1.0 + a.encoder_scale_error) + 1e-9).astype(np.int64)
    stamps = T0_NS + ns
    for stamp, payload in zip(stamps.tolist(), cdr_encoder_batch(stamps, counts)):
        messages.append((stamp + 1_500_000, "/encoder", stamp, payload))

    for cp, tm in zip(cps, mark_times):
        stamp = T0_NS + round(tm * 1e9)
        messages.append((stamp + 150_000_000, "/control_point", stamp, cdr_control_point(stamp, cp["id"])))

    for gap in a.gap:
        topic, start, length = gap.rsplit(":", 2)
        lo = T0_NS + round(float(start) * 1e9)
        hi = lo + round(float(length) * 1e9)
        messages = [m for m in messages if not (m[1] == topic and lo <= m[2] < hi)]
    messages.sort(key=lambda m: (m[0], m[1]))
    setup_text = setup_toml(a, plat, imus, cps[:-1] if a.close_on_cp1 else cps)
    path = os.path.join(a.out_dir, "run.mcap")
    with open(path, "wb") as fh:
        wr = Writer(fh, compression=CompressionType.ZSTD)
        wr.start(profile="ros2", library="rims scripts/independent_sim.py")
        wr.add_metadata("rims.setup", {"setup.toml": setup_text})
        sids = {name: wr.register_schema(name=name, encoding="ros2msg", data=text.encode()) for name, text in SCHEMAS.items()}
        topics = {
            "/imu1/data_raw": "sensor_msgs/msg/Imu",
            "/imu2/data_raw": "sensor_msgs/msg/Imu",
            "/encoder": "rims_msgs/msg/EncoderCount",
            "/platforms": "rims_msgs/msg/PlatformState",
            "/control_point": "rims_msgs/msg/ControlPoint",
        }
        cids = {tp: wr.register_channel(topic=tp, message_encoding="cdr", schema_id=sids[s]) for tp, s in topics.items()}
        seq = {tp: 0 for tp in topics}
        for log_time, topic, _stamp, payload in messages:
            wr.add_message(channel_id=cids[topic], log_time=log_time, data=payload, publish_time=log_time, sequence=seq[topic])
            seq[topic] += 1
        wr.finish()
    with open(os.path.join(a.out_dir, "setup.toml"), "w") as fh:
        fh.write(setup_text)

    # truth
    legs = []
    for i, seg in enumerate(course.segs):
        legs.append(dict(
            kind=seg["kind"], from_cp=cps[i]["id"], to_cp=cps[i + 1]["id"],
            t_start_s=seg["t0"], t_end_s=seg["t0"] + seg["dur"],
            t_start_ns=T0_NS + round(seg["t0"] * 1e9), t_end_ns=T0_NS + round((seg["t0"] + seg["dur"]) * 1e9),
            length_m=seg["length"], dist_end_m=seg["dist0"] + seg["length"],
            x0=seg["x0"], y0=seg["y0"], x1=seg["x1"], y1=seg["y1"],
            heading_start_deg=math.degrees(seg["psi0"]), heading_end_deg=math.degrees(seg["psi1"]),
            turn_deg=math.degrees(seg["turn"]),
            direction=seg["direction"],
            turn="left" if seg["turn"] > 0 else ("right" if seg["turn"] < 0 else "none"),
        ))
    t10 = np.arange(0.0, course.duration, 0.1)
    tr = course.state(t10)
    t_settled = a.static_s - (a.spin_on_s + a.spin_up_s) - 1.0
    floor = {}
    gyro_noise, accel_noise = a.gyro_noise, a.accel_noise
    if replay_dens is not None:  # the replayed stretches' white-noise densities
        gyro_noise = float(np.mean([d[0] for d in replay_dens]))
        accel_noise = float(np.mean([d[1] for d in replay_dens]))
    if gyro_noise > 0 and accel_noise > 0:
        floor["rims_pair"] = noise_floor(course, legs, gyro_noise / math.sqrt(2.0), accel_noise / math.sqrt(2.0),
                                         t_settled, a.floor_runs, np.random.default_rng(a.seed + 1000))
        # one IMU: its own gyro noise (heading), the pair's accelerometers (as rims_single uses)
        floor["rims_single"] = noise_floor(course, legs, gyro_noise, accel_noise / math.sqrt(2.0),
                                           t_settled, a.floor_runs, np.random.default_rng(a.seed + 2000))
    # the single IMU's deterministic heading error from the kappa drift (aligned once, at the
    # end of the static period): integral of (kappa(t) - kappa(t_static)) w_r
    t_fine = np.arange(a.static_s, course.duration, 0.01)
    _, w_f, _ = rate.eval(t_fine)
    k_f = a.kappa_drift * (t_fine - a.static_s) / t_run
    e_single = np.cumsum(k_f * senses[0] * w_f) * 0.01
    single_drift = drift_metric(t_fine, e_single, legs, a.static_s)
    # the same when the single IMU is aligned at a later stop k instead (its gyro bias measured
    # in the middle of that stop, the heading free from its end): for an initial static period
    # too short to align in
    single_drift_by_stop = []
    for s0, s1 in course.stops:
        t_align = a.static_s if s0 == 0.0 else 0.5 * (s0 + s1)
        e_k = np.cumsum(np.where(t_fine >= s1, a.kappa_drift * (t_fine - t_align) / t_run * senses[0] * w_f, 0.0)) * 0.01
        d_k = drift_metric(t_fine, e_k, legs, a.static_s)
        single_drift_by_stop.append(None if d_k is None else float(d_k))
    truth = dict(
        generator="scripts/independent_sim.py",
        args=vars(a),
        t0_ns=T0_NS,
        duration_s=course.duration,
        distance_m=course.distance,
        imu_samples=n,
        static_end_s=a.static_s,
        settled_static_s=t_settled,
        control_points=[dict(cp, t_mark_ns=T0_NS + round(tm * 1e9)) for cp, tm in zip(cps, mark_times)],
        stops=[dict(t_start_s=s0, t_end_s=s1) for s0, s1 in course.stops],
        legs=legs,
        trajectory=dict(
            t_ns=[T0_NS + round(v * 1e9) for v in t10],
            x_m=tr["x"].tolist(), y_m=tr["y"].tolist(), heading_rad=tr["psi"].tolist(),
            dist_m=tr["dist"].tolist(),
        ),
        noise_floor=floor,
        # the residual errors each IMU got (after the calibrated model; "true" domain)
        residuals=[dict(gyro_matrix=r["gyro_m"].tolist(), accel_matrix=r["accel_m"].tolist(),
                        gyro_bias_rad_s=np.asarray(r["gyro"]).tolist(), accel_bias_m_s2=np.asarray(r["accel"]).tolist())
                   for r in resid],
        replayed_noise_density=replay_dens,
        # what the rotation-correlated z-gyro error does to a single IMU aligned once at the end
        # of the static period (the pair cancels it): heading error at the end, and the
        # heading-drift metric of that error alone
        single_imu_kappa_heading_error_end_deg=float(np.degrees(e_single[-1])) if len(e_single) else 0.0,
        single_imu_kappa_heading_drift_deg_per_s=None if single_drift is None else float(single_drift),
        single_imu_kappa_heading_drift_deg_per_s_aligned_at_stop=single_drift_by_stop,
    )
    with open(os.path.join(a.out_dir, "truth.json"), "w") as fh:
        json.dump(truth, fh, indent=1)
    print(json.dumps(dict(recording=path, duration_s=course.duration, distance_m=course.distance,
                          messages=len(messages), noise_floor=floor)))


if __name__ == "__main__":
    main(sys.argv[1:])
