"""A killed recorder loses at most the world's recorder lead: in lockstep the world does
not run more than 500 steps ahead of what the recorder has flushed to disk, from step 0
on, and the log is readable however early the recorder is killed."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import StateWatch, launcher_exited, left_behind, logs_dir, wait_for_processes

from bus.session import free_tcp_port
from recorder.logfile.log import read_log
from recorder.record.recover import recover
from world.stdout import LineKind, parse_line

pytestmark = pytest.mark.processes

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"
LEAD = 500  # world/__main__.py's default --recorder-lead


def world_summary(logs: Path) -> dict:
    lines = map(parse_line, (logs / "world.log").read_text().splitlines())
    return next(x.summary for x in lines if x.kind is LineKind.SUMMARY)


@pytest.mark.parametrize("at", [1, 300, 3000])
def test_a_killed_recorder_loses_at_most_the_lead(tmp_path, at):
    out, port = tmp_path / "lead.mcap", free_tcp_port()
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", "3", "--steps", "100000",
         "--run-id", "lead", "--out", str(out), "--endpoint", f"tcp/127.0.0.1:{port}",
         "--no-progress", "--no-eval"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    try:
        procs = wait_for_processes(logs_dir(out), ["world", "recorder"], launcher)
        with StateWatch(port, "lead", unless=launcher_exited(launcher)) as watch:
            watch.wait_step(at)
        os.kill(procs["recorder"].pid, signal.SIGKILL)
        _, stderr = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 1 and "recorder" in stderr, stderr
    assert not left_behind(procs.values())
    world_steps = world_summary(logs_dir(out))["steps"]
    log = read_log(out)  # never an empty file: the header and the run are on disk first
    assert log.truncated and log.config.run_id == "lead"
    states = log.states()
    last = states[-1].k if states else -1
    # steps 0 .. world_steps - 1 ran; those after the last on disk are lost: at most LEAD
    assert (world_steps - 1) - last <= LEAD, (world_steps, last)
    recover(out, tmp_path / "fixed.mcap")  # a complete log of what is on disk
    assert read_log(tmp_path / "fixed.mcap").states() == states
