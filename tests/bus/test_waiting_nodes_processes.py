"""Nodes waiting for a world: Ctrl-C and SIGTERM stop them at once, and a world that
never comes is one line of error, without Zenoh's Rust source paths."""

import signal
import subprocess
import sys
import time

import pytest

from bus.session import free_tcp_port, hub_config, open_session

pytestmark = pytest.mark.processes


def start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *args], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
    )


def wait_for_line(process: subprocess.Popen, text: str, timeout: float = 20.0) -> list[str]:
    """The stderr lines up to the first holding ``text``."""
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = process.stderr.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    pytest.fail(f"no line with {text!r}: {lines}")


def stop_and_check(process: subprocess.Popen, signum: int, waited: list[str]) -> str:
    sent = time.monotonic()
    process.send_signal(signum)
    status = process.wait(timeout=5)
    assert time.monotonic() - sent < 2.0, "did not stop at once"
    rest = process.stderr.read()
    assert status == 128 + signum, waited + [rest]
    assert "Traceback" not in rest and ".rs:" not in rest
    assert len(rest.strip().splitlines()) == 1, rest
    return rest


def agent(endpoint: str, *extra: str) -> list[str]:
    return ["-m", "agents", "--id", "0", "--run", "w", "--connect", endpoint, *extra]


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_an_agent_waiting_for_the_bus_stops_at_once(signum):
    process = start(agent(f"tcp/127.0.0.1:{free_tcp_port()}", "--wait", "60"))
    try:
        waited = wait_for_line(process, "waiting for the bus")
        assert "stopped by" in stop_and_check(process, signum, waited)
    finally:
        process.kill()


def test_an_agent_waiting_for_a_world_stops_at_once():
    port = free_tcp_port()
    with open_session(hub_config(port)):  # a hub, but no world answers world/run
        process = start(agent(f"tcp/127.0.0.1:{port}", "--wait", "60"))
        try:
            waited = wait_for_line(process, "waiting for a world on swarm/w/world/run")
            assert "stopped by SIGTERM" in stop_and_check(process, signal.SIGTERM, waited)
        finally:
            process.kill()


def test_no_world_within_the_wait_is_one_line_without_rust_paths():
    result = subprocess.run(
        [sys.executable, *agent(f"tcp/127.0.0.1:{free_tcp_port()}", "--wait", "0.5")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert "cannot connect to tcp/127.0.0.1:" in lines[-1] and "within 0.5 s" in lines[-1]
    assert ".rs" not in result.stderr and "Traceback" not in result.stderr
