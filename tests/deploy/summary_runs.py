"""The runs that the summary's d(s) is tested on, and the whole log's scores of the
periods it shows (recorder.evaluate.metric.evaluate_log), for test_evaluation.py and
test_evaluation_processes.py."""

from __future__ import annotations

from pathlib import Path

from agents.runconfig import RunConfig
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log


def summary_config(**kw) -> RunConfig:
    base = dict(run_id="ev", n_agents=4, method=2, beta="achievement-decrease", steps=450)
    return RunConfig(**{**base, **kw})


def whole_log_scores(path: Path) -> list[tuple[int, float]]:
    """(period, d) of the first and the last two complete periods of the whole log."""
    scores = evaluate_log(read_log(path), workers=1).scores
    chosen = sorted({0, len(scores) - 2, len(scores) - 1} - {-1})
    return [(scores[j].period, scores[j].d) for j in chosen]
