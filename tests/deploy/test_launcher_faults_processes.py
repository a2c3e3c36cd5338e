"""The launcher against faults around it, with real processes on loopback: its stdout
(closed, a full pipe, a full disk), SIGHUP, a busy endpoint, a frozen recorder, a node of
another run, a full disk for the log, bad certificates. Each checks the exit status and
the line that names the cause."""

import fcntl
import os
import signal
import socket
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
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"
STOP_SECONDS = 15.0  # as test_launcher_processes: a stop on 2 loaded cores


def launch(tmp_path, *args, stdout=subprocess.PIPE, shell_redirect=""):
    """run_swarm.py --out tmp/run.mcap ARGS; ``shell_redirect`` (e.g. ``>&-``) goes through sh."""
    out = tmp_path / "run.mcap"
    argv = [sys.executable, str(RUN_SWARM), "--out", str(out), "--no-progress", *args]
    if shell_redirect:
        argv = ["sh", "-c", 'exec "$@" ' + shell_redirect, "sh", *argv]
    process = subprocess.Popen(argv, stdout=stdout, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    return process, out


def running(out, n_agents, launcher):
    names = ["world", "recorder", *(f"agent-{i}" for i in range(n_agents))]
    procs = wait_for_processes(logs_dir(out), names, launcher)
    wait_for(
        lambda: out.exists() and out.stat().st_size > 4096,
        "a log",
        unless=launcher_exited(launcher),
    )
    return procs


def finish(process, timeout=STOP_SECONDS + 30):
    try:
        stdout, stderr = process.communicate(timeout=timeout)
    finally:
        if process.poll() is None:
            process.kill()
    return process.returncode, stdout or "", stderr or ""


def events(out):
    log = read_log(out)
    return [Event.decode(m.data).kind for m in log.on(keys.event(log.config.run_id))]


def full_pipe():
    """A pipe whose buffer is full and that nobody reads: (read end, write end)."""
    r, w = os.pipe()
    flags = fcntl.fcntl(w, fcntl.F_GETFL)
    fcntl.fcntl(w, fcntl.F_SETFL, flags | os.O_NONBLOCK)
    try:
        while True:
            os.write(w, b"x" * 65536)
    except BlockingIOError:
        pass
    fcntl.fcntl(w, fcntl.F_SETFL, flags)
    return r, w


# --- 19.7: the launcher's own output and its signals -------------------------------------


@pytest.mark.parametrize("stdout", ["full pipe", "closed", "/dev/full"])
@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129)])
def test_a_signal_stops_the_launcher_whatever_its_stdout(tmp_path, stdout, sig, status):
    if stdout == "full pipe":
        r, w = full_pipe()
        process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000", stdout=w)
        os.close(w)
    elif stdout == "closed":
        r = None
        process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000", stdout=None,
                              shell_redirect=">&-")  # fmt: skip
    else:
        r = None
        with open(stdout, "w") as full:
            process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000", stdout=full)
    try:
        procs = running(out, 2, process)
        process.send_signal(sig)
        start = time.monotonic()
        code, _, stderr = finish(process)
        assert time.monotonic() - start < STOP_SECONDS
    finally:
        if r is not None:
            os.close(r)
    assert code == status, stderr
    assert "Traceback" not in stderr, stderr
    assert not left_behind(procs.values())
    assert not read_log(out).truncated and "run-end" in events(out)


def test_a_signal_during_the_scoring_stops_it_at_once(tmp_path):
    """d(s) of a finished log, numba compiling its kernels (a fresh cache): Ctrl-C ends it."""
    out = tmp_path / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--out", str(out), "--no-progress", "--agents", "2",
         "--steps", "400"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
        env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")},
    )  # fmt: skip
    first = process.stdout.readline()
    assert first.startswith("done"), first
    time.sleep(0.5)
    process.send_signal(signal.SIGINT)
    start = time.monotonic()
    code, stdout, stderr = finish(process)
    assert time.monotonic() - start < 5.0
    assert code == 130, (stdout, stderr)
    assert "d(s): not computed (stopped)" in stdout and "Traceback" not in stderr, stderr


# --- 23.7: no log named that does not exist ----------------------------------------------


def frozen_recorder(out, launcher):
    """The recorder, stopped (SIGSTOP) as soon as it is started, before it writes a log."""
    pid = wait_for(lambda: read_pids(logs_dir(out)).get("recorder"), "the recorder started",
                   interval=0.002, unless=launcher_exited(launcher))  # fmt: skip
    os.kill(pid, signal.SIGSTOP)
    return pid


@pytest.mark.parametrize("how", ["ctrl-c", "recorder killed"])
def test_no_log_is_named_where_none_was_written(tmp_path, how):
    process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000")
    recorder = frozen_recorder(out, process)
    time.sleep(0.5)
    if how == "ctrl-c":
        process.send_signal(signal.SIGINT)
    else:
        os.kill(recorder, signal.SIGKILL)
    code, stdout, stderr = finish(process)
    assert code == (130 if how == "ctrl-c" else 1), (stdout, stderr)
    assert not out.exists()
    assert str(out) not in stdout and "no log written" in stdout, stdout
    if how != "ctrl-c":
        assert stdout.startswith("failed: recorder died (killed by SIGKILL) before the run"), stdout
    assert "Traceback" not in stderr, stderr


# --- 23.8: a busy port said as such ------------------------------------------------------


def test_a_busy_endpoint_is_said_before_anything_starts(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        process, out = launch(tmp_path, "--agents", "2", "--endpoint", endpoint)
        code, stdout, stderr = finish(process)
    assert code == 2, (stdout, stderr)
    assert f"--endpoint {endpoint}: address in use" in stderr and len(stderr.splitlines()) == 1
    assert not logs_dir(out).exists()


# --- 19.6: the launcher's own wait has a deadline ----------------------------------------


def test_a_frozen_world_fails_the_start_after_the_ready_timeout(tmp_path):
    process, out = launch(tmp_path, "--agents", "2", "--ready-timeout", "1")
    world = wait_for(lambda: read_pids(logs_dir(out)).get("world"), "the world started",
                     interval=0.002, unless=launcher_exited(process))  # fmt: skip
    os.kill(world, signal.SIGSTOP)
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    assert stdout.startswith("failed: the world did not say ready within 11 s (frozen?"), stdout
    assert "no log written" in stdout and "Traceback" not in stderr


# --- 19.5: a node that rejoins checks it is the same run ---------------------------------


def change_run_json(out, **changes):
    path = logs_dir(out) / "run.json"
    RunConfig.from_file(path).replace(**changes).to_file(path)


def test_a_restarted_agent_with_a_changed_run_json_is_refused(tmp_path):
    process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000", "--restart", "agents")
    procs = running(out, 2, process)
    change_run_json(out, alpha=1.5)
    os.kill(procs["agent-0"].pid, signal.SIGKILL)
    agent_log = logs_dir(out) / "agent-0.log"
    wait_for(lambda: "refused" in agent_log.read_text(), "the restarted agent's refusal",
             unless=launcher_exited(process))  # fmt: skip
    restarted = Proc.of("agent-0", read_pids(logs_dir(out))["agent-0"])
    wait_for(lambda: restarted is None or not restarted.running(), "the refused agent's exit")
    time.sleep(0.5)  # the launcher looks at its processes ten times a second
    process.send_signal(signal.SIGINT)
    code, stdout, stderr = finish(process)
    assert code == 130, (stdout, stderr)
    why = "refused: --config is not the world's run configuration: alpha 1.5 (the world's 0.01)"
    assert why in agent_log.read_text().strip().splitlines()[-1], agent_log.read_text()
    assert "agent-0 died (exit 2) at step" in stderr and why in stderr, stderr
    assert stderr.count("restarted (") == 1, stderr  # a refused agent is not restarted again


def test_a_restarted_recorder_with_a_changed_run_json_is_refused(tmp_path):
    process, out = launch(tmp_path, "--agents", "2", "--steps", "1000000", "--restart", "recorder")
    procs = running(out, 2, process)
    change_run_json(out, steps=50)
    os.kill(procs["recorder"].pid, signal.SIGKILL)
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    assert stdout.startswith("failed: the recorder died (exit 2) at step"), stdout
    assert "refused: --config is not the configuration of the log it continues" in stdout
    assert "steps 50 (the log's 1000000)" in stdout, stdout
    assert not left_behind(procs.values())


# --- 19.9: certificate trouble names itself ----------------------------------------------


def test_a_node_whose_certificate_tls_refuses_is_named(tmp_path, monkeypatch, capsys):
    """Past the launcher's own check (test_secure), an expired certificate that TLS refuses
    at connect: the failure line names the node that never came."""
    from certificates import forge

    from deploy import run_swarm, secure

    keys_dir = tmp_path / "k"
    secure.init(keys_dir, 2)
    forge(keys_dir, "agent-1", days=(-10, -2))
    monkeypatch.setattr(run_swarm, "check_secure_dir", lambda *args: None)
    out = tmp_path / "r.mcap"
    argv = ["--profile", "secure", "--secure-dir", str(keys_dir), "--agents", "2", "--out",
            str(out), "--ready-timeout", "4", "--no-progress"]  # fmt: skip
    assert run_swarm.main(argv) == 1
    stdout = capsys.readouterr().out.splitlines()[1]  # after the profile's line
    assert stdout.startswith(
        f"failed: not every process was ready in time: agent-1 never came (see "
        f"{logs_dir(out) / 'agent-1.log'})"
    ), stdout


# --- 19.8: a full disk is one line -------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path):
    """A 600 kB tmpfs (root only; mounted here, unmounted at the end)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=600k", "tmpfs", str(disk)],
                           capture_output=True, text=True)  # fmt: skip
    if mount.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {mount.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=True)


def test_a_full_disk_is_one_line_and_every_log_keeps_its_last_line(tmp_path, small_disk):
    out = small_disk / "run.mcap"
    process = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--out", str(out), "--no-progress", "--agents", "2",
         "--steps", "100000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
    )  # fmt: skip
    code, stdout, stderr = finish(process)
    assert code == 1, (stdout, stderr)
    first = stdout.splitlines()[0]
    assert first.startswith("failed: the recorder died (exit 1) at step "), first
    assert f"cannot write {out}: No space left on device (disk full)" in first, first
    assert f"python -m recorder.recover {out}" in first, first
    logs = logs_dir(out)
    last = {p.stem: p.read_text().strip().splitlines()[-1] for p in logs.glob("*.log")}
    assert "cannot write" in last["recorder"], last
    assert all("answered" in last[f"agent-{i}"] for i in range(2)), last
    assert any("ended: stopped" in line for line in (logs / "world.log").read_text().splitlines())
    texts = [stderr, *(p.read_text() for p in logs.glob("*.log"))]
    assert not any("Traceback" in text for text in texts), texts
    fixed = tmp_path / "fixed.mcap"
    subprocess.run([sys.executable, "-m", "recorder.recover", str(out), "--out", str(fixed)],
                   check=True, capture_output=True)  # fmt: skip
    assert len(read_log(fixed).states()) > 50
