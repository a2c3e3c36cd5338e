"""Replay rate at --speed 0: messages per second that reach one subscriber, none lost.

    python benchmarks/bench_replay.py [--agents 30] [--steps 1000] [--repeat 3]

Writes a lockstep log with the in-process runner, then, per repeat, starts
``python -m recorder.replay LOG --speed 0`` as a process and subscribes to ``swarm/**``
from this one (a client on the replay's port, counting in a callback: ``direct``, on
Zenoh's own thread, then zenoh-python's default, a Python thread of its own). The rate is
the messages received over the time from the first to the last; every record message of
the log must arrive (exit 1 otherwise). The replay's own figure (puts per second, which
counts messages queued, not delivered) is printed beside it.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from agents.runconfig import RunConfig
from bus.callbacks import direct
from bus.session import BusConfig, free_tcp_port
from bus.shell import open_when_ready
from deploy.inproc import run_inproc
from recorder.logfile.log import LogReader
from recorder.replay.play import Selection, select

HANDLERS = {
    "direct": "bus.callbacks.direct, on Zenoh's thread",
    "default": "zenoh-python's default callback thread",
}


class Counter:
    def __init__(self) -> None:
        self.n = 0
        self.first = 0.0
        self.last = 0.0
        self.lock = threading.Lock()

    def __call__(self, _sample) -> None:
        now = time.perf_counter()
        with self.lock:
            if self.n == 0:
                self.first = now
            self.n += 1
            self.last = now


def one_pass(log: Path, expected: int, handler: str) -> tuple[float, str]:
    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "recorder.replay", str(log), "--speed", "0", "--quiet",
         "--listen", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    counter = Counter()
    bus = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))
    with open_when_ready(bus, 30.0) as session:
        callback = direct(counter) if handler == "direct" else counter
        sub = session.declare_subscriber("swarm/**", callback)
        _, err = proc.communicate(timeout=600)
        deadline = time.monotonic() + 10
        while counter.n < expected and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    if proc.returncode != 0:
        sys.exit(f"replay failed ({proc.returncode}): {err}")
    if counter.n != expected:
        sys.exit(f"lost messages: {counter.n} of {expected} arrived")
    own = next((line.split("replay: ")[1] for line in err.splitlines() if "published" in line), "")
    return counter.n / (counter.last - counter.first), own


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=30)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        run_inproc(RunConfig(run_id="bench", n_agents=args.agents, steps=args.steps), log)
        expected = len(select(LogReader(log).messages(), Selection()))
        print(f"log: {args.agents} agents, {args.steps} steps, {expected:,} record messages, "
              f"{log.stat().st_size / 1e6:.1f} MB")  # fmt: skip
        for handler in HANDLERS:
            rates = []
            for i in range(args.repeat):
                rate, own = one_pass(log, expected, handler)
                rates.append(rate)
                print(f"{handler} pass {i + 1}: {rate:,.0f} msg/s received, all {expected:,}; "
                      f"replay: {own}")  # fmt: skip
            median = statistics.median(rates)
            steps = median / (expected / args.steps)
            print(f"replay --speed 0, one subscriber ({HANDLERS[handler]}): median "
                  f"{median:,.0f} msg/s ({steps:,.0f} steps/s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
