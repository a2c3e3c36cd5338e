"""python -m recorder.evaluate as a separate process: as a module, and in a pipeline
whose reader goes away (``... | head``)."""

import signal
import subprocess
import sys

import pytest
from conftest import with_sigint_ignored

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc

pytestmark = pytest.mark.processes


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("pipe") / "m1.mcap"
    run_inproc(RunConfig(run_id="pipe", n_agents=3, method=1, steps=300, seed=1), path)
    return path


def evaluate(*args):
    return [sys.executable, "-m", "recorder.evaluate", *map(str, args), "--effort", "0.1"]


def test_runs_as_a_module(log):
    done = subprocess.run(
        [*evaluate(log), "--no-progress"], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert [line.split()[0] for line in done.stdout.splitlines()[3:6]] == ["1", "2", "3"]


def test_a_closed_pipe_ends_quietly_after_the_files_are_written(log, tmp_path):
    out = tmp_path / "d.json"
    process = subprocess.Popen(
        evaluate(log, "--json", out), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    process.stdout.close()  # the reader is gone before the table is printed
    _, err = process.communicate(timeout=120)
    assert process.returncode == 141, err
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err
    assert out.read_text().startswith("[")


def test_in_a_shell_pipeline_with_head(log):
    done = subprocess.run(
        ["bash", "-c", " ".join(evaluate(log)) + " | head -1; echo status ${PIPESTATUS[0]}"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = done.stdout.splitlines()
    assert lines[0] == f"log: {log}" and lines[-1] in ("status 0", "status 141"), lines
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr


def test_ctrl_c_exits_130_quietly_and_writes_nothing(tmp_path):
    path = tmp_path / "n10.mcap"
    run_inproc(RunConfig(run_id="sig", n_agents=10, steps=1000, seed=1), path)
    out = tmp_path / "d.json"
    argv = [sys.executable, "-m", "recorder.evaluate", str(path), "--json", str(out)]
    process = subprocess.Popen(
        with_sigint_ignored([*argv, "--effort", "20"]), stderr=subprocess.PIPE, text=True
    )
    seen = ""
    while "/10 [" not in seen:  # the progress bar: scoring has begun
        char = process.stderr.read(1)
        assert char, seen
        seen += char
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, seen + err
    assert "Traceback" not in err and "interrupted; nothing written" in err, err
    assert list(tmp_path.iterdir()) == [path]
