"""The multi-process swarm: one world, one recorder and N agent processes on loopback.

``run_swarm`` starts them as separate OS processes (never forked from a
process that holds a session), in a star around the world, waits for the
world to report every agent ready, shows progress, and shuts everything down
within ``shutdown_timeout`` at the end or on Ctrl-C, leaving no process
behind. Each process's output goes to ``<log>.logs/<name>.log``.
"""

from __future__ import annotations

import compileall
import importlib.util
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from tqdm import tqdm

from bus.runconfig import RunConfig
from bus.session import HUB_RUNTIME, SPOKE_RUNTIME, free_tcp_port, local_connect_endpoint
from bus.shell import write_config_file


@dataclass(frozen=True)
class SwarmOptions:
    endpoint: str | None = None  # where the world listens; default a free loopback port
    ready_timeout: float = 30.0
    shutdown_timeout: float = 5.0
    progress: bool = True


@dataclass
class SwarmResult:
    path: Path
    logs: Path
    ready_seconds: float | None = None  # launch until the world saw every process
    run_seconds: float | None = None  # step 0 until the world's last step
    world_status: int | None = None
    statuses: dict[str, int | None] = field(default_factory=dict)
    interrupted: bool = False


class Interrupted(Exception):
    """SIGINT or SIGTERM reached the launcher."""


def _interrupt(signum: int, _frame: object) -> None:
    raise Interrupted(signal.Signals(signum).name)


class Swarm:
    """The child processes of one run."""

    def __init__(self, config: RunConfig, out: Path, options: SwarmOptions) -> None:
        self.config = config
        self.out = out
        self.options = options
        self.logs = out.parent / f"{out.stem}.logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.config_file = self.logs / "run.json"
        write_config_file(config, self.config_file)
        self.endpoint = options.endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"  # the world's
        self.connect = local_connect_endpoint(self.endpoint)  # everyone else's
        # the user's ZENOH_RUNTIME, if set, for every process; else one per role
        self.runtime = {
            role: os.environ.get("ZENOH_RUNTIME", default)
            for role, default in (("hub", HUB_RUNTIME), ("spoke", SPOKE_RUNTIME))
        }
        _compile_packages()
        self.processes: dict[str, subprocess.Popen] = {}
        self.log_files: dict[str, IO] = {}

    def _start(self, name: str, args: list[str], stdout_pipe: bool = False) -> subprocess.Popen:
        path = self.logs / f"{name}.log"
        path.write_text("", encoding="utf-8")
        role = "hub" if name == "world" else "spoke"
        # append mode: the launcher adds the world's stdout lines beside the child's stderr
        log_file = open(path, "a", encoding="utf-8", buffering=1)  # noqa: SIM115
        self.log_files[name] = log_file
        process = subprocess.Popen(
            [sys.executable, *args],
            stdout=subprocess.PIPE if stdout_pipe else log_file,
            stderr=log_file,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "ZENOH_RUNTIME": self.runtime[role]},
            start_new_session=True,  # Ctrl-C reaches the launcher only; it shuts down in order
            text=True,
        )
        self.processes[name] = process
        return process

    def start(self) -> subprocess.Popen:
        cfg = str(self.config_file)
        world = self._start(
            "world",
            [
                "-m",
                "world",
                "--config",
                cfg,
                "--listen",
                self.endpoint,
                "--ready-timeout",
                str(self.options.ready_timeout),
            ],
            stdout_pipe=True,
        )
        self._start(
            "recorder",
            ["-m", "recorder", "--config", cfg, "--connect", self.connect, "--out", str(self.out)],
        )
        for i in range(self.config.n_agents):
            self._start(
                f"agent-{i}",
                [
                    "-m",
                    "agents",
                    "--id",
                    str(i),
                    "--run",
                    self.config.run_id,
                    "--config",
                    cfg,
                    "--connect",
                    self.connect,
                ],
            )
        return world

    def stop(self, timeout: float) -> dict[str, int | None]:
        """SIGTERM to the world first, then to the rest; SIGKILL whatever is left at timeout."""
        deadline = time.monotonic() + timeout
        order = ["world", "recorder"] + [n for n in self.processes if n.startswith("agent-")]
        for name in order:
            process = self.processes.get(name)
            if process is not None and process.poll() is None:
                process.send_signal(signal.SIGTERM)
                if name == "world":
                    _wait(process, min(2.0, deadline - time.monotonic()))
        for process in self.processes.values():
            _wait(process, deadline - time.monotonic())
        for process in self.processes.values():
            if process.poll() is None:
                process.kill()
                process.wait()
        self.close_files()
        return {name: p.returncode for name, p in self.processes.items()}

    def wait_all(self, timeout: float) -> dict[str, int | None]:
        """Wait for every process to leave by itself; stop the stragglers."""
        deadline = time.monotonic() + timeout
        for process in self.processes.values():
            _wait(process, deadline - time.monotonic())
        return self.stop(max(0.5, deadline - time.monotonic()))

    def close_files(self) -> None:
        for f in self.log_files.values():
            f.close()


def _compile_packages() -> None:
    """Byte-compile the project once, so that N processes starting at once do not compile
    it N times (where PYTHONDONTWRITEBYTECODE is set, that is about 50 ms a process)."""
    for package in ("agents", "bus", "world", "recorder"):
        spec = importlib.util.find_spec(package)
        for location in (spec.submodule_search_locations or []) if spec else []:
            compileall.compile_dir(location, quiet=1)


def _wait(process: subprocess.Popen, timeout: float) -> None:
    try:
        process.wait(timeout=max(0.0, timeout))
    except subprocess.TimeoutExpired:
        pass


def run_swarm(
    config: RunConfig, out: str | Path, options: SwarmOptions | None = None
) -> SwarmResult:
    """Run ``config`` as a swarm of OS processes; the log is written to ``out``."""
    options = options or SwarmOptions()
    launched = time.monotonic()
    swarm = Swarm(config, Path(out), options)
    result = SwarmResult(path=swarm.out, logs=swarm.logs)
    previous = {s: signal.signal(s, _interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    bar = tqdm(total=config.steps, disable=not options.progress, unit="step", mininterval=0.5)
    try:
        world = swarm.start()
        world_log = swarm.log_files["world"]
        started = None
        for line in world.stdout:
            if line.startswith("step "):
                k = int(line.split()[1].split("/")[0])
                bar.update(k - bar.n)
            elif line.strip() == "ready":
                started = time.monotonic()
                result.ready_seconds = started - launched
            else:
                world_log.write(line)
        result.world_status = world.wait()
        if started is not None:
            result.run_seconds = time.monotonic() - started
        result.statuses = swarm.wait_all(options.shutdown_timeout)
    except Interrupted:
        result.interrupted = True
        result.statuses = swarm.stop(options.shutdown_timeout)
        result.world_status = result.statuses.get("world")
    finally:
        bar.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if any(p.poll() is None for p in swarm.processes.values()):
            swarm.stop(0.0)
        swarm.close_files()
    return result
