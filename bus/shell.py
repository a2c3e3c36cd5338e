"""What every node shell needs around its Zenoh session.

A stop flag set by SIGINT and SIGTERM, counters of dropped messages by reason, reliable
publishers that never drop, a session opener that waits for the hub, the run
configuration fetched from the world, and a node's one-line log and error report.
"""

from __future__ import annotations

import collections
import json
import sys
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from bus import keys
from bus.errors import BusError
from bus.runconfig import RunConfig
from bus.session import BusConfig, SessionError, describe, open_session
from bus.stopflag import StopFlag, Stopped

T = TypeVar("T")

STOP_POLL = 0.05  # seconds between a wait's looks at its stop flag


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


def _stop_flag(stop: StopFlag | None) -> StopFlag:
    return stop if stop is not None else StopFlag.current or StopFlag()


def open_when_ready(
    cfg: BusConfig,
    timeout: float,
    stop: StopFlag | None = None,
    on_wait: Callable[[str], None] | None = None,
) -> zenoh.Session:
    """Open the session, retrying while a client's hub is not listening yet.

    Raises Stopped at once when ``stop`` (default: the installed StopFlag) is set, and
    SessionError in one line, naming the endpoints, after ``timeout`` seconds.
    ``on_wait(text)`` is called once, when the first attempt fails.
    """
    flag = _stop_flag(stop)
    deadline = time.monotonic() + timeout
    told = on_wait is None
    while True:
        if flag.is_set():
            raise Stopped(f"waiting for the bus ({describe(cfg)})", flag.signal)
        try:
            return open_session(cfg)
        except SessionError as exc:
            if time.monotonic() >= deadline:
                where = " ".join(cfg.connect) or describe(cfg)
                hint = "is the world running?"
                raise SessionError(
                    f"cannot connect to {where} within {timeout:g} s ({hint}): {exc.reason}",
                    exc.reason,
                ) from None
            if not told:
                told = True
                on_wait(f"waiting for the bus ({describe(cfg)}), up to {timeout:g} s")
            flag.wait(STOP_POLL)


def fetch_run_config(
    session: zenoh.Session,
    run: str,
    timeout: float,
    stop: StopFlag | None = None,
    on_wait: Callable[[str], None] | None = None,
) -> RunConfig:
    """Ask the world (its ``world/run`` queryable) for the run configuration.

    A reply that is no valid configuration is skipped (a forger's, or a world of
    another version); Stopped when ``stop`` is set, BusError after ``timeout``.
    ``on_wait(text)`` is called once, when the first query has no answer.
    """
    flag = _stop_flag(stop)
    told = on_wait is None
    key = keys.world_run(run)
    deadline = time.monotonic() + timeout
    refused: list[str] = []
    while time.monotonic() < deadline:
        if flag.is_set():
            raise Stopped(f"waiting for a world on {key}", flag.signal)
        for reply in session.get(key, timeout=0.25):
            if reply.ok is not None:
                try:
                    return RunConfig.decode(reply.ok.payload.to_bytes())
                except BusError as exc:  # MessageError or RunConfigError
                    refused.append(str(exc))
        if not told:
            told = True
            on_wait(f"waiting for a world on {key}, up to {timeout:g} s")
        flag.wait(STOP_POLL)
    why = f"; refused {len(refused)} replies, the last: {refused[-1]}" if refused else ""
    raise BusError(f"no world answered {key} within {timeout:g} s{why}")


def config_difference(ours: RunConfig, theirs: RunConfig, whose: str) -> str | None:
    """None where two run configurations are the same run, else the fields that differ
    (the first three, by name) in one phrase: ``alpha 1.5 (the world's 0.01)``."""
    a, b = (json.loads(json.dumps(c.to_wire(), sort_keys=True)) for c in (ours, theirs))
    names = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if not names:
        return None
    return ", ".join(
        f"{k} {_short(a.get(k, 'default'))} ({whose} {_short(b.get(k, 'default'))})"
        for k in names[:3]
    ) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def _short(value: object) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= 40 else text[:37] + "..."


def run_node(name: str, main: Callable[[T], int], config: T) -> int:
    """``main(config)``, with a bus error reported as one line of the node's log (exit 1)
    and a stop while waiting as one line too (exit 130 or 143)."""
    try:
        return main(config)
    except Stopped as exc:
        log(name, str(exc))
        return exc.exit_status
    except BusError as exc:
        log(name, str(exc))
        return 1


def log(name: str, text: str) -> None:
    """One line to stderr, flushed: what a node's log file shows after a crash."""
    print(f"{time.strftime('%H:%M:%S')} {name}: {text}", file=sys.stderr, flush=True)
