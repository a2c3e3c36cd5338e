"""deploy/robot/zenoh-client.json5 stays a configuration an agent on a robot can run with."""

import signal
import time
from pathlib import Path

import pytest
import zenoh
from worldproc import Watcher, WorldProcs

from agents.runconfig import RunConfig
from world.stdout import READY

pytestmark = pytest.mark.processes

CLIENT = Path(__file__).resolve().parents[2] / "deploy" / "robot" / "zenoh-client.json5"
PLACEHOLDER = "tcp/192.168.1.10:7447"  # the world's endpoint as the guide's file names it


def client_file(tmp_path: Path, endpoint: str) -> Path:
    """The guide's file with its one endpoint pointed at this test's world."""
    text = CLIENT.read_text(encoding="utf-8")
    assert text.count(PLACEHOLDER) == 1, "the file must name exactly one world endpoint"
    out = tmp_path / "zenoh-client.json5"
    out.write_text(text.replace(PLACEHOLDER, endpoint), encoding="utf-8")
    return out


def test_the_file_is_client_mode_with_explicit_endpoints_and_no_scouting():
    conf = zenoh.Config.from_file(str(CLIENT))
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("connect/endpoints") == f'["{PLACEHOLDER}"]'
    assert conf.get_json("listen/endpoints") == "[]"
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("scouting/gossip/enabled") == "false"


def test_an_agent_with_the_client_file_runs_against_a_world(tmp_path):
    """One agent started as on a robot (only --zenoh-config, no --connect), the other as
    the launcher starts it: the run completes and both rovers move."""
    cfg = RunConfig(run_id="client", n_agents=2, steps=40)
    p = WorldProcs(tmp_path, cfg, "--no-recorder")
    try:
        p.start_agent(1)
        # as on a robot: no --connect, no --config (it asks the world for the run's)
        client = client_file(tmp_path, p.endpoint)
        args = ["-m", "agents", "--id", "0", "--run", cfg.run_id, "--zenoh-config", str(client)]
        p.agents[0] = p._popen("agent-0", args)
        summary = p.summary()
        assert p.wait_world() == 0, p.world_err()
        assert summary["outcome"] == "complete" and summary["lost"] == [] and summary["moved"]
        assert summary["links"]["per_agent"]["0"]["up"]["sent"] == 40
        assert p.agents[0].wait(timeout=30) == 0
    finally:
        p.close()


def test_a_frozen_robot_agent_is_lost_within_the_files_lease(tmp_path):
    """A robot whose network goes silent (here: its agent frozen, SIGSTOP) is seen as
    gone after the 3 s lease of the file, not Zenoh's default 10 s: agent-lost, and its
    rover stops."""
    cfg = RunConfig(run_id="lease", n_agents=2, steps=400, clock="realtime", rate=20.0)
    p = WorldProcs(tmp_path, cfg, "--no-recorder")
    watcher = Watcher(p.port, cfg.run_id)
    try:
        p.start_agent(1)
        args = ["-m", "agents", "--id", "0", "--run", cfg.run_id, "--zenoh-config",
                str(client_file(tmp_path, p.endpoint))]  # fmt: skip
        p.agents[0] = p._popen("agent-0", args)
        p.wait_line(lambda s: s == READY)
        while watcher.last_k() < 20:
            time.sleep(0.02)
        p.agents[0].send_signal(signal.SIGSTOP)
        frozen = time.monotonic()
        lost = watcher.wait_event("agent-lost", timeout=15)
        took = time.monotonic() - frozen
        print(f"frozen agent lost after {took:.1f} s")
        assert lost.agent == 0 and 2.0 < took < 8.0, took
    finally:
        if p.agents.get(0) is not None:
            p.agents[0].send_signal(signal.SIGCONT)
        watcher.close()
        p.close()
