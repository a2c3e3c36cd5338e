"""The launcher with real processes: signals at any moment, a killed launcher, a dead
recorder, restarts, simultaneous launchers. Processes are found through pids.json only."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import (
    Proc,
    launcher_exited,
    left_behind,
    logs_dir,
    read_pids,
    wait_for,
    wait_for_processes,
)

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from bus.session import free_tcp_port, guest_config
from bus.shell import open_when_ready
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"


def launch(tmp_path, *args, name="run"):
    out = tmp_path / f"{name}.mcap"
    process = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--out", str(out), "--no-progress", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
    )
    return process, out


def pids(out):
    return read_pids(logs_dir(out))


def procs(out):
    """The processes of pids.json that still exist, as Procs."""
    return [p for name, pid in pids(out).items() if (p := Proc.of(name, pid)) is not None]


def running(out, n_agents, launcher, states=10):
    """Every process running and more than ``states`` world states in the log; its Procs."""
    names = ["world", "recorder", *(f"agent-{i}" for i in range(n_agents))]
    found = wait_for_processes(logs_dir(out), names, launcher)

    def logged():
        if not out.exists() or out.stat().st_size < 4096:
            return False
        return len(read_log(out).states()) > states

    wait_for(logged, f"more than {states} states in {out}", unless=launcher_exited(launcher))
    return found


# A stop the user waits for: Ctrl-C ends the launcher within a second or two on an idle
# machine (benchmarks/bench_swarm.py measures it); the bound holds on 2 loaded cores.
STOP_SECONDS = 15.0


def finish(process, timeout=15):
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
    return process.returncode, stdout, stderr


def assert_clean(out, stdout, stderr):
    assert "Traceback" not in stderr, stderr
    assert "processes that" not in stderr, stderr
    assert not left_behind(procs(out))


@pytest.mark.parametrize(
    ("sig", "times", "status"), [(signal.SIGINT, 1, 130), (signal.SIGTERM, 2, 143)]
)
def test_a_signal_mid_run_is_a_clean_stop(tmp_path, sig, times, status):
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000000")
    running(out, 3, process)
    for _ in range(times):
        process.send_signal(sig)
        time.sleep(0.05)
    start = time.monotonic()
    code, stdout, stderr = finish(process, timeout=STOP_SECONDS + 5)
    assert time.monotonic() - start < STOP_SECONDS
    assert code == status, (stdout, stderr)
    assert len(stdout.splitlines()) == 1 and stdout.startswith("interrupted"), stdout
    assert "log (complete)" in stdout
    assert_clean(out, stdout, stderr)
    log = read_log(out)
    assert not log.truncated and len(log.states()) > 10
    kinds = [Event.decode(m.data).kind for m in log.on(keys.event(log.config.run_id))]
    assert "run-end" in kinds


def test_a_signal_during_start_up_is_a_clean_stop(tmp_path):
    process, out = launch(tmp_path, "--agents", "10", "--steps", "1000000")
    wait_for(lambda: len(pids(out)) >= 2, "world and recorder started")
    process.send_signal(signal.SIGINT)
    start = time.monotonic()
    code, stdout, stderr = finish(process, timeout=STOP_SECONDS + 5)
    assert time.monotonic() - start < STOP_SECONDS
    assert code == 130, (stdout, stderr)
    assert_clean(out, stdout, stderr)


def test_a_killed_launcher_leaves_no_process_and_a_complete_log(tmp_path):
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000000")
    children = running(out, 3, process).values()
    process.kill()
    process.wait()
    # what a user relies on: nothing left running 5 s after the launcher died
    wait_for(lambda: not left_behind(children), "end of every child", timeout=5.0)
    log = read_log(out)
    assert not log.truncated and len(log.states()) > 10


def test_a_dead_recorder_fails_the_run(tmp_path):
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000000")
    running(out, 3, process)
    os.kill(pids(out)["recorder"], signal.SIGKILL)
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    assert stdout.startswith("failed: the recorder died (killed by SIGKILL)"), stdout
    assert "processes that died: {'recorder': 'killed by SIGKILL'}" in stderr
    assert "Traceback" not in stderr
    assert not left_behind(procs(out))


def test_a_restarted_recorder_keeps_the_run_going(tmp_path):
    # at least 5 s (--pace 200): the recorder is killed mid-run however fast the machine
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000", "--pace", "200",
                          "--restart", "recorder", "--no-eval")  # fmt: skip
    running(out, 3, process)
    first = pids(out)["recorder"]
    os.kill(first, signal.SIGKILL)
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 0, (stdout, stderr)
    assert pids(out)["recorder"] != first
    assert "restarted: recorder 1x" in stdout and "recorder died" in stderr
    log = read_log(out)
    assert not log.truncated
    ks = [s.k for s in log.states()]
    assert ks[0] == 0 and ks[-1] == 1000  # what the killed one had not flushed is lost
    kinds = [Event.decode(m.data).kind for m in log.on(keys.event(log.config.run_id))]
    # recorder-lost went out while no recorder listened
    assert {"recorder-back", "recorder-segment", "run-end"} <= set(kinds)


def test_two_launchers_started_together_write_two_logs(tmp_path):
    args = [sys.executable, str(RUN_SWARM), "--inproc", "--steps", "20", "--no-progress"]
    both = [
        subprocess.Popen([*args, "--no-eval"], cwd=tmp_path, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    for p in both:
        assert p.wait(timeout=60) == 0
    logs = list((tmp_path / "runs").glob("*.mcap"))
    assert len(logs) == 2 and all(not read_log(p).truncated for p in logs)


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_inproc_ctrl_c_leaves_a_complete_log_and_no_traceback(tmp_path, sig, status):
    process, out = launch(tmp_path, "--inproc", "--steps", "10000000", "--agents", "3")
    wait_for(lambda: out.exists() and out.stat().st_size > 100_000, "a growing log")
    process.send_signal(sig)
    process.send_signal(sig)  # a second one must not break the log's finishing
    code, stdout, stderr = finish(process)
    assert code == status, (stdout, stderr)
    assert "Traceback" not in stderr
    assert stdout.startswith(f"interrupted ({sig.name})") and "log (complete)" in stdout
    assert not read_log(out).truncated


def test_realtime_summary_gives_the_ticks(tmp_path):
    process, out = launch(
        tmp_path, "--clock", "realtime", "--rate", "20", "--steps", "40", "--no-eval"
    )
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 0, (stdout, stderr)
    first, ticks = stdout.splitlines()[:2]
    assert " steps/s)" in first
    rate = float(first.split(" steps/s)")[0].rsplit("(", 1)[1])
    assert 15 < rate < 22  # ticks per second of running, start-up not counted
    assert ticks.startswith("ticks: ") and "Hz achieved" in ticks and "overruns" in ticks


def test_a_restarted_agent_rejoins(tmp_path):
    # at least 5 s (--pace 100): the restarted agent rejoins before the end however fast
    # the machine (idle: 4 steps after it was lost)
    process, out = launch(tmp_path, "--agents", "3", "--steps", "500", "--pace", "100",
                          "--restart", "agents", "--no-eval")  # fmt: skip
    running(out, 3, process)
    first = pids(out)["agent-1"]
    os.kill(first, signal.SIGKILL)
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 3, (stdout, stderr)  # complete, with a lost agent
    assert pids(out)["agent-1"] != first and "restarted: agent-1 1x" in stdout
    lost = next(x for x in stdout.splitlines() if x.startswith("lost agents: "))
    assert re.fullmatch(r"lost agents: 1 at step \d+ \(agent-lost\), back at step \d+", lost)
    log = read_log(out)
    events = [Event.decode(m.data) for m in log.on(keys.event(log.config.run_id))]
    assert [e.agent for e in events if e.kind == "agent-rejoined"] == [1]
    assert log.states()[-1].alive[1]


def test_a_dead_world_fails_the_run_and_the_log_is_finished(tmp_path):
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000000")
    running(out, 3, process)
    os.kill(pids(out)["world"], signal.SIGKILL)
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    assert stdout.startswith("failed: the world died (killed by SIGKILL)"), stdout
    assert "steps/s" not in stdout  # nothing invented: the world gave no summary
    assert not read_log(out).truncated
    assert_clean(out, stdout, stderr)


def test_record_leaves_out_the_kinds_not_asked_for(tmp_path):
    process, out = launch(
        tmp_path, "--steps", "200", "--record", "telemetry", "--no-eval", name="rec"
    )
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 0, (stdout, stderr)
    log = read_log(out)
    run = log.config.run_id
    topics = {m.topic for m in log.messages}
    assert keys.telemetry(run, 0) in topics and keys.world_state(run) in topics
    assert keys.cmd(run, 0) not in topics and keys.sensor(run, 0) not in topics
    assert "/scene" not in topics  # the viewing channels only with --record ...,viewing


def test_two_signals_during_shutdown_are_a_clean_stop(tmp_path):
    """SIGINT twice once the world has ended its run (its summary line is in world.log):
    the recorder finishing, or the evaluation, is cut short cleanly."""
    process, out = launch(tmp_path, "--steps", "400")
    world_log = out.parent / f"{out.stem}.logs" / "world.log"
    wait_for(lambda: world_log.exists() and "summary {" in world_log.read_text(), "summary")
    process.send_signal(signal.SIGINT)
    process.send_signal(signal.SIGINT)
    code, stdout, stderr = finish(process)
    assert code == 130, (stdout, stderr)
    assert_clean(out, stdout, stderr)
    assert not read_log(out).truncated


def test_two_swarms_on_one_out_started_together_one_is_refused(tmp_path):
    argv = [sys.executable, str(RUN_SWARM), "--steps", "100", "--no-progress", "--no-eval"]
    both = [
        subprocess.Popen(
            [*argv, "--out", "same.mcap"],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    results = [finish(p, timeout=60) for p in both]
    assert sorted(code for code, _, _ in results) == [0, 2], results
    refused = next(err for code, _, err in results if code == 2)
    assert "exists" in refused.splitlines()[-1]
    log = read_log(tmp_path / "same.mcap")
    assert not log.truncated and len(log.states()) == 101


def test_the_summary_counts_rejected_messages(tmp_path):
    """Garbage on the agents' keys: the world's and the agents' rejections are counted in
    the launcher's summary."""
    port = free_tcp_port()
    # at least 6 s (--pace 200): the garbage comes mid-run however fast the machine
    process, out = launch(tmp_path, "--steps", "1200", "--pace", "200", "--no-eval",
                          "--endpoint", f"tcp/127.0.0.1:{port}")  # fmt: skip
    running(out, 3, process)
    run_id = read_log_config(out)
    with open_when_ready(guest_config(port, run_id), timeout=10) as session:  # admitted
        targets = [keys.cmd(run_id, i) for i in range(3)] + [
            keys.sensor(run_id, i) for i in range(3)
        ]
        publishers = [session.declare_publisher(key) for key in targets]
        # a fresh client learns where the subscribers are before its puts reach them
        wait_for(lambda: all(p.matching_status.matching for p in publishers), "subscribers")
        for publisher in publishers:
            publisher.put(b"\xc1garbage")
        time.sleep(0.3)
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 0, (stdout, stderr)
    line = next(x for x in stdout.splitlines() if x.startswith("rejected messages: "))
    assert "world cmd/decode 3" in line and "agents decode 3" in line, line


def read_log_config(out):
    return json.loads((out.parent / f"{out.stem}.logs" / "run.json").read_text())["run_id"]


def test_every_agent_lost_is_a_failed_run(tmp_path):
    process, out = launch(tmp_path, "--agents", "3", "--steps", "1000000")
    running(out, 3, process)
    for i in range(3):
        os.kill(pids(out)[f"agent-{i}"], signal.SIGKILL)
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    assert stdout.startswith("failed: every agent was lost"), stdout
    assert "processes that died" in stderr and "Traceback" not in stderr
    assert not read_log(out).truncated
    assert not left_behind(procs(out))


def test_a_paced_run_keeps_its_pace_and_its_states(tmp_path):
    """--pace 50: step k starts no earlier than k / 50 s after step 0, so step 0 to step 99
    takes at least 1.98 s (the summary's time), and the states are the in-process run's."""
    process, out = launch(tmp_path, "--steps", "100", "--pace", "50", "--no-eval")
    code, stdout, stderr = finish(process, timeout=60)
    assert code == 0, (stdout, stderr)
    took = re.search(r"100/100 steps in ([\d.]+) s \(", stdout)
    assert took and float(took[1]) >= 1.975, stdout
    config = RunConfig.from_file(logs_dir(out) / "run.json")
    run_inproc(config, tmp_path / "inproc.mcap")
    assert [s.encode() for s in read_log(out).states()] == [
        s.encode() for s in read_log(tmp_path / "inproc.mcap").states()
    ]
