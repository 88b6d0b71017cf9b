#!/usr/bin/env python3
"""Decode every message of a RIMS recording with the reference ROS 2 decoder
(`mcap` + `mcap-ros2-support`) and print it as JSON, one object per line.

The first line describes the file: {"profile": ..., "metadata": {name: {key: value}},
"channels": {topic: {"schema": ..., "schema_encoding": ..., "message_encoding": ...}}}.
Every following line is one message: {"topic", "schema", "log_time", "publish_time",
"sequence", "msg"} where "msg" is the decoded message as nested objects. Floats are printed
with repr() as strings so that the comparison on the Rust side is exact.

Usage: decode_rims.py RECORDING.mcap
"""

import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def plain(value):
    """Decoded ROS 2 message -> JSON-ready value (floats as exact repr strings)."""
    if hasattr(value, "__slots__"):
        return {name: plain(getattr(value, name)) for name in value.__slots__}
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (bytes, bytearray)):
        return list(value)
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        channels = {}
        if summary is not None:
            for channel in summary.channels.values():
                schema = summary.schemas.get(channel.schema_id)
                channels[channel.topic] = {
                    "schema": schema.name if schema else "",
                    "schema_encoding": schema.encoding if schema else "",
                    "message_encoding": channel.message_encoding,
                }
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        print(
            json.dumps(
                {"profile": header.profile, "metadata": metadata, "channels": channels}
            )
        )
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=False
        ):
            print(
                json.dumps(
                    {
                        "topic": channel.topic,
                        "schema": schema.name,
                        "log_time": message.log_time,
                        "publish_time": message.publish_time,
                        "sequence": message.sequence,
                        "msg": plain(decoded),
                    }
                )
            )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
