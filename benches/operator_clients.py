#!/usr/bin/env python3
"""Clients of rims-bridge for benches/daemon_soak.sh --operator: N operator-page viewers on the
page's WebSocket (/ws) and one Foxglove WebSocket client (foxglove.sdk.v1) subscribed to every
advertised channel. Each reads everything it is sent for DURATION seconds and prints what it
received. Standard library only (RFC 6455 client framing written here for the benchmark).

Usage: operator_clients.py PAGE_HOST:PORT FOXGLOVE_HOST:PORT DURATION [VIEWERS]
"""
import base64
import json
import os
import select
import socket
import struct
import sys
import time


def connect(addr, path, protocol=None):
    host, port = addr.rsplit(":", 1)
    s = socket.create_connection((host, int(port)), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    head = (f"GET {path} HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n")
    if protocol:
        head += f"Sec-WebSocket-Protocol: {protocol}\r\n"
    s.sendall((head + "\r\n").encode())
    buf = b""
    while b"\r\n\r\n" not in buf:
        chunk = s.recv(4096)
        if not chunk:
            raise RuntimeError(f"{addr}{path}: closed during the handshake")
        buf += chunk
    status = buf.split(b"\r\n", 1)[0]
    if b" 101 " not in status:
        raise RuntimeError(f"{addr}{path}: {status!r}")
    return s, buf.split(b"\r\n\r\n", 1)[1]


def send_text(s, text):
    payload = text.encode()
    mask = os.urandom(4)
    n = len(payload)
    if n < 126:
        head = struct.pack("!BB", 0x81, 0x80 | n)
    else:
        head = struct.pack("!BBH", 0x81, 0x80 | 126, n)
    s.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def frames(buf):
    """Split complete frames off buf: ([(opcode, payload)], rest)."""
    out = []
    while len(buf) >= 2:
        op, n = buf[0] & 0x0F, buf[1] & 0x7F
        i = 2
        if n == 126:
            if len(buf) < 4:
                break
            n = struct.unpack("!H", buf[2:4])[0]
            i = 4
        elif n == 127:
            if len(buf) < 10:
                break
            n = struct.unpack("!Q", buf[2:10])[0]
            i = 10
        if len(buf) < i + n:
            break
        out.append((op, buf[i:i + n]))
        buf = buf[i + n:]
    return out, buf


def main():
    page, fox, duration = sys.argv[1], sys.argv[2], float(sys.argv[3])
    viewers = int(sys.argv[4]) if len(sys.argv) > 4 else 5
    clients = []  # [socket, buffer, name, counts]
    for k in range(viewers):
        s, rest = connect(page, "/ws")
        clients.append([s, rest, f"page{k + 1}", {"messages": 0, "pose": 0}])
    s, rest = connect(fox, "/", "foxglove.sdk.v1")
    fox_client = [s, rest, "foxglove", {"messages": 0, "binary": 0, "channels": 0}]
    clients.append(fox_client)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        ready, _, _ = select.select([c[0] for c in clients], [], [], 0.5)
        for c in clients:
            if c[0] not in ready:
                continue
            data = c[0].recv(1 << 16)
            if not data:
                raise RuntimeError(f"{c[2]}: closed by the bridge")
            got, c[1] = frames(c[1] + data)
            for op, payload in got:
                c[3]["messages"] += 1
                if c is fox_client:
                    if op == 2:
                        c[3]["binary"] += 1
                    elif op == 1:
                        m = json.loads(payload)
                        if m.get("op") == "advertise":
                            subs = [{"id": ch["id"], "channelId": ch["id"]} for ch in m["channels"]]
                            c[3]["channels"] += len(subs)
                            send_text(c[0], json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif op == 1 and b'"topic":"pose"' in payload:
                    c[3]["pose"] += 1
    for c in clients:
        print(f"  {c[2]}: " + ", ".join(f"{k} {v}" for k, v in c[3].items()))


if __name__ == "__main__":
    main()
