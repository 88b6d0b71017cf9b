#!/usr/bin/env python3
"""Open a rosbag2 bag directory with the `rosbags` package (an implementation independent of
RIMS and of the `mcap` package) and decode every message of every topic.

The message types come from the bag itself: the definitions stored with each connection are
registered into a ROS 2 Humble type store (standard types are already in it). Prints one JSON
object per line: first {"duration_ns", "start_ns", "message_count", "topics": {topic:
{"type", "count", "qos"}}}, then one {"topic", "t_ns", "msg"} per message in bag order, with
floats as repr() strings so the comparison on the Rust side is exact.

Usage: read_rosbag2.py BAG_DIR
"""

import json
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg


def plain(value):
    """Decoded message -> JSON-ready value (floats as exact repr strings)."""
    if hasattr(value, "__dataclass_fields__"):
        return {
            k: plain(getattr(value, k))
            for k in value.__dataclass_fields__
            if k != "__msgtype__"
        }
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def main(bag):
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(Path(bag)) as reader:
        types = {}
        for conn in reader.connections:
            if conn.msgtype in typestore.fielddefs:
                continue
            text = conn.msgdef.data if hasattr(conn.msgdef, "data") else conn.msgdef
            for name, fields in get_types_from_msg(text, conn.msgtype).items():
                if name not in typestore.fielddefs:
                    types[name] = fields
        typestore.register(types)
        topics = {}
        for conn in reader.connections:
            qos = conn.ext.offered_qos_profiles if hasattr(conn.ext, "offered_qos_profiles") else None
            if not isinstance(qos, str):
                qos = repr(qos)
            topics[conn.topic] = {"type": conn.msgtype, "count": conn.msgcount, "qos": qos}
        print(
            json.dumps(
                {
                    "duration_ns": reader.duration,
                    "start_ns": reader.start_time,
                    "message_count": reader.message_count,
                    "topics": topics,
                }
            )
        )
        for conn, t_ns, raw in reader.messages():
            msg = typestore.deserialize_cdr(raw, conn.msgtype)
            print(json.dumps({"topic": conn.topic, "t_ns": t_ns, "msg": plain(msg)}))


if __name__ == "__main__":
    main(sys.argv[1])
