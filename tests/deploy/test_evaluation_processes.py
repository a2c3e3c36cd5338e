"""The summary's d(s) from a scoring process (deploy.scorer, an OS process of its own): its
scores are this process's, bit for bit, from what an in-process run handed over or from
the log; one that dies leaves the scoring here; it ends at once when the launcher closes
it (the tests of deploy.evaluation without a process are in test_evaluation.py)."""

from __future__ import annotations

import pytest
from summary_runs import summary_config, whole_log_scores, written_in_turn

from bus import keys
from deploy.evaluation import SummaryTap, peek_step, quick_scores
from deploy.inproc import run_inproc
from deploy.scorer import ScorerProcess
from recorder.logfile.log import LogWriter, read_log

pytestmark = pytest.mark.processes


def test_the_scoring_process_gives_the_scores_of_this_one(tmp_path):
    config = summary_config()
    with ScorerProcess() as scorer:
        tap = SummaryTap(config, scorer)
        run_inproc(config, tmp_path / "run.mcap", watch=tap, viewing=False)
        scores = quick_scores(tmp_path / "run.mcap", tap=tap, note=lambda _t: None)
        assert scorer.used_early == (1, 3, 4)
        assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")
    with ScorerProcess() as scorer:  # no tap: it reads the log
        from_log = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
        assert from_log == scores and scorer.used_early == ()


def test_the_scoring_process_scores_a_followed_log_as_it_is_written(tmp_path):
    config = summary_config()
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    with ScorerProcess() as scorer:
        scorer.follow(config, tmp_path / "swarm.mcap")
        written_in_turn(tmp_path / "run.mcap", tmp_path / "swarm.mcap", config)
        scores = quick_scores(tmp_path / "swarm.mcap", scoring=scorer, note=lambda _t: None)
        assert scorer.used_early == (1, 3, 4)
    assert list(scores.periods) == whole_log_scores(tmp_path / "swarm.mcap")


def test_a_scoring_process_that_died_leaves_the_scoring_here(tmp_path):
    config = summary_config(n_agents=3, steps=250)
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    notes: list[str] = []
    with ScorerProcess(note=notes.append) as scorer:
        scorer._process.kill()  # the process this test started, by its own handle
        scorer._process.wait()
        scores = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
    assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")
    assert len(notes) == 1 and "scoring process failed" in notes[0], notes


def test_a_handed_over_period_that_lacks_a_report_is_scored_from_the_whole_log(tmp_path):
    """Agent 2's telemetry of step 320 is missing: period 4's early score cannot be the
    whole log's, so the process puts the messages it was handed back in front of the
    rest, finds period 4 short in them, and reads the log: periods 1 and 3 scored early,
    the whole log's scores all the same."""
    config = summary_config(method=2, beta="constant")
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    dropped = keys.telemetry(config.run_id, 2)
    cut = tmp_path / "cut.mcap"
    with ScorerProcess() as scorer:
        tap = SummaryTap(config, scorer)
        with LogWriter(cut, config) as out:
            for m in read_log(tmp_path / "run.mcap").messages:
                if not (m.topic == dropped and peek_step(m.data) == 320):
                    out.write(m.topic, m.log_time, m.data)
                    tap(m.topic, m.log_time, m.data)  # as the run hands its log over
        assert tap.kept() is not None
        scores = quick_scores(cut, tap=tap, note=lambda _t: None)
        assert scorer.used_early == (1, 3)
    assert list(scores.periods) == whole_log_scores(cut)


def test_the_process_ends_at_once_when_closed(tmp_path):
    config = summary_config(n_agents=3, method=1, steps=250)
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    with ScorerProcess() as scorer:
        process = scorer._process  # this test's own child, by its handle
        scores = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
    # close waits its grace, then kills: a process still tearing down would be -9
    assert process.returncode == 0
    assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")


def test_a_deploy_folder_where_the_launcher_is_run_is_not_imported(tmp_path, monkeypatch):
    """A user's own project beside them, with a deploy/ package of its own: the process
    imports this project's, not the working directory's."""
    config = summary_config(n_agents=3, method=1, steps=250)
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    (tmp_path / "deploy").mkdir()
    (tmp_path / "deploy" / "__init__.py").write_text("raise SystemExit('the wrong deploy')\n")
    monkeypatch.chdir(tmp_path)
    notes: list[str] = []
    with ScorerProcess(note=notes.append) as scorer:
        scores = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
    assert notes == [] and list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")
