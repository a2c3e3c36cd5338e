"""A run beside clients of its bus that are none of its nodes (docs/architecture.md,
Isolation): listeners that stop reading, floods, giant messages. Each intruder is a real
Python Zenoh client process (intruder.py) on the world's endpoint; each run is a 5-agent
lockstep swarm that must end exit 0 with the in-process run's log."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import StateWatch, agent_command, launcher_exited, logs_dir, wait_for_processes
from log_compare import assert_matches_inproc

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from bus.session import free_tcp_port
from deploy.inproc import run_inproc
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

INTRUDER = Path(__file__).with_name("intruder.py")
RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"


def agents(n):
    return [f"agent-{i}" for i in range(n)]


def run_beside(tmp_path, *intruders, steps=4000, seconds=12.0, rate=100_000.0, pace=None):
    """A 5-agent lockstep run (run id ``t``, at most ``pace`` steps a second) with
    ``intruders`` (intruder.py modes) on its bus; the run's config, result, its log and
    what each intruder printed."""
    config = RunConfig(run_id="t", n_agents=5, method=2, steps=steps, seed=3)
    port = free_tcp_port()
    procs = [
        subprocess.Popen(
            [sys.executable, str(INTRUDER), mode, str(port), "t", str(seconds), str(rate)],
            stdout=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for mode in intruders
    ]
    try:
        options = SwarmOptions(endpoint=f"tcp/127.0.0.1:{port}", progress=False, pace=pace)
        result = run_swarm(config, tmp_path / "run.mcap", options)
    finally:
        for proc in procs:
            proc.kill()
    said = [proc.communicate()[0].split() for proc in procs]
    return config, result, read_log(tmp_path / "run.mcap"), said


def assert_clean(tmp_path, config, result, log):
    world_log = (result.logs / "world.log").read_text()
    assert result.world_status == 0, world_log
    assert set(result.statuses.values()) == {0}, result.statuses
    assert result.summary["lost"] == [] and result.summary["outcome"] == "complete"
    # Zenoh gives up on a blocked link after 5 s: a stall shows as a step of 5 s or more
    assert result.summary["step_ms"]["max"] < 3000, result.summary["step_ms"]
    assert_matches_inproc(tmp_path, config, log)


def test_listeners_that_stop_reading_cost_the_run_nothing(tmp_path):
    """Stuck 30 s in its callback, reading one sample a second, never reading its channel:
    three such clients on swarm/** at once. Before the Guard one alone stalled a step
    for 5-10 s and lost agents from about step 2,000 of this run."""
    config, result, log, said = run_beside(tmp_path, "stuck", "slow", "deaf", seconds=60)
    assert said[0][:2] == ["connected", "stuck"], said
    assert all(s[:1] == ["connected"] for s in said), said
    assert_clean(tmp_path, config, result, log)


def test_floods_and_giant_messages_cost_the_flooder(tmp_path):
    """Small msgpack maps as fast as one client can put them (asked 100,000 a second, for
    5 s; the 12 s case by hand: docs/architecture.md) on a key no node uses and on agent
    0's cmd key, and 30 messages of 10 MB, at once: refused where they enter the hub.
    Before the Guard the cmd flood alone changed the run's states. The run outlasts the
    floods however fast the machine: 1,600 steps at --pace 100, at least 16 s (flat out,
    it once ended before a flooder had said what it sent)."""
    config, result, log, said = run_beside(
        tmp_path, "flood-key", "flood-cmd", "giant", steps=1600, seconds=5.0, pace=100.0
    )
    sent = [int(s[-1]) for s in said if s[-2:-1] == ["sent"]]
    assert len(sent) == 3 and min(sent[:2]) > 50_000 and sent[2] == 30, said
    assert_clean(tmp_path, config, result, log)
    assert result.summary["rejected"] == {}  # none of it reached the world


def test_a_second_process_with_an_agents_index_is_refused(tmp_path):
    """A second ``python -m agents --id 2`` joins the running run: the hub refuses its node
    id (agent 2 holds it), it tells the world and exits 4; the world names it in an event
    and the summary, and the run's states are the clean run's. The run outlasts the
    second agent's 12 s of tries (ID_TAKEN_WAIT) however fast the machine: 750 steps at
    --pace 25, at least 30 s (flat out, 12,000 steps ended first once)."""
    port = free_tcp_port()
    out = tmp_path / "run.mcap"
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", "5", "--method", "2", "--seed", "3",
         "--steps", "750", "--pace", "25", "--run-id", "t", "--out", str(out),
         "--no-progress", "--no-eval", "--endpoint", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    second = None
    try:
        wait_for_processes(logs_dir(out), ["world", "recorder", "agent-2"], launcher)
        with StateWatch(port, "t", unless=launcher_exited(launcher)) as watch:
            watch.wait_step(10)  # agent 2 holds its id: the world steps only with every agent
        second = subprocess.run(
            agent_command(2, "t", f"tcp/127.0.0.1:{port}", "--config",
                          str(logs_dir(out) / "run.json")),
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        stdout, stderr = launcher.communicate(timeout=400)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert second.returncode == 4, second.stderr
    assert "another process is agent 2 (the world counted it)" in second.stderr
    assert launcher.returncode == 0, (stdout, stderr)
    assert "refused: a second agent 2 (1x)" in stdout.splitlines(), stdout
    log = read_log(out)
    events = [Event.decode(m.data) for m in log.on(keys.event("t"))]
    assert [(e.kind, e.agent) for e in events if e.kind == "agent-refused"] == [
        ("agent-refused", 2)
    ]
    config = RunConfig(run_id="t", n_agents=5, method=2, steps=750, seed=3)
    run_inproc(config, tmp_path / "inproc.mcap")
    assert [s.encode() for s in log.states()] == [
        s.encode() for s in read_log(tmp_path / "inproc.mcap").states()
    ]


def test_an_agent_that_loses_a_live_world_waits_rejoins_and_is_named(tmp_path):
    """Agent 1 frozen 12 s (longer than the 10 s lease): the world times it out and Zenoh
    closes its link, so on waking it sees the world's token go before run-end; it waits,
    Zenoh reconnects it, it rejoins. The launcher names the loss with its steps and exits
    3; a SIGTERM'd agent under --restart agents (exit 0) is restarted all the same."""
    port, out = free_tcp_port(), tmp_path / "run.mcap"
    launcher = subprocess.Popen(
        # at least 35 s: the run outlasts the 12 s freeze (from about step 150) and the
        # reconnection (idle: at once) however fast the machine (flat out, 15,000 steps
        # ended first in CI)
        [sys.executable, str(RUN_SWARM), "--agents", "3", "--steps", "875", "--pace", "25",
         "--run-id", "t", "--out", str(out), "--no-progress", "--no-eval", "--restart",
         "agents", "--endpoint", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    frozen = None
    try:
        procs = wait_for_processes(logs_dir(out), ["world", "recorder", *agents(3)], launcher)
        frozen = procs["agent-1"]
        with StateWatch(port, "t", unless=launcher_exited(launcher)) as watch:
            watch.wait_step(100)
            os.kill(procs["agent-2"].pid, signal.SIGTERM)  # it exits 0: restarted
            os.kill(frozen.pid, signal.SIGSTOP)
            lost = watch.wait(lambda s: not s.alive[1], "agent 1 timed out")
            time.sleep(12.0)
            os.kill(frozen.pid, signal.SIGCONT)
            watch.wait(lambda s: s.k > lost.k and s.alive[1], "agent 1 back", timeout=60)
        stdout, stderr = launcher.communicate(timeout=600)
    finally:
        if frozen is not None and frozen.running():
            os.kill(frozen.pid, signal.SIGCONT)
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 3, (stdout, stderr)
    assert stdout.startswith("done, with lost agents: "), stdout
    line = next(x for x in stdout.splitlines() if x.startswith("lost agents: "))
    assert re.search(r"\b1 at step \d+ \(agent-timeout\), back at step \d+", line), line
    assert re.search(r"\b2 at step \d+ \(agent-lost\), back at step \d+", line), line
    assert "restarted: agent-2 1x" in stdout
    agent_log = (logs_dir(out) / "agent-1.log").read_text()
    assert "token is gone before its run-end" in agent_log and "token is back" in agent_log
    log = read_log(out)
    first = min(e.k for e in map(Event.decode, (m.data for m in log.on(keys.event("t"))))
                if e.kind in ("agent-timeout", "agent-lost"))  # fmt: skip
    config = RunConfig.from_file(logs_dir(out) / "run.json")
    run_inproc(config.replace(steps=first), tmp_path / "inproc.mcap")
    reference = read_log(tmp_path / "inproc.mcap").states()
    assert [s.encode() for s in log.states()[: first + 1]] == [s.encode() for s in reference]
