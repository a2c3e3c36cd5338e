"""Figures of the metric: d(s) against s, and the paper's trajectory snapshots.

Figures are drawn on ``matplotlib.figure.Figure`` with the Agg canvas directly, so nothing
here touches pyplot's global backend or state.
"""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus.links import DIRECTIONS, PARAM_FIELDS, LinkTable
from recorder.evaluate.metric import Evaluation, PeriodScore

SNAPSHOT_STEPS = (0, 100, 250, 500, 750)  # and the last step (the paper's figures)
TRAIL = 30  # positions drawn behind each rover
SHAPE_SAMPLES = 400
PANEL = 3.2  # inches, each snapshot panel (square)
ROW_TITLE = 0.45  # inches above each row for its run's label
COLOURBAR = 0.9  # inches for the agents' colour bar
# the trajectory figure's fixed layout, in inches
FIGURE_TITLE = 0.36  # above the rows, for the figure's title
FIGURE_FOOT = 0.14  # below the last row
PANEL_MARGINS = (0.5, 0.42, 0.06, 0.26)  # of a panel around its axes (left, bottom, right, top)
Y_LABEL = 0.18  # left of the first column, for its y label
BAR = (0.1, 0.12, 0.85)  # the colour bar's gap from the panels, its width, its share of a row
AGENT_CMAP = "turbo"


def _save(figure: Figure, path: str | Path) -> Path:
    path = Path(path)
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=110)
    return path


def _label(evaluation: Evaluation) -> str:
    text = evaluation.run.label
    return text if evaluation.resample == 1 else f"{text}, resample {evaluation.resample}"


# the fields a legend names first, in this order (then the others, sorted)
LEGEND_ORDER = ("method", "n_agents", "shape", "beta", "alpha", "eta", "dropout", "latency",
                "jitter", "estimator", "seed", "resample")  # fmt: skip
LEGEND_TITLE = ("method", "n_agents", "shape", "beta", "alpha", "seed")  # shared: the title
LEGEND_FIELDS = 4  # a label names at most this many of the fields that differ


def _value(value: object) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, dict):
        return json.dumps(value, sort_keys=True, separators=(",", ":"))
    return str(value)


def config_fields(config: RunConfig, resample: int = 1) -> dict[str, str]:
    """A run's configuration as flat ``{field: text}``: the shape by its name, the link
    table as ``dropout``, ``latency``, ``jitter`` (one value when every link has it, else
    per direction, else "per agent"); the run id, and under Method 1 the fields only
    Method 2 reads, left out."""
    wire = config.to_wire()
    unused = ("beta", "beta_params", "estimator") if config.method == 1 else ()  # Method 2's
    skip = ("run_id", "links", "shape", *unused)
    out = {k: _value(v) for k, v in wire.items() if k not in skip}
    shape = config.shape
    out["shape"] = str(shape.get("name", shape.get("path", _value(shape))))
    table = (
        LinkTable.uniform(config.n_agents)
        if config.links is None
        else LinkTable.from_wire(config.links)
    )
    for param in PARAM_FIELDS:
        values = {d: {getattr(p, param) for p in getattr(table, d)} for d in DIRECTIONS}
        if len(values["down"] | values["up"]) == 1:
            out[param] = _value(next(iter(values["down"] | values["up"])))
        else:
            for d in DIRECTIONS:
                out[f"{param} {d}"] = (
                    _value(next(iter(values[d]))) if len(values[d]) == 1 else "per agent"
                )
    out["resample"] = str(resample)
    return out


def legend_labels(evaluations: Sequence[Evaluation]) -> tuple[list[str], str]:
    """(a label per log naming what differs between the logs' runs, the legend's title
    naming what they share). One log: its whole label. Runs that differ in nothing: the
    log files' names."""
    if len(evaluations) == 1:
        return [_label(evaluations[0])], ""
    fields = [config_fields(e.run.config, e.resample) for e in evaluations]
    keys = [k for k in fields[0] if all(k in f for f in fields)]
    rank = {k: j for j, k in enumerate(LEGEND_ORDER)}
    keys.sort(key=lambda k: (rank.get(k.split()[0], len(rank)), k))
    differ = [k for k in keys if len({f.get(k) for f in fields}) > 1]
    differ += [k for f in fields for k in f if k not in keys and k not in differ]
    same = [k for k in keys if k not in differ and k in LEGEND_TITLE]
    title = ", ".join(f"{k}={fields[0][k]}" for k in same)
    if not differ:
        return [Path(e.run.path).name for e in evaluations], title
    shown = differ[:LEGEND_FIELDS]
    more = ", ..." if len(differ) > LEGEND_FIELDS else ""
    labels = [", ".join(f"{k}={f.get(k, '-')}" for k in shown) + more for f in fields]
    if len(set(labels)) < len(labels):  # what is shown does not tell them apart
        labels = [f"{label} ({Path(e.run.path).name})" for label, e in zip(labels, evaluations)]
    return labels, title


def plot_metric(evaluations: Sequence[Evaluation], path: str | Path) -> Path:
    """d(s) against the period s, one line per log, labelled by what differs between the
    logs' runs (``legend_labels``; the legend's title says what they share)."""
    figure = Figure(figsize=(7.5, 4.5), layout="constrained")
    ax = figure.add_subplot()
    many = len(evaluations) > 10  # beyond the 10 colours of the default cycle: a colour map
    colours = colormaps[AGENT_CMAP](np.linspace(0.05, 0.95, len(evaluations)))
    labels, common = legend_labels(evaluations)
    for evaluation, colour, label in zip(evaluations, colours, labels):
        scored = [s for s in evaluation.scores if s.d is not None]
        ax.plot(
            [s.period for s in scored],
            [s.d for s in scored],
            marker="o",
            label=label,
            **({"color": colour} if many else {}),
        )
    ax.set_xlabel("period s (1/eta steps each)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))  # periods are whole numbers
    ax.set_ylabel("d(s) (shape units)")
    ax.set_title("formation error d(s): mean Fréchet distance after the best similarity")
    ax.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0)
    title = textwrap.fill(common, 60) if common else None
    ax.legend(fontsize="small", title=title, title_fontsize="x-small")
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


def agent_colours(n: int) -> tuple[ListedColormap, BoundaryNorm]:
    """One colour per agent from a continuous map (neighbours in the pursuit cycle get
    neighbouring colours), and the norm that maps agent i to its colour."""
    cmap = ListedColormap(colormaps[AGENT_CMAP](np.linspace(0.05, 0.95, max(n, 1))))
    return cmap, BoundaryNorm(np.arange(-0.5, n + 0.5), cmap.N)


def plot_trajectories(evaluations: Sequence[Evaluation], path: str | Path) -> Path:
    """``trajectory_figure`` of the logs, written to ``path``."""
    return _save(trajectory_figure(evaluations), path)


def trajectory_figure(evaluations: Sequence[Evaluation]) -> Figure:
    """Per log a row of snapshots at k = 0, 100, 250, 500, 750 and the last step.

    Each panel shows the desired shape under the similarity fitted for the period of that
    step (dashed) and each rover's last 30 positions up to k (its position at k marked),
    one colour per agent with a colour bar of the agent indices; each row is titled by
    its run's configuration.

    The panels sit on a fixed grid in inches (``PANEL_MARGINS``), all of one size, so no
    layout engine is needed (matplotlib's constrained layout measured every tick label
    twice over, half the figure's time).
    """
    rows = len(evaluations)
    columns = max(len(snapshot_steps(int(e.run.ks.max()))) for e in evaluations)
    width = PANEL * columns + COLOURBAR
    height = (PANEL + ROW_TITLE) * rows + FIGURE_TITLE + FIGURE_FOOT
    figure = Figure(figsize=(width, height))

    def box(x: float, y: float, w: float, h: float) -> tuple[float, float, float, float]:
        """A rectangle given in inches from the bottom left, in figure fractions."""
        return x / width, y / height, w / width, h / height

    left, bottom, right, top = PANEL_MARGINS
    pitch = PANEL - Y_LABEL / columns  # the columns share the y label's room
    plot_height = PANEL - bottom - top
    gap, bar_width, bar_share = BAR
    t = np.linspace(0.0, 1.0, SHAPE_SAMPLES + 1)
    for r, evaluation in enumerate(evaluations):
        row_top = height - FIGURE_TITLE - r * (PANEL + ROW_TITLE)
        plot_bottom = row_top - ROW_TITLE - PANEL + bottom
        run = evaluation.run
        n = run.config.n_agents
        gamma = shape_from_spec(run.config.shape).points(t)
        ks = run.ks
        cmap, norm = agent_colours(n)
        colours = cmap(norm(np.arange(n)))
        for c, k in enumerate(snapshot_steps(int(ks.max()))):
            x = Y_LABEL + c * pitch + left
            ax = figure.add_axes(box(x, plot_bottom, pitch - left - right, plot_height))
            score = _score_at(evaluation.scores, k)
            if score is not None:
                desired = score.transform.apply(gamma)
                ax.plot(desired[:, 0], desired[:, 1], "k--", lw=0.8, alpha=0.6)
            window = (ks <= k) & (ks > k - TRAIL)
            trail = run.positions[window]  # (w, N, 2)
            if len(trail):
                segments = np.ascontiguousarray(trail.transpose(1, 0, 2))  # (N, w, 2)
                ax.add_collection(LineCollection(segments, colors=colours, lw=1.2))
                ax.scatter(
                    trail[-1, :, 0], trail[-1, :, 1], c=colours, s=14, edgecolors="k",
                    linewidths=0.3, zorder=3,
                )  # fmt: skip
            ax.autoscale_view()
            ax.set_aspect("equal", adjustable="datalim")
            title = f"k = {k}"
            if score is not None and score.d is not None:
                title += f"   (d({score.period}) = {score.d:.3g})"
            ax.set_title(title, fontsize="small")
            ax.tick_params(labelsize="x-small")
            ax.set_xlabel("x (shape units)", fontsize="small")
            if c == 0:
                ax.set_ylabel("y (shape units)", fontsize="small")
        bar_bottom = plot_bottom + plot_height * (1 - bar_share) / 2
        cax = figure.add_axes(
            box(columns * PANEL + gap, bar_bottom, bar_width, plot_height * bar_share)
        )
        bar = figure.colorbar(ScalarMappable(norm=norm, cmap=cmap), cax=cax)
        bar.set_label("agent", fontsize="small")
        bar.set_ticks(agent_ticks(n))
        bar.ax.tick_params(labelsize="x-small")
        figure.text(
            columns * PANEL / 2 / width,
            (row_top - ROW_TITLE * 0.45) / height,
            _label(evaluation),
            ha="center",
            va="center",
            fontsize="medium",
        )
    figure.suptitle(
        "desired shape (dashed: the similarity fitted for the period) and each rover's "
        f"last {TRAIL} positions (dot: at k)",
        y=1 - FIGURE_TITLE * 0.55 / height,
        va="center",
        fontsize="medium",
    )
    return figure


def agent_ticks(n: int) -> list[int]:
    """At most about 10 integer ticks from 0 to n - 1, the last agent included."""
    step = max(1, math.ceil(n / 10))
    ticks = list(range(0, n, step))
    if ticks[-1] != n - 1:
        ticks.append(n - 1)
    return ticks
