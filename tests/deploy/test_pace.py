"""--pace, the lockstep run's speed cap (docs/guide.md): the values the launcher and the
world refuse (exit 2, one line, nothing written) and the one they pass on. The paced run
itself: tests/deploy/test_launcher_processes.py."""

import pytest

from agents.runconfig import RunConfig
from deploy import run_swarm
from world.__main__ import parse
from world.node.config import pace_problem


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--pace", "0"], "--pace: must lie in (0, 1e+06]"),
        (["--pace", "-5"], "--pace: must lie in"),
        (["--pace", "nan"], "--pace: must lie in"),
        (["--pace", "inf"], "--pace: must lie in"),
        (["--pace", "1e7"], "--pace: must lie in"),
        (["--pace", "10", "--clock", "realtime"], "--pace: paces a lockstep run"),
        (["--pace", "10", "--robots", "0"], "--pace: a run with real rovers"),
        (["--pace", "10", "--inproc"], "--pace is for the swarm"),
    ],
)
def test_the_launcher_refuses_a_bad_pace(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_:
        run_swarm.main(args)
    err = capsys.readouterr().err
    assert exit_.value.code == 2, err
    assert len(err.splitlines()) == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("config", "pace", "problem"),
    [
        (RunConfig(), 50.0, None),
        (RunConfig(), 0.0, "must lie in"),
        (RunConfig(clock="realtime", dt=0.05), 50.0, "a realtime run ticks at its rate"),
        (RunConfig(robots=(1,)), 50.0, "steps once a dt already"),
    ],
)
def test_the_world_takes_a_pace_for_a_lockstep_run_without_real_rovers(
    tmp_path, capsys, config, pace, problem
):
    found = pace_problem(pace, config)
    assert found is None if problem is None else problem in found
    path = tmp_path / "run.json"
    config.to_file(path)
    argv = ["--config", str(path), "--listen", "tcp/127.0.0.1:0", "--pace", repr(pace)]
    if problem is None:
        assert parse(argv).pace == pace
        assert parse(argv[:-2]).pace is None
        return
    with pytest.raises(SystemExit) as exit_:
        parse(argv)
    assert exit_.value.code == 2
    assert f"error: --pace: {found}" in capsys.readouterr().err
