"""The multi-process swarm: real world, recorder and agent processes on loopback Zenoh."""

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Event, Telemetry, WorldState, pack
from bus.runconfig import BETA_STRATEGIES, RunConfig
from bus.session import spoke_config
from bus.shell import open_when_ready
from deploy.inproc import run_inproc
from deploy.swarm import SwarmOptions, run_swarm
from recorder.log import read_log
from recorder.metric import evaluate_log

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"


def swarm(tmp_path, name="swarm.mcap", **kwargs):
    config = RunConfig(run_id=kwargs.pop("run_id", "t"), **kwargs)
    result = run_swarm(config, tmp_path / name, SwarmOptions(progress=False))
    assert result.world_status == 0, (
        tmp_path / f"{Path(name).stem}.logs" / "world.log"
    ).read_text()
    assert set(result.statuses.values()) == {0}, result.statuses
    return config, read_log(tmp_path / name)


def states(log):
    s = log.states()
    return np.array([x.pos for x in s]), [x.alive for x in s], [x.last_cmd for x in s]


CASES = [(n, 1, "constant") for n in (3, 10)] + [
    (n, 2, b) for n in (3, 10) for b in BETA_STRATEGIES
]


@pytest.mark.parametrize(("n", "method", "beta"), CASES)
def test_lockstep_matches_inproc_bit_for_bit(tmp_path, n, method, beta):
    config, log = swarm(tmp_path, n_agents=n, method=method, beta=beta, steps=150, seed=5)
    run_inproc(config, tmp_path / "inproc.mcap")
    pos, alive, last = states(log)
    ref_pos, ref_alive, ref_last = states(read_log(tmp_path / "inproc.mcap"))
    assert pos.shape == (151, n, 2)
    assert np.array_equal(pos, ref_pos)  # bit for bit
    assert alive == ref_alive and last == ref_last


def test_recorder_loses_nothing_and_keeps_order(tmp_path):
    n, steps = 5, 300
    _, log = swarm(tmp_path, n_agents=n, method=2, steps=steps)
    counts = Counter(m.topic for m in log.messages)
    assert counts[keys.world_state("t")] == steps + 1
    for i in range(n):
        for key in (keys.sensor("t", i), keys.cmd("t", i), keys.telemetry("t", i)):
            assert counts[key] == steps, key
        assert [Command.decode(m.data).k for m in log.on(keys.cmd("t", i))] == list(range(steps))
        assert [Telemetry.decode(m.data).k for m in log.on(keys.telemetry("t", i))] == list(
            range(steps)
        )
    assert [WorldState.decode(m.data).k for m in log.on(keys.world_state("t"))] == list(
        range(steps + 1)
    )
    kinds = [Event.decode(m.data).kind for m in log.on(keys.event("t"))]
    assert kinds[0] == "run-start" and kinds[-1] == "run-end"
    assert not log.truncated


def decoded(log):
    """Every message's decoded content, per topic, in order (log times differ run to run)."""
    out = {}
    for m in log.messages:
        if m.topic.endswith("/event"):
            continue
        out.setdefault(m.topic, []).append(m.data)
    return out


def test_seeded_dropout_gives_identical_logs_and_a_worse_formation(tmp_path):
    lossy = LinkTable.from_options(3, dropout=0.3).to_wire()
    cfg = dict(n_agents=3, method=1, steps=1000, seed=2)
    _, a = swarm(tmp_path, "a.mcap", links=lossy, **cfg)
    _, b = swarm(tmp_path, "b.mcap", links=lossy, **cfg)
    assert decoded(a) == decoded(b)
    assert sum(1 for m in a.on(keys.sensor("t", 0))) < 0.8 * 1000
    _, clean = swarm(tmp_path, "c.mcap", **cfg)
    lossy_d = [p.d for p in evaluate_log(a).scores]
    clean_d = [p.d for p in evaluate_log(clean).scores]
    assert np.mean(lossy_d[-3:]) > 1.5 * np.mean(clean_d[-3:])


def test_realtime_uplink_latency_delays_commands_by_two_ticks(tmp_path):
    cfg = dict(n_agents=3, method=1, steps=60, clock="realtime", rate=20.0, dt=0.05)
    _, fast = swarm(tmp_path, "fast.mcap", **cfg)
    late_links = LinkTable(
        down=LinkTable.uniform(3).down, up=LinkTable.from_options(3, latency=0.1).up
    ).to_wire()
    _, slow = swarm(tmp_path, "slow.mcap", links=late_links, **cfg)
    for log, lag in ((fast, 1), (slow, 3)):
        for state in log.states()[10:]:
            assert set(state.last_cmd) == {state.k - lag}, (state.k, state.last_cmd)


def test_realtime_ticks_hold_their_period(tmp_path):
    _, log = swarm(tmp_path, n_agents=30, method=1, steps=200, clock="realtime", rate=20.0, dt=0.05)
    t = np.array([s.t for s in log.states()])
    period = np.diff(t) * 1000.0
    assert np.percentile(np.abs(period - 50.0), 99) < 2.0, np.sort(period)[-10:]


def test_a_killed_agent_is_noticed_within_a_step(tmp_path):
    out = tmp_path / "kill.mcap"
    launcher = start_launcher("kill", out, agents=4)
    try:
        victim = wait_for_pid("agents --id 2 --run kill", timeout=20)
        time.sleep(1.5)
        os.kill(victim, signal.SIGKILL)
        time.sleep(1.0)
        launcher.send_signal(signal.SIGINT)
        stdout, stderr = launcher.communicate(timeout=10)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert "interrupted" in stdout, stderr
    assert not pgrep("--run kill"), "processes left behind"
    log = read_log(out)
    lost = [Event.decode(m.data) for m in log.on(keys.event("kill"))]
    lost = [e for e in lost if e.kind == "agent-lost"]
    assert [e.agent for e in lost] == [2]
    states = log.states()
    last_answer = max(Command.decode(m.data).k for m in log.on(keys.cmd("kill", 2)))
    assert lost[0].k <= last_answer + 2  # noticed at the next step boundary
    after = [s for s in states if s.k > lost[0].k]
    assert after and all(not s.alive[2] for s in after)
    assert all(s.alive[0] and s.alive[1] and s.alive[3] for s in after)
    assert len({s.pos[2] for s in after}) == 1  # the rover stands still
    assert len({s.pos[0] for s in after}) == len(after)  # the others go on
    assert all(math.isfinite(v) for s in states for p in s.pos for v in p)


def start_launcher(run_id, out, agents, *extra):
    """run_swarm.py in the background for a long lockstep run."""
    return subprocess.Popen(
        [
            sys.executable,
            str(RUN_SWARM),
            "--agents",
            str(agents),
            "--steps",
            "100000",
            "--run-id",
            run_id,
            "--out",
            str(out),
            "--no-progress",
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_a_paused_world_loses_no_agent(tmp_path):
    """A world paused longer than the step timeout (a machine that stalls) finds every
    answer waiting when it resumes: it records a stall and loses no agent. The timeout
    starts again with each answer, so a slow bus is waited for too."""
    out = tmp_path / "stall.mcap"
    launcher = start_launcher("stall", out, 3, "--step-timeout", "0.3")
    try:
        wait_for_pid("agents --id 2 --run stall", timeout=20)
        world = wait_for_pid("world --config .*stall", timeout=5)
        time.sleep(1.5)
        # the world keeps a Zenoh tx thread (it must drain while its rx blocks); agents not
        assert "tx-0" in thread_names(world)
        assert "tx-0" not in thread_names(pgrep("agents --id 0 --run stall")[0])
        os.kill(world, signal.SIGSTOP)
        time.sleep(1.5)
        os.kill(world, signal.SIGCONT)
        time.sleep(1.0)
        launcher.send_signal(signal.SIGINT)
        launcher.communicate(timeout=10)
    finally:
        for pid in pgrep("world --config .*stall"):
            os.kill(pid, signal.SIGCONT)
        if launcher.poll() is None:
            launcher.kill()
    log = read_log(out)
    events = [Event.decode(m.data) for m in log.on(keys.event("stall"))]
    assert not [e for e in events if e.kind in ("agent-timeout", "agent-lost")], events
    stalls = [e for e in events if e.kind == "stall"]
    assert len(stalls) == 1 and stalls[0].detail.startswith("step took 1."), stalls
    states = log.states()
    assert states[-1].k > stalls[0].k + 50  # the run went on after it
    assert all(all(s.alive) for s in states)


def thread_names(pid):
    return {p.read_text().strip() for p in Path(f"/proc/{pid}/task").glob("*/comm")}


def pgrep(pattern):
    result = subprocess.run(["pgrep", "-f", pattern], capture_output=True, text=True)
    return [int(p) for p in result.stdout.split()]


def wait_for_pid(pattern, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pids = pgrep(pattern)
        if pids:
            return pids[0]
        time.sleep(0.1)
    raise AssertionError(f"no process matching {pattern!r}")


def test_ctrl_c_shuts_everything_down_within_5_seconds(tmp_path):
    out = tmp_path / "int.mcap"
    launcher = start_launcher("intr", out, agents=5)
    wait_for_pid("agents --id 4 --run intr", timeout=20)
    time.sleep(2.0)
    start = time.monotonic()
    launcher.send_signal(signal.SIGINT)
    stdout, _ = launcher.communicate(timeout=10)
    assert time.monotonic() - start < 5.0
    assert launcher.returncode == 1 and "interrupted" in stdout
    assert not pgrep("--run intr")
    log = read_log(out)
    assert not log.truncated and len(log.states()) > 10


def test_malformed_messages_are_dropped_and_counted(tmp_path):
    """A rogue publisher on the agents' keys: nothing crashes, no NaN reaches the world."""
    config = RunConfig(run_id="rogue", n_agents=3, steps=6000)  # outlasts the rogue
    port = 17000 + os.getpid() % 1000
    result = {}

    def rogue():
        with open_when_ready(spoke_config(port, mode="client"), timeout=30) as session:
            # the world's states flow once every process is on the bus; unlike run-start,
            # they cannot all go by before this subscriber is in place
            states = session.declare_subscriber(keys.world_state("rogue"))
            deadline = time.monotonic() + 30
            while states.try_recv() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            states.undeclare()
            time.sleep(0.3)  # a fresh client learns where the subscribers are before it puts
            for payload in (
                b"\xc1garbage",
                pack({"k": 5, "v": [math.nan, 0.0]}),
                pack({"k": "x"}),
                pack({"k": 1, "v": [1e308, 0.0]}),
            ):
                for i in range(3):
                    session.put(keys.cmd("rogue", i), payload)
                    session.put(keys.sensor("rogue", i), payload)
            time.sleep(0.5)
        result["sent"] = True

    thread = threading.Thread(target=rogue)
    thread.start()
    res = run_swarm(
        config,
        tmp_path / "rogue.mcap",
        SwarmOptions(progress=False, endpoint=f"tcp/127.0.0.1:{port}"),
    )
    thread.join()
    assert result.get("sent") and res.world_status == 0 and set(res.statuses.values()) == {0}
    log = read_log(tmp_path / "rogue.mcap")
    states = log.states()
    assert len(states) == config.steps + 1 and all(all(s.alive) for s in states)
    assert all(math.isfinite(v) for s in states for p in s.pos for v in p)
    events = [Event.decode(m.data) for m in log.on(keys.event("rogue"))]
    drops = {e.kind: e.detail for e in events if e.kind.endswith("drops")}
    assert "world-drops" in drops and "non-finite" in drops["world-drops"]
    assert "decode" in drops["world-drops"] and "out-of-range" in drops["world-drops"]
    assert sum(1 for e in events if e.kind == "agent-drops") == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--latency", "0.1,0.2"], "latency"),
        (["--dropout", "1.5"], "dropout"),
        (["--jitter", "-0.1"], "jitter"),
        (["--latency", "abc"], "latency"),
        (["--link-config", "missing.json"], "missing.json"),
        (["--endpoint", "tcp/localhost"], "--endpoint"),
        (["--rate", "0"], "--rate"),
        (["--clock", "sometimes"], "invalid choice"),
        (["--step-timeout", "0"], "step_timeout"),
        (["--inproc", "--clock", "realtime"], "lockstep only"),
    ],
)
def test_swarm_bad_values_exit_2_before_anything_starts(tmp_path, args, message):
    result = subprocess.run(
        [sys.executable, str(RUN_SWARM), "--agents", "3", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert not (tmp_path / "runs").exists()


def test_a_killed_recorder_leaves_a_log_readable_to_its_last_second(tmp_path):
    out = tmp_path / "cut.mcap"
    launcher = start_launcher("cut", out, agents=3)
    try:
        recorder = wait_for_pid("recorder --config", timeout=20)
        time.sleep(3.0)
        killed_at = time.time_ns()
        os.kill(recorder, signal.SIGKILL)
        time.sleep(0.5)
        launcher.send_signal(signal.SIGINT)
        launcher.communicate(timeout=10)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert not pgrep("--run cut")
    log = read_log(out)
    assert log.truncated
    times = [m.log_time for m in log.on(keys.world_state("cut"))]
    assert len(times) > 100
    assert killed_at - times[-1] < 1.5e9  # lost at most the last second and a bit
