"""python -m recorder.recover LOG.mcap [--out FIXED.mcap] [--force]: a killed log made whole.

A recorder killed before it finished its log leaves an MCAP file without its
summary, indexes and footer, cut somewhere inside its last chunk; ``mcap``'s
``make_reader`` cannot summarise it. This rewrites every complete record of it
(schemas, channels, metadata, and the messages of every complete chunk, in
file order, with their channels, times and sequence numbers) as a complete,
indexed MCAP file. What was in the cut chunk is lost: at most what the
recorder had not flushed (see the recorder's ``--flush-steps`` and
``--flush-interval``).

The input is never written over unless ``--force`` names it as ``--out``; the
default output is ``LOG.recovered.mcap``. The output appears only once it is
complete (written beside it under a temporary name, then renamed).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.records import Channel, DataEnd, Header, Message, Metadata, Schema

from recorder.errors import LogError, RecorderError
from recorder.logfile.log import check_input, real_path
from recorder.logfile.mcap_reader import DAMAGED, reference_stream
from recorder.logfile.mcap_writer import FastWriter


class RecoverError(RecorderError, ValueError):
    """An input that is not an MCAP file, or an output that may not be written."""


@dataclass
class Scan:
    """What reading a file to its last complete record found."""

    complete: bool = False  # the data section ended (DataEnd): nothing was cut
    cut: str = ""  # why reading stopped early: the error at the cut
    messages: int = 0


def complete_records(
    stream: IO[bytes], scan: Scan, name: str = "input"
) -> Iterator[Header | Schema | Channel | Message | Metadata]:
    """The records of an MCAP stream up to its last complete one, data section only.

    Messages come out of each complete chunk; a chunk cut by a kill raises at its
    start, so none of its messages is given. ``scan`` is filled in as reading goes.
    RecoverError if the stream does not start as an MCAP file.
    """
    records = reference_stream(stream)  # StreamReader's, within the reader's bounds
    started = False
    while True:
        try:
            record = next(records)
        except StopIteration:
            return
        except DAMAGED as exc:
            if not started:
                raise RecoverError(f"{name}: not an MCAP file ({type(exc).__name__})") from None
            scan.cut = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            return
        started = True
        if isinstance(record, DataEnd):
            scan.complete = True
            return
        if isinstance(record, Message):
            scan.messages += 1
        if isinstance(record, (Header, Schema, Channel, Message, Metadata)):
            yield record


def default_out(path: Path) -> Path:
    """``LOG.mcap`` -> ``LOG.recovered.mcap``."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(f"{stem}.recovered.mcap")


def recover(path: str | Path, out: str | Path, *, force: bool = False) -> Scan:
    """Write the complete records of log ``path`` into a complete MCAP file ``out``."""
    path, out = Path(path), Path(out)
    try:
        check_input(path)
    except LogError as exc:
        raise RecoverError(str(exc)) from None
    if out.is_dir():
        raise RecoverError(f"--out {out} is a directory")
    if out.exists() and not force:
        same = real_path(out) == real_path(path)
        what = "the input" if same else "a file that exists"
        raise RecoverError(f"--out {out} is {what}: give --force to write over it")
    scan = Scan()
    temporary = out.with_name(f".{out.name}.{os.getpid()}.partial")
    try:
        with open(path, "rb") as source, open(temporary, "wb") as target:
            _copy(complete_records(source, scan, str(path)), target)
            target.flush()
            os.fsync(target.fileno())
        os.replace(temporary, out)
    finally:
        temporary.unlink(missing_ok=True)
    return scan


def _copy(records: Iterator, target: IO[bytes]) -> None:
    writer = FastWriter(target)
    schemas: dict[int, int] = {0: 0}  # input id -> output id (0: no schema)
    channels: dict[int, int] = {}
    started = False
    for record in records:
        if isinstance(record, Header):
            writer.start(profile=record.profile, library=record.library)
            started = True
            continue
        if not started:  # a file without a header record still gets one
            writer.start()
            started = True
        if isinstance(record, Schema):
            schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            channels[record.id] = writer.register_channel(
                record.topic, record.message_encoding, schemas.get(record.schema_id, 0)
            )
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is not None:  # a message before its channel is no message of a log
                writer.add_message(
                    channel, record.log_time, record.data, record.publish_time, record.sequence
                )
    if not started:
        writer.start()
    writer.finish()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m recorder.recover", description=__doc__)
    parser.add_argument("log", type=Path, help="the MCAP log whose writer was killed")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="the complete log to write (default LOG.recovered.mcap)",
    )
    parser.add_argument(
        "--force", action="store_true", help="write over --out if it exists (even the input)"
    )
    args = parser.parse_args(argv)
    out = args.out if args.out is not None else default_out(args.log)
    try:
        scan = recover(args.log, out, force=args.force)
    except RecoverError as exc:
        print(f"recover: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"recover: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    state = "was complete" if scan.complete else f"was cut ({scan.cut}): its last chunk is lost"
    print(f"{args.log}: {scan.messages} messages written to {out}; the input {state}")
    return 0
