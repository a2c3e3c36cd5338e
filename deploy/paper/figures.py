"""The report's figures: shapes, d(s) with a band over seeds, the sweeps, bus vs in-process.

Drawn on ``matplotlib.figure.Figure`` with the Agg canvas (no pyplot state), like
``recorder.evaluate.plots``, whose trajectory snapshots the report reuses.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, NullFormatter

from agents.shapes import shape_from_spec
from deploy.paper.experiments import Entry
from deploy.paper.runner import RunResult, band
from recorder.evaluate.metric import Evaluation

DPI = 100
D_LABEL = "d(s) (u, log scale)"
S_LABEL = "period s (100 steps each)"


def _mantissa(v: float) -> int:
    return round(v / 10 ** math.floor(math.log10(v))) if v > 0 else 0


def plain_log(ax, axis: str = "y") -> None:
    """Plain numbers (10, 20, 50, 100) on a log axis: every tick within one decade, else
    the decades and their 2 and 5 multiples."""
    which = ax.yaxis if axis == "y" else ax.xaxis
    low, high = ax.get_ylim() if axis == "y" else ax.get_xlim()
    plain = FuncFormatter(lambda v, _: f"{v:g}")
    some = FuncFormatter(lambda v, _: f"{v:g}" if _mantissa(v) in (2, 5) else "")
    which.set_major_formatter(plain)
    which.set_minor_formatter(plain if high / max(low, 1e-300) < 10 else some)


def period_axes(ax, log: bool) -> None:
    """d(s) over periods 1 to 10: ticks, grid, labels; a log scale in plain numbers."""
    if log:
        ax.set_yscale("log")
        plain_log(ax)
    ax.set_xticks(range(1, 11))
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlabel(S_LABEL)
    ax.set_ylabel(D_LABEL)


def save(figure: Figure, path: Path) -> Path:
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=DPI)
    return path


def shapes_figure(names: Sequence[str], path: Path) -> Path:
    """Each desired shape gamma(t), t in [0, 1), with its start gamma(0) and direction."""
    columns = 4
    rows = -(-len(names) // columns)
    figure = Figure(figsize=(3.0 * columns, 3.0 * rows + 0.4), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    t = np.linspace(0.0, 1.0, 801)
    for ax, name in zip(axes, names):
        shape = shape_from_spec({"kind": "builtin", "name": name})
        p = shape.points(t)
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.5)
        ax.plot(*p[0], "o", color="k", ms=5, label="gamma(0)")
        j = 40  # an arrow along the direction of increasing t, near the start
        ax.annotate(
            "", xy=p[j + 8], xytext=p[j], arrowprops={"arrowstyle": "->", "color": "tab:red"}
        )
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
        ax.tick_params(labelsize="x-small")
    for ax in axes[len(names) :]:
        ax.set_axis_off()
    axes[0].legend(fontsize="x-small", loc="best")
    figure.suptitle(
        "desired shapes gamma(t) in shape units (dot: t = 0; arrow: direction of t); "
        "a formation draws them enlarged 1/eta = 100 times"
    )
    return save(figure, path)


def _curves(
    ax, entries: Sequence[Entry], results: dict[str, dict[int, RunResult]], log: bool = True
) -> None:
    colours = [f"C{i}" for i in range(10)]
    for i, entry in enumerate(entries):
        runs = results[entry.setting.key]
        periods = len(next(iter(runs.values())).d)
        s = np.arange(1, periods + 1)
        stats = [band(r.d[j] for r in runs.values()) for j in range(periods)]
        med = np.array([b[0] if b else np.nan for b in stats])
        lo = np.array([b[1] if b else np.nan for b in stats])
        hi = np.array([b[2] if b else np.nan for b in stats])
        colour = colours[i % 10]
        ax.plot(s, med, marker="o", ms=3, color=colour, label=entry.label)
        ax.fill_between(s, lo, hi, color=colour, alpha=0.18, lw=0)
    period_axes(ax, log)


def ds_figure(
    entries: Sequence[Entry],
    results: dict[str, dict[int, RunResult]],
    title: str,
    path: Path,
    seeds: int,
) -> Path:
    """d(s) of each entry: median over the seeds, min-max band."""
    figure = Figure(figsize=(9.5, 4.6), layout="constrained")
    ax = figure.add_subplot()
    _curves(ax, entries, results)
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title(f"{title}\nline: median over {seeds} seeds; band: min to max", fontsize="medium")
    return save(figure, path)


def ds_panels(
    panels: Sequence[tuple[str, Sequence[Entry]]],
    results: dict[str, dict[int, RunResult]],
    title: str,
    path: Path,
    seeds: int,
) -> Path:
    """One d(s) panel per (title, entries), shared axes, one legend."""
    columns = min(3, max(2, len(panels)))
    rows = -(-len(panels) // columns)
    figure = Figure(figsize=(4.6 * columns, 3.6 * rows + 0.6), layout="constrained")
    axes = figure.subplots(rows, columns, squeeze=False, sharey=True).ravel()
    for ax, (name, entries) in zip(axes, panels):
        _curves(ax, entries, results)
        ax.set_title(name, fontsize="medium")
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    handles, labels = axes[0].get_legend_handles_labels()
    if len(panels) < len(axes):
        axes[len(panels)].legend(handles, labels, loc="center", fontsize="medium")
    else:
        figure.legend(handles, labels, loc="outside lower center", ncol=len(labels))
    figure.suptitle(f"{title}\nline: median over {seeds} seeds; band: min to max")
    return save(figure, path)


def sweep_figure(
    sweeps: Sequence[tuple[str, str, bool, Sequence[Entry]]],
    results: dict[str, dict[int, RunResult]],
    path: Path,
    seeds: int,
) -> Path:
    """d(10) against a swept value, a line per method: (title, x label, log x, entries)."""
    figure = Figure(figsize=(10.5, 7.6), layout="constrained")
    axes = figure.subplots(2, 2, squeeze=False).ravel()
    for ax, (title, xlabel, logx, entries) in zip(axes, sweeps):
        for i, label in enumerate(dict.fromkeys(e.label for e in entries)):
            line = [e for e in entries if e.label == label]
            xs = np.array([e.x for e in line], dtype=float)
            stats = [band(r.d[-1] for r in results[e.setting.key].values()) for e in line]
            med = np.array([b[0] if b else np.nan for b in stats])
            lo = np.array([b[1] if b else np.nan for b in stats])
            hi = np.array([b[2] if b else np.nan for b in stats])
            ax.plot(xs, med, marker="o", color=f"C{i}", label=label)
            ax.fill_between(xs, lo, hi, color=f"C{i}", alpha=0.18, lw=0)
        if logx:
            ax.set_xscale("log")
            xs = sorted({e.x for e in entries})
            ax.set_xticks(xs, [f"{x:g}" for x in xs])
            ax.xaxis.set_minor_formatter(NullFormatter())
        else:
            ax.set_xticks(sorted({e.x for e in entries}))
        ax.set_yscale("log")
        plain_log(ax)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("d(10) (u, log scale)")
        ax.set_title(title, fontsize="medium")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
    figure.suptitle(
        f"final formation error d(10) (line: median over {seeds} seeds; band: min to max); "
        "Method 2 with achievement-decrease, lockstep"
    )
    return save(figure, path)


def until(evaluation: Evaluation, last: int) -> Evaluation:
    """``evaluation`` with the states after step ``last`` left out (the snapshots end at
    k = 999, the last step the controllers acted on, as the paper's do)."""
    run = evaluation.run
    keep = run.ks <= last
    cut = dataclasses.replace(
        run, ks=run.ks[keep], positions=run.positions[keep], tau=run.tau[keep]
    )
    return dataclasses.replace(evaluation, run=cut)


def bus_figure(
    rows: Sequence[tuple[str, Sequence[float | None], Sequence[float | None]]], path: Path
) -> Path:
    """d(s) of the same runs in process and over the bus: (label, inproc d, bus d)."""
    figure = Figure(figsize=(7.5, 4.6), layout="constrained")
    ax = figure.add_subplot()
    for i, (label, inproc, bus) in enumerate(rows):
        s = np.arange(1, len(inproc) + 1)
        ax.plot(s, np.array(inproc, dtype=float), color=f"C{i}", lw=3, alpha=0.5,
                label=f"{label}: in process")  # fmt: skip
        ax.plot(s, np.array(bus, dtype=float), "x--", color=f"C{i}", label=f"{label}: bus")
    period_axes(ax, log=True)
    ax.legend(fontsize="small")
    ax.set_title("the same configurations in process and over the Zenoh bus (lockstep, seed 0)")
    return save(figure, path)
