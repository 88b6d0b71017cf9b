#!/usr/bin/env python3
"""Regenerate the protocol golden files in crates/rims-core/tests/data/protocol/.

An independent Python implementation of docs/protocol.md (WitMotion 11-byte frames; the
project's COBS + CRC-16/CCITT-FALSE framing for the `rims` IMU and MCU messages). It writes
byte logs with deliberate corruption (`*.bin`) and, next to each, the decoded output the Rust
framers must produce (`*.expected.txt`), computed here by a reference decoder that follows the
documented rules. Standard library only; deterministic.

    python3 scripts/gen_protocol_golden.py            # rewrite the files
    python3 scripts/gen_protocol_golden.py --check    # exit 1 if the committed files differ
"""

import math
import os
import struct
import sys

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "rims-core", "tests", "data", "protocol")

# ---------------------------------------------------------------------------------------------
# CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, xorout 0.


def crc16(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


assert crc16(b"123456789") == 0x29B1

# ---------------------------------------------------------------------------------------------
# COBS


def cobs_encode(data: bytes) -> bytes:
    out = bytearray([0])
    code_idx, code = 0, 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_idx] = code
                code_idx, code = len(out), 1
                out.append(0)
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data: bytes):
    """Returns bytes, or an error name ('cobs')."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0:
            return "cobs"
        i += 1
        end = i + code - 1
        if end > n:
            return "cobs"
        block = data[i:end]
        if 0 in block:
            return "cobs"
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ---------------------------------------------------------------------------------------------
# Project messages (docs/protocol.md)

VERSION = 1
K_IMU, K_TEL, K_SET, K_EN, K_DIS, K_HOME, K_HB = 0x1, 0x2, 0x8, 0x9, 0xA, 0xB, 0xC
MAX_PACKET = 48
MAX_WIRE = MAX_PACKET + 1  # COBS-encoded, without delimiter


def packet(kind: int, body: bytes, version: int = VERSION) -> bytes:
    p = bytes([(version << 4) | kind]) + body
    return p + struct.pack("<H", crc16(p))


def wire(pkt: bytes) -> bytes:
    return cobs_encode(pkt) + b"\x00"


def imu_body(seq, t_us, accel, gyro) -> bytes:
    return struct.pack("<II6f", seq, t_us, *accel, *gyro)


def tel_body(seq, t_us, enc, steps, rates, status, markers, last_cmd) -> bytes:
    return struct.pack("<IIi2i2iHHI", seq, t_us, enc, *steps, *rates, status, markers, last_cmd)


def fmt_f(v: float) -> str:
    return "%.9f" % v


def decode_frame(enc: bytes):
    """Reference decoder: returns ('ok', kind, fields) or ('error', name)."""
    if len(enc) > MAX_WIRE:
        return ("error", "oversize")
    p = cobs_decode(enc)
    if isinstance(p, str):
        return ("error", p)
    if len(p) < 3:
        return ("error", "too_short")
    if struct.unpack("<H", p[-2:])[0] != crc16(p[:-2]):
        return ("error", "crc")
    hdr, body = p[0], p[1:-2]
    if hdr >> 4 != VERSION:
        return ("error", "version")
    kind = hdr & 0xF
    lengths = {K_IMU: 32, K_TEL: 36, K_SET: 12, K_EN: 4, K_DIS: 4, K_HOME: 4, K_HB: 4}
    if kind not in lengths:
        return ("error", "unknown_kind")
    if len(body) != lengths[kind]:
        return ("error", "length")
    if kind == K_IMU:
        seq, t_us, *v = struct.unpack("<II6f", body)
        if any(not math.isfinite(x) for x in v):
            return ("error", "non_finite")
        return ("ok", "imu", seq,
                "imu seq=%d t_us=%d accel=%s gyro=%s" % (seq, t_us, ",".join(map(fmt_f, v[:3])), ",".join(map(fmt_f, v[3:]))))
    if kind == K_TEL:
        seq, t_us, enc_, s1, s2, r1, r2, st, mk, lc = struct.unpack("<IIi2i2iHHI", body)
        return ("ok", "telemetry", seq,
                "telemetry seq=%d t_us=%d encoder=%d steps=%d,%d milli_steps_per_s=%d,%d status=0x%04x markers=%d last_command_seq=%d"
                % (seq, t_us, enc_, s1, s2, r1, r2, st, mk, lc))
    seq = struct.unpack("<I", body[:4])[0]
    if kind == K_SET:
        r1, r2 = struct.unpack("<2i", body[4:])
        return ("ok", "command", seq, "command seq=%d set_rates %d,%d" % (seq, r1, r2))
    name = {K_EN: "enable", K_DIS: "disable", K_HOME: "home", K_HB: "heartbeat"}[kind]
    return ("ok", "command", seq, "command seq=%d %s" % (seq, name))


def reference_rims(stream: bytes):
    """Split at 0x00, decode each non-empty frame, track sequence gaps per message class."""
    lines, last_seq = [], {}
    stats = dict(messages=0, crc_errors=0, cobs_errors=0, oversize=0, invalid=0)
    cur = bytearray()
    for b in stream:
        if b != 0:
            cur.append(b)
            continue
        if not cur:
            continue
        r = decode_frame(bytes(cur))
        cur = bytearray()
        if r[0] == "error":
            lines.append("error " + r[1])
            key = {"crc": "crc_errors", "too_short": "crc_errors", "cobs": "cobs_errors", "oversize": "oversize"}.get(r[1], "invalid")
            stats[key] += 1
            continue
        _, cls, seq, text = r
        stats["messages"] += 1
        lines.append(text)
        if cls in last_seq:
            d = (seq - last_seq[cls]) & 0xFFFFFFFF
            if d == 0:
                lines.append("seq duplicate")
            elif d < 1 << 31 and d != 1:
                lines.append("seq gap missing=%d" % (d - 1))
            elif d >= 1 << 31:
                lines.append("seq restart")
        if not (cls in last_seq and seq == last_seq[cls]):
            last_seq[cls] = seq
    lines.append("stats " + " ".join("%s=%d" % kv for kv in stats.items()))
    return lines


# ---------------------------------------------------------------------------------------------
# WitMotion


def wit_frame(kind: int, words) -> bytes:
    f = bytes([0x55, kind]) + struct.pack("<4h", *words)
    return f + bytes([sum(f) & 0xFF])


def wit_time_frame(y, mo, d, h, mi, s, ms) -> bytes:
    f = bytes([0x55, 0x50, y - 2000, mo, d, h, mi, s]) + struct.pack("<H", ms)
    return f + bytes([sum(f) & 0xFF])


G = 9.80665
K_ACC = 16.0 * G / 32768.0
K_GYR = math.radians(2000.0) / 32768.0


def reference_wit(stream: bytes):
    """Slide-one-byte framer + strict-adjacency pairing, as documented."""
    lines = []
    st = dict(frames=0, checksum_errors=0, unknown_types=0, skipped_bytes=0, resyncs=0)
    samples = unpaired_accel = unpaired_rate = 0
    buf = bytearray()
    hunting = False
    skipped_at_last = 0
    last_time = None
    pending = None

    def slide():
        nonlocal hunting
        del buf[0]
        st["skipped_bytes"] += 1
        hunting = True

    for b in stream:
        buf.append(b)
        frame = None
        while buf:
            if buf[0] != 0x55:
                slide()
                continue
            if len(buf) >= 2 and not (0x50 <= buf[1] <= 0x5F):
                st["unknown_types"] += 1
                slide()
                continue
            if len(buf) < 11:
                break
            if sum(buf[:10]) & 0xFF == buf[10]:
                frame = bytes(buf)
                buf.clear()
                st["frames"] += 1
                if hunting:
                    hunting = False
                    st["resyncs"] += 1
                break
            st["checksum_errors"] += 1
            slide()
        if frame is None:
            continue
        lines.append("frame " + frame.hex(" "))
        if st["skipped_bytes"] != skipped_at_last:
            skipped_at_last = st["skipped_bytes"]
            if pending is not None:
                unpaired_accel += 1
                pending = None
            last_time = None
        time_before, last_time = last_time, None
        kind = frame[1]
        w = struct.unpack("<4h", frame[2:10])
        if kind == 0x51:
            if pending is not None:
                unpaired_accel += 1
            pending = ([w[0] * K_ACC, w[1] * K_ACC, w[2] * K_ACC], w[3] / 100.0, time_before)
        elif kind == 0x52:
            if pending is None:
                unpaired_rate += 1
            else:
                acc, temp, t = pending
                pending = None
                samples += 1
                gyr = [w[0] * K_GYR, w[1] * K_GYR, w[2] * K_GYR]
                ts = "none" if t is None else "%04d-%02d-%02dT%02d:%02d:%02d.%03d" % t
                lines.append("sample accel_m_s2=%s gyro_rad_s=%s temperature_c=%.2f device_time=%s"
                             % (",".join(map(fmt_f, acc)), ",".join(map(fmt_f, gyr)), temp, ts))
        else:
            if pending is not None:
                unpaired_accel += 1
                pending = None
            if kind == 0x50:
                d = frame[2:10]
                last_time = (2000 + d[0], d[1], d[2], d[3], d[4], d[5], d[6] | d[7] << 8)
    st2 = dict(st, samples=samples, unpaired_accel=unpaired_accel, unpaired_rate=unpaired_rate)
    lines.append("stats " + " ".join("%s=%d" % kv for kv in st2.items()))
    return lines


def gen_witmotion():
    s = bytearray(b"\x12\x34\x55")  # start mid-stream, a stray header
    for k in range(12):
        ms = 100 + 10 * k
        t = wit_time_frame(2026, 12, 14, 1, 2, 3 + ms // 1000, ms % 1000)
        a = wit_frame(0x51, [int(300 * math.sin(k)), int(-200 * math.cos(k)), 2048 + k, 2560 + k])
        g = wit_frame(0x52, [int(1000 * math.sin(0.5 * k)), -k * 17, 32767 if k == 3 else -32768 if k == 4 else k, 0])
        ang = wit_frame(0x53, [k * 100, -k * 100, 32767 - k, 0x4A2B])
        if k == 2:
            a = a[:5] + bytes([a[5] ^ 0x40]) + a[6:]  # bit flip: bad checksum, sample lost
        if k == 5:
            g = g[:7]  # bytes dropped inside the rate frame
        if k == 7:
            s += b"\x55\x61\x01\x02\x55\x71"  # foreign (BLE) headers between frames
        if k == 9:
            s += b"\xff" * 5  # line noise
        s += t + a + g + ang
    s += wit_frame(0x54, [1, 2, 3, 4]) + wit_frame(0x5B, [0, 0, 0, 0])  # mag; undecoded type
    s += wit_frame(0x52, [1, 1, 1, 0])  # unpaired rate
    s += wit_frame(0x51, [0, 0, 2048, 2500])[:9]  # truncated at the end
    return bytes(s), reference_wit(bytes(s))


def gen_rims_imu():
    s = bytearray(b"\x00")
    for seq in range(20):
        if seq == 10:
            continue  # lost on the way: a sequence gap
        t_us = (0xFFFFFFFF - 5000 + 1000 * seq) & 0xFFFFFFFF  # wraps at seq 5
        acc = [0.1 * math.sin(seq), -0.2 * math.cos(seq), 9.80665 + 0.001 * seq]
        gyr = [0.01 * seq, -0.5, 3.0 if seq % 2 else -3.0]
        w = wire(packet(K_IMU, imu_body(seq, t_us, acc, gyr)))
        if seq == 5:
            # Flip a data byte that stays non-zero: valid COBS, CRC error.
            codes, j = set(), 0
            while j < len(w) - 1:
                codes.add(j)
                j += w[j]
            i = next(i for i in range(3, len(w) - 2) if i not in codes and w[i] not in (0, 1))
            w = w[:i] + bytes([w[i] ^ 0x01]) + w[i + 1:]
        if seq == 13:
            s += b"hello\x00"  # garbage, delimited
        if seq == 15:
            s += b"\x2a" * 60 + b"\x00"  # oversize
        s += w
    s += wire(packet(K_IMU, imu_body(20, 0, [float("nan"), 0, 0], [0, 0, 0])))  # NaN: rejected
    s += wire(packet(K_IMU, imu_body(21, 0, [0, 0, 0], [0, 0, 0]), version=2))  # unsupported version
    s += wire(packet(K_IMU, imu_body(22, 0, [0, 0, 0], [0, 0, 0])[:20]))  # wrong length
    s += wire(packet(0x5, b"\x00\x00\x00\x00"))  # unknown kind
    s += b"\x00\x00"  # empty frames: ignored
    s += wire(packet(K_IMU, imu_body(23, 1234, [1, 2, 3], [4, 5, 6])))
    s += wire(packet(K_IMU, imu_body(23, 1234, [1, 2, 3], [4, 5, 6])))  # duplicate
    s += wire(packet(K_IMU, imu_body(2, 0, [1, 2, 3], [4, 5, 6])))  # sender restarted
    s += wire(packet(K_IMU, imu_body(24, 0, [0, 0, 0], [0, 0, 0])))[:-6]  # truncated at the end
    return bytes(s), reference_rims(bytes(s))


def gen_mcu():
    s = bytearray()
    enc, steps, markers = 0, [0, 0], 0
    for seq in range(16):
        enc += 37
        rate = 1_600_000 if seq >= 4 else 400_000 * seq
        steps[0] += rate // 1000
        steps[1] -= rate // 1000
        if seq in (6, 11):
            markers += 1
        status = 0x0003 | (0x0020 if seq >= 4 else 0) | (0x0010 if seq == 15 else 0)
        if seq == 15:
            status &= ~0x0001
        w = wire(packet(K_TEL, tel_body(seq, 1_000_000 + 1000 * seq, enc - 2**31 + 100 if seq == 8 else enc,
                                        steps, [rate, -rate], status, markers, 100 + seq // 4)))
        if seq == 9:
            w = w[:10] + w[12:]  # two bytes lost: CRC or COBS error
        if seq == 12:
            w = b"\x01\x01\x01" + w  # noise glued in front: this frame is lost
        s += w
    s += b"\x00"
    # Commands (the host → MCU direction), one corrupted.
    cmds = [
        wire(packet(K_EN, struct.pack("<I", 100))),
        wire(packet(K_HOME, struct.pack("<I", 101))),
        wire(packet(K_SET, struct.pack("<I2i", 102, 3_200_000, -3_200_000))),
        wire(packet(K_HB, struct.pack("<I", 103))),
        wire(packet(K_HB, struct.pack("<I", 104))),
        wire(packet(K_SET, struct.pack("<I2i", 105, -2**31, 2**31 - 1))),
        wire(packet(K_DIS, struct.pack("<I", 106))),
    ]
    c = bytearray()
    for i, w in enumerate(cmds):
        if i == 4:
            w = w[:3] + bytes([w[3] ^ 0x80]) + w[4:]
        c += w
    return bytes(s), reference_rims(bytes(s)), bytes(c), reference_rims(bytes(c))


def outputs():
    wit, wit_exp = gen_witmotion()
    imu, imu_exp = gen_rims_imu()
    tel, tel_exp, cmd, cmd_exp = gen_mcu()
    files = {
        "witmotion_stream.bin": wit,
        "witmotion_stream.expected.txt": "\n".join(wit_exp) + "\n",
        "rims_imu_stream.bin": imu,
        "rims_imu_stream.expected.txt": "\n".join(imu_exp) + "\n",
        "mcu_telemetry_stream.bin": tel,
        "mcu_telemetry_stream.expected.txt": "\n".join(tel_exp) + "\n",
        "mcu_commands_stream.bin": cmd,
        "mcu_commands_stream.expected.txt": "\n".join(cmd_exp) + "\n",
    }
    return {k: v.encode() if isinstance(v, str) else v for k, v in files.items()}


def main():
    check = "--check" in sys.argv[1:]
    os.makedirs(OUT, exist_ok=True)
    bad = 0
    for name, data in outputs().items():
        path = os.path.join(OUT, name)
        if check:
            try:
                same = open(path, "rb").read() == data
            except FileNotFoundError:
                same = False
            if not same:
                print("differs: " + path)
                bad += 1
        else:
            with open(path, "wb") as f:
                f.write(data)
            print("wrote %s (%d bytes)" % (os.path.relpath(path), len(data)))
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
