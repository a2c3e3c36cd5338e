"""The agent node as a robot runs it: no configuration file, only a world on the bus."""

import subprocess
import sys

import pytest
from conftest import agent_command

from agents.runconfig import RunConfig
from bus.session import free_tcp_port

pytestmark = pytest.mark.processes


def test_an_agent_without_a_config_file_asks_the_world(tmp_path):
    config = RunConfig(run_id="robot", n_agents=2, method=2, steps=50)
    config.to_file(tmp_path / "run.json")
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    world = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "world",
            "--config",
            str(tmp_path / "run.json"),
            "--listen",
            endpoint,
            "--no-recorder",
            "--quiet",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    agents = [
        subprocess.Popen(agent_command(i, "robot", endpoint), stderr=subprocess.PIPE, text=True)
        for i in range(2)
    ]
    try:
        assert world.wait(timeout=30) == 0, world.stderr.read()
        for agent in agents:
            assert agent.wait(timeout=10) == 0
            assert "answered 50 readings, last k = 49" in agent.stderr.read()
    finally:
        for p in (world, *agents):
            if p.poll() is None:
                p.kill()


def test_bad_agent_arguments_exit_2(tmp_path, capsys):
    from agents.__main__ import parse

    for args, message in (
        (["--id", "-1", "--run", "r"], "--id"),
        (["--id", "0", "--run", "r", "--connect", "nowhere"], "endpoint"),
        (["--id", "0", "--run", "r", "--config", str(tmp_path / "missing.json")], "cannot read"),
        (["--id", "0"], "--run"),
    ):
        with pytest.raises(SystemExit) as exit_:
            parse(args)
        assert exit_.value.code == 2, args
        assert message in capsys.readouterr().err, args
