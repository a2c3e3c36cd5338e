"""Some messages of a finished log, found through its indexes instead of read in turn.

``read_log`` reads every record of a log: about 0.5 s for the 26 MB log of a 3000-step
swarm of 30 rovers, most of it walking the 280,000 records in Python. A finished log
(docs/log.md) ends with a summary: its channels, its statistics (each channel's message
count) and an index of each chunk; each chunk is followed by message indexes (for each
channel in it, each message's log time and offset in the decompressed chunk).

``IndexedLog`` reads the summary and, for the channels of the topics asked for, the
message indexes; it decompresses each chunk once, checks each indexed record (a
message of that channel and log time, inside the chunk) and keeps the first bytes of
each payload (``heads``), with no Python loop over the messages. ``messages(mask)`` then
decompresses again only the chunks that hold the messages asked for. They are the
messages ``read_log(path, topics)`` gives of those channels, in the same order
(``tests/recorder/logfile/test_indexed.py`` compares the two). Where the file does not
let it vouch for that, it raises ``NotIndexed`` naming why, and the caller reads the
log in turn: no summary (a log cut short, whose writer was killed), a record that is
not where its index says, a count that differs from the statistics, a chunk that does
not decompress, a channel the summary does not name.
"""

from __future__ import annotations

from collections.abc import Callable, Container
from pathlib import Path
from typing import IO

import numpy as np
from mcap.opcode import Opcode
from mcap.reader import make_reader

from agents.runconfig import RunConfig
from recorder.errors import LogError
from recorder.logfile.log import LogMessage, LogReader
from recorder.logfile.mcap_reader import (
    DAMAGED,
    MESSAGE,
    MESSAGE_FIXED,
    MESSAGE_INDEX_HEAD,
    RECORD_HEAD,
    RECORD_LIMIT,
    chunk_data,
)

_FIXED = RECORD_HEAD.size + MESSAGE_FIXED  # a message record's bytes before its payload
_LOG_TIME = RECORD_HEAD.size + 2 + 4  # where its log time is (after channel and sequence)


class NotIndexed(LogError):
    """The log cannot be read through its indexes (the message says why): read it in turn."""


class IndexedLog:
    """The messages of ``topics(config)`` in a finished log, in file order: for each, its
    topic (``topic``: an index into ``topics``), its log time, its payload's size and its
    payload's first ``head`` bytes (``heads``, zeros past its end). NotIndexed (module
    docstring) where the indexes cannot vouch for them; LogError if it is not a run log."""

    def __init__(
        self, path: str | Path, topics: Callable[[RunConfig], Container[str]], head: int = 16
    ) -> None:
        self.path = Path(path)
        self.config = LogReader(self.path).config
        wanted = topics(self.config)
        with open(self.path, "rb") as f:
            try:
                summary = make_reader(f).get_summary()
            except DAMAGED as exc:
                why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                raise NotIndexed(f"{self.path}: no summary that reads ({why})") from exc
            if summary is None or summary.statistics is None:
                raise NotIndexed(f"{self.path}: no summary with statistics (a cut log?)")
            ids = {cid: channel.topic for cid, channel in summary.channels.items()}
            self.topics = sorted({topic for topic in ids.values() if topic in wanted})
            number = {cid: self.topics.index(t) for cid, t in ids.items() if t in wanted}
            chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            if len(chunks) != summary.statistics.chunk_count:
                raise NotIndexed(
                    f"{self.path}: {len(chunks)} chunk indexes for "
                    f"{summary.statistics.chunk_count} chunks"
                )
            parts = [_indexed(f, self.path, chunk, ids, number, head) for chunk in chunks]
        _check_counts(self.path, parts, number, len(self.topics), summary.statistics)
        self._chunks = chunks
        self.chunk = np.repeat(np.arange(len(parts)), [len(p[0]) for p in parts])
        self.offset, self.topic, self.log_time, self.size, self.heads = (
            np.concatenate([p[c] for p in parts or [_empty(head)]]) for c in range(5)
        )

    def __len__(self) -> int:
        return len(self.offset)

    def messages(self, mask: np.ndarray) -> list[LogMessage]:
        """The messages where ``mask`` (one flag a message) is true, in file order."""
        chosen = np.flatnonzero(mask)
        out: list[LogMessage] = []
        with open(self.path, "rb") as f:
            for j in np.unique(self.chunk[chosen]):
                data, _ = _chunk_bytes(f, self.path, self._chunks[j])
                for m in chosen[self.chunk[chosen] == j]:
                    found = payload(data, int(self.offset[m]), int(self.size[m]))
                    out.append(LogMessage(self.topics[self.topic[m]], int(self.log_time[m]), found))
        return out


def _chunk_bytes(f: IO[bytes], path: Path, chunk) -> tuple[bytes, bytes]:
    """(the chunk's decompressed records, the bytes of its message indexes)."""
    where = chunk.chunk_start_offset
    if chunk.chunk_length > RECORD_LIMIT or chunk.message_index_length > RECORD_LIMIT:
        raise NotIndexed(f"{path}: the chunk at byte {where} is larger than a chunk can be")
    f.seek(where)
    buf = f.read(chunk.chunk_length + chunk.message_index_length)
    if len(buf) != chunk.chunk_length + chunk.message_index_length:
        raise NotIndexed(f"{path}: the chunk at byte {where} runs past the end of the file")
    opcode, length = RECORD_HEAD.unpack_from(buf)
    if opcode != Opcode.CHUNK or 9 + length != chunk.chunk_length:
        raise NotIndexed(f"{path}: no chunk of {chunk.chunk_length} bytes at byte {where}")
    try:
        data = chunk_data(buf, 9, chunk.chunk_length)
    except DAMAGED as exc:
        raise NotIndexed(f"{path}: the chunk at byte {where} does not decompress ({exc})") from exc
    if data is None:
        raise NotIndexed(f"{path}: the chunk at byte {where} does not parse")
    return data, buf


def _indexed(
    f: IO[bytes], path: Path, chunk, ids: dict[int, str], number: dict[int, int], head: int
) -> tuple[np.ndarray, ...]:
    """``checked_entries`` of the chunk that ``chunk`` (a chunk index) indexes."""
    data, buf = _chunk_bytes(f, path, chunk)
    where = chunk.chunk_start_offset
    indexes = []
    for cid, at in chunk.message_index_offsets.items():
        if cid not in ids:
            raise NotIndexed(
                f"{path}: the chunk at byte {where} has channel {cid}, not in the summary"
            )
        p = at - where
        if cid in number:
            if not chunk.chunk_length <= p <= len(buf) - MESSAGE_INDEX_HEAD.size:
                raise NotIndexed(f"{path}: channel {cid}'s message index is outside its chunk's")
            indexes.append((cid, index_entries(buf, p, len(buf), cid, f"{path}: byte {at}")))
    return checked_entries(data, indexes, number, head, f"{path}: the chunk at byte {where}")


def index_entries(buf: bytes, p: int, end: int, cid: int, where: str) -> np.ndarray:
    """The (log time, offset) pairs, flat, of channel ``cid``'s message index record at
    ``buf[p:]`` (it must end by ``end``); NotIndexed naming ``where`` if it is not one."""
    opcode, length, channel, size = MESSAGE_INDEX_HEAD.unpack_from(buf, p)
    if opcode != Opcode.MESSAGE_INDEX or channel != cid or size % 16 or length != 6 + size:
        raise NotIndexed(f"{where}: not a message index of channel {cid}")
    if p + 9 + length > end:
        raise NotIndexed(f"{where}: a message index that runs past its place")
    return np.frombuffer(buf, "<u8", size // 8, p + MESSAGE_INDEX_HEAD.size)


def index_channel(buf: bytes, p: int) -> int:
    """The channel of the message index record at ``buf[p:]``."""
    return MESSAGE_INDEX_HEAD.unpack_from(buf, p)[2]


def checked_entries(
    data: bytes,
    indexes: list[tuple[int, np.ndarray]],
    number: dict[int, int],
    head: int,
    where: str,
) -> tuple[np.ndarray, ...]:
    """(offsets, topic numbers, log times, payload sizes, heads) of the messages that
    ``indexes`` (channel, ``index_entries``) give in decompressed chunk ``data``, ordered
    by offset, each checked against its record there (a message of that channel and log
    time, inside the chunk); NotIndexed naming ``where`` if one is not."""
    if not indexes:
        return _empty(head)
    cids = [cid for cid, _ in indexes]
    counts = [len(e) // 2 for _, e in indexes]
    pairs = np.concatenate([e for _, e in indexes]).reshape(-1, 2)  # (log time, offset) each
    time, offset = pairs[:, 0], pairs[:, 1]
    channel = np.repeat(cids, counts)
    d = np.frombuffer(data, np.uint8)
    if len(offset) and offset.max() > len(d) - _FIXED:
        raise NotIndexed(f"{where}: a message index points past the chunk")
    offset = offset.astype(np.int64)
    length = np.minimum(_u64(d, offset + 1), len(d)).astype(np.int64)  # no overflow below
    fits = (d[offset] == MESSAGE) & (length >= _FIXED - 9) & (length <= len(d) - 9 - offset)
    fits &= _gather(d, offset + 9, 2).view("<u2")[:, 0] == channel
    fits &= _u64(d, offset + _LOG_TIME) == time
    if not fits.all() or len(np.unique(offset)) != len(offset):
        raise NotIndexed(f"{where}: a message is not where its index says")
    order = np.argsort(offset, kind="stable")
    offset, size = offset[order], (length[order] - (_FIXED - 9)).astype(np.int64)
    heads = _gather(d, offset + _FIXED, head)
    heads[np.arange(head)[None, :] >= size[:, None]] = 0  # past the payload's end
    numbers = np.repeat([number[cid] for cid in cids], counts)[order]
    return offset, numbers, time[order].astype(np.int64), size, heads


def payload(data: bytes, offset: int, size: int) -> bytes:
    """The payload of the message record at ``offset`` of decompressed chunk ``data``."""
    return data[offset + _FIXED : offset + _FIXED + size]


def _gather(d: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """(len(starts), width) bytes of ``d`` from each start (the last byte where it ends)."""
    index = starts[:, None] + np.arange(width)
    return d[np.minimum(index, len(d) - 1)]


def _u64(d: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return _gather(d, starts, 8).view("<u8")[:, 0]


def _empty(head: int) -> tuple[np.ndarray, ...]:
    nothing = np.zeros(0, np.int64)
    return nothing, nothing, nothing, nothing, np.zeros((0, head), np.uint8)


def _check_counts(path: Path, parts: list, number: dict[int, int], topics: int, statistics) -> None:
    """NotIndexed unless each topic has as many indexed messages as the statistics count
    (a message outside the chunks, or left out of an index, is not missed unseen)."""
    found = np.bincount(
        np.concatenate([p[1] for p in parts] or [[]]).astype(np.int64), minlength=topics
    )
    expected = np.zeros(topics, np.int64)
    for cid, no in number.items():
        expected[no] += statistics.channel_message_counts.get(cid, 0)
    if not np.array_equal(found, expected):
        raise NotIndexed(
            f"{path}: the message indexes do not hold every message the statistics count"
        )
