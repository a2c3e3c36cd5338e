"""The runs that the summary's d(s) is tested on, the whole log's scores of the periods it
shows (recorder.evaluate.metric.evaluate_log), and a log written as a recorder writes it,
for test_evaluation.py and test_evaluation_processes.py."""

from __future__ import annotations

import hashlib
from pathlib import Path

from conftest import wait_for

from agents.runconfig import RunConfig
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import LogWriter, read_log


def summary_config(**kw) -> RunConfig:
    base = dict(run_id="ev", n_agents=4, method=2, beta="achievement-decrease", steps=450)
    return RunConfig(**{**base, **kw})


def whole_log_scores(path: Path) -> list[tuple[int, float]]:
    """(period, d) of the first and the last two complete periods of the whole log.

    The evaluator is deterministic, so a log whose configuration and messages were scored
    before (the same run written again, or cut only in its summary) is not scored again:
    0.19 s each."""
    log = read_log(path)
    content = hashlib.sha256(log.config.encode())
    for m in log.messages:
        content.update(b"%s %d %d " % (m.topic.encode(), m.log_time, len(m.data)) + m.data)
    key = content.digest()
    if key not in _SCORED:
        scores = evaluate_log(log, workers=1).scores
        chosen = sorted({0, len(scores) - 2, len(scores) - 1} - {-1})
        _SCORED[key] = [(scores[j].period, scores[j].d) for j in chosen]
    return list(_SCORED[key])


_SCORED: dict[bytes, list[tuple[int, float]]] = {}  # by the sha256 of what a log holds


def written_in_turn(src, dst, config, until=lambda: True, flush_every: int = 500) -> None:
    """``src``'s messages written to ``dst`` as a recorder writes them (a chunk every
    ``flush_every`` messages); once half are written, ``until()`` is waited for."""
    messages = read_log(src).messages
    with LogWriter(dst, config) as out:
        for j, m in enumerate(messages, 1):
            out.write(m.topic, m.log_time, m.data)
            if j % flush_every == 0:
                out.flush()
            if j == len(messages) // 2:
                wait_for(until, "the reader to take the first half of the log", interval=0.01)
