"""Hosts on one machine: Linux network namespaces joined by veth pairs and a bridge.

``Lan`` makes one namespace per host and a switch namespace holding the bridge (nothing
is added to the root namespace), names them uniquely for this process (``mh<pid>-<tag>-``)
and deletes exactly those at the end, whatever happens. ``unavailable`` says why
namespaces cannot be made here (not root, no ``ip``, the kernel refuses), for a skip.
The kernel has no netem: delay and loss come from the project's own link emulation.
"""

from __future__ import annotations

import argparse
import atexit
import ipaddress
import os
import re
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from agents.runconfig import RunConfig
from bus.cli import plain_doc
from bus.session import HUB_RUNTIME, SPOKE_RUNTIME
from bus.signing import SECRET_ENV, new_secret
from bus.stopflag import signal_status
from deploy.children import spawn
from world.stdout import LineKind, parse_line

PREFIX = 24  # every host's address is in one /24


class LanError(RuntimeError):
    """An `ip` command failed while the namespaces were being made."""


def _ip(*args: str) -> None:
    done = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if done.returncode != 0:
        raise LanError(f"ip {' '.join(args)}: {done.stderr.strip() or done.returncode}")


def unavailable() -> str | None:
    """Why namespaces cannot be made on this machine, or None if they can."""
    if sys.platform != "linux":
        return f"network namespaces are Linux only (this is {sys.platform})"
    if os.geteuid() != 0:
        return "making network namespaces needs root (euid is not 0)"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2) on PATH"
    return None


_NAME_RE = re.compile(r"[a-z0-9][a-z0-9-]{0,19}")


def check_hosts(hosts: Mapping[str, str]) -> None:
    """LanError unless ``hosts`` maps short names to distinct IPv4 addresses of one /24."""
    if not hosts:
        raise LanError("name at least one host")
    addresses = set()
    for name, address in hosts.items():
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            raise LanError(f"host name must be 1-20 of a-z, 0-9 and '-', got {name!r}")
        try:
            ip = ipaddress.IPv4Address(address)
        except (ipaddress.AddressValueError, TypeError):
            raise LanError(f"host {name}: not an IPv4 address: {address!r}") from None
        addresses.add(ip)
    if len(addresses) != len(hosts):
        raise LanError(f"two hosts share an address: {dict(hosts)}")
    if len({ipaddress.IPv4Network(f"{ip}/{PREFIX}", strict=False) for ip in addresses}) != 1:
        raise LanError(f"the hosts' addresses are not in one /{PREFIX}: {dict(hosts)}")


def _exit_on_term(signum: int, _frame: object) -> None:
    raise SystemExit(signal_status(signum))


class Lan:
    """Hosts ``{name: address}`` on one bridged /24, each its own network namespace."""

    def __init__(self, hosts: Mapping[str, str]) -> None:
        check_hosts(hosts)
        self.tag = f"mh{os.getpid()}-{secrets.token_hex(2)}"
        self.hosts = dict(hosts)
        self.switch = f"{self.tag}-sw"
        self.ns = {name: f"{self.tag}-{name}" for name in self.hosts}
        self.made: list[str] = []  # the namespaces this Lan created, deleted by close()
        self.processes: list[subprocess.Popen] = []
        self._previous_term: object = None

    def __enter__(self) -> Lan:
        atexit.register(self.close)
        # SIGTERM would end the process without cleaning up: make it an exit that does
        if (
            threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
        ):
            self._previous_term = signal.signal(signal.SIGTERM, _exit_on_term)
        try:
            self._make()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _make(self) -> None:
        _ip("netns", "add", self.switch)
        self.made.append(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for index, (name, address) in enumerate(self.hosts.items()):
            ns = self.ns[name]
            _ip("netns", "add", ns)
            self.made.append(ns)
            port = f"p{index}"  # the switch's end; names are per namespace
            _ip("-n", self.switch, "link", "add", port, "type", "veth", "peer", "name", "eth0",
                "netns", ns)  # fmt: skip
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{address}/{PREFIX}", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")

    def spawn(
        self,
        host: str,
        argv: Sequence[str],
        log_file: IO,
        env: Mapping[str, str],
        *,
        stdout_pipe: bool = False,
    ) -> subprocess.Popen:
        """Start ``argv`` on ``host`` (``ip netns exec`` execs it: the pid is the process's)."""
        process = spawn(["ip", "netns", "exec", self.ns[host], *argv], log_file, dict(env),
                        stdout_pipe=stdout_pipe)  # fmt: skip
        self.processes.append(process)
        return process

    def reachable(self, host: str, address: str, port: int) -> bool:
        """True if a TCP connection from ``host`` to ``address:port`` is accepted."""
        probe = (
            "import socket,sys\n"
            f"s=socket.create_connection(({address!r},{port}),timeout=1)\n"
            "s.close()\n"
        )
        done = subprocess.run(["ip", "netns", "exec", self.ns[host], sys.executable, "-c", probe],
                              capture_output=True, timeout=30)  # fmt: skip
        return done.returncode == 0

    def stop_processes(self, timeout: float = 5.0) -> None:
        """SIGTERM to every process started here that still runs, SIGKILL at the deadline."""
        for process in self.processes:
            if process.poll() is None:
                process.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for process in self.processes:
            try:
                process.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()

    def close(self) -> None:
        """Stop the processes, then delete the namespaces this Lan made (and only those)."""
        self.stop_processes()
        while self.made:
            ns = self.made.pop()
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
        atexit.unregister(self.close)
        if (
            self._previous_term is not None
            and threading.current_thread() is threading.main_thread()
        ):
            signal.signal(signal.SIGTERM, self._previous_term)
            self._previous_term = None

    def exists(self) -> list[str]:
        """Those of this Lan's namespaces that still exist."""
        run = Path("/run/netns")
        names = {p.name for p in run.glob("*")} if run.is_dir() else set()
        return sorted(n for n in (self.switch, *self.ns.values()) if n in names)


@dataclass
class Placement:
    """Which host runs which node, and each node's bus options (``--connect`` etc.)."""

    world: tuple[str, list[str]]  # (host, bus options)
    recorder: tuple[str, list[str]]
    agents: dict[int, tuple[str, list[str]]]
    extra: dict[str, tuple[str, list[str]]] = field(default_factory=dict)  # name: (host, argv)
    # the agents ask the world for the run configuration (hosts that share no files)
    agents_ask_world: bool = False


@dataclass
class Outcome:
    world_status: int | None
    summary: dict | None
    statuses: dict[str, int | None]
    logs: Path


def run_across(lan: Lan, config: RunConfig, out: Path, placement: Placement,
               timeout: float = 300.0) -> Outcome:  # fmt: skip
    """One run with its nodes on the hosts of ``placement``; the world's summary line.

    The extra processes (a router) start first, then the world, the recorder and the
    agents, as the launcher starts them; the world's stdout is read to its end."""
    logs = out.parent / f"{out.stem}.logs"
    logs.mkdir(parents=True, exist_ok=False)
    run_file = logs / "run.json"
    config.to_file(run_file)
    env = {k: v for k, v in os.environ.items() if k != SECRET_ENV}
    secret = new_secret()
    files: dict[str, IO] = {}
    procs: dict[str, subprocess.Popen] = {}

    def start(name: str, host: str, argv: list[str], extra_env: dict, **kw) -> subprocess.Popen:
        files[name] = open(logs / f"{name}.log", "w", encoding="utf-8", buffering=1)  # noqa: SIM115
        procs[name] = lan.spawn(host, argv, files[name], {**env, **extra_env}, **kw)
        return procs[name]

    py = sys.executable
    try:
        for name, (host, argv) in placement.extra.items():
            start(name, host, [py, *argv], {})
        host, bus = placement.world
        world_env = {SECRET_ENV: secret, "ZENOH_RUNTIME": HUB_RUNTIME}
        world = start("world", host, [py, "-m", "world", "--config", str(run_file), *bus],
                      world_env, stdout_pipe=True)  # fmt: skip
        host, bus = placement.recorder
        start("recorder", host, [py, "-m", "recorder", "--config", str(run_file), "--out",
              str(out), *bus], {SECRET_ENV: secret, "ZENOH_RUNTIME": SPOKE_RUNTIME})  # fmt: skip
        for i, (host, bus) in sorted(placement.agents.items()):
            argv = [py, "-m", "agents", "--id", str(i), "--run", config.run_id, *bus]
            if not placement.agents_ask_world:
                argv += ["--config", str(run_file)]
            start(f"agent-{i}", host, argv, {"ZENOH_RUNTIME": SPOKE_RUNTIME})
        summary = None
        deadline = time.monotonic() + timeout
        for line in world.stdout:  # ends when the world exits
            files["world"].write(line)
            said = parse_line(line)
            if said.kind is LineKind.SUMMARY:
                summary = said.summary
            if time.monotonic() > deadline:
                break
        try:
            world_status = world.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            world_status = None
        # the recorder and the agents leave by themselves once the world has gone
        statuses = {}
        for name, process in procs.items():
            if name in placement.extra:
                continue
            try:
                statuses[name] = process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                statuses[name] = None
        return Outcome(world_status, summary, statuses, logs)
    finally:
        lan.stop_processes()
        for f in files.values():
            f.close()


def main(argv: Sequence[str] | None = None) -> int:
    """The command line: help, or with --check whether namespaces can be made here."""
    parser = argparse.ArgumentParser(
        prog="python deploy/multihost/lan.py",
        description=plain_doc(__doc__)
        + "\n\nA library: tests/deploy/test_multihost_processes.py and "
        "benchmarks/bench_scale.py run\nswarms across such hosts with it. On its own it "
        "checks this machine.",
        epilog="Exit status: 0; with --check, 1 if namespaces cannot be made here.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="say whether network namespaces can be made on this machine, and if not why",
    )
    args = parser.parse_args(argv)
    if not args.check:
        parser.print_help()
        return 0
    why = unavailable()
    print(why or "network namespaces can be made here")
    return 0 if why is None else 1


if __name__ == "__main__":
    sys.exit(main())
