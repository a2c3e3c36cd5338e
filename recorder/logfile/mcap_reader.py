"""A lean MCAP reader for run logs: what ``mcap.stream_reader.StreamReader`` reads, faster.

``StreamReader`` (the reference) reads a file field by field through
``mcap.data_stream`` (two small reads and a ``struct.unpack`` a field, a record object
a message): 4 to 5 microseconds a message, most of reading a log. This reader takes
the file in large pieces and each chunk's records out of its decompressed bytes with
``struct.unpack_from`` (about 5 times the reference's rate: benchmarks/bench_log_read.py),
and gives only what ``recorder.logfile.log.LogReader`` uses, as tuples:

    (CHANNEL, channel_id, topic)
    (MESSAGE, channel_id, log_time, data)
    (METADATA, name, metadata)

It gives them in the reference's order and at the same moments (a chunk's records
once the whole chunk is read and parsed), the other records (header, schemas,
indexes, summary, statistics, attachments) passed over. The reference's defaults are
kept: no CRC is checked (``validate_crcs=False``); records beyond a bound are refused (below).

On a bad or cut file it behaves as the reference, to the exception: the magic is
checked by the reference's ``read_magic``, chunks are decompressed by the same calls
(a bad frame raises what it raises there), and at the first record the fast path
cannot vouch for (cut by the end of the file, fields that disagree with the record's
length, text that is not UTF-8) the reference takes over: ``breakup_chunk`` for a
chunk's records, ``StreamReader`` from that record on for the file's, which give what
they give and raise what they raise. ``reference_records`` is the slow obvious twin,
the reference's records mapped to the same tuples; the tests compare the two.

Bounds (both readers, so that a crafted file costs what its bytes are): a record may be
at most RECORD_LIMIT bytes long and a chunk may decompress to at most RECORD_LIMIT bytes
(the recorder's chunks are about 1 MiB); beyond that ``TooLarge`` (an McapError) is
raised before anything is allocated, whatever the chunk's record or its zstd frame
claims. A run of zero bytes (opcode 0, length 0: records of nothing, 9 bytes each) is
passed over at once, as the reference would pass over each of them.
"""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Callable, Iterator
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, RecordLengthLimitExceeded, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader, read_magic
from mcap.writer import MCAP0_MAGIC
from zstandard import ZstdError

try:  # optional in the mcap package too: a chunk of a missing codec is refused as it refuses it
    import zstandard
except ImportError:  # pragma: no cover (a dependency of mcap here)
    zstandard = None
try:
    import lz4.frame as lz4
except ImportError:  # pragma: no cover
    lz4 = None

CHANNEL = int(Opcode.CHANNEL)
MESSAGE = int(Opcode.MESSAGE)
METADATA = int(Opcode.METADATA)
_CHUNK = int(Opcode.CHUNK)
_MESSAGE_INDEX = int(Opcode.MESSAGE_INDEX)
_FOOTER = int(Opcode.FOOTER)

Record = tuple  # one of the three shapes of the module docstring

# what reading a cut or damaged file raises, here and in StreamReader: a short or bad
# record, a chunk that does not decompress, a length beyond what an index holds
DAMAGED = (McapError, EOFError, ValueError, OSError, struct.error, OverflowError, ZstdError)
RECORD_LIMIT = 64 * 2**20  # bytes: a record's length, and a chunk's decompressed size
FIRST_PIECE = 64 * 1024  # enough for the header and the run metadata (LogReader.config)
PIECE = 4 * 1024 * 1024
MAX_READ = 64 * 1024 * 1024  # one read's most, so a huge length of a cut file allocates no more

RECORD_HEAD = struct.Struct("<BQ")  # every record: opcode, record length
_HEAD_AND_MESSAGE = struct.Struct("<BQH4xQ")  # and a message's channel, (sequence), log time
_MESSAGE = struct.Struct("<H4xQ")
MESSAGE_FIXED = 2 + 4 + 8 + 8  # a message record's fields before its payload
MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # a message index: opcode, length, channel, array bytes
_CHUNK_FIXED = struct.Struct("<QQQII")  # start, end, uncompressed size and CRC, name length
_U64 = struct.Struct("<Q")
_INDEX_FIXED = struct.Struct("<HI")  # a message index's channel and array byte length

# the top-level records parsed by the reference's own read() (rare: a few per file)
_READERS: dict[int, Callable[[ReadDataStream], McapRecord]] = {
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.DATA_END: DataEnd.read,
    Opcode.FOOTER: Footer.read,
    Opcode.HEADER: Header.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
}


def _as_record(record: McapRecord) -> Record | None:
    """The tuple of a reference record, None for a record LogReader does not use."""
    if isinstance(record, Message):
        return (MESSAGE, record.channel_id, record.log_time, record.data)
    if isinstance(record, Channel):
        return (CHANNEL, record.id, record.topic)
    if isinstance(record, Metadata):
        return (METADATA, record.name, record.metadata)
    return None


def _from_reference(records: Iterator[McapRecord]) -> Iterator[Record]:
    for record in records:
        out = _as_record(record)
        if out is not None:
            yield out


class TooLarge(McapError):
    """A chunk that would decompress to more than RECORD_LIMIT bytes."""


def decompressed(compression: str, data: bytes, uncompressed_size: int) -> bytes:
    """A chunk's records, decompressed as the reference does (``get_chunk_data_stream``),
    but TooLarge, before any allocation, for more than RECORD_LIMIT bytes: the zstd
    frame's content size where it gives one, else the chunk's ``uncompressed_size``
    (which the reference then allocates)."""
    if compression == "zstd":
        if zstandard is None:
            raise UnsupportedCompressionError("zstandard")
        try:
            claimed = zstandard.frame_content_size(data)  # -1: the frame does not say
        except ZstdError:  # no frame: decompress raises its own error, allocating nothing
            return zstandard.decompress(data, uncompressed_size)
        size = uncompressed_size if claimed < 0 else claimed
        if size > RECORD_LIMIT:
            raise TooLarge(
                f"a chunk that decompresses to {size} bytes, more than {RECORD_LIMIT} "
                "(no chunk of a run log is so large)"
            )
        return zstandard.decompress(data, uncompressed_size)
    if compression == "lz4":
        if lz4 is None:
            raise UnsupportedCompressionError("lz4")
        return lz4.decompress(data)
    return data  # "" (and, as in the reference, any other name): the records as they are


def _reference_chunk(chunk: Chunk) -> list[McapRecord]:
    """The reference's records of a chunk, decompressed within the bounds."""
    return _breakup(decompressed(chunk.compression, chunk.data, chunk.uncompressed_size))


_ZERO_RECORD = bytes(9)


def _breakup(data: bytes) -> list[McapRecord]:
    """The records of decompressed chunk ``data`` as the reference's ``breakup_chunk``
    reads them (its loop, its record classes), runs of zero records passed over at once."""
    stream = ReadDataStream(io.BytesIO(data))
    records: list[McapRecord] = []
    while stream.count < len(data):
        p = stream.count
        if data[p : p + 9] == _ZERO_RECORD:
            stream.read(_past_zeros(data, p) - p)
            continue
        opcode = stream.read1()
        length = stream.read8()
        if opcode == Opcode.CHANNEL:
            records.append(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            records.append(Message.read(stream, length))
        elif opcode == Opcode.SCHEMA:
            records.append(Schema.read(stream))
        else:
            stream.read(length)
    return records


def reference_stream(stream: IO[bytes], skip_magic: bool = False) -> Iterator[McapRecord]:
    """``StreamReader``'s records, with the bounds of the module docstring (its own
    ``record_size_limit``; its chunks taken whole and broken up by ``_reference_chunk``)."""
    reader = StreamReader(
        stream, skip_magic=skip_magic, emit_chunks=True, record_size_limit=RECORD_LIMIT
    )
    for record in reader.records:
        if isinstance(record, Chunk):
            yield from _reference_chunk(record)
        else:
            yield record


def reference_records(stream: IO[bytes]) -> Iterator[Record]:
    """The records of ``read_records``, read by ``StreamReader`` (the reference)."""
    return _from_reference(reference_stream(stream))


class _Overrun(Exception):
    """A field read past the bytes a record was given."""


class _View:
    """A stream over ``buf[start:end]`` that refuses (``_Overrun``) a read past ``end``,
    where the reference, reading the file on, would read what follows."""

    __slots__ = ("_buf", "_pos", "_end")

    def __init__(self, buf: bytes, start: int, end: int) -> None:
        self._buf, self._pos, self._end = buf, start, end

    def read(self, n: int) -> bytes:
        start = self._pos
        if n < 0 or start + n > self._end:
            raise _Overrun
        self._pos = start + n
        return self._buf[start : start + n]


def parse_record(
    read: Callable[[ReadDataStream], McapRecord], buf: bytes, start: int, end: int, exact: bool
) -> McapRecord | None:
    """The record whose fields are ``buf[start:end]``, read by the reference's ``read``;
    None where the reference would read it otherwise: its fields run past ``end`` (or,
    ``exact``, stop short of it: inside a chunk the reference does not skip the rest),
    or a field does not parse."""
    stream = ReadDataStream(_View(buf, start, end))
    try:
        record = read(stream)
    except (_Overrun, ValueError, struct.error, McapError):
        return None
    if exact and stream.count != end - start:
        return None
    return record


class _Rest:
    """The bytes still in hand, then the rest of the stream: where the reference takes over."""

    def __init__(self, head: bytes, stream: IO[bytes]) -> None:
        self._head = io.BytesIO(head)
        self._stream = stream

    def read(self, n: int = -1) -> bytes:
        data = self._head.read(n)
        if n < 0:
            return data + self._stream.read()
        if len(data) < n:
            data += self._stream.read(n - len(data))
        return data


def _by_reference(head: bytes, stream: IO[bytes]) -> Iterator[Record]:
    """The records from here on as the reference reads them (it raises where it raises).
    ``skip_magic`` only skips the opening magic: the one after the footer is still read."""
    return _from_reference(reference_stream(_Rest(head, stream), skip_magic=True))


class _Pieces:
    """The file in large pieces: ``buf`` holds the unread bytes from where it was cut."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.stream = stream
        self.buf = b""
        self.eof = False

    def hold(self, pos: int, end: int) -> int:
        """Make ``buf`` hold the file's bytes from ``pos`` to ``end`` (fewer at its end);
        returns where ``pos`` is in the new ``buf``."""
        if end <= len(self.buf) or self.eof:
            return pos
        parts = [self.buf[pos:]]
        have, want = len(self.buf) - pos, end - pos
        piece = FIRST_PIECE if not self.buf else PIECE
        while have < want:
            data = self.stream.read(min(max(want - have, piece), MAX_READ))
            if not data:
                self.eof = True
                break
            parts.append(data)
            have += len(data)
        self.buf = b"".join(parts)
        return 0


def read_records(stream: IO[bytes]) -> Iterator[Record]:
    """The channels, messages and metadata of an MCAP stream, in file order, as the
    reference gives them (module docstring); raises where and what the reference raises."""
    pieces = _Pieces(stream)
    pos = pieces.hold(0, len(MCAP0_MAGIC))
    buf = pieces.buf
    if buf[pos : pos + 8] != MCAP0_MAGIC:
        read_magic(ReadDataStream(io.BytesIO(buf[pos : pos + 8])))  # raises as the reference
    pos += 8
    while True:
        if pos + 9 > len(buf):
            pos = pieces.hold(pos, pos + 9)
            buf = pieces.buf
            if pos + 9 > len(buf):
                yield from _by_reference(buf[pos:], stream)
                return
        opcode, length = RECORD_HEAD.unpack_from(buf, pos)
        if opcode == 0 and length == 0:  # zeros: passed over at once (module docstring)
            pos = _past_zeros(buf, pos)
            continue
        if length > RECORD_LIMIT:
            raise RecordLengthLimitExceeded(opcode, length, RECORD_LIMIT)  # as the reference
        end = pos + 9 + length
        if end > len(buf):
            pos = pieces.hold(pos, end)
            buf = pieces.buf
            end = pos + 9 + length
        if end > len(buf):
            yield from _by_reference(buf[pos:], stream)
            return
        start = pos + 9
        if opcode == _CHUNK:
            data = chunk_data(buf, start, end)
            if data is None:
                yield from _by_reference(buf[pos:], stream)
                return
            records, rest = chunk_records(data)
            if rest is not None:  # the reference from there on (raising: none of the chunk's)
                records += _from_reference(_breakup(data[rest:]))
            yield from records
        elif opcode == _MESSAGE_INDEX:
            if not _index_fits(buf, start, end):
                yield from _by_reference(buf[pos:], stream)
                return
        elif opcode == MESSAGE:
            if length < MESSAGE_FIXED:
                yield from _by_reference(buf[pos:], stream)
                return
            channel_id, log_time = _MESSAGE.unpack_from(buf, start)
            yield (MESSAGE, channel_id, log_time, buf[start + MESSAGE_FIXED : end])
        elif opcode in _READERS:
            record = parse_record(_READERS[opcode], buf, start, end, exact=False)
            if record is None:
                yield from _by_reference(buf[pos:], stream)
                return
            out = _as_record(record)
            if out is not None:
                yield out
            if opcode == _FOOTER:
                pos = pieces.hold(end, end + 8)
                buf = pieces.buf
                if buf[pos : pos + 8] != MCAP0_MAGIC:
                    read_magic(ReadDataStream(io.BytesIO(buf[pos : pos + 8])))
                return
        # any other opcode: a record of a later MCAP version, passed over as the reference does
        pos = end


def chunk_at(stream: IO[bytes], offset: int) -> list[Record]:
    """The records of the chunk record at byte ``offset`` of a seekable stream (a chunk
    index's ``chunk_start_offset``), read within the bounds; McapError if none is there."""
    stream.seek(offset)
    head = stream.read(9)
    if len(head) < 9:
        raise McapError(f"no chunk at byte {offset}: the file ends there")
    opcode, length = RECORD_HEAD.unpack(head)
    if opcode != _CHUNK:
        raise McapError(f"no chunk at byte {offset} (opcode {opcode:#04x})")
    if length > RECORD_LIMIT:
        raise RecordLengthLimitExceeded(opcode, length, RECORD_LIMIT)
    body = stream.read(length)
    data = chunk_data(body, 0, len(body)) if len(body) == length else None
    if data is None:
        raise McapError(f"the chunk at byte {offset} is cut or does not parse")
    records, rest = chunk_records(data)
    if rest is not None:
        records += _from_reference(_breakup(data[rest:]))
    return records


def _index_fits(buf: bytes, start: int, end: int) -> bool:
    """A message index the reference reads within its record (16-byte entries while
    the array's byte length is not reached)."""
    if start + _INDEX_FIXED.size > end:
        return False
    _channel, array_length = _INDEX_FIXED.unpack_from(buf, start)
    return _INDEX_FIXED.size + -(-array_length // 16) * 16 <= end - start


def chunk_data(buf: bytes, start: int, end: int) -> bytes | None:
    """A chunk record's records, decompressed as the reference does (its errors raised);
    None if its fields do not fit its record or its compression name is not UTF-8."""
    fixed_end = start + _CHUNK_FIXED.size
    if fixed_end > end:
        return None
    _start, _end, uncompressed_size, _crc, name_length = _CHUNK_FIXED.unpack_from(buf, start)
    data_start = fixed_end + name_length + 8
    if data_start > end:
        return None
    try:
        compression = str(buf[fixed_end : data_start - 8], "utf-8")
    except UnicodeDecodeError:
        return None
    (data_length,) = _U64.unpack_from(buf, data_start - 8)
    if data_start + data_length > end:
        return None
    return decompressed(compression, buf[data_start : data_start + data_length], uncompressed_size)


_NONZERO = re.compile(rb"[^\x00]")
_ZEROS = bytes(1 << 16)


def _past_zeros(data: bytes, p: int) -> int:
    """Past the whole 9-byte records of zeros from ``p`` (where one starts). The zeros are
    passed 64 KiB at a time by a comparison (a memcmp: 2 ms for 18 MiB, where the search
    alone took 100 ms), the search looks at the last block only (test_mcap_reader.py:
    the reference's offsets)."""
    q = p
    while data.startswith(_ZEROS, q):
        q += len(_ZEROS)
    found = _NONZERO.search(data, q, q + len(_ZEROS))
    q = len(data) if found is None else found.start()
    return p + (q - p) // 9 * 9


def chunk_records(data: bytes) -> tuple[list[Record], int | None]:
    """A decompressed chunk's channels and messages, and None; or those before the first
    record the reference would read otherwise (cut by the chunk's end, fields that do not
    fill it), and where that record starts."""
    out: list[Record] = []
    append = out.append
    unpack = _HEAD_AND_MESSAGE.unpack_from
    n = len(data)
    p = 0
    while p < n:
        if p + _HEAD_AND_MESSAGE.size <= n:
            opcode, length, channel_id, log_time = unpack(data, p)
        elif p + 9 <= n:
            opcode, length = RECORD_HEAD.unpack_from(data, p)
        else:
            return out, p
        if opcode == 0 and length == 0:
            p = _past_zeros(data, p)
            continue
        end = p + 9 + length
        if end > n:
            return out, p
        if opcode == MESSAGE:  # (a whole message of 22 bytes or more took the first unpack)
            if length < MESSAGE_FIXED:
                return out, p
            append((MESSAGE, channel_id, log_time, data[p + 9 + MESSAGE_FIXED : end]))
        elif opcode == CHANNEL:
            channel = parse_record(Channel.read, data, p + 9, end, exact=True)
            if channel is None:
                return out, p
            append((CHANNEL, channel.id, channel.topic))
        elif opcode == Opcode.SCHEMA:
            if parse_record(Schema.read, data, p + 9, end, exact=True) is None:
                return out, p
        p = end
    return out, None
