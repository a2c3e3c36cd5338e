"""The summary's d(s) from a scoring process (deploy.scorer, an OS process of its own): its
scores are this process's, bit for bit, and one that dies leaves the scoring here (the
tests of deploy.evaluation without a process are in test_evaluation.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.runconfig import RunConfig
from deploy.evaluation import SummaryTap, quick_scores
from deploy.inproc import run_inproc
from deploy.scorer import ScorerProcess
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes


def _config(**kw) -> RunConfig:
    base = dict(run_id="ev", n_agents=4, method=2, beta="achievement-decrease", steps=450)
    return RunConfig(**{**base, **kw})


def _expected(path: Path) -> list[tuple[int, float]]:
    scores = evaluate_log(read_log(path), workers=1).scores
    chosen = sorted({0, len(scores) - 2, len(scores) - 1} - {-1})
    return [(scores[j].period, scores[j].d) for j in chosen]


def test_the_scoring_process_gives_the_scores_of_this_one(tmp_path):
    config = _config()
    with ScorerProcess() as scorer:
        tap = SummaryTap(config, scorer)
        run_inproc(config, tmp_path / "run.mcap", watch=tap, viewing=False)
        scores = quick_scores(tmp_path / "run.mcap", tap=tap, note=lambda _t: None)
        assert scorer.used_early == (1, 3, 4)
        assert list(scores.periods) == _expected(tmp_path / "run.mcap")
    with ScorerProcess() as scorer:  # no tap: it reads the log
        from_log = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
        assert from_log == scores and scorer.used_early == ()


def test_a_scoring_process_that_died_leaves_the_scoring_here(tmp_path):
    config = _config(n_agents=3, steps=250)
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    notes: list[str] = []
    with ScorerProcess(note=notes.append) as scorer:
        scorer._process.kill()  # the process this test started, by its own handle
        scorer._process.wait()
        scores = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
    assert list(scores.periods) == _expected(tmp_path / "run.mcap")
    assert len(notes) == 1 and "scoring process failed" in notes[0], notes
