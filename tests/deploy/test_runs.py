"""python -m deploy.runs (issue 23 item 17): listing the runs under runs/ and removing old
ones, never a log without a yes on a terminal or --yes."""

import json
import os
import subprocess
import sys
import time

import pytest

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from deploy.runs import chosen, find_runs, main, parse_age

DAY = 86400


@pytest.fixture(scope="module")
def log_bytes(tmp_path_factory):
    path = tmp_path_factory.mktemp("runs-log") / "x.mcap"
    run_inproc(RunConfig(run_id="runs", n_agents=2, steps=100), path, viewing=False)
    return path.read_bytes()


@pytest.fixture
def folder(tmp_path, log_bytes):
    """Four runs: old (10 days, complete, with its .logs/), middle (3 days, truncated),
    new (now, complete), bare (a .logs/ folder alone)."""
    runs = tmp_path / "runs"
    runs.mkdir()
    now = time.time()
    for name, age, data in (
        ("old", 10 * DAY, log_bytes),
        ("middle", 3 * DAY, log_bytes[: len(log_bytes) // 2]),
        ("new", 0, log_bytes),
    ):
        log = runs / f"{name}.mcap"
        log.write_bytes(data)
        os.utime(log, (now - age, now - age))
    (runs / "old.logs").mkdir()
    (runs / "old.logs" / "world.log").write_text("x" * 1000)
    (runs / "bare.logs").mkdir()
    os.utime(runs / "bare.logs", (now - 5 * DAY, now - 5 * DAY))
    (runs / ".new.mcap.partial").write_bytes(b"a temporary: no run")
    return runs


def test_runs_are_listed_oldest_first_with_outcome_and_size(folder, log_bytes):
    runs = find_runs(folder)
    assert [(r.id, r.outcome) for r in runs] == [
        ("old", "complete"), ("bare", "no log"), ("middle", "truncated"), ("new", "complete")
    ]  # fmt: skip
    assert runs[0].size == len(log_bytes) + 1000
    assert len(runs[0].paths) == 2  # the log and its .logs/ folder


def test_what_remove_chooses(folder):
    runs = find_runs(folder)
    ids = lambda **kw: [r.id for r in chosen(runs, **kw)]  # noqa: E731
    assert ids(older_than=parse_age("7d")) == ["old"]
    assert ids(keep=2) == ["old", "bare"]
    assert ids(keep=2, older_than=parse_age("4d")) == ["old", "bare"]
    assert ids(keep=3, older_than=parse_age("1d")) == ["old"]
    assert ids(names=["middle"]) == ["middle"]
    assert ids(keep=10) == []


@pytest.mark.processes
def test_a_running_run_is_never_removed(folder, capsys):
    """A process of the run (the run's id on its command line) is alive: the run stays."""
    code = "import time; print('started', flush=True); time.sleep(60)"
    process = subprocess.Popen([sys.executable, "-c", code, "new"], stdout=subprocess.PIPE)
    try:
        # its command line is the run's once it has started (before, a fork of this one's)
        assert process.stdout.readline() == b"started\n"
        (folder / "new.logs").mkdir()
        (folder / "new.logs" / "pids.json").write_text(json.dumps({"world": process.pid}))
        run = next(r for r in find_runs(folder) if r.id == "new")
        assert run.running
        assert main(["remove", "--dir", str(folder), "--keep", "0", "--yes"]) == 0
        assert "still running, kept: new" in capsys.readouterr().err
        assert sorted(p.name for p in folder.iterdir()) == [
            ".new.mcap.partial",
            "new.logs",
            "new.mcap",
        ]
    finally:
        process.kill()
        process.wait()
        process.stdout.close()


def test_ages():
    assert parse_age("30m") == 1800 and parse_age("2w") == 14 * DAY and parse_age("1.5h") == 5400
    for bad in ("7", "d", "-1d", "7 days"):
        with pytest.raises(ValueError):
            parse_age(bad)


def test_without_a_terminal_and_without_yes_nothing_is_removed(folder, capsys):
    before = sorted(p.name for p in folder.iterdir())
    assert main(["remove", "--dir", str(folder), "--older-than", "1d"]) == 2  # stdin: no tty
    assert "not removing: no terminal to ask on" in capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == before


def test_yes_removes_the_chosen_runs_whole(folder, capsys):
    assert main(["remove", "--dir", str(folder), "--keep", "1", "--yes"]) == 0
    assert "removed 3 runs" in capsys.readouterr().out
    assert sorted(p.name for p in folder.iterdir()) == [".new.mcap.partial", "new.mcap"]


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["remove"], "remove needs run ids, --older-than AGE or --keep N"),
        (["remove", "old", "--keep", "1"], "not both"),
        (["remove", "--older-than", "soon"], "not an age"),
        (["remove", "--keep", "-1"], "not an integer >= 0"),
    ],
)
def test_bad_options_exit_2_with_one_line(folder, capsys, argv, words):
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--dir", str(folder)])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert words in err and len(err.splitlines()) == 1, err


def test_a_name_that_is_no_run_removes_nothing(folder, capsys):
    assert main(["remove", "nosuchrun", "old", "--dir", str(folder), "--yes"]) == 2
    assert "no such run: nosuchrun" in capsys.readouterr().err
    assert (folder / "old.mcap").exists()


def test_list_json(folder, capsys):
    assert main(["list", "--dir", str(folder), "--json"]) == 0
    records = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in records] == ["old", "bare", "middle", "new"]
    assert set(records[0]) == {"id", "date", "outcome", "size", "paths", "running"}


@pytest.mark.processes
@pytest.mark.parametrize(("answer", "status", "left"), [("n\n", 1, True), ("y\n", 0, False)])
def test_on_a_terminal_it_asks_first(folder, answer, status, left):
    """A real terminal (a pty) on stdin: the answer decides."""
    controller, terminal = os.openpty()
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "deploy.runs", "remove", "--dir", str(folder), "old"],
            stdin=terminal, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )  # fmt: skip
        os.write(controller, answer.encode())
        out, err = process.communicate(timeout=60)
    finally:
        os.close(controller)
        os.close(terminal)
    assert process.returncode == status, (out, err)
    assert (folder / "old.mcap").exists() == left and (folder / "old.logs").exists() == left
