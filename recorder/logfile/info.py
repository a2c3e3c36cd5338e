"""python -m recorder.info LOG.mcap [--json]: what a run log holds, as ``mcap info`` or
``ros2 bag info`` tell it.

The file (size, complete or truncated), the run (its label and its configuration on one
line), the steps of its states, the duration in log time, the messages by channel, the
run's outcome as its ``run-summary`` event gives it, the agents it lost, and the
recorder's segments (one more than its restarts).

A complete log is read from its summary section and indexes: the statistics give the
message counts and times, and only the chunks holding events, the first state and the
last state are read (about a second for any size). A truncated log (its writer was
killed), or one whose summary cannot be read, is streamed once from the start. Every
chunk is read within the reader's bounds (``recorder.logfile.mcap_reader``).

Exit status 0; 2 with one line for a file that is not a run log; 141 when the reader
of stdout goes away (``... | head``).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import ChunkIndex
from mcap.summary import Summary

from agents.runconfig import RunConfig
from bus import keys
from bus.cli import OneLineErrors, print_quietly
from bus.errors import BusError
from bus.messages import Event, WorldState
from bus.stopflag import signal_status
from recorder.errors import RecorderError
from recorder.logfile.log import LogMessage, LogReader, check_input, run_label
from recorder.logfile.mcap_reader import DAMAGED, MESSAGE, RECORD_LIMIT, chunk_at

EXIT_ERROR = 2
EXIT_BROKEN_PIPE = signal_status(signal.SIGPIPE)
LOST_KINDS = ("agent-lost", "agent-timeout", "robot-lost")  # events that lose an agent


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    messages: int
    encoding: str = ""  # "" where the log was streamed (its summary is not read)
    schema: str = ""


@dataclass(frozen=True)
class LogInfo:
    """What ``python -m recorder.info`` shows; ``to_dict`` is its ``--json``."""

    path: str
    size: int  # bytes
    complete: bool  # the file has its summary (the writer finished it)
    indexed: bool  # read from the summary and indexes (else streamed from the start)
    cut: str  # where truncated: the error the reading stopped at
    run_id: str
    label: str
    config: dict
    messages: int
    channels: tuple[ChannelInfo, ...]
    states: int
    first_step: int | None
    last_step: int | None
    start_ns: int | None  # log times of the first and the last message
    end_ns: int | None
    outcome: str | None  # the run-summary's, None without one
    steps_done: int | None
    planned: int
    lost: tuple[int, ...]  # the agents lost at the end (run-summary's ``lost``)
    lost_events: tuple[tuple[int, int, str], ...] = ()  # (agent, step, kind) of each loss
    segments: int = 1
    ended: bool = False  # a run-end event is in the log
    notes: tuple[str, ...] = field(default=())

    @property
    def duration(self) -> float | None:
        """Seconds of log time from the first message to the last."""
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict:
        out = asdict(self)
        out["channels"] = [asdict(c) for c in self.channels]
        out["lost_events"] = [{"agent": a, "k": k, "kind": kind} for a, k, kind in self.lost_events]
        out["duration"] = self.duration
        return out


class _Reading:
    """What the passes over a log gather: events, first and last state, counts."""

    def __init__(self, config: RunConfig) -> None:
        self.config = config
        self.state_topic = keys.world_state(config.run_id)
        self.event_topic = keys.event(config.run_id)
        self.events: list[tuple[int, Event]] = []  # (log time, event)
        self.first: tuple[int, int] | None = None  # (log time, k) of the earliest state
        self.last: tuple[int, int] | None = None

    def take(self, topic: str, log_time: int, data: bytes) -> None:
        if topic == self.event_topic:
            try:
                self.events.append((log_time, Event.decode(data)))
            except (BusError, ValueError, TypeError, RecursionError):
                pass  # a malformed event tells nothing: the evaluator counts those
        elif topic == self.state_topic:
            try:
                k = WorldState.decode(data).k
            except (BusError, ValueError, TypeError, RecursionError):
                return
            if self.first is None or (log_time, k) < self.first:
                self.first = (log_time, k)
            if self.last is None or (log_time, k) >= self.last:
                self.last = (log_time, k)


def _summary(path: Path) -> Summary | None:
    """The log's summary section, or None (none, a cut file, or one that does not read)."""
    with open(path, "rb") as f:
        try:
            return make_reader(f).get_summary()
        except (*DAMAGED, StopIteration):
            return None


def _chunks_with(summary: Summary, channel: int | None) -> list[ChunkIndex]:
    return [c for c in summary.chunk_indexes if channel in c.message_index_offsets]


def _from_summary(path: Path, reading: _Reading, summary: Summary) -> list[ChannelInfo] | None:
    """Channels and counts from the statistics; the events and the first and last state
    from the chunks that hold them. None if the summary lacks what this needs."""
    stats = summary.statistics
    if stats is None or not any(c.message_index_offsets for c in summary.chunk_indexes):
        return None  # no statistics, or no message indexes to find the chunks by
    if any(c.uncompressed_size > RECORD_LIMIT for c in summary.chunk_indexes):
        return None  # not a log of this project: stream it, within the bounds
    by_topic = {c.topic: c.id for c in summary.channels.values()}
    wanted = {by_topic.get(reading.event_topic), by_topic.get(reading.state_topic)}
    states = _chunks_with(summary, by_topic.get(reading.state_topic))
    chosen = {
        c.chunk_start_offset: c for c in _chunks_with(summary, by_topic.get(reading.event_topic))
    }
    if states:
        for c in (
            min(states, key=lambda c: c.message_start_time),
            max(states, key=lambda c: c.message_end_time),
        ):
            chosen[c.chunk_start_offset] = c
    topics = {c.id: c.topic for c in summary.channels.values()}
    with open(path, "rb") as f:
        for offset in sorted(chosen):
            for record in chunk_at(f, offset):
                if record[0] == MESSAGE and record[1] in wanted:
                    reading.take(topics[record[1]], record[2], record[3])
    out = []
    for channel in sorted(summary.channels.values(), key=lambda c: c.id):
        schema = summary.schemas.get(channel.schema_id)
        out.append(
            ChannelInfo(
                topic=channel.topic,
                messages=stats.channel_message_counts.get(channel.id, 0),
                encoding=channel.message_encoding,
                schema=schema.name if schema is not None else "",
            )
        )
    return out


def _streamed(
    messages: Iterable[LogMessage], reading: _Reading
) -> tuple[list[ChannelInfo], int | None, int | None]:
    counts: Counter[str] = Counter()
    start = end = None
    for m in messages:
        counts[m.topic] += 1
        start = m.log_time if start is None else min(start, m.log_time)
        end = m.log_time if end is None else max(end, m.log_time)
        reading.take(m.topic, m.log_time, m.data)
    return [ChannelInfo(topic, n) for topic, n in counts.items()], start, end


def log_info(path: str | Path) -> LogInfo:
    """What log ``path`` holds; RecorderError (LogError) if it is not a run log."""
    path = Path(path)
    check_input(path)
    reader = LogReader(path)
    config = reader.config
    reading = _Reading(config)
    summary = _summary(path)
    channels = None
    if summary is not None:
        try:
            channels = _from_summary(path, reading, summary)
        except DAMAGED:
            channels, reading = None, _Reading(config)
    if channels is not None and summary is not None and summary.statistics is not None:
        start, end = summary.statistics.message_start_time, summary.statistics.message_end_time
        indexed = True
    else:
        channels, start, end = _streamed(reader.messages(), reading)
        indexed = False
    state_count = next((c.messages for c in channels if c.topic == reading.state_topic), 0)
    events = [e for _, e in sorted(reading.events, key=lambda te: te[0])]
    detail: dict = {}
    for e in events:
        if e.kind == "run-summary":
            try:
                loaded = json.loads(e.detail)
            except (ValueError, RecursionError):
                loaded = None
            detail = loaded if isinstance(loaded, dict) else {}
    lost = detail.get("lost")
    lost = tuple(i for i in lost if type(i) is int) if isinstance(lost, list) else ()
    outcome = detail.get("outcome") if isinstance(detail.get("outcome"), str) else None
    steps_done = detail.get("steps") if type(detail.get("steps")) is int else None
    notes = []
    if reader.truncated:
        notes.append(f"truncated: read up to its last complete chunk ({reader.cut})")
    if outcome is None:
        notes.append("no run-summary event: the run's outcome is unknown (it did not finish?)")
    return LogInfo(
        path=str(path),
        size=path.stat().st_size,
        complete=summary is not None and not reader.truncated,
        indexed=indexed,
        cut=reader.cut,
        run_id=config.run_id,
        label=run_label(config),
        config=config.to_wire(),
        messages=sum(c.messages for c in channels),
        channels=tuple(channels),
        states=state_count,
        first_step=None if reading.first is None else reading.first[1],
        last_step=None if reading.last is None else reading.last[1],
        start_ns=start,
        end_ns=end,
        outcome=outcome,
        steps_done=steps_done,
        planned=config.steps,
        lost=lost,
        lost_events=tuple(
            (e.agent, e.k, e.kind) for e in events if e.kind in LOST_KINDS and e.agent is not None
        ),
        segments=1 + sum(1 for e in events if e.kind == "recorder-segment"),
        ended=any(e.kind == "run-end" for e in events),
        notes=tuple(notes),
    )


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"  # pragma: no cover


def format_info(info: LogInfo) -> str:
    """The printed report: one field a line, then the channels."""
    state = "complete" if info.complete else "truncated"
    how = "read from its summary and indexes" if info.indexed else "streamed from the start"
    steps = (
        "none"
        if info.first_step is None
        else f"{info.first_step} to {info.last_step} ({info.states} states) of {info.planned}"
    )
    duration = "-" if info.duration is None else f"{info.duration:.3f} s of log time"
    if info.outcome is None:
        outcome = "unknown (no run-summary event)"
    else:
        outcome = f"{info.outcome}, {info.steps_done} of {info.planned} steps"
    lost = ", ".join(f"{a} ({kind} at step {k})" for a, k, kind in info.lost_events)
    if info.lost and not lost:
        lost = ", ".join(str(a) for a in info.lost)
    elif info.lost:
        lost = f"{list(info.lost)} at the end; {lost}"
    lines = [
        f"file:        {info.path}, {_size(info.size)}, {state} ({how})",
        f"run:         {info.run_id}: {info.label}",
        f"config:      {json.dumps(info.config, sort_keys=True, separators=(',', ':'))}",
        f"steps:       {steps}",
        f"duration:    {duration}",
        f"messages:    {info.messages} in {len(info.channels)} channels",
        f"outcome:     {outcome}" + ("" if info.ended else "; no run-end event"),
        f"lost agents: {lost or 'none'}",
        f"segments:    {info.segments}"
        + (f" (the recorder restarted {info.segments - 1} time(s))" if info.segments > 1 else ""),
        "channels:",
    ]
    width = max((len(str(c.messages)) for c in info.channels), default=1)
    for c in info.channels:
        kind = "/".join(x for x in (c.encoding, c.schema) if x)
        lines.append(f"  {c.messages:>{width}}  {c.topic}" + (f"  [{kind}]" if kind else ""))
    lines.extend(f"note: {n}" for n in info.notes)
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        prog="python -m recorder.info",
        name="info",
        description="What a run log holds: the file, the run's configuration on one line, "
        "its steps and duration, the messages by channel, the outcome, the agents lost and "
        "the recorder's segments (as mcap info or ros2 bag info).",
        epilog="Exit status: 0; 2 for a file that is not a run log (one line on stderr).",
    )
    parser.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap", help="run logs")
    parser.add_argument(
        "--json", action="store_true", help="print a JSON list, one object a log (default: text)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        infos = [log_info(path) for path in args.logs]
    except RecorderError as exc:
        print(f"info: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    if args.json:
        text = json.dumps([i.to_dict() for i in infos], indent=1)
    else:
        text = "\n\n".join(format_info(i) for i in infos)
    return 0 if print_quietly(text) else EXIT_BROKEN_PIPE
