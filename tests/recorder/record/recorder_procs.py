"""Start a world, agents and a recorder as real processes on loopback, for the recorder's tests.

Each test keeps the Popen objects of the processes it started and signals only those.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from agents.runconfig import RunConfig
from bus.session import HUB_RUNTIME, SPOKE_RUNTIME, free_tcp_port


class Procs:
    """The processes of one run, all started by this test."""

    def __init__(self, tmp: Path, config: RunConfig, secret: str | None = None) -> None:
        self.tmp = tmp
        self.config = config
        self.port = free_tcp_port()
        self.connect = f"tcp/127.0.0.1:{self.port}"
        self.config_file = tmp / f"{config.run_id}.json"
        config.to_file(self.config_file)
        self.secret = secret
        self.started: dict[str, subprocess.Popen] = {}
        self.outputs: dict[str, Path] = {}

    def _env(self, role: str, secret: bool) -> dict[str, str]:
        env = {**os.environ, "ZENOH_RUNTIME": HUB_RUNTIME if role == "hub" else SPOKE_RUNTIME}
        env.pop("SWARM_WORLD_SECRET", None)
        if secret and self.secret is not None:
            env["SWARM_WORLD_SECRET"] = self.secret
        return env

    def start(self, name: str, args: list[str], role: str = "spoke", secret: bool = False):
        path = self.tmp / f"{name}.{len(self.started)}.log"
        self.outputs[name] = path
        with open(path, "w") as output:
            process = subprocess.Popen(
                [sys.executable, *args],
                stdout=output,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=self._env(role, secret),
                start_new_session=True,
            )
        self.started[name] = process
        return process

    def world(self, *extra: str):
        args = ["-m", "world", "--config", str(self.config_file)]
        args += ["--listen", self.connect, "--quiet", *extra]
        return self.start("world", args, role="hub", secret=True)

    def recorder(self, out: Path, *extra: str, name: str = "recorder"):
        args = ["-m", "recorder", "--config", str(self.config_file), "--connect", self.connect]
        return self.start(name, [*args, "--out", str(out), *extra], secret=True)

    def agents(self):
        for i in range(self.config.n_agents):
            args = ["-m", "agents", "--id", str(i), "--run", self.config.run_id]
            args += ["--config", str(self.config_file), "--connect", self.connect]
            self.start(f"agent-{i}", args)

    def output(self, name: str) -> str:
        return self.outputs[name].read_text()

    def wait(self, name: str, timeout: float = 30.0) -> int:
        try:
            return self.started[name].wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{name} still running after {timeout} s:\n{self.output(name)}"
            ) from None

    def signal(self, name: str, signum: int) -> None:
        self.started[name].send_signal(signum)

    def close(self) -> None:
        """SIGTERM, then SIGKILL, to whatever this test started and is still running."""
        for process in self.started.values():
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 5
        for process in self.started.values():
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def run_once(tmp: Path, config: RunConfig, name: str, *recorder_args: str, secret=None) -> Path:
    """One whole run (world, recorder, agents) to its end; the recorder's log path."""
    out = tmp / f"{name}.mcap"
    procs = Procs(tmp, config, secret)
    try:
        procs.world()
        procs.recorder(out, *recorder_args)
        procs.agents()
        assert procs.wait("world", 60) == 0, procs.output("world")
        assert procs.wait("recorder", 20) == 0, procs.output("recorder")
    finally:
        procs.close()
    return out
