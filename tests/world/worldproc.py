"""A world node, its agents and a recorder as real processes on loopback, for tests/world.

Every process is one this helper started; it signals them by their own pids only.
"""

from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh
from conftest import wait_for

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event, WorldState
from bus.session import free_tcp_port, guest_config
from bus.shell import open_when_ready
from world.stdout import LineKind, parse_line


class WorldProcs:
    """``python -m world`` with N ``python -m agents`` and (optionally) a recorder."""

    def __init__(self, tmp: Path, config: RunConfig, *world_args: str, env=None) -> None:
        self.tmp = tmp
        self.config = config
        self.run = config.run_id
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.config_file = tmp / "run.json"
        config.to_file(self.config_file)
        self.env = {**os.environ, **(env or {})}
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self.agents: dict[int, subprocess.Popen] = {}
        self.recorders: list[subprocess.Popen] = []
        self.world = self._popen(
            "world",
            ["-m", "world", "--config", str(self.config_file), "--listen", self.endpoint,
             "--ready-timeout", "30", *world_args],
            stdout=subprocess.PIPE,
        )  # fmt: skip
        threading.Thread(target=self._read_stdout, daemon=True).start()

    def _popen(self, name: str, args: list[str], stdout=None) -> subprocess.Popen:
        err = open(self.tmp / f"{name}.err", "a", encoding="utf-8")  # noqa: SIM115
        return subprocess.Popen(
            [sys.executable, *args],
            stdout=stdout if stdout is not None else err,
            stderr=err,
            stdin=subprocess.DEVNULL,
            env=self.env,
            text=True,
        )

    def _read_stdout(self) -> None:
        try:
            for line in self.world.stdout:
                self.lines.put(line.rstrip("\n"))
        except (ValueError, OSError):  # the test closed the pipe
            pass

    def start_agent(self, i: int) -> subprocess.Popen:
        self.agents[i] = self._popen(
            f"agent-{i}",
            ["-m", "agents", "--id", str(i), "--run", self.run, "--config",
             str(self.config_file), "--connect", self.endpoint],
        )  # fmt: skip
        return self.agents[i]

    def start_agents(self) -> None:
        for i in range(self.config.n_agents):
            self.start_agent(i)

    def start_recorder(self, out: Path, *args: str) -> subprocess.Popen:
        process = self._popen(
            f"recorder-{len(self.recorders)}",
            ["-m", "recorder", "--config", str(self.config_file), "--connect", self.endpoint,
             "--out", str(out), *args],
        )  # fmt: skip
        self.recorders.append(process)
        return process

    def wait_line(self, predicate, timeout: float = 20.0) -> str:
        """The first stdout line of the world (from now on) for which ``predicate`` holds."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no such world line within {timeout} s; seen {self.seen}")
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            self.seen.append(line)
            if predicate(line):
                return line

    def summary(self, timeout: float = 30.0) -> dict:
        line = self.wait_line(lambda s: parse_line(s).kind is LineKind.SUMMARY, timeout)
        return parse_line(line).summary

    def wait_world(self, timeout: float = 30.0) -> int:
        return self.world.wait(timeout=timeout)

    def close(self) -> None:
        for process in [self.world, *self.agents.values(), *self.recorders]:
            if process.poll() is None:
                process.kill()
            process.wait()
        if self.world.stdout:
            self.world.stdout.close()

    def world_err(self) -> str:
        return (self.tmp / "world.err").read_text(encoding="utf-8")


class Watcher:
    """A plain Zenoh session on the run's keys: the world's states and events as they come,
    with their attachments (channels, not callbacks: nothing hangs at exit)."""

    def __init__(self, port: int, run: str) -> None:
        self.run = run
        self.session = open_when_ready(guest_config(port, run, mode="peer"), 10.0)
        self.states = self.session.declare_subscriber(
            keys.world_state(run), zenoh.handlers.FifoChannel(1 << 16)
        )
        self.events = self.session.declare_subscriber(
            keys.event(run), zenoh.handlers.FifoChannel(1 << 16)
        )

        def world_answers():  # the query goes out behind the subscriptions, on one link: an
            replies = self.session.liveliness().get(keys.world_token(run), timeout=0.5)
            return any(r.ok is not None for r in replies)  # answer means the world has them

        wait_for(world_answers, "the world's token", 20.0, interval=0.05)
        self.state_log: list[tuple[WorldState, bytes, bytes | None]] = []
        self.event_log: list[tuple[Event, bytes, bytes | None]] = []

    def poll(self) -> None:
        while (s := self.states.try_recv()) is not None:
            payload = s.payload.to_bytes()
            tag = None if s.attachment is None else s.attachment.to_bytes()
            self.state_log.append((WorldState.decode(payload), payload, tag))
        while (s := self.events.try_recv()) is not None:
            payload = s.payload.to_bytes()
            tag = None if s.attachment is None else s.attachment.to_bytes()
            self.event_log.append((Event.decode(payload), payload, tag))

    def last_k(self) -> int:
        self.poll()
        return self.state_log[-1][0].k if self.state_log else -1

    def wait_event(self, kind: str, timeout: float = 15.0) -> Event:
        def seen():
            self.poll()
            return next((e for e, _, _ in self.event_log if e.kind == kind), None)

        return wait_for(seen, f"{kind} event (seen: {self.event_log})", timeout)

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def close(self) -> None:
        self.states.undeclare()
        self.events.undeclare()
        self.session.close()
