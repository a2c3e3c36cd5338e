"""What every node shell needs around its Zenoh session.

A stop flag set by SIGINT and SIGTERM, counters of dropped messages by
reason, reliable publishers that never drop, a session opener that waits for
the hub, and the run configuration fetched from the world.
"""

from __future__ import annotations

import argparse
import collections
import ctypes
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import zenoh

from bus import keys
from bus.errors import BusError
from bus.messages import pack, unpack
from bus.runconfig import RunConfig
from bus.session import BusConfig, SessionError, open_session

T = TypeVar("T")


class StopFlag:
    """A threading.Event that SIGINT and SIGTERM set (install in the main thread)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None

    @classmethod
    def install(cls) -> StopFlag:
        flag = cls()

        def handler(signum: int, _frame: object) -> None:
            flag.signal = signum
            flag.event.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        return flag

    def set(self) -> None:
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


_THIS_THREAD = threading.local()  # lives in the thread state: empty in a new one


def direct(callback: Callable[[T], None]) -> zenoh.handlers.Callback:
    """``callback`` run on the Zenoh thread that received the sample.

    zenoh-python's default hands every sample to a Python thread of its own: a wake-up
    and a context switch per message. Run directly, a callback must be quick and must
    not block on the bus (no ``get``, no blocking put into a full queue).

    The first call on each Zenoh thread also keeps a Python thread state for that
    thread (one ``PyGILState_Ensure`` never released). Without it, every call creates
    and destroys one: a ``mmap`` and ``munmap`` of its frame stack a message, which
    cost more than the hand-over saved. Measured at N = 30 lockstep: 350-361 steps/s
    against 289-297 without the kept state, in three back-to-back pairs.
    """

    def run(sample: T) -> None:
        if not getattr(_THIS_THREAD, "kept", False):  # a thread state made for this call
            ctypes.pythonapi.PyGILState_Ensure()  # the GIL is held: only counts up
            _THIS_THREAD.kept = True
        callback(sample)

    return zenoh.handlers.Callback(run, indirect=False)


class DropCounts:
    """Messages dropped, by reason (``MessageError.reason`` and the node's own)."""

    def __init__(self) -> None:
        self._counts: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()

    def add(self, reason: str) -> None:
        with self._lock:
            self._counts[reason] += 1

    def as_dict(self) -> dict[str, int]:
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())

    def __str__(self) -> str:
        counts = self.as_dict()
        return ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())) or "none"


def reliable_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher that blocks rather than drops when the link is congested."""
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def open_when_ready(cfg: BusConfig, timeout: float) -> zenoh.Session:
    """Open the session, retrying while a client's hub is not listening yet."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return open_session(cfg)
        except SessionError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.05)


def fetch_run_config(session: zenoh.Session, run: str, timeout: float) -> RunConfig:
    """Ask the world (its ``world/run`` queryable) for the run configuration."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.get(keys.world_run(run), timeout=1.0):
            if reply.ok is not None:
                return decode_run_config(reply.ok.payload.to_bytes())
        time.sleep(0.1)
    raise BusError(f"no world answered {keys.world_run(run)} within {timeout:g} s")


def encode_run_config(config: RunConfig) -> bytes:
    """The ``world/run`` payload: the msgpack map of ``RunConfig.to_wire``."""
    return pack(config.to_wire())


def decode_run_config(payload: bytes) -> RunConfig:
    return RunConfig.from_wire(unpack(payload))


def write_config_file(config: RunConfig, path: str | Path) -> None:
    """The ``--config FILE`` format of the nodes: JSON of ``RunConfig.to_wire``."""
    Path(path).write_text(json.dumps(config.to_wire(), indent=1, sort_keys=True), encoding="utf-8")


def config_option(parser: argparse.ArgumentParser, path: str) -> RunConfig:
    """The run configuration of a --config FILE option, or exit 2 naming the problem."""
    try:
        return read_config_file(path)
    except BusError as exc:
        parser.error(str(exc))


def read_config_file(path: str | Path) -> RunConfig:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise BusError(f"cannot read run configuration {path}: {exc}") from exc
    return RunConfig.from_wire(data)


def run_node(name: str, main: Callable[[T], int], config: T) -> int:
    """``main(config)``, with a bus error reported as one line of the node's log (exit 1)."""
    try:
        return main(config)
    except BusError as exc:
        log(name, str(exc))
        return 1


def log(name: str, text: str) -> None:
    """One line to stderr, flushed: what a node's log file shows after a crash."""
    print(f"{time.strftime('%H:%M:%S')} {name}: {text}", file=sys.stderr, flush=True)


def add_bus_options(parser: argparse.ArgumentParser, *, mode: str) -> None:
    """--connect, --listen, --mode and --zenoh-config, for every node's command line."""
    group = parser.add_argument_group("bus")
    group.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="an endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="an endpoint to listen on (repeatable)",
    )
    group.add_argument("--mode", choices=("peer", "client"), default=mode)
    group.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="a Zenoh JSON5 configuration, applied first",
    )


def bus_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> BusConfig:
    """The BusConfig of the options above, or exit 2 naming the problem."""
    try:
        return BusConfig(
            mode=args.mode,
            listen=tuple(args.listen or ()),
            connect=tuple(args.connect or ()),
            config_file=args.zenoh_config,
        )
    except BusError as exc:
        parser.error(str(exc))
