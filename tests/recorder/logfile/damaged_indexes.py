"""Run logs with one thing wrong for their indexes, for test_indexed.py and test_follow.py."""

from __future__ import annotations

import io
import struct

from mcap.reader import make_reader

from agents.runconfig import RunConfig
from bus import keys

NOT_THERE = "not where its index says"
INDEX_HEAD = 15  # a message index record's opcode, length, channel and array length


def changed(data: bytes, at: int, value: bytes) -> bytes:
    return data[:at] + value + data[at + len(value) :]


def damaged(data: bytes, config: RunConfig) -> dict[str, bytes]:
    """The log's bytes with one thing wrong for its indexes, by what is wrong."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def index_of(topic: str) -> int:  # where the first chunk's message index of ``topic`` is
        cid = next(c.id for c in summary.channels.values() if c.topic == topic)
        return first.message_index_offsets[cid]

    (summary_at,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)  # the footer's field
    state = index_of(keys.world_state(config.run_id))
    telemetry = index_of(keys.telemetry(config.run_id, 1))
    entry = state + INDEX_HEAD  # the first state's (log time, offset)
    (offset,) = struct.unpack_from("<Q", data, entry + 8)
    length, size = struct.unpack_from("<QxxI", data, telemetry + 1)
    frame = first.chunk_start_offset + 9 + 8 * 3 + 4 + 4 + len(first.compression) + 8
    chunk_end = first.chunk_start_offset + first.chunk_length
    other = telemetry + INDEX_HEAD + 8  # another channel's message
    short = changed(data, telemetry + 1, struct.pack("<Q", length - 16))
    return {
        "no summary": (data[:summary_at], "no summary"),
        "an entry's offset moved": (
            changed(data, entry + 8, struct.pack("<Q", offset + 1)),
            NOT_THERE,
        ),
        "an entry at another channel's message": (
            changed(data, entry + 8, data[other : other + 8]),
            NOT_THERE,
        ),
        "an entry's log time changed": (changed(data, entry, struct.pack("<Q", 10**15)), NOT_THERE),
        "an index's channel changed": (
            changed(data, state + 9, struct.pack("<H", 60000)),
            "not a message index of channel",
        ),
        "an index without its last entry": (
            changed(short, telemetry + 11, struct.pack("<I", size - 16)),
            "statistics count",
        ),
        "a chunk that does not decompress": (changed(data, frame, bytes(4)), "not decompress"),
        "a record put between chunks": (
            data[:chunk_end] + bytes(9) + data[chunk_end:],
            "not a message index of channel",
        ),
    }
