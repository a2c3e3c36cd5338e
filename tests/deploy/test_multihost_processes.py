"""One swarm over several hosts: Linux network namespaces joined by a bridge (netns.py).

The world and the recorder run on one host, the ten agents on two others; the nodes
are the ones a single-host run starts, with routable addresses and nothing else
changed, so the lockstep log must be the loopback run's, world state for world state.
Then the same run through a Zenoh router with the documented deploy/multihost/*.json5
configurations. Skipped, with the reason, where namespaces cannot be made.
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for

from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from deploy.multihost.lan import Lan, LanError, Placement, run_across, unavailable
from deploy.swarm import SwarmOptions, run_swarm
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

MULTIHOST = Path(__file__).resolve().parents[2] / "deploy" / "multihost"
N = 10
PORT = 7447  # each namespace has its own ports: a fixed one is free
WORLD, A, B, ROUTER = "10.77.0.1", "10.77.0.2", "10.77.0.3", "10.77.0.10"

# the README's heart run, with the project's link emulation standing in for the network
# the kernel cannot emulate (no netem): one step of delay and 1 % loss each way, seeded
CONFIG = RunConfig(
    run_id="t",
    n_agents=N,
    method=2,
    beta="achievement-decrease",
    alpha=0.1,
    shape={"kind": "builtin", "name": "heart"},
    steps=1000,
    seed=5,
    links=LinkTable.from_options(N, latency=0.005, dropout=0.01).to_wire(),
)


@pytest.fixture
def namespaces():
    """Skip, printing the reason, where network namespaces cannot be made."""
    reason = unavailable()
    if reason is not None:
        print(f"skipped: {reason}")
        pytest.skip(reason)


@pytest.fixture
def lan(namespaces):
    """The hosts world (world and recorder), agents-a, agents-b and router, on a /24."""
    hosts = {"world": WORLD, "agents-a": A, "agents-b": B, "router": ROUTER}
    try:
        made = Lan(hosts).__enter__()
    except LanError as exc:
        print(f"skipped: network namespaces cannot be made here: {exc}")
        pytest.skip(f"network namespaces cannot be made here: {exc}")
    yield made
    made.close()
    assert made.exists() == [], "namespaces left behind"


def agent_host(i: int) -> str:
    return "agents-a" if i < N // 2 else "agents-b"


def channels(log):
    """Every channel but the events (their details name wall-clock figures) and world/run
    (the same configuration, its link table's keys in another order): (log time, bytes)."""
    skip = {keys.event("t"), keys.world_run("t"), "/events"}
    out: dict[str, list] = {}
    for m in log.messages:
        if m.topic not in skip:
            out.setdefault(m.topic, []).append((m.log_time, m.data))
    return out


@pytest.fixture(scope="module")
def loopback(tmp_path_factory):
    """The same run on loopback, by the launcher."""
    out = tmp_path_factory.mktemp("loopback") / "loopback.mcap"
    result = run_swarm(CONFIG, out, SwarmOptions(progress=False))
    assert result.world_status == 0, (result.logs / "world.log").read_text()
    return read_log(out)


def check_run(outcome, out, loopback):
    world_log = (outcome.logs / "world.log").read_text()
    assert outcome.world_status == 0, world_log
    assert outcome.summary["outcome"] == "complete", outcome.summary
    assert set(outcome.statuses.values()) == {0}, outcome.statuses
    log = read_log(out)
    assert not log.truncated
    states = [m.data for m in log.on(keys.world_state("t"))]
    assert len(states) == CONFIG.steps + 1
    assert states == [m.data for m in loopback.on(keys.world_state("t"))]  # bit for bit
    assert channels(log) == channels(loopback)
    links = outcome.summary["links"]
    assert links["down"]["dropped"] > 0 and links["up"]["dropped"] > 0  # the emulation acted
    d = [p.d for p in evaluate_log(log, effort=0.2).scores]
    assert np.mean(d[-3:]) < 10.0 < d[0], d  # it forms: d 40 -> about 4.5
    return log


def test_lan_reaches_across_namespaces(lan, tmp_path):
    """The bridge joins the hosts: a listener on the world host is reachable from an
    agent host at its routable address, and not on the agent host's own loopback."""
    log_file = open(tmp_path / "listener.log", "w")  # noqa: SIM115
    code = f"import socket,time\ns=socket.create_server(('{WORLD}',{PORT}))\ntime.sleep(60)\n"
    lan.spawn("world", ["python3", "-c", code], log_file, {})
    wait_for(lambda: lan.reachable("agents-a", WORLD, PORT), "the world host's port")
    assert not lan.reachable("agents-b", "127.0.0.1", PORT)
    lan.stop_processes()
    log_file.close()


def test_swarm_across_three_hosts_is_the_loopback_run(lan, tmp_path, loopback):
    """World and recorder on one host, agents 0-4 and 5-9 on two others, all on the
    world's routable address: the log is the loopback run's and the swarm forms."""
    connect = ["--connect", f"tcp/{WORLD}:{PORT}"]
    placement = Placement(
        world=("world", ["--listen", f"tcp/{WORLD}:{PORT}"]),
        recorder=("world", connect),
        agents={i: (agent_host(i), connect) for i in range(N)},
    )
    out = tmp_path / "hosts.mcap"
    check_run(run_across(lan, CONFIG, out, placement), out, loopback)


def test_swarm_through_a_router_with_the_documented_configurations(lan, tmp_path, loopback):
    """deploy/multihost/*.json5 as documented: a router host joins the world host and the
    agent hosts, the agents connect to the router only and ask the world for the run
    configuration (agent hosts share no files with the world's); the run is the loopback
    run. The world listens on its own loopback only: the router is the agents' one way in."""
    zc = "--zenoh-config"
    placement = Placement(
        world=("world", [zc, str(MULTIHOST / "world-host.json5")]),
        recorder=("world", [zc, str(MULTIHOST / "recorder.json5")]),
        agents={i: (agent_host(i), [zc, str(MULTIHOST / "agent-host.json5")]) for i in range(N)},
        extra={
            "router": (
                "router",
                ["-m", "deploy.multihost.router", zc, str(MULTIHOST / "router.json5")],
            )
        },
        agents_ask_world=True,
    )
    out = tmp_path / "router.mcap"
    check_run(run_across(lan, CONFIG, out, placement), out, loopback)


def test_router_command_refuses_a_bad_endpoint_by_name():
    done = subprocess.run(
        [sys.executable, "-m", "deploy.multihost.router", "--listen", "tcp/nowhere"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert "tcp/nowhere" in done.stderr


def test_namespaces_go_when_their_maker_is_stopped_by_sigterm(namespaces):
    """A process holding a Lan (and a process in it) gets SIGTERM: the namespaces go."""
    code = (
        "import sys, time\n"
        "from deploy.multihost.lan import Lan\n"
        "with Lan({'x': '10.77.1.1', 'y': '10.77.1.2'}) as lan:\n"
        "    lan.spawn('x', ['sleep', '60'], sys.stderr, {})\n"
        "    print(' '.join([lan.switch, *lan.ns.values()]), flush=True)\n"
        "    time.sleep(60)\n"
    )
    maker = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        names = maker.stdout.readline().split()
        assert len(names) == 3, names
        assert set(names) <= {p.name for p in Path("/run/netns").iterdir()}
        maker.send_signal(signal.SIGTERM)
        assert maker.wait(timeout=30) == 143
        assert not set(names) & {p.name for p in Path("/run/netns").iterdir()}
    finally:
        if maker.poll() is None:
            maker.kill()
            maker.wait()
