#!/usr/bin/env python3
"""Read MCAP files through their summary and indexes with the reference `mcap` library, as a
tool that needs the index does, and print one JSON object per file:

{"path", "has_summary", "message_count" (statistics), "chunks", "chunks_with_message_indexes",
 "indexed_messages" (sum over the chunks' message indexes), "metadata": [names],
 "messages": [[topic, sequence, log_time, publish_time, crc32(data)], ...] in file order}

The messages are read with the seeking reader (chunk indexes), not by scanning the file.

Usage: read_indexed.py FILE.mcap...
"""

import json
import struct
import sys
import zlib

from mcap.reader import SeekingReader


def describe(path):
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        out = {"path": path, "has_summary": summary is not None}
        if summary is None:
            return out
        out["message_count"] = summary.statistics.message_count if summary.statistics else None
        out["chunks"] = len(summary.chunk_indexes)
        out["chunks_with_message_indexes"] = sum(
            1 for c in summary.chunk_indexes if c.message_index_offsets
        )
        out["metadata"] = [m.name for m in reader.iter_metadata()]
        messages = []
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            messages.append(
                [
                    channel.topic,
                    message.sequence,
                    message.log_time,
                    message.publish_time,
                    zlib.crc32(message.data),
                ]
            )
        out["messages"] = messages
        # Message indexes: the records at each chunk's message_index_offsets
        # (opcode 0x07, u64 length, u16 channel id, u32 entries length, 16 bytes per entry).
        indexed = 0
        for c in summary.chunk_indexes:
            for channel_id, offset in c.message_index_offsets.items():
                f.seek(offset)
                opcode, _length, cid, entries = struct.unpack("<BQHI", f.read(15))
                assert opcode == 0x07 and cid == channel_id, (opcode, cid, channel_id)
                indexed += entries // 16
        out["indexed_messages"] = indexed
        return out


def main(paths):
    for p in paths:
        print(json.dumps(describe(p)))


if __name__ == "__main__":
    main(sys.argv[1:])
