"""A frozen agent (SIGSTOP) misses the step timeout: it is recorded as timed out, its
rover stops, and the others run on. Processes are found through pids.json only."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import StateWatch, launcher_exited, left_behind, logs_dir, wait_for_processes

from bus import keys
from bus.messages import Event
from bus.session import free_tcp_port
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"


def test_a_frozen_agent_times_out_and_the_others_run_on(tmp_path):
    out, port = tmp_path / "frozen.mcap", free_tcp_port()
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", "3", "--steps", "100000",
         "--step-timeout", "0.3", "--run-id", "frozen", "--out", str(out),
         "--endpoint", f"tcp/127.0.0.1:{port}", "--no-progress", "--no-eval"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    frozen = None
    try:
        names = ["world", "recorder", "agent-0", "agent-1", "agent-2"]
        procs = wait_for_processes(logs_dir(out), names, launcher)
        frozen = procs["agent-1"]
        with StateWatch(port, "frozen", unless=launcher_exited(launcher)) as watch:
            watch.wait_step(50)
            os.kill(frozen.pid, signal.SIGSTOP)
            lost = watch.wait(lambda s: not s.alive[1], "agent 1 marked lost")
            watch.wait_step(lost.k + 50)  # the others go on
        os.kill(frozen.pid, signal.SIGCONT)  # so that it can stop cleanly
        launcher.send_signal(signal.SIGINT)
        _, stderr = launcher.communicate(timeout=30)
    finally:
        if frozen is not None and frozen.running():
            os.kill(frozen.pid, signal.SIGCONT)
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 130, stderr
    assert not left_behind(procs.values())
    log = read_log(out)
    assert not log.truncated
    events = [Event.decode(m.data) for m in log.on(keys.event("frozen"))]
    timeouts = [e for e in events if e.kind in ("agent-timeout", "agent-lost")]
    assert [(e.kind, e.agent) for e in timeouts] == [("agent-timeout", 1)], timeouts
    after = [s for s in log.states() if s.k > timeouts[0].k]
    assert len(after) > 50 and all(s.alive[0] and s.alive[2] and not s.alive[1] for s in after)
    assert len({s.pos[1] for s in after}) == 1  # its rover stands still
    assert len({s.pos[0] for s in after}) == len(after)  # the others move
