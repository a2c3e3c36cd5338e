"""Crafted hostile run logs (issue 19 item 10), for the tests of the offline tools.

Each is a real in-process run's log, rewritten by the project's writer (``LogWriter``) or
by mcap's own record classes, with one hostile thing in it: a chunk that claims 1 TiB,
a chunk of zeros, an event nested 100,000 deep, a state at step 10^9 of a 10^9-step
run, every rover on one point, two states of one step that disagree, a loop of links.
"""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import Chunk

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event, WorldState
from deploy.inproc import run_inproc
from recorder.logfile.log import LogWriter, read_log
from recorder.logfile.mcap_reader import RECORD_LIMIT

RUN = "hostile"
DEPTH = 100_000
ZEROS = 9 * 2**21  # 18 MiB of zeros: 2^21 empty records (256 MB behaves alike, checked by hand)


def base_log(path: Path) -> Path:
    """A real 300-step run of 3 agents (three periods), without viewing channels, in
    chunks of 500 messages (as a recorder that flushes often writes it)."""
    raw = path.with_name("raw-" + path.name)
    run_inproc(RunConfig(run_id=RUN, n_agents=3, steps=300, seed=1), raw, viewing=False)
    log = read_log(raw)
    with LogWriter(path, log.config) as out:
        for j, m in enumerate(log.messages, 1):
            out.write(m.topic, m.log_time, m.data)
            if j % 500 == 0:
                out.flush()
    return path


def chunk_starts(data: bytes) -> list[int]:
    """Where each top-level chunk record of an MCAP file starts."""
    pos, out = 8, []
    while pos + 9 <= len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == Opcode.CHUNK:
            out.append(pos)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            break
        pos += 9 + length
    return out


def chunk_record(compression: str, data: bytes, uncompressed_size: int) -> bytes:
    """A chunk record as mcap's writer writes it, of ``data`` as given."""
    builder = RecordBuilder()
    Chunk(
        compression=compression,
        data=data,
        message_start_time=0,
        message_end_time=0,
        uncompressed_crc=0,
        uncompressed_size=uncompressed_size,
    ).write(builder)
    return builder.end()


def after_first_chunk(base: bytes, record: bytes) -> bytes:
    """``base`` with ``record`` put after its first chunk (the run record and step 0 before)."""
    start = chunk_starts(base)[0]
    (length,) = struct.unpack_from("<Q", base, start + 1)
    end = start + 9 + length
    return base[:end] + record + base[end:]


def zstd_zeros(size: int) -> bytes:
    """A zstd frame of ``size`` zero bytes that says so in its header, made a MiB at a time."""
    compressor = zstandard.ZstdCompressor().compressobj(size=size)
    parts, left, block = [], size, bytes(2**20)
    while left:
        parts.append(compressor.compress(block[: min(left, len(block))]))
        left -= min(left, len(block))
    parts.append(compressor.flush())
    return b"".join(parts)


def claims_a_tebibyte_in_its_record(base: bytes) -> bytes:
    """The first chunk's record says 1 TiB uncompressed (its zstd frame says the truth)."""
    data = bytearray(base)
    struct.pack_into("<Q", data, chunk_starts(base)[0] + 9 + 16, 2**40)
    return bytes(data)


def claims_a_tebibyte_in_its_frame(base: bytes) -> bytes:
    """A chunk whose zstd frame header says 1 TiB (zstandard would allocate it)."""
    compressor = zstandard.ZstdCompressor().compressobj(size=2**40)
    frame = compressor.compress(bytes(1000)) + compressor.flush(zstandard.COMPRESSOBJ_FLUSH_BLOCK)
    return after_first_chunk(base, chunk_record("zstd", frame, 2**40))


def zeros_chunk(base: bytes, size: int, compressed: bool) -> bytes:
    """A chunk whose records are ``size`` zero bytes (records of opcode 0, length 0)."""
    zeros = bytes(size)
    if compressed:
        return after_first_chunk(base, chunk_record("zstd", zstd_zeros(size), size))
    return after_first_chunk(base, chunk_record("", zeros, size))


def record_longer_than_the_limit(base: bytes) -> bytes:
    """A chunk record whose length is RECORD_LIMIT + 1 (its bytes cut: the reading must
    not wait for them, nor allocate them)."""
    head = struct.pack("<BQ", Opcode.CHUNK, RECORD_LIMIT + 1) + bytes(64)
    return after_first_chunk(base, head)


def rewritten(src: Path, dst: Path, config: RunConfig | None = None, change=None, extra=()) -> Path:
    """``src`` copied by LogWriter (``change(message)`` -> [(topic, time, data)], default
    the message itself), then ``extra``."""
    log = read_log(src)
    with LogWriter(dst, config or log.config) as out:
        for m in log.messages:
            for topic, t, data in change(m) if change else [(m.topic, m.log_time, m.data)]:
                out.write(topic, t, data)
        for topic, t, data in extra:
            out.write(topic, t, data)
    return dst


def nested_deep(src: Path, dst: Path) -> Path:
    """An event, a state and a run-summary's JSON detail nested DEPTH deep."""
    deep = b"\x91" * DEPTH + b"\xc0"  # msgpack: [[[...nil...]]]
    summary = Event(k=300, kind="run-summary", detail="[" * DEPTH + "]" * DEPTH)
    extra = [
        (keys.event(RUN), 10**12, deep),
        (keys.world_state(RUN), 10**12, deep),
        (keys.event(RUN), 10**12, summary.encode()),
    ]
    return rewritten(src, dst, extra=extra)


def state_at_step_1e9(src: Path, dst: Path) -> Path:
    """A run of 10^9 steps whose log holds steps 0-300 and a state at k = 10^9."""
    log = read_log(src)
    late = dataclasses.replace(log.states()[-1], k=10**9)
    config = dataclasses.replace(log.config, steps=10**9)
    t = int(10**9 * log.config.dt * 1e9)
    return rewritten(src, dst, config, extra=[(keys.world_state(RUN), t, late.encode())])


def every_rover_on_one_point(src: Path, dst: Path) -> Path:
    topic = keys.world_state(RUN)

    def change(m):
        if m.topic != topic:
            return [(m.topic, m.log_time, m.data)]
        state = WorldState.decode(m.data)
        state = dataclasses.replace(state, pos=tuple((1.0, 2.0) for _ in state.pos))
        return [(m.topic, m.log_time, state.encode())]

    return rewritten(src, dst, change=change)


def conflicting_states(src: Path, dst: Path, k: int = 150) -> Path:
    """A second, different state of step ``k`` right after the first."""
    topic = keys.world_state(RUN)

    def change(m):
        out = [(m.topic, m.log_time, m.data)]
        if m.topic == topic:
            state = WorldState.decode(m.data)
            if state.k == k:
                other = dataclasses.replace(state, pos=tuple((x + 50, y) for x, y in state.pos))
                out.append((m.topic, m.log_time, other.encode()))
        return out

    return rewritten(src, dst, change=change)


def symlink_loop(directory: Path) -> Path:
    a, b = directory / "loop-a.mcap", directory / "loop-b.mcap"
    a.symlink_to(b.name)
    b.symlink_to(a.name)
    return a


def all_hostile(directory: Path) -> dict[str, Path]:
    """Every hostile log of this module, under ``directory``, by name."""
    base = base_log(directory / "base.mcap")
    data = base.read_bytes()
    files = {
        "tib-record": claims_a_tebibyte_in_its_record(data),
        "tib-frame": claims_a_tebibyte_in_its_frame(data),
        "zeros-over-limit": zeros_chunk(data, RECORD_LIMIT + 9, compressed=True),
        "zeros-18MiB": zeros_chunk(data, ZEROS, compressed=True),
        "zeros-18MiB-raw": zeros_chunk(data, ZEROS, compressed=False),
        "record-over-limit": record_longer_than_the_limit(data),
    }
    out = {}
    for name, content in files.items():
        out[name] = directory / f"{name}.mcap"
        out[name].write_bytes(content)
    out["deep"] = nested_deep(base, directory / "deep.mcap")
    out["step-1e9"] = state_at_step_1e9(base, directory / "step-1e9.mcap")
    out["one-point"] = every_rover_on_one_point(base, directory / "one-point.mcap")
    out["conflict"] = conflicting_states(base, directory / "conflict.mcap")
    out["loop"] = symlink_loop(directory)
    out["base"] = base
    return out
