"""A log read as its writer writes it, a chunk at a time, through the chunks' message indexes.

The recorder's writer puts each chunk on disk followed by its message indexes (for each
channel in it, each message's log time and offset in the decompressed chunk), then the
next chunk; at the end the data-end record, the summary (its statistics count each
channel's messages) and the footer (docs/log.md). ``LogFollower.read`` reads what has
been written since its last call: each chunk whose message indexes are all on disk
(the next record has begun) is decompressed, and its messages of the topics asked for
are found through the indexes and checked against their records, as
``recorder.logfile.indexed`` does for a finished log; the caller's ``select`` picks
some of them from their first payload bytes, and only those become ``LogMessage``s.
Only a chunk that brings a channel not seen before is walked record by record, to
learn the channel's topic.

Once it has read the footer, with every channel's count equal to the statistics',
``finished`` is true: the messages it gave are those ``read_log(path, topics)`` gives
(of those ``select`` chose), in the same order (``tests/recorder/logfile/test_follow.py``).
Anything it cannot vouch for (a record it does not expect, such as a message outside a
chunk; a message not where its index says; counts that differ) raises ``NotIndexed``.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Container
from pathlib import Path

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Statistics
from mcap.writer import MCAP0_MAGIC

from recorder.logfile.indexed import (
    NotIndexed,
    checked_entries,
    index_channel,
    index_entries,
    payload,
)
from recorder.logfile.log import LogMessage
from recorder.logfile.mcap_reader import (
    CHANNEL,
    DAMAGED,
    RECORD_HEAD,
    RECORD_LIMIT,
    chunk_data,
    chunk_records,
    parse_record,
)

_SKIPPED = {  # records with nothing for the follower (the summary's are read at the end)
    Opcode.HEADER, Opcode.SCHEMA, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.CHUNK_INDEX,
    Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET,
}  # fmt: skip

# select(topic numbers, payload heads, payload sizes) -> which to give, one flag a message
Select = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class LogFollower:
    """Follows the log at ``path`` for its messages on the topics in ``wanted``;
    ``topics`` lists those found so far, in the order found (``select``'s topic numbers
    index it); ``head``: how many payload bytes ``select`` is shown. Use as a context
    manager (the file is closed on exit)."""

    def __init__(self, path: str | Path, wanted: Container[str], head: int = 12) -> None:
        self.path = Path(path)
        self.topics: list[str] = []
        self.finished = False  # the footer is read and every count agrees with the statistics
        self._wanted = wanted
        self._head = head
        self._file = open(self.path, "rb")  # noqa: SIM115 (closed by close or on exit)
        self._buf = b""  # the bytes read and not yet taken, from ``_pos`` on
        self._pos = 0
        self._magic = False
        self._channels: dict[int, str] = {}
        self._number: dict[int, int] = {}  # channel -> its topic's index in ``topics``
        self._counts: Counter[int] = Counter()  # messages found, by channel
        self._chunk: bytes | None = None  # the last chunk record, its indexes still coming
        self._chunk_at = 0  # where it starts
        self._counted = False  # the statistics are read, and agree
        self._indexes: list[tuple[int, bytes, int]] = []  # its (channel, record, where)

    def __enter__(self) -> LogFollower:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._file.close()

    def is_at(self, path: Path) -> bool:
        """Whether the file followed is still the one at ``path`` (not replaced)."""
        try:
            there = os.stat(path)
        except OSError:
            return False
        here = os.fstat(self._file.fileno())
        return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)

    def read(self, select: Select) -> list[LogMessage]:
        """The messages ``select`` chooses of each chunk completed since the last call, in
        file order. NotIndexed where the file is not what the writer writes."""
        self._file.seek(self._pos + len(self._buf))
        buf = self._buf + self._file.read()
        out: list[LogMessage] = []
        p = 0
        if not self._magic:
            if len(buf) < len(MCAP0_MAGIC):
                return out
            if buf[: len(MCAP0_MAGIC)] != MCAP0_MAGIC:
                raise NotIndexed(f"{self.path}: not an MCAP file")
            self._magic, p = True, len(MCAP0_MAGIC)
        while not self.finished and p + 9 <= len(buf):
            opcode, length = RECORD_HEAD.unpack_from(buf, p)
            if length > RECORD_LIMIT:
                raise NotIndexed(f"{self.path}: a record of {length} bytes at byte {self._pos + p}")
            end = p + 9 + length
            if end > len(buf):
                break  # still being written
            if opcode == Opcode.MESSAGE_INDEX:
                if self._chunk is None:
                    raise NotIndexed(f"{self.path}: a message index with no chunk before it")
                cid = index_channel(buf, p)
                if cid in self._number or cid not in self._channels:  # wanted, or may be
                    self._indexes.append((cid, buf[p:end], self._pos + p))
            else:
                out += self._chunk_done(select)
                self._take(opcode, buf, p, end)
            p = end
        self._pos += p
        self._buf = buf[p:]
        return out

    def _take(self, opcode: int, buf: bytes, p: int, end: int) -> None:
        """A record other than a message index."""
        if opcode == Opcode.CHUNK:
            self._chunk, self._chunk_at = buf[p:end], self._pos + p
        elif opcode == Opcode.CHANNEL:
            channel = parse_record(Channel.read, buf, p + 9, end, exact=False)
            if channel is None:
                raise NotIndexed(f"{self.path}: a channel record that does not parse")
            self._channel(channel.id, channel.topic)
        elif opcode == Opcode.STATISTICS:
            statistics = parse_record(Statistics.read, buf, p + 9, end, exact=False)
            if statistics is None:
                raise NotIndexed(f"{self.path}: a statistics record that does not parse")
            counts = {c: statistics.channel_message_counts.get(c, 0) for c in self._number}
            if counts != {c: self._counts[c] for c in self._number}:
                raise NotIndexed(
                    f"{self.path}: the message indexes do not hold every message the "
                    "statistics count"
                )
            self._counted = True
        elif opcode == Opcode.FOOTER:
            if not self._counted:
                raise NotIndexed(f"{self.path}: a footer without statistics before it")
            self.finished = True
        elif opcode != Opcode.DATA_END and opcode not in _SKIPPED:
            raise NotIndexed(f"{self.path}: a record of opcode {opcode:#04x} outside a chunk")

    def _channel(self, cid: int, topic: str) -> None:
        if self._channels.setdefault(cid, topic) != topic:
            raise NotIndexed(f"{self.path}: channel {cid} is two topics")
        if topic in self._wanted and cid not in self._number:
            if topic not in self.topics:
                self.topics.append(topic)
            self._number[cid] = self.topics.index(topic)

    def _chunk_done(self, select: Select) -> list[LogMessage]:
        """The messages ``select`` chooses of the chunk whose indexes are complete."""
        record, indexes = self._chunk, self._indexes
        self._chunk, self._indexes = None, []
        if record is None:
            return []
        where = f"{self.path}: the chunk at byte {self._chunk_at}"
        try:
            data = chunk_data(record, 9, len(record))
        except DAMAGED as exc:
            raise NotIndexed(f"{where} does not decompress ({exc})") from exc
        if data is None:
            raise NotIndexed(f"{where} does not parse")
        if any(cid not in self._channels for cid, _, _ in indexes):  # its channel records
            records, rest = chunk_records(data)
            if rest is not None:
                raise NotIndexed(f"{where}: its records do not parse")
            for r in records:
                if r[0] == CHANNEL:
                    self._channel(r[1], r[2])
            if any(cid not in self._channels for cid, _, _ in indexes):
                raise NotIndexed(f"{where}: a message index of a channel it does not have")
        wanted = []
        for cid, record, at in indexes:
            if cid in self._number:
                entries = index_entries(record, 0, len(record), cid, f"{self.path}: byte {at}")
                self._counts[cid] += len(entries) // 2
                wanted.append((cid, entries))
        offset, number, time, size, heads = checked_entries(
            data, wanted, self._number, self._head, where
        )
        chosen = np.flatnonzero(select(number, heads, size))
        topics = self.topics
        return [
            LogMessage(topics[n], t, payload(data, o, z))
            for n, t, o, z in zip(
                number[chosen].tolist(),
                time[chosen].tolist(),
                offset[chosen].tolist(),
                size[chosen].tolist(),
                strict=True,
            )
        ]
