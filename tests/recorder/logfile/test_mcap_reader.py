"""recorder.logfile.mcap_reader against its reference (mcap's StreamReader): whole files of the
project and of mcap's own Writer, the same files cut at many offsets, bytes flipped,
and crafted bad records; the same records and the same error (type and text) each time."""

import functools
import io
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer
from run_logs import NAMES, write_run_logs

import recorder.logfile.mcap_reader as mcap_reader
from bus import keys
from recorder.errors import LogError
from recorder.logfile.log import LogReader
from recorder.logfile.mcap_reader import CHANNEL, MESSAGE, METADATA, read_records, reference_records

# what LogReader turns into ``truncated`` or "not an MCAP log"
LOG_READER_CATCHES = (McapError, EOFError, ValueError, OSError, struct.error)


def outcome(read, data: bytes):
    """(records given, the type and text of the error that ended the reading, or None)."""
    records = []
    try:
        for record in read(io.BytesIO(data)):
            records.append(record)
    except Exception as exc:  # noqa: BLE001 (compared, whatever it is, with the reference's)
        return records, type(exc), str(exc)
    return records, None, None


def assert_reads_as_reference(data: bytes) -> tuple:
    fast = outcome(read_records, data)
    assert fast == outcome(reference_records, data)
    return fast


MESSAGES = 10


def reference_file(compression: CompressionType, chunked: bool = True, lean: bool = False) -> bytes:
    """A small file of mcap's Writer: several chunks (or none), a schema, channels with
    and without metadata, metadata records, empty and non-ASCII payloads, an attachment;
    ``lean``: a summary of nothing but the footer (no indexes, statistics, repeats)."""
    out = io.BytesIO()
    summary = {}
    if lean:
        summary = dict(
            index_types=IndexType.NONE,
            repeat_channels=False,
            repeat_schemas=False,
            use_statistics=False,
            use_summary_offsets=False,
        )
    writer = Writer(out, chunk_size=120, compression=compression, use_chunking=chunked, **summary)
    writer.start(profile="", library="test")
    writer.add_metadata("run", {"config": "{}"})
    schema = writer.register_schema("s", "jsonschema", b'{"type": "object"}')
    channels = [
        writer.register_channel("a", "msgpack", 0),
        writer.register_channel("b/é", "json", schema, metadata={"k": "v", "é": ""}),
    ]
    for k in range(MESSAGES):
        writer.add_message(channels[k % 2], 10 * k, bytes(range(k % 4)) * (k % 3), 10 * k + 1, k)
        if k == 4:
            writer.add_metadata("other", {"x": "1"})
            channels.append(writer.register_channel("c", "msgpack", 0))
    writer.add_attachment(5, 6, "note.txt", "text/plain", b"attached")
    writer.finish()
    return out.getvalue()


@functools.cache
def reference_files() -> dict[str, bytes]:
    return {
        "zstd": reference_file(CompressionType.ZSTD),
        "lz4": reference_file(CompressionType.LZ4),
        "none": reference_file(CompressionType.NONE),
        "lean": reference_file(CompressionType.NONE, lean=True),
        "unchunked": reference_file(CompressionType.NONE, chunked=False),
    }


def chunks(data: bytes) -> list[Chunk]:
    records = StreamReader(io.BytesIO(data), emit_chunks=True).records
    return [r for r in records if isinstance(r, Chunk)]


def boundaries(data: bytes) -> list[int]:
    """The offsets where the file's top-level records start, and its end."""
    offsets, pos = [], 8
    while pos < len(data) - 8:
        offsets.append(pos)
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    return [*offsets, pos, len(data)]


def chunk_starts(data: bytes) -> list[int]:
    return [b for b in boundaries(data)[:-1] if data[b] == Opcode.CHUNK]


@pytest.fixture(scope="module")
def run_logs(tmp_path_factory):
    """A run log of the project, and its messages again in a log flushed into many chunks."""
    folder = write_run_logs(tmp_path_factory.mktemp("logs"), "mr")
    return {name: (folder / f"{name}.mcap").read_bytes() for name in NAMES}


def test_a_run_log_reads_as_the_reference_reads_it(run_logs):
    for data in run_logs.values():
        records, error, _ = assert_reads_as_reference(data)
        assert error is None
        topics = {r[2] for r in records if r[0] == CHANNEL}
        assert {keys.world_state("mr"), keys.telemetry("mr", 2), "/scene"} <= topics
        assert sum(r[0] == MESSAGE for r in records) > 1000
        assert [r[1] for r in records if r[0] == METADATA] == ["run"]
    assert len(chunks(run_logs["chunked"])) > 5


@pytest.mark.parametrize("name", ["zstd", "lz4", "none", "lean", "unchunked"])
def test_files_of_the_reference_writer_read_as_the_reference_reads_them(name):
    data = reference_files()[name]
    records, error, _ = assert_reads_as_reference(data)
    assert error is None
    if name == "unchunked":
        assert not chunks(data)
    else:
        assert len(chunks(data)) >= 4
    assert sum(r[0] == MESSAGE for r in records) == MESSAGES
    assert [r[1] for r in records if r[0] == METADATA] == ["run", "other"]
    assert {r[2] for r in records if r[0] == CHANNEL} == {"a", "b/é", "c"}


def test_every_cut_of_a_small_file_ends_as_the_reference_ends():
    data = reference_files()["lean"]
    assert len(chunks(data)) >= 4
    kinds = set()
    for cut in range(len(data)):
        records, error, _ = assert_reads_as_reference(data[:cut])
        assert error is not None and issubclass(error, LOG_READER_CATCHES), cut
        kinds.add(error)
    assert len(kinds) >= 2  # the end of a field and the end of a record (EndOfFile, struct.error)


@pytest.mark.parametrize("name", ["zstd", "lz4", "none", "unchunked"])
def test_cuts_at_the_record_edges_end_as_the_reference_ends(name):
    data = reference_files()[name]
    for edge in boundaries(data):
        for cut in range(max(edge - 2, 0), min(edge + 3, len(data))):
            _records, error, _ = assert_reads_as_reference(data[:cut])
            assert error is not None and issubclass(error, LOG_READER_CATCHES), cut


def test_cuts_of_run_logs_at_their_record_edges(run_logs):
    data = run_logs["chunked"]
    given_before = 0
    for edge in chunk_starts(data):
        for cut in (edge - 1, edge, edge + 5):
            records, error, _ = assert_reads_as_reference(data[:cut])
            assert error is not None
            assert len(records) >= given_before  # more of the file, never fewer records
            given_before = len(records)
    assert given_before > 1000


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_run_logs_cut_anywhere(run_logs, data):
    log = run_logs[data.draw(st.sampled_from(sorted(run_logs)))]
    cut = data.draw(st.integers(0, len(log) - 1))
    _records, error, _ = assert_reads_as_reference(log[:cut])
    assert error is not None and issubclass(error, LOG_READER_CATCHES)


def record_starts(data: bytes) -> list[int]:
    """Where every record starts: the top-level ones, and those inside uncompressed chunks."""
    starts = boundaries(data)[:-2]
    for top in list(starts):
        if data[top] != Opcode.CHUNK:
            continue
        name_length = struct.unpack_from("<I", data, top + 9 + 28)[0]
        if name_length:  # compressed: its inner bytes are the codec's
            continue
        pos = top + 9 + 32 + 8
        end = pos + struct.unpack_from("<Q", data, pos - 8)[0]
        while pos < end:
            starts.append(pos)
            pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    return sorted(starts)


@functools.cache
def structured_files() -> dict[str, tuple[bytes, list[int]]]:
    files = reference_files()
    return {name: (files[name], record_starts(files[name])) for name in ("none", "unchunked")}


@settings(max_examples=30, deadline=None)
@given(st.data())
def test_files_with_bytes_flipped_read_as_the_reference_reads_them(data):
    """Bad bytes anywhere give the reference's records and its error. Uncompressed files
    only: a flipped zstd frame may ask for gigabytes."""
    original, _ = structured_files()[data.draw(st.sampled_from(["none", "unchunked"]))]
    corrupt = bytearray(original)
    for _ in range(data.draw(st.integers(1, 3))):
        corrupt[data.draw(st.integers(0, len(corrupt) - 1))] = data.draw(st.integers(0, 255))
    assert_reads_as_reference(bytes(corrupt))


@settings(max_examples=80, deadline=None)
@given(st.data())
def test_records_with_bad_fields_read_as_the_reference_reads_them(data):
    """A record's opcode, length or leading fields made wrong (in or out of chunks):
    fields that overrun their record, stop short of it, or are not UTF-8."""
    original, starts = structured_files()[data.draw(st.sampled_from(["none", "unchunked"]))]
    corrupt = bytearray(original)
    for _ in range(data.draw(st.integers(1, 2))):
        at = data.draw(st.sampled_from(starts)) + data.draw(st.integers(0, 8) | st.integers(9, 48))
        if at >= len(corrupt):
            continue
        was = corrupt[at]
        corrupt[at] = data.draw(
            st.sampled_from([0, 1, 2, 5, 0x80, 0xFF, (was + 1) % 256, (was - 1) % 256])
            | st.integers(0, 40)
        )
    assert_reads_as_reference(bytes(corrupt))


def text(value: bytes) -> bytes:
    return struct.pack("<I", len(value)) + value


def record(opcode: int, body: bytes, length: int | None = None) -> bytes:
    return struct.pack("<BQ", opcode, len(body) if length is None else length) + body


def channel(channel_id: int, topic: bytes = b"t", length: int | None = None) -> bytes:
    body = struct.pack("<HH", channel_id, 0) + text(topic) + text(b"msgpack") + b"\0" * 4
    return record(Opcode.CHANNEL, body, length)


def schema(name: bytes, length: int | None = None) -> bytes:
    body = struct.pack("<H", 1) + text(name) + text(b"e") + text(b"")
    return record(Opcode.SCHEMA, body, length)


def message(channel_id: int, log_time: int, payload: bytes, length: int | None = None) -> bytes:
    fields = struct.pack("<HIQQ", channel_id, 0, log_time, 0)
    return record(Opcode.MESSAGE, fields + payload, length)


def chunk(records: bytes, name: bytes = b"", data_length: int | None = None) -> bytes:
    size = len(records) if data_length is None else data_length
    body = struct.pack("<QQQI", 0, 0, len(records), 0) + text(name) + struct.pack("<Q", size)
    return record(Opcode.CHUNK, body + records)


def index(array_length: int, entries: int, length: int | None = None) -> bytes:
    body = struct.pack("<HI", 1, array_length) + b"\1" * 16 * entries
    return record(Opcode.MESSAGE_INDEX, body, length)


def crafted(*records: bytes) -> bytes:
    """A file of these records between a header and a footer; messages around them."""
    magic = b"\x89MCAP0\r\n"
    head = record(Opcode.HEADER, text(b"") + text(b"x")) + channel(1) + message(1, 1, b"a")
    tail = message(1, 9, b"z") + record(Opcode.DATA_END, b"\0" * 4)
    footer = record(Opcode.FOOTER, b"\0" * 20)
    return magic + head + b"".join(records) + tail + footer + magic


CRAFTED = {
    "a message shorter than its fixed fields": crafted(message(1, 2, b"", length=10)),
    "a message in a chunk shorter than its fields": crafted(
        chunk(message(1, 2, b"bc", length=12) + message(1, 3, b"d"))
    ),
    "a channel in a chunk longer than its fields": crafted(
        chunk(channel(2, length=24 + 32) + message(2, 2, b"b") + message(1, 3, b"c"))
    ),
    "a schema in a chunk longer than its fields": crafted(
        chunk(schema(b"s", length=16 + 32) + message(1, 2, b"b") + message(1, 3, b"c"))
    ),
    "a schema name in a chunk that is not UTF-8": crafted(chunk(schema(b"\xe2\x82"))),
    "a message in a chunk shorter than its fields, then one": crafted(
        chunk(record(Opcode.MESSAGE, b"\0" * 12) + message(1, 3, b"c"))
    ),
    "a chunk ending in a short message": crafted(chunk(record(Opcode.MESSAGE, b"\1" * 12))),
    "a chunk ending in part of a record header": crafted(chunk(message(1, 2, b"b") + b"\5\1")),
    "a chunk ending in one byte": crafted(chunk(message(1, 2, b"b") + b"\5")),
    "a channel in a chunk shorter than its fields": crafted(chunk(channel(2, length=20))),
    "a topic that is not UTF-8": crafted(channel(2, b"\xff\xfe")),
    "a topic in a chunk that is not UTF-8": crafted(chunk(channel(2, b"\xc3"))),
    "records of an unknown opcode": crafted(record(0x80, b"?"), chunk(record(0x81, b"??"))),
    "a chunk of an unknown compression": crafted(chunk(message(1, 2, b"b"), name=b"xz")),
    "a compression name that is not UTF-8": crafted(chunk(message(1, 2, b"b"), name=b"\xff")),
    "chunk data past its record": crafted(chunk(message(1, 2, b"b"), data_length=60)),
    "chunk data short of its record": crafted(
        chunk(message(1, 2, b"b") + b"\0" * 5, data_length=31)
    ),
    "an index array past its record": crafted(index(20, 1, length=6 + 20)),
    "an index array of a partial entry": crafted(index(20, 2)),
    "a record over 4 GiB": crafted(record(Opcode.ATTACHMENT, b"", length=2**32 + 1)),
    "no magic after the footer": crafted()[:-8] + b"\x89MCAP0\r\x0b",
}


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_bad_records_read_as_the_reference_reads_them(name):
    records, _error, _ = assert_reads_as_reference(CRAFTED[name])
    assert records[:2] == [(CHANNEL, 1, "t"), (MESSAGE, 1, 1, b"a")]


def test_a_missing_codec_is_refused_as_the_reference_refuses_it(monkeypatch):
    monkeypatch.setattr(mcap_reader, "lz4", None)
    records, error, why = outcome(read_records, reference_files()["lz4"])
    assert error is UnsupportedCompressionError and "lz4" in why
    assert [r[1] for r in records] == ["run"]  # what came before the first chunk


def messages_of(path):
    """(topic, log_time, data) of a LogReader pass, and how it ended."""
    reader = LogReader(path)
    try:
        messages = [(m.topic, m.log_time, m.data) for m in reader.messages()]
    except LogError as exc:
        return "LogError", str(exc).split(": ", 1)[1].split(" (")[0]
    return messages, reader.truncated


def expected_of(data: bytes):
    """What LogReader gave when it read with the reference: the records up to the
    reference's error, truncated if a record of the run came before it."""
    records, error, _ = outcome(reference_records, data)
    channels = {r[1]: r[2] for r in records if r[0] == CHANNEL}
    messages = [(channels[r[1]], r[2], r[3]) for r in records if r[0] == MESSAGE]
    run = any(r[0] == METADATA and r[1] == "run" for r in records)
    if error is not None and not run and not messages:
        return "LogError", "not an MCAP log"
    return messages, error is not None


def test_log_reader_on_cut_run_logs(run_logs, tmp_path):
    data = run_logs["chunked"]
    edges = boundaries(data)
    cuts = [0, 5, 8, edges[1] + 3, edges[2], edges[3] + 7, len(data) // 2, len(data) - 3]
    seen = set()
    for cut in cuts:
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])
        got = messages_of(path)
        assert got == expected_of(data[:cut]), cut
        seen.add(got[0] if got[0] == "LogError" else ("truncated", bool(got[0])))
    assert seen == {"LogError", ("truncated", False), ("truncated", True)}
    path = tmp_path / "whole.mcap"
    path.write_bytes(data)
    messages, truncated = messages_of(path)
    assert not truncated and messages == expected_of(data)[0]
    assert sum(isinstance(r, Message) for r in StreamReader(io.BytesIO(data)).records) == len(
        messages
    )


def past_zeros_reference(data, p):
    """The slow, obvious _past_zeros: the first nonzero byte by a search from p."""
    rest = data[p:].lstrip(b"\x00")
    return p + (len(data) - p - len(rest)) // 9 * 9


@pytest.mark.parametrize("size", [0, 9, 100, (1 << 16) - 1, 1 << 16, (1 << 16) + 1, 3 << 16])
def test_zeros_are_passed_over_as_the_reference_passes_over_them(size):
    block = 1 << 16  # the fast one's comparison
    for start in (0, 1, 9, block - 5, block):
        for where in (None, 0, 8, 9, block - start - 1, block - start, block, size - 1):
            data = bytearray(size)
            if where is not None and 0 <= where < size:
                data[where] = 7
            for buf in (data, bytes(data)):
                p = min(start, size)
                assert mcap_reader._past_zeros(buf, p) == past_zeros_reference(buf, p)
