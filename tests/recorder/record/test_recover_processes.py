"""python -m recorder.recover: a log whose recorder was killed, made a complete MCAP file."""

import hashlib
import signal
import subprocess
import sys

import pytest
from conftest import wait_for
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from recorder_procs import Procs

from agents.runconfig import RunConfig
from bus import keys
from recorder.evaluate.cli import main as evaluate_main
from recorder.logfile.log import LogWriter, read_log
from recorder.record.recover import default_out, main

pytestmark = pytest.mark.processes


def complete_messages(path):
    """The messages a streaming read gets before the cut (the reference for what is whole)."""
    messages = []
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == "Message":
                    messages.append((record.channel_id, record.log_time, record.data))
        except Exception:  # noqa: BLE001 (the cut: whatever the reader raises there)
            pass
    return messages


@pytest.fixture(scope="module")
def killed_log(tmp_path_factory):
    """The log of a lockstep run whose recorder was SIGKILLed mid-run."""
    tmp = tmp_path_factory.mktemp("killed")
    config = RunConfig(run_id="killed", n_agents=3, steps=100_000)
    procs = Procs(tmp, config)
    out = tmp / "killed.mcap"
    try:
        procs.world("--recorder-timeout", "30")
        procs.recorder(out)
        procs.agents()
        wait_for(lambda: out.exists() and out.stat().st_size > 200_000, what="a long log")
        procs.signal("recorder", signal.SIGKILL)
        procs.wait("recorder")
    finally:
        procs.close()
    return out


def test_a_killed_log_is_rewritten_complete_and_indexed(killed_log, tmp_path, capsys):
    digest = hashlib.sha256(killed_log.read_bytes()).digest()
    with open(killed_log, "rb") as f, pytest.raises(Exception):  # noqa: B017 (mcap's own)
        make_reader(f).get_summary()
    fixed = tmp_path / "fixed.mcap"
    assert main([str(killed_log), "--out", str(fixed)]) == 0
    assert "its last chunk is lost" in capsys.readouterr().out
    assert hashlib.sha256(killed_log.read_bytes()).digest() == digest  # input untouched
    whole = complete_messages(killed_log)
    with open(fixed, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(whole) > 1000
        copied = [(m.channel_id, m.log_time, m.data) for _, _, m in reader.iter_messages()]
    assert sorted(copied) == sorted(whole)
    log = read_log(fixed)
    assert not log.truncated and len(log.states()) > 100
    assert {m.topic for m in log.messages} >= {keys.world_state("killed"), keys.cmd("killed", 2)}
    # the evaluator refuses the cut log without --partial, and scores the recovered one
    capsys.readouterr()
    options = ["--no-progress", "--effort", "0.05", "--workers", "1"]
    assert evaluate_main([str(killed_log), *options]) == 2
    assert "truncated" in capsys.readouterr().err
    assert evaluate_main([str(fixed), *options]) == 0, capsys.readouterr().err


def test_the_default_out_and_no_overwriting(killed_log, tmp_path, capsys):
    copy = tmp_path / "run.mcap"
    copy.write_bytes(killed_log.read_bytes())
    assert default_out(copy) == tmp_path / "run.recovered.mcap"
    assert main([str(copy)]) == 0
    assert (tmp_path / "run.recovered.mcap").is_file()
    capsys.readouterr()
    assert main([str(copy)]) == 2  # the output exists
    assert "--force" in capsys.readouterr().err
    assert main([str(copy), "--out", str(copy)]) == 2  # the input itself, not without --force
    assert "is the input" in capsys.readouterr().err
    assert main([str(copy), "--out", str(copy), "--force"]) == 0  # asked for: in place
    assert summary_count(copy) == summary_count(tmp_path / "run.recovered.mcap")


def summary_count(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary().statistics.message_count


def test_not_an_mcap_file_is_one_line_and_exit_2(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, world" * 100)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path in (junk, empty, tmp_path / "missing.mcap", tmp_path):
        result = subprocess.run(
            [sys.executable, "-m", "recorder.recover", str(path)],
            capture_output=True,
            text=True,
        )
        assert result.returncode == 2, result
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert not (tmp_path / "junk.recovered.mcap").exists()


def test_a_complete_log_is_rewritten_unchanged(tmp_path):
    config = RunConfig(run_id="whole", n_agents=2)
    with LogWriter(tmp_path / "whole.mcap", config) as writer:
        for k in range(2000):
            writer.write(keys.cmd("whole", k % 2), k, b"\x80")
            if k % 500 == 0:
                writer.flush()
    assert main([str(tmp_path / "whole.mcap")]) == 0
    a, b = read_log(tmp_path / "whole.mcap"), read_log(tmp_path / "whole.recovered.mcap")
    assert a.messages == b.messages and a.config == b.config
