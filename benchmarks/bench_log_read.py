"""Reading a run log: messages per second of logfile.mcap_reader against mcap's StreamReader.

    python benchmarks/bench_log_read.py            # a 30-agent, 1000-step log
    python benchmarks/bench_log_read.py --quick    # 200 steps

Writes a log with the in-process runner (viewing channels included, as a run writes
it), then, alternating the two in this process and keeping each one's best of
``--repeat`` passes:

1. the records alone: ``read_records`` (recorder/logfile/mcap_reader.py) against
   ``mcap.stream_reader.StreamReader`` (the reference), each a whole pass over the file;
2. what a caller gets: ``LogReader.messages()`` (which reads with the fast reader)
   against the same loop over the reference's records (LogReader as it read before).

Beside them: the time zstd takes to decompress the chunks, which both readers pay
(a floor no parsing removes). The two readers' records are compared once (exit 1 if
they differ).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import zstandard
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader
from results import record

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.logfile.log import LogMessage, LogReader
from recorder.logfile.mcap_reader import MESSAGE, read_records, reference_records


def count_fast(path: Path) -> int:
    """Messages in one pass of the fast reader."""
    with open(path, "rb") as f:
        return sum(1 for r in read_records(f) if r[0] == MESSAGE)


def count_reference(path: Path) -> int:
    """Messages in one pass of the reference (its own records, not mapped to tuples)."""
    with open(path, "rb") as f:
        return sum(1 for r in StreamReader(f, skip_magic=False).records if type(r) is Message)


def reference_log_messages(path: Path) -> Iterator[LogMessage]:
    """LogReader's loop as it was over StreamReader's records (for the second figure)."""
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        for r in StreamReader(f, skip_magic=False).records:
            if isinstance(r, Channel):
                channels[r.id] = r.topic
            elif isinstance(r, Message):
                yield LogMessage(channels[r.channel_id], r.log_time, r.data)


def best_of(repeat: int, passes: dict[str, Callable[[], int]]) -> dict[str, float]:
    """Each pass's best seconds, the passes alternated so that a slow spell hits both."""
    best = dict.fromkeys(passes, float("inf"))
    for _ in range(repeat):
        for name, one in passes.items():
            start = time.perf_counter()
            one()
            best[name] = min(best[name], time.perf_counter() - start)
    return best


def decompress_seconds(path: Path, repeat: int) -> float:
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        for c in chunks:
            zstandard.decompress(c.data, c.uncompressed_size)
        best = min(best, time.perf_counter() - start)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=30)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="200 steps, 3 passes")
    args = parser.parse_args(argv)
    steps, repeat = (200, 3) if args.quick else (args.steps, args.repeat)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        run_inproc(RunConfig(run_id="bench", n_agents=args.agents, steps=steps), log)
        with open(log, "rb") as f:
            fast_records = list(read_records(f))
        with open(log, "rb") as f:
            if fast_records != list(reference_records(f)):  # (compared once, untimed)
                print("bench_log_read: the fast reader's records differ from the reference's")
                return 1
        n = sum(1 for r in fast_records if r[0] == MESSAGE)
        del fast_records
        print(f"log: {args.agents} agents, {steps} steps, {n:,} messages, "
              f"{log.stat().st_size / 1e6:.1f} MB")  # fmt: skip

        records = best_of(repeat, {
            "fast": lambda: count_fast(log),
            "reference": lambda: count_reference(log),
        })  # fmt: skip
        messages = best_of(repeat, {
            "fast": lambda: sum(1 for _ in LogReader(log).messages()),
            "reference": lambda: sum(1 for _ in reference_log_messages(log)),
        })  # fmt: skip
        unzip = decompress_seconds(log, repeat)

    for title, best, baseline in (
        ("records (read_records)", records, "mcap StreamReader"),
        ("LogReader.messages()", messages, "LogReader over StreamReader"),
    ):
        fast, ref = n / best["fast"], n / best["reference"]
        print(f"{title}: {fast:,.0f} msg/s ({best['fast']:.3f} s) vs {baseline} "
              f"{ref:,.0f} msg/s ({best['reference']:.3f} s): {fast / ref:.1f}x")  # fmt: skip
        record(f"log reading, {title}", fast, "messages/s", baseline=baseline,
               baseline_value=ref, lower_is_better=False)  # fmt: skip
    print(f"zstd decompression of the chunks alone: {unzip:.3f} s "
          f"({unzip / records['fast']:.0%} of the fast pass, "
          f"{unzip / records['reference']:.0%} of the reference's)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
