"""The world node's pure parts and its command line (its bus behaviour: test_world_processes.py)."""

import signal

import pytest

from agents.runconfig import RunConfig
from world.__main__ import parse
from world.node.clocks import late_agents, step_time_summary
from world.node.shell import exit_status
from world.stats import tick_stats


def test_step_time_summary_by_nearest_rank():
    seconds = [0.001] * 98 + [0.010, 0.200]
    assert step_time_summary(seconds) == "p50 1.00 ms p99 10.00 ms max 200.00 ms"
    assert step_time_summary([0.002]) == "p50 2.00 ms p99 2.00 ms max 2.00 ms"


def test_tick_statistics_of_a_clock_that_overran_twice():
    starts = [0.0, 0.05, 0.10, 0.30, 0.35, 0.40]  # tick 3 due at 0.15 began 0.15 s late
    ticks = tick_stats(starts, 0.05, 0.0)
    assert ticks["rate_hz"] == round(5 / 0.40, 3)
    assert ticks["max_ms"] == 200.0 and ticks["p50_ms"] == 50.0
    assert ticks["overruns"] == 3  # ticks 3, 4 and 5 all started more than a period late
    assert tick_stats([0.0], 0.05, 0.0) is None


def test_exit_status_follows_the_outcome():
    assert exit_status("complete", None) == 0
    assert exit_status("stopped", signal.SIGINT) == 130
    assert exit_status("stopped", signal.SIGTERM) == 143
    assert exit_status("recorder-lost", None) == exit_status("all-agents-lost", None) == 3
    assert exit_status("not-ready", None) == 1


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e7", "soon"])
def test_bad_timeouts_exit_2_naming_the_option(tmp_path, capsys, value):
    RunConfig().to_file(tmp_path / "run.json")
    for option in ("--recorder-timeout", "--ready-timeout"):
        with pytest.raises(SystemExit) as exit_info:
            parse(["--config", str(tmp_path / "run.json"), option, value])
        assert exit_info.value.code == 2
        assert option in capsys.readouterr().err


def test_the_recorder_timeout_reaches_the_node_config(tmp_path):
    RunConfig().to_file(tmp_path / "run.json")
    cfg = parse(["--config", str(tmp_path / "run.json"), "--recorder-timeout", "2.5"])
    assert cfg.recorder_timeout == 2.5 and cfg.wait_for_recorder
    assert parse(["--config", str(tmp_path / "run.json")]).recorder_timeout == 10.0


def test_an_agent_that_rejoined_during_the_wait_is_not_late_for_its_reading():
    """Agent 2's process died and a new one's token came back while the step waited (a
    restart during a held step): the new process never had the reading; it answers from
    the next step, not lost again for this one. Agent 1 did not answer: late."""
    expected = {0: 7, 1: 7, 2: 7, 3: 7}
    answered = {0: "cmd", 3: "cmd"}
    assert late_agents(expected, answered, lost=set(), rejoined={2}) == [1]
    assert late_agents(expected, answered, lost={1}, rejoined=set()) == [2]
    assert late_agents(expected, answered, lost=set(), rejoined=set()) == [1, 2]
