"""Figures of the metric: d(s) against s, and the paper's trajectory snapshots.

Figures are drawn on ``matplotlib.figure.Figure`` with the Agg canvas directly, so nothing
here touches pyplot's global backend or state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from agents.shapes import shape_from_spec
from recorder.metric import Evaluation, PeriodScore

SNAPSHOT_STEPS = (0, 100, 250, 500, 750)  # and the last step (the paper's figures)
TRAIL = 30  # positions drawn behind each rover
SHAPE_SAMPLES = 400


def _save(figure: Figure, path: str | Path) -> Path:
    path = Path(path)
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=110)
    return path


def _label(evaluation: Evaluation) -> str:
    text = evaluation.run.label
    return text if evaluation.resample == 1 else f"{text}, resample {evaluation.resample}"


def plot_metric(evaluations: Sequence[Evaluation], path: str | Path) -> Path:
    """d(s) against the period s, one line per log, labelled by its run configuration."""
    figure = Figure(figsize=(7.5, 4.5), layout="constrained")
    ax = figure.add_subplot()
    for evaluation in evaluations:
        scored = [s for s in evaluation.scores if s.d is not None]
        ax.plot(
            [s.period for s in scored], [s.d for s in scored], marker="o", label=_label(evaluation)
        )
    ax.set_xlabel("period s")
    ax.set_ylabel("d(s)")
    ax.set_title("formation error d(s): mean Fréchet distance after the best similarity")
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize="small")
    return _save(figure, path)


def snapshot_steps(last: int, steps: Sequence[int] = SNAPSHOT_STEPS) -> list[int]:
    """The paper's snapshot steps that the run reached, and its last step."""
    out = [k for k in steps if k < last]
    return [*out, last]


def _score_at(scores: Sequence[PeriodScore], k: int) -> PeriodScore | None:
    """The score of the period holding step k, else of the nearest scored period."""
    scored = [s for s in scores if s.transform is not None]
    if not scored:
        return None
    for s in scored:
        if s.k0 <= k <= s.k1:
            return s
    return min(scored, key=lambda s: min(abs(k - s.k0), abs(k - s.k1)))


def plot_trajectories(evaluations: Sequence[Evaluation], path: str | Path) -> Path:
    """Per log a row of snapshots at k = 0, 100, 250, 500, 750 and the last step.

    Each panel shows the desired shape under the similarity fitted for the period of that
    step (dashed) and each rover's last 30 positions up to k (its position at k marked).
    """
    rows = len(evaluations)
    columns = max(len(snapshot_steps(int(e.run.ks.max()))) for e in evaluations)
    figure = Figure(figsize=(2.6 * columns, 2.8 * rows + 0.4), layout="constrained")
    t = np.linspace(0.0, 1.0, SHAPE_SAMPLES + 1)
    for r, evaluation in enumerate(evaluations):
        run = evaluation.run
        gamma = shape_from_spec(run.config.shape).points(t)
        ks = run.ks
        colours = [f"C{i % 10}" for i in range(run.config.n_agents)]
        for c, k in enumerate(snapshot_steps(int(ks.max()))):
            ax = figure.add_subplot(rows, columns, r * columns + c + 1)
            score = _score_at(evaluation.scores, k)
            if score is not None:
                desired = score.transform.apply(gamma)
                ax.plot(desired[:, 0], desired[:, 1], "k--", lw=0.8, alpha=0.6)
            window = (ks <= k) & (ks > k - TRAIL)
            trail = run.positions[window]  # (w, N, 2)
            for i in range(run.config.n_agents):
                ax.plot(trail[:, i, 0], trail[:, i, 1], "-", color=colours[i], lw=1.0)
                if len(trail):
                    ax.plot(trail[-1, i, 0], trail[-1, i, 1], "o", color=colours[i], ms=3)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"k = {k}", fontsize="small")
            ax.tick_params(labelsize="x-small")
            if c == 0:
                ax.set_ylabel(_label(evaluation), fontsize="x-small")
    figure.suptitle("desired shape (dashed, fitted similarity) and the last 30 positions")
    return _save(figure, path)
