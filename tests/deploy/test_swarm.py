"""The multi-process swarm: real world, recorder and agent processes on loopback Zenoh.

One multi-process case per behaviour. What holds for every configuration alike (each
beta strategy, estimator and seed) is checked in-process in test_swarm_equivalence.py.
The tests find the processes they signal in the launcher's ``pids.json`` and watch
the run as a Zenoh client of the world (conftest.py); they never look a process up
by its command line, so another swarm on the machine is never touched.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import (
    DEADLINE,
    Proc,
    StateWatch,
    launcher_exited,
    left_behind,
    logs_dir,
    read_pids,
    wait_for,
    wait_for_processes,
)
from log_compare import assert_matches_inproc

from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Event, Telemetry, WorldState, pack
from bus.session import free_tcp_port, guest_config, open_session
from deploy import run_swarm as run_swarm_cli
from deploy.swarm import SwarmOptions, run_swarm
from recorder.errors import LogError
from recorder.logfile.log import read_log

processes = pytest.mark.processes  # every test here but the command-line checks

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"
INTERRUPTED = 130  # the launcher's status after a clean stop on SIGINT


def swarm(tmp_path, name="swarm.mcap", **kwargs):
    config = RunConfig(run_id=kwargs.pop("run_id", "t"), **kwargs)
    result = run_swarm(config, tmp_path / name, SwarmOptions(progress=False))
    world_log = logs_dir(tmp_path / name) / "world.log"
    assert result.world_status == 0, world_log.read_text()
    assert set(result.statuses.values()) == {0}, result.statuses
    return config, read_log(tmp_path / name)


@processes
def test_lockstep_method_1_matches_inproc_bit_for_bit(tmp_path):
    config, log = swarm(tmp_path, n_agents=3, method=1, steps=150, seed=5)
    assert_matches_inproc(tmp_path, config, log)


@pytest.fixture(scope="module")
def lockstep10(tmp_path_factory):
    """One lockstep swarm of 10 agents, Method 2, shared by the tests that read its log."""
    tmp_path = tmp_path_factory.mktemp("lockstep10")
    kwargs = dict(n_agents=10, method=2, beta="achievement-decrease", steps=300, seed=5)
    config, log = swarm(tmp_path, **kwargs)
    return tmp_path, config, log


@processes
def test_lockstep_method_2_matches_inproc_bit_for_bit(lockstep10):
    assert_matches_inproc(*lockstep10)


@processes
def test_recorder_loses_nothing_and_keeps_order(lockstep10):
    _, config, log = lockstep10
    n, steps = config.n_agents, config.steps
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


@processes
def test_seeded_dropout_over_the_bus_is_the_inproc_run(tmp_path):
    """Link fates are seeded: the lossy swarm drops exactly what the in-process run drops
    (which repeats bit for bit and forms worse: test_swarm_equivalence.py)."""
    lossy = LinkTable.from_options(3, dropout=0.3).to_wire()
    config, log = swarm(tmp_path, n_agents=3, method=1, steps=1000, seed=2, links=lossy)
    assert_matches_inproc(tmp_path, config, log)
    assert sum(1 for _ in log.on(keys.sensor("t", 0))) < 0.8 * 1000


@processes
def test_realtime_holds_its_rate_and_delays_commands_by_their_latency(tmp_path):
    """Agent 1's commands take 0.1 s (two ticks at 20 Hz) to reach the world: its rover
    moves by the command of three ticks before, the others' by that of the tick before.
    On a loaded machine an answer can miss its tick (a longer lag, now and then); a
    delay never comes out shorter. Tick jitter is measured by the benchmarks, not here."""
    n, rate, steps = 10, 20.0, 100
    period = 1.0 / rate
    latency = tuple(0.1 if i == 1 else 0.0 for i in range(n))
    links = LinkTable(
        down=LinkTable.uniform(n).down, up=LinkTable.from_options(n, latency=latency).up
    ).to_wire()
    _, log = swarm(
        tmp_path, n_agents=n, method=1, steps=steps, clock="realtime", rate=rate, dt=period,
        links=links,
    )  # fmt: skip
    run = [s for s in log.states() if 10 <= s.k < steps]
    for i, lag in ((0, 1), (1, 3), (2, 1)):
        lags = Counter(s.k - s.last_cmd[i] for s in run)
        assert min(lags) >= lag, (i, lags)  # never early
        assert lags[lag] >= 0.9 * len(run), (i, lags)
    ticks = [s for s in log.states() if s.k < steps]
    k = np.array([s.k for s in ticks])
    t = np.array([s.t for s in ticks])
    assert np.all(t >= k * period - 1e-3), "a tick came early"
    slope = np.polyfit(k, t, 1)[0]
    assert abs(slope - period) < 0.005 * period, slope  # no drift: ticks keep the rate


# --- runs started with the launcher's command line, signalled by pid --------------------


def agents(n):
    return [f"agent-{i}" for i in range(n)]


@dataclass
class Launch:
    """A launcher started in the background, and what the test knows of its run."""

    launcher: subprocess.Popen
    out: Path
    port: int  # where the world listens
    watch: StateWatch
    seen: dict[str, Proc] = field(default_factory=dict)  # every process met, by name

    @property
    def logs(self) -> Path:
        return logs_dir(self.out)

    def processes(self, names):
        """The named processes, once the launcher's pids.json lists them running."""
        found = wait_for_processes(self.logs, names, self.launcher)
        self.seen.update(found)
        return found

    def interrupt(self):
        """Ctrl-C to the launcher: (stdout, stderr, seconds until every process met had
        exited, seconds until the launcher had)."""
        start = time.monotonic()
        self.launcher.send_signal(signal.SIGINT)
        wait_for(lambda: not left_behind(self.seen.values()), "every process gone",
                 interval=0.01)  # fmt: skip
        children = time.monotonic() - start
        stdout, stderr = self.launcher.communicate(timeout=DEADLINE)
        return stdout, stderr, children, time.monotonic() - start

    def left_behind(self) -> list[Proc]:
        """The run's processes (in pids.json now, or met before) that are still running."""
        procs = dict(self.seen)
        for name, pid in read_pids(self.logs).items():
            if name not in procs or procs[name].pid != pid:  # restarted since
                proc = Proc.of(name, pid)
                if proc is not None:
                    procs[f"{name}@{pid}"] = proc
        return [p for p in procs.values() if p.running()]


@contextmanager
def launched(tmp_path, run_id, n_agents, *extra):
    """run_swarm.py for a long lockstep run, watched as a client of the world's hub."""
    port = free_tcp_port()
    out = tmp_path / f"{run_id}.mcap"
    launcher = subprocess.Popen(
        [
            sys.executable, str(RUN_SWARM), "--agents", str(n_agents), "--steps", "100000",
            "--run-id", run_id, "--out", str(out), "--endpoint", f"tcp/127.0.0.1:{port}",
            "--no-progress", *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    run = None
    try:
        with StateWatch(port, run_id, unless=launcher_exited(launcher)) as watch:
            run = Launch(launcher, out, port, watch)
            yield run
    finally:
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.communicate(timeout=DEADLINE)
            except subprocess.TimeoutExpired:
                launcher.kill()
                launcher.communicate()
        for proc in run.left_behind() if run is not None else []:
            os.kill(proc.pid, signal.SIGCONT)  # a stopped process cannot act on SIGKILL
            os.kill(proc.pid, signal.SIGKILL)


@processes
def test_a_killed_agent_is_noticed_within_a_step(tmp_path):
    with launched(tmp_path, "kill", 4) as run:
        victim = run.processes(["world", "recorder", *agents(4)])["agent-2"]
        run.watch.wait_step(50)
        os.kill(victim.pid, signal.SIGKILL)
        lost = run.watch.wait(lambda s: not s.alive[2], "agent 2 marked lost")
        run.watch.wait_step(lost.k + 20)
        stdout, stderr, *_ = run.interrupt()
        assert run.launcher.returncode == INTERRUPTED, stdout + stderr
        assert not run.left_behind(), "processes left behind"
    log = read_log(run.out)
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


@processes
def test_a_paused_world_loses_no_agent(tmp_path):
    """A world paused longer than the step timeout (a machine that stalls) finds every
    answer waiting when it resumes: it records a stall and loses no agent. The timeout
    starts again with each answer, so a slow bus is waited for too."""
    pause = 1.5
    with launched(tmp_path, "stall", 3, "--step-timeout", "0.3") as run:
        procs = run.processes(["world", "recorder", *agents(3)])
        world = procs["world"]
        run.watch.wait_step(50)
        # the world keeps a Zenoh tx thread (it must drain while its rx blocks); agents not
        assert "tx-0" in world.threads()
        assert "tx-0" not in procs["agent-0"].threads()
        os.kill(world.pid, signal.SIGSTOP)
        try:
            time.sleep(pause)  # the stall itself, not a wait for something
        finally:
            os.kill(world.pid, signal.SIGCONT)
        resumed = run.watch.poll().k
        run.watch.wait_step(resumed + 60)
        run.interrupt()
    log = read_log(run.out)
    events = [Event.decode(m.data) for m in log.on(keys.event("stall"))]
    assert not [e for e in events if e.kind in ("agent-timeout", "agent-lost")], events
    # a loaded machine may add short stalls of its own; the pause is reported once, whole
    stalls = [e for e in events if e.kind == "stall"]
    took = [float(e.detail.removeprefix("step took ").removesuffix(" s")) for e in stalls]
    paused = [(e, s) for e, s in zip(stalls, took) if s >= pause - 0.1]
    assert len(paused) == 1, stalls
    assert paused[0][1] < pause + 10.0, stalls
    states = log.states()
    assert states[-1].k > paused[0][0].k + 50  # the run went on after it
    assert all(all(s.alive) for s in states)


@processes
def test_ctrl_c_shuts_everything_down_within_5_seconds(tmp_path):
    with launched(tmp_path, "intr", 5) as run:
        run.processes(["world", "recorder", *agents(5)])
        run.watch.wait_step(20)
        stdout, stderr, children, launcher = run.interrupt()
        # the launcher's shutdown timeout (5 s) bounds its children's; it then reads the log
        assert children < 5.0 and launcher < 10.0, (children, launcher, stdout + stderr)
        assert run.launcher.returncode == INTERRUPTED, stdout + stderr
        assert not run.left_behind(), "processes left behind"
    log = read_log(run.out)
    assert not log.truncated and len(log.states()) > 10


@processes
def test_a_killed_recorder_leaves_a_log_readable_to_its_last_second(tmp_path):
    with launched(tmp_path, "cut", 3) as run:
        recorder = run.processes(["world", "recorder", *agents(3)])["recorder"]
        run.watch.wait_step(0)

        def flushed():  # the recorder has flushed chunks of states to the file
            try:
                return len(read_log(run.out).states()) > 100
            except LogError:  # not there yet, or no run metadata or state in it yet
                return False

        wait_for(flushed, "100 world states in the log", unless=launcher_exited(run.launcher))
        run.watch.poll()
        killed_at = time.monotonic()
        os.kill(recorder.pid, signal.SIGKILL)
        run.interrupt()
        assert not run.left_behind(), "processes left behind"
    log = read_log(run.out)
    assert log.truncated
    kept = [s.k for s in log.states()]
    assert len(kept) > 100
    # lost at most the last second and a bit: the states older than that are all there
    assert kept[-1] >= run.watch.k_before(killed_at - 1.5), (kept[-1], run.watch.seen[-5:])
    assert kept == list(range(len(kept)))


@processes
def test_malformed_messages_are_dropped_and_counted(tmp_path):
    """A rogue publisher on the agents' keys: nothing crashes, no NaN reaches the world."""
    payloads = (
        b"\xc1garbage",
        pack({"k": 5, "v": [math.nan, 0.0]}),
        pack({"k": "x"}),
        pack({"k": 1, "v": [1e308, 0.0]}),
    )
    reporters = set()

    def on_event(sample: zenoh.Sample) -> None:
        event = Event.decode(sample.payload.to_bytes())
        if event.kind == "agent-drops":
            reporters.add(event.agent)

    with launched(tmp_path, "rogue", 3) as run:
        run.processes(["world", "recorder", *agents(3)])
        run.watch.wait_step(10)
        with open_session(guest_config(run.port, "rogue")) as session:  # admitted
            events = session.declare_subscriber(keys.event("rogue"), on_event)
            publishers = [
                session.declare_publisher(key("rogue", i))
                for i in range(3)
                for key in (keys.cmd, keys.sensor)
            ]
            # a client sends a put only once it knows of a subscriber for it
            wait_for(lambda: all(p.matching_status.matching for p in publishers),
                     "subscribers on every agent key")  # fmt: skip
            for payload in payloads:
                for publisher in publishers:
                    publisher.put(payload)
            wait_for(lambda: reporters == {0, 1, 2}, "agent-drops from every agent")
            for publisher in publishers:
                publisher.undeclare()
            events.undeclare()
        run.watch.wait_step(run.watch.poll().k + 20)
        stdout, stderr, *_ = run.interrupt()
        assert run.launcher.returncode == INTERRUPTED, stdout + stderr
    log = read_log(run.out)
    assert not log.truncated
    states = log.states()
    assert all(all(s.alive) for s in states)
    assert all(math.isfinite(v) for s in states for p in s.pos for v in p)
    events = [Event.decode(m.data) for m in log.on(keys.event("rogue"))]
    drops = {e.kind: e.detail for e in events if e.kind.endswith("drops")}
    assert "world-drops" in drops and "non-finite" in drops["world-drops"]
    assert "decode" in drops["world-drops"] and "out-of-range" in drops["world-drops"]
    assert {e.agent for e in events if e.kind == "agent-drops"} == {0, 1, 2}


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
def test_swarm_bad_values_exit_2_before_anything_starts(
    tmp_path, monkeypatch, capsys, args, message
):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        run_swarm_cli.main(["--agents", "3", *args])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir()), "something was written"
