#!/usr/bin/env python3
"""scipy side of the `filter_loop` benchmark: the same workload through scipy.signal.sosfilt.

    python3 -m venv /tmp/scipyenv && /tmp/scipyenv/bin/pip install scipy numpy
    /tmp/scipyenv/bin/python benches/compare_scipy.py

Same design (butter bandstop 0.8..1.25 Hz around f_rot = 1 Hz, fs = 1000 Hz, order 4 and 8),
same block (4096 frames of 4 or 6 interleaved channels, filtered along time with zi state
carried between calls). scipy can only use FIXED coefficients here: retuning per sample would
mean one sosfilt call per sample (also timed, "retuned", to show what that costs).
Reports channel-samples per second, best of several repeats, like criterion's Throughput.
"""
import time

import numpy as np
import scipy
import scipy.signal as sig

FS = 1000.0
FRAMES = 4096


def workload(n_channels):
    i = np.arange(FRAMES)
    f_rot = 1.0 + 0.5 * np.sin(i * 1e-3) + 1e-3 * ((i * 7919) % 13)
    phase = np.cumsum(2 * np.pi * f_rot / FS)
    ch = np.arange(n_channels)
    data = 9.81 * (ch % 2)[None, :] + 0.05 * np.cos(phase[:, None] + ch[None, :])
    return np.ascontiguousarray(data), f_rot


def best_rate(fn, elements, repeats=30, min_time=0.2):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        n = 0
        while True:
            fn()
            n += 1
            dt = time.perf_counter() - t0
            if dt >= min_time / repeats:
                break
        best = min(best, dt / n)
    return elements / best


def main():
    print(f"scipy {scipy.__version__}, numpy {np.__version__}")
    for order in (4, 8):
        for n_channels in (4, 6):
            data, f_rot = workload(n_channels)
            sos = sig.butter(order, [0.8, 1.25], "bandstop", fs=FS, output="sos")
            zi = sig.sosfilt_zi(sos)[:, :, None] * data[0][None, None, :]
            state = {"zi": zi}

            def fixed():
                y, state["zi"] = sig.sosfilt(sos, data, axis=0, zi=state["zi"])
                return y

            rate = best_rate(fixed, FRAMES * n_channels)
            print(f"filter_loop/fixed/bandstop{order}/{n_channels}ch: {rate / 1e6:.1f} M channel-samples/s")

            # Retuned every sample: a new design and one sosfilt call per frame (short run).
            short = 256

            def retuned():
                z = zi.copy()
                for n in range(short):
                    f = f_rot[n]
                    s = sig.butter(order, [0.8 * f, 1.25 * f], "bandstop", fs=FS, output="sos")
                    _, z = sig.sosfilt(s, data[n:n + 1], axis=0, zi=z)

            rate = best_rate(retuned, short * n_channels, repeats=3, min_time=0.3)
            print(f"filter_loop/retuned/bandstop{order}/{n_channels}ch: {rate / 1e6:.3f} M channel-samples/s")


if __name__ == "__main__":
    main()
