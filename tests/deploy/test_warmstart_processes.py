"""Agents forked from the warm parent (deploy.warmstart), with real processes: each its
own process, the launcher's child, in its own session, with its own log; a killed one
restarted; none left behind by a SIGKILLed launcher. Processes are found through
pids.json only."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import left_behind, logs_dir, read_pids, wait_for, wait_for_processes

from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"
N = 4


def launch(tmp_path, *args):
    out = tmp_path / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--out", str(out), "--no-progress", "--no-eval",
         "--agents", str(N), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    return process, out


def stat(pid):
    """(state, ppid, session) of a process, from /proc/<pid>/stat."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()
    return fields[0], int(fields[1]), int(fields[3])


def agents_running(out, launcher):
    names = ["world", "recorder", "agents-parent", *(f"agent-{i}" for i in range(N))]
    found = wait_for_processes(logs_dir(out), names, launcher)

    def answering():  # every agent has answered readings: its session is open
        return out.exists() and out.stat().st_size > 4096 and len(read_log(out).states()) > 10

    wait_for(answering, f"more than 10 states in {out}")
    return found


def test_forked_agents_are_the_launchers_children_with_their_own_logs_and_restart(tmp_path):
    # at least 15 s: the restarted agent 2 rejoins long before the end however fast the
    # machine (flat out, on an idle machine 2,500 steps were over before it had opened its
    # session)
    launcher, out = launch(tmp_path, "--steps", "750", "--pace", "50", "--restart", "agents")
    held = None
    try:
        found = agents_running(out, launcher)
        # the world waits for agent 0 (well within its 10 s lease) while the forked agents
        # are checked and agent 2 is restarted: they must not end first, and agent 2's new
        # process, back within that one step's wait, answers from the next step (the
        # world once lost it again for the reading its dead process had)
        held = found["agent-0"].pid
        os.kill(held, signal.SIGSTOP)
        parent = found["agents-parent"].pid
        for i in range(N):
            pid = found[f"agent-{i}"].pid
            state, ppid, session = stat(pid)
            assert ppid == launcher.pid, f"agent-{i}: parent {ppid}, not the launcher"
            assert session == pid, f"agent-{i}: not in its own session"
            assert pid != parent
        killed = found["agent-2"].pid
        os.kill(killed, signal.SIGKILL)
        again = wait_for(
            lambda: (pid := read_pids(logs_dir(out)).get("agent-2")) != killed and pid,
            "agent-2 restarted",
        )
        assert stat(again)[1] == launcher.pid  # forked again, adopted again
        os.kill(held, signal.SIGCONT)
        stdout, stderr = launcher.communicate(timeout=120)
    finally:
        if held is not None and Path(f"/proc/{held}").exists():
            os.kill(held, signal.SIGCONT)
        if launcher.poll() is None:
            launcher.kill()
            launcher.communicate()
    assert launcher.returncode == 3, (stdout, stderr)  # done, with a lost agent
    assert "agent-2 died (killed by SIGKILL)" in stderr and "restarted: agent-2 1x" in stdout
    assert "lost agents: 2 at step " in stdout and ", back at step " in stdout, stdout
    logs = logs_dir(out)
    for i in range(N):
        text = (logs / f"agent-{i}.log").read_text()
        assert f"agent {i}: answered" in text, text
        assert all(f"agent {j}:" not in text for j in range(N) if j != i), text
    restarted = (logs / "agent-2.log").read_text()
    assert restarted.count("--- restarted by the launcher") == 1
    assert restarted.count("agent 2: answered") == 1  # the killed one said nothing more
    log = read_log(out)
    losses = [e.kind for e in log.events() if e.agent == 2 and e.kind.startswith("agent-")]
    # lost once and back once, within one step's wait or steps later; never lost again for
    # the reading its dead process had, and answering to the end
    assert losses == ["agent-lost", "agent-rejoined"], losses
    assert log.states()[-1].alive[2]


def test_a_sigkilled_launcher_leaves_no_forked_agent_and_no_warm_parent(tmp_path):
    launcher, out = launch(tmp_path, "--steps", "1000000")
    try:
        children = agents_running(out, launcher).values()
    finally:
        launcher.kill()
        launcher.communicate()
    # a SIGTERM from the kernel (PDEATHSIG) to each: as long as after a Ctrl-C (DEADLINE)
    wait_for(lambda: not left_behind(children), "end of every child")
    assert not read_log(out).truncated
