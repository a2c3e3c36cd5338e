"""A swarm on loopback under a forged far-future reading: the agent refuses it, answers
every real reading, and says what it refused (10.8)."""

import subprocess
import sys
import threading
import time

import pytest
import zenoh
from conftest import agent_command

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Sensor, WorldState
from bus.session import free_tcp_port, guest_config
from bus.shell import open_when_ready

pytestmark = pytest.mark.processes

RUN = "window"
STEPS = 300


def test_a_forged_far_future_reading_leaves_the_run_whole(tmp_path):
    RunConfig(run_id=RUN, n_agents=2, steps=STEPS).to_file(tmp_path / "run.json")
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    world = subprocess.Popen(
        [sys.executable, "-m", "world", "--config", str(tmp_path / "run.json"),
         "--listen", endpoint, "--no-recorder", "--quiet"],
        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    agents = [
        subprocess.Popen(
            agent_command(i, RUN, endpoint),
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for i in range(2)
    ]
    try:
        # the forger has the guest id: the hub admits its puts as a node's (docs/architecture.md)
        with open_when_ready(guest_config(port, RUN), 30) as session:
            step = [-1]
            seen = threading.Event()

            def on_state(sample: zenoh.Sample) -> None:
                step[0] = WorldState.decode(sample.payload.to_bytes()).k
                if step[0] >= 20:
                    seen.set()

            states = session.declare_subscriber(keys.world_state(RUN), on_state)
            forger = session.declare_publisher(keys.sensor(RUN, 0))
            deadline = time.monotonic() + 30
            while not (forger.matching_status.matching and seen.is_set()):
                assert time.monotonic() < deadline, "the run did not reach step 20"
                time.sleep(0.01)
            assert step[0] < STEPS - 50, "the run was over before the forged reading"
            forged = Sensor(10**12, 0.0, (1.0, 0.0), None, 0.0, 0.25)
            forger.put(forged.encode())
            states.undeclare()
            forger.undeclare()
        assert world.wait(timeout=60) == 0, world.stderr.read()
        logs = []
        for agent in agents:
            assert agent.wait(timeout=20) == 0
            logs.append(agent.stderr.read())
        assert f"answered {STEPS} readings, last k = {STEPS - 1}" in logs[0], logs[0]
        assert "future-step: 1" in logs[0], logs[0]
        assert f"answered {STEPS} readings" in logs[1]
    finally:
        for p in (world, *agents):
            if p.poll() is None:
                p.kill()
