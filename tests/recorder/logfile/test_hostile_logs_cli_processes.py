"""The offline tools' command lines on hostile logs (issue 19 item 10), each a real
process: it ends in seconds with exit status 0 and its notes, or 2 and one line, never
a traceback, and its peak memory stays bounded (its own VmHWM: wait4's ru_maxrss would
count the RSS this test process had when it forked the tool)."""

import os
import subprocess
import sys
import tempfile
import threading
import time

import pytest
from hostile_logs import all_hostile

pytestmark = pytest.mark.processes

MEMORY = 700 * 2**20  # bytes of peak RSS: the interpreter, numpy, numba, the log
SECONDS = 120  # far above what each takes (seconds), far below what some took before (hours)
# ``python -m MODULE ARGS`` that writes its peak RSS (kB, VmHWM: this process's own since
# its exec, where ru_maxrss also counts its parent's at the fork) to $HWM_FILE at exit
WITH_HWM = (
    "import atexit, os, runpy, sys\n"
    "def hwm():\n"
    "    with open('/proc/self/status') as f:\n"
    "        kb = next(line.split()[1] for line in f if line.startswith('VmHWM:'))\n"
    "    with open(os.environ['HWM_FILE'], 'w') as f:\n"
    "        f.write(kb)\n"
    "atexit.register(hwm)\n"
    "sys.argv = sys.argv[1:]\n"
    "runpy.run_module(sys.argv[0], run_name='__main__', alter_sys=True)\n"
)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return all_hostile(tmp_path_factory.mktemp("hostile-cli"))


def peak(args):
    """(exit status, stdout, stderr) of ``python -m ARGS``, checking what every case must
    hold: an end within SECONDS, no traceback, a peak RSS under MEMORY."""
    start = time.monotonic()
    with (
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
        tempfile.TemporaryDirectory() as folder,
    ):
        hwm_file = os.path.join(folder, "hwm")
        process = subprocess.Popen(
            [sys.executable, "-c", WITH_HWM, *map(str, args)], stdout=out, stderr=err,
            stdin=subprocess.DEVNULL, env={**os.environ, "HWM_FILE": hwm_file},
        )  # fmt: skip
        deadline = threading.Timer(SECONDS, process.kill)  # by its pid: this test's own
        deadline.start()
        try:
            process.wait()
        finally:
            deadline.cancel()
        out.seek(0), err.seek(0)
        stdout, stderr = out.read().decode(), err.read().decode()
        with open(hwm_file) as f:
            peak_kb = int(f.read())
    assert time.monotonic() - start < SECONDS
    assert "Traceback" not in stderr, stderr
    assert peak_kb * 1024 < MEMORY, peak_kb
    return process.returncode, stdout, stderr


def evaluate(path):
    return peak(["recorder.evaluate", path, "--effort", "0.2", "--no-progress"])


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("tib-frame", "truncated log (its writer stopped before finishing, or the file is "
         "damaged there: TooLarge: a chunk that decompresses to 1099511627776 bytes"),
        ("record-over-limit", "RecordLengthLimitExceeded"),
        ("loop", "cannot be read: Too many levels of symbolic links"),
    ],
)  # fmt: skip
def test_evaluate_refuses_with_one_line(files, name, words):
    status, out, err = evaluate(files[name])
    assert status == 2 and out == ""
    assert len(err.splitlines()) == 1 and words in err, err


@pytest.mark.parametrize(
    ("name", "note"),
    [
        ("deep", "note: 2 bad messages skipped (event: decode 1; state: decode 1)"),
        ("step-1e9", "note: gaps in the log (states missing): periods 4..10000000"),
        ("one-point", "note: period 1: every rover stays on one point"),
        ("conflict", "note: 2 bad messages skipped (state: conflicting 2)"),
    ],
)
def test_evaluate_scores_what_can_be_scored_and_notes_the_rest(files, name, note):
    status, out, err = evaluate(files[name])
    assert status == 0, err
    assert note in out, out


def test_recover_writes_up_to_the_bound_or_refuses(files, tmp_path):
    status, out, err = peak(["recorder.recover", files["tib-frame"], "--out", tmp_path / "a"])
    assert status == 0 and "the input was cut (TooLarge" in out, (out, err)
    status, out, err = peak(["recorder.recover", files["loop"], "--out", tmp_path / "b"])
    assert status == 2 and "symbolic links" in err and not (tmp_path / "b").exists()


def test_render_shows_a_run_of_1e9_steps_in_its_default_length(files, tmp_path):
    out = tmp_path / "v.gif"
    args = ["recorder.render", files["step-1e9"], "--out", out, "--fps", "2", "--width", "240"]
    status, stdout, err = peak([*args, "--no-progress"])
    assert status == 0, err
    assert "(41 frames, steps 0 to 1000000000, 20.5 s)" in stdout, stdout
    status, _, err = peak([*args, "--every-step", "--force"])
    assert status == 2 and "more than 100000" in err and len(err.splitlines()) == 1, err


def test_replay_cuts_a_pause_of_years_short(files):
    # ten times the recorded pace: the 15 s of states in 1.5 s, the years still cut to 5 s
    args = ["recorder.replay", files["step-1e9"], "--no-wait", "--quiet", "--speed", "10"]
    status, _, err = peak([*args, "--listen", "tcp/127.0.0.1:0"])
    assert status == 0, err
    assert "1 pause(s) of the log longer than 5 s: each cut to that" in err
    status, _, err = peak(["recorder.replay", files["loop"], "--no-wait"])
    assert status == 2 and "symbolic links" in err


def test_info_tells_what_a_hostile_log_holds_or_refuses(files):
    status, out, err = peak(["recorder.info", files["tib-frame"]])
    assert status == 0, err
    assert "truncated (streamed from the start)" in out and "TooLarge" in out
    status, out, _ = peak(["recorder.info", files["step-1e9"]])
    assert status == 0 and "steps:       0 to 1000000000 (302 states)" in out, out
    status, _, err = peak(["recorder.info", files["loop"]])
    assert status == 2 and len(err.splitlines()) == 1 and "symbolic links" in err
