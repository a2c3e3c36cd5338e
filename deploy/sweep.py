"""Sweeps: a grid of settings over seeds, run and scored in parallel, resumable.

    python -m deploy.sweep --method 2 --beta constant,achievement-decrease \\
        --alpha 0.01,0.1 --seeds 0-19 --out sweeps/beta-alpha

Every combination of the grid's values (a ``Grid``) is a setting
(``deploy.paper.experiments.Setting``); each setting runs once per seed, in process by
default (``deploy.paper.runner.run_one``: ``deploy.inproc.run_inproc``, scored by
``recorder.evaluate.metric.evaluate_log``), or as a swarm of OS processes on the Zenoh bus with
``--bus`` (``deploy.swarm.run_swarm``), over worker processes. Each finished run (a
cell) is saved at once in ``OUT/cells/``; a rerun skips the cells already there. At the
end ``OUT`` holds ``runs.csv`` and ``runs.json`` (d(s) per period, formed, broke up, per
run; per setting in the JSON too) and ``d.png`` (d(s): median and min-max band over the
seeds, per setting). What the files hold: docs/sweeps.md.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import itertools
import json
import math
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from tqdm import tqdm

from agents.errors import AgentsError
from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus.errors import BusError
from bus.stopflag import interrupt_on
from deploy.options import MAX_ALPHA
from deploy.paper import PaperError
from deploy.paper.experiments import METHOD2_BETA, STEPS, Setting
from deploy.paper.report import broke_up, formed
from deploy.paper.runner import RunResult, band, run_one, score_log, warm
from deploy.runid import logs_dir
from recorder.errors import RecorderError

CELLS = "cells"
BUS_RUNS = "bus"  # OUT/bus: a failed bus run's log and process output
MAX_SEEDS = 100_000
BUS_RECORD = ("state", "run", "event", "telemetry")  # what scoring needs: no viewing channels


class SweepError(Exception):
    """A grid value, seed list or output that cannot be used; the message names it."""


@dataclass(frozen=True)
class Grid:
    """The values of each setting field to sweep; every combination is one setting."""

    method: tuple[int, ...] = (2,)
    shape: tuple[str, ...] = ("fourier1",)
    n: tuple[int, ...] = (3,)
    beta: tuple[str, ...] = (METHOD2_BETA,)
    alpha: tuple[float, ...] = (0.01,)
    estimator: tuple[str, ...] = ("matched",)
    dropout: tuple[float, ...] = (0.0,)
    latency: tuple[float, ...] = (0.0,)

    def settings(self) -> list[Setting]:
        """Every combination, in grid order, once (Method 1 has no beta, no estimator)."""
        names = [f.name for f in fields(self)]
        seen: dict[str, Setting] = {}
        for values in itertools.product(*(getattr(self, name) for name in names)):
            setting = Setting(**dict(zip(names, values)))
            seen.setdefault(setting.key, setting)
        return list(seen.values())


@dataclass(frozen=True)
class Cell:
    """One run of the sweep: a setting with a seed."""

    setting: Setting
    seed: int
    steps: int
    bus: bool = False

    @property
    def name(self) -> str:
        """Its file name in ``OUT/cells`` (without .json)."""
        return f"{self.setting.key}-K{self.steps}-s{self.seed}" + ("-bus" if self.bus else "")

    def config(self) -> RunConfig:
        return self.setting.config(self.seed, self.steps)


@dataclass
class SweepResult:
    """The runs of a sweep by cell, those that failed (with why), and what it took."""

    cells: list[Cell]
    results: dict[Cell, RunResult] = field(default_factory=dict)
    failed: dict[Cell, str] = field(default_factory=dict)
    skipped: int = 0  # finished in an earlier run of the sweep
    wall: float = 0.0


def parse_seeds(text: str) -> tuple[int, ...]:
    """``0-19``, ``3``, ``0,2,5-7``: the seeds, in order, each once; SweepError if bad."""
    seeds: dict[int, None] = {}
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        try:
            first, last = int(low), int(high) if dash else int(low)
        except ValueError:
            raise SweepError(f"--seeds {text!r}: {part!r} is not a seed or a range A-B") from None
        if not 0 <= first <= last:
            raise SweepError(f"--seeds {text!r}: {part!r} is not a range A-B with 0 <= A <= B")
        if len(seeds) + last - first + 1 > MAX_SEEDS:
            raise SweepError(f"--seeds {text!r}: more than {MAX_SEEDS:,} seeds")
        seeds.update(dict.fromkeys(range(first, last + 1)))
    return tuple(seeds)


def plan(grid: Grid, seeds: Sequence[int], steps: int = STEPS, bus: bool = False) -> list[Cell]:
    """Every cell of the sweep, each checked (a run configuration is built for it, its shape
    made): SweepError naming the first bad value, before anything runs."""
    if not seeds:
        raise SweepError("no seeds")
    for name in (f.name for f in fields(grid)):
        if not getattr(grid, name):
            raise SweepError(f"--{_option(name)}: no value")
    cells = []
    for setting in grid.settings():
        try:
            config = setting.config(seeds[0], steps)
            shape_from_spec(config.shape)
            for seed in seeds:
                setting.config(seed, steps)
        except (BusError, AgentsError) as exc:
            raise SweepError(f"{setting.key}: {exc}") from None
        if not setting.alpha < MAX_ALPHA:
            raise SweepError(f"{setting.key}: alpha {setting.alpha:g} is not below "
                             f"{MAX_ALPHA:g} (each step overshoots)")  # fmt: skip
        if steps < config.period:
            raise SweepError(
                f"--steps {steps}: below one period ({config.period} steps, 1/eta): no d(s)"
            )
        cells += [Cell(setting, seed, steps, bus) for seed in seeds]
    return cells


def _option(name: str) -> str:
    return "agents" if name == "n" else name


# --- running ---------------------------------------------------------------------------


def _bus_run(cell: Cell, workdir: str) -> RunResult:
    """The cell as a swarm of processes over Zenoh, scored as an in-process run is. Its
    log and process output stay in ``workdir`` if it fails, and go if it does not."""
    from deploy.swarm import SwarmOptions, run_swarm  # only --bus starts processes

    config = cell.config()
    out = Path(workdir) / f"{cell.name}.mcap"
    _remove_run(out)  # an earlier attempt's
    c0 = _cpu_seconds()
    result = run_swarm(config, out, SwarmOptions(progress=False, record=BUS_RECORD))
    c1 = _cpu_seconds()
    if result.interrupted:
        raise KeyboardInterrupt  # Ctrl-C or SIGTERM: the sweep stops, this cell is not done
    if result.world_status != 0 or not result.log_complete:
        raise PaperError(
            f"{cell.name}: the swarm failed ({result.failure or result.world_status}); "
            f"see {out} and {logs_dir(out)}"
        )
    try:
        evaluation, beta, rotations = score_log(out, config)
    except RecorderError as exc:
        raise PaperError(f"{cell.name}: cannot be scored: {exc} (see {out})") from exc
    _remove_run(out)
    summary = result.summary or {}
    links = summary.get("links", {})
    scores = {s.period: s for s in evaluation.scores}
    periods = range(1, cell.steps // config.period + 1)
    return RunResult(
        key=cell.setting.key,
        seed=cell.seed,
        d=tuple(scores[s].d if s in scores else None for s in periods),
        e=tuple(
            scores[s].transform.e if s in scores and scores[s].transform else None for s in periods
        ),
        beta=tuple(beta) if cell.setting.method == 2 else None,
        rotations=tuple(rotations) if cell.setting.method == 2 else None,
        outcome=str(summary.get("outcome", "?")),
        dropped=sum(int(links.get(d, {}).get("dropped", 0)) for d in ("down", "up")),
        run_cpu=c1 - c0,
        eval_cpu=_cpu_seconds() - c1,
    )


def _remove_run(out: Path) -> None:
    out.unlink(missing_ok=True)
    shutil.rmtree(logs_dir(out), ignore_errors=True)


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_cell(cell: Cell, workdir: str) -> RunResult:
    """Run and score one cell (its log is deleted); PaperError if it cannot be scored."""
    if cell.bus:
        return _bus_run(cell, workdir)
    result, _ = run_one(cell.setting, cell.seed, cell.steps, workdir, keep=False)
    if result.outcome == "stopped":  # run_inproc took the Ctrl-C or SIGTERM
        raise KeyboardInterrupt
    return result


def _task(args: tuple[Cell, str]) -> tuple[Cell, RunResult | None, str | None]:
    cell, workdir = args
    try:
        return cell, run_cell(cell, workdir), None
    except PaperError as exc:
        return cell, None, str(exc)


def _map(args: list[tuple[Cell, str]], workers: int) -> Iterator[tuple]:
    if workers == 1:
        yield from map(_task, args)
        return
    context = multiprocessing.get_context("spawn")  # no fork of a process holding threads
    with context.Pool(processes=workers) as pool:
        try:
            yield from pool.imap_unordered(_task, args)
        except BaseException:  # Ctrl-C: stop the workers; the finished cells are saved
            pool.terminate()
            raise
        pool.close()
        pool.join()


def cell_path(out: Path, cell: Cell) -> Path:
    return out / CELLS / f"{cell.name}.json"


def load_cell(out: Path, cell: Cell) -> RunResult | None:
    """The saved result of ``cell``, None if there is none (or one of another configuration,
    or one that does not read: it is run again)."""
    path = cell_path(out, cell)
    try:
        data = json.loads(path.read_text())
        if data["config"] != cell.config().to_wire() or data["bus"] != cell.bus:
            return None
        return RunResult.from_dict(data["result"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def save_cell(out: Path, cell: Cell, result: RunResult) -> None:
    """Write the cell's result atomically: a kill leaves it whole or absent."""
    path = cell_path(out, cell)
    data = {"config": cell.config().to_wire(), "bus": cell.bus, "result": result.to_dict()}
    temporary = path.with_name(f".{path.name}.{os.getpid()}.partial")
    temporary.write_text(json.dumps(data, sort_keys=True))
    os.replace(temporary, path)


def run_sweep(
    cells: Sequence[Cell],
    out: str | Path,
    *,
    workers: int | None = None,
    progress: bool = True,
) -> SweepResult:
    """Run the cells not yet saved in ``out`` over ``workers`` processes (default: one per
    CPU in process, one with the bus), saving each as it ends; then write the tables and
    the figure (``write_outputs``)."""
    out = Path(out)
    (out / CELLS).mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    sweep = SweepResult(cells=list(cells))
    todo = []
    for cell in cells:
        saved = load_cell(out, cell)
        if saved is None:
            todo.append(cell)
        else:
            sweep.results[cell] = saved
    sweep.skipped = len(sweep.results)
    if workers is None:
        workers = 1 if any(c.bus for c in todo) else os.cpu_count() or 1
    workers = max(1, min(workers, len(todo)))
    bar = tqdm(total=len(cells), initial=sweep.skipped, unit="run", disable=not progress,
               mininterval=0.5)  # fmt: skip
    try:
        if todo:
            with tempfile.TemporaryDirectory(prefix="sweep-") as workdir:
                if workers > 1:  # numba's kernels compiled once, before the workers load them
                    warm(workdir)
                bus = out / BUS_RUNS
                if any(c.bus for c in todo):
                    bus.mkdir(exist_ok=True)
                tasks = [(c, str(bus) if c.bus else workdir) for c in todo]
                for cell, result, error in _map(tasks, workers):
                    if result is None:
                        sweep.failed[cell] = error or "failed"
                    else:
                        save_cell(out, cell, result)
                        sweep.results[cell] = result
                    bar.update()
                with contextlib.suppress(OSError):  # kept only where a bus run failed
                    bus.rmdir()
    finally:
        bar.close()
    sweep.wall = time.perf_counter() - start
    write_outputs(sweep, out)
    return sweep


# --- the table and the figure ----------------------------------------------------------


def _finite(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None


def run_rows(sweep: SweepResult) -> list[dict[str, Any]]:
    """One row per finished run, in the order of the cells."""
    rows = []
    for cell in sweep.cells:
        result = sweep.results.get(cell)
        if result is None:
            continue
        s = cell.setting
        row: dict[str, Any] = {
            "setting": s.key, "method": s.method, "shape": s.shape, "agents": s.n,
            "beta": s.beta, "alpha": s.alpha, "estimator": s.estimator, "dropout": s.dropout,
            "latency": s.latency, "seed": cell.seed, "steps": cell.steps, "bus": cell.bus,
            "outcome": result.outcome, "formed": formed(result, s.shape),
            "broke_up": broke_up(result, s.shape),
        }  # fmt: skip
        row["d"] = [_finite(d) for d in result.d]
        rows.append(row)
    return rows


def setting_rows(sweep: SweepResult) -> list[dict[str, Any]]:
    """Per setting: runs, formed, broke up, and d(s) per period: median, min, max."""
    by_key: dict[str, list[dict[str, Any]]] = {}
    for row in run_rows(sweep):
        by_key.setdefault(row["setting"], []).append(row)
    out = []
    for key, rows in by_key.items():
        periods = len(rows[0]["d"])
        bands = [band(r["d"][j] for r in rows) for j in range(periods)]
        out.append({
            "setting": key, "runs": len(rows), "formed": sum(r["formed"] for r in rows),
            "broke_up": sum(r["broke_up"] for r in rows),
            "d_median": [b[0] if b else None for b in bands],
            "d_min": [b[1] if b else None for b in bands],
            "d_max": [b[2] if b else None for b in bands],
        })  # fmt: skip
    return out


def write_outputs(sweep: SweepResult, out: Path) -> list[Path]:
    """``runs.csv``, ``runs.json`` and ``d.png`` in ``out`` (no figure without a finished run).
    The figure shows what ``runs.json`` holds: where that is what it held already and
    every cell is in it, done or failed (a rerun that found every run done), the
    ``d.png`` there is not drawn again."""
    rows = run_rows(sweep)
    periods = max((len(r["d"]) for r in rows), default=0)
    written = [out / "runs.csv", out / "runs.json"]
    with open(written[0], "w", newline="") as f:
        columns = [k for k in (rows[0] if rows else {"setting": 0}) if k != "d"]
        writer = csv.writer(f)
        writer.writerow(columns + [f"d{s}" for s in range(1, periods + 1)])
        for row in rows:
            d = ["" if v is None else repr(v) for v in row["d"]]
            writer.writerow([row[c] for c in columns] + d)
    data = {
        "runs": rows,
        "settings": setting_rows(sweep),
        "failed": {cell.name: why for cell, why in sweep.failed.items()},
    }
    text = json.dumps(data, indent=1) + "\n"
    try:
        same = written[1].read_text(encoding="utf-8") == text
    except (OSError, UnicodeDecodeError):  # none yet, or not this text
        same = False
    written[1].write_text(text, encoding="utf-8")
    if rows:
        drawn = out / "d.png"
        every = all(c in sweep.results or c in sweep.failed for c in sweep.cells)
        written.append(drawn if same and every and drawn.is_file() else figure(sweep, drawn))
    return written


def _label(setting: Setting, varied: Iterable[str]) -> str:
    names = {"n": "N", "method": "Method"}
    values = [(v, getattr(setting, v)) for v in varied]
    parts = [f"{names.get(v, v)} {x:g}" if isinstance(x, float) else f"{names.get(v, v)} {x}"
             for v, x in values if x != "-"]  # fmt: skip  # "-": Method 1 has no beta
    return ", ".join(parts) or setting.key


def figure(sweep: SweepResult, path: Path) -> Path:
    """d(s) per setting: the median over its seeds, a min-max band, on a log scale."""
    import numpy as np
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    from deploy.paper.figures import plain_log, save

    settings = {c.setting.key: c.setting for c in sweep.cells}
    varied = [f.name for f in fields(Setting)  # the fields that differ name the curves
              if len({getattr(s, f.name) for s in settings.values()} - {"-"}) > 1]  # fmt: skip
    figure_ = Figure(figsize=(9.5, 4.6), layout="constrained")
    ax = figure_.add_subplot()
    positive = False
    for i, row in enumerate(setting_rows(sweep)):
        s = np.arange(1, len(row["d_median"]) + 1)
        values = [np.array([np.nan if v is None else v for v in row[k]], dtype=float)
                  for k in ("d_median", "d_min", "d_max")]  # fmt: skip
        label = _label(settings[row["setting"]], varied) + f" ({row['runs']} runs)"
        ax.plot(s, values[0], marker="o", ms=3, color=f"C{i % 10}", label=label)
        ax.fill_between(s, values[1], values[2], color=f"C{i % 10}", alpha=0.18, lw=0)
        positive = positive or bool(np.nanmin(values[1], initial=np.inf) > 0)
    if positive:  # d = 0 has no place on a log scale
        ax.set_yscale("log")
        plain_log(ax)
    ax.grid(True, which="both", alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("period s")
    ax.set_ylabel("d(s) (u, log scale)")
    ax.legend(fontsize="small", loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title("d(s) per setting\nline: median over the seeds; band: min to max",
                 fontsize="medium")  # fmt: skip
    return save(figure_, path)


# --- the command line ------------------------------------------------------------------


def _values(convert: Callable[[str], Any]) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        items = [t.strip() for t in text.split(",")]
        if not all(items):
            raise argparse.ArgumentTypeError(f"{text!r}: an empty value in the comma list")
        try:
            return tuple(dict.fromkeys(convert(t) for t in items))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not a comma list of numbers") from None

    return parse


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be at least 1")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m deploy.sweep",
        description="Run a grid of settings over seeds (every combination of the comma "
        "lists), score each run, and write runs.csv, runs.json and d.png into --out; a rerun "
        "skips the runs already done. Exit status: 0 done, 1 a run failed, 2 a bad option, "
        "130 stopped.",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="the results' folder")
    p.add_argument("--method", type=_values(int), default=(2,), metavar="1,2", help="default 2")
    p.add_argument("--shape", type=_values(str), default=("fourier1",), metavar="NAMES",
                   help="built-in shapes (default fourier1)")  # fmt: skip
    p.add_argument("--agents", type=_values(int), default=(3,), metavar="N", help="default 3")
    p.add_argument("--beta", type=_values(str), default=(METHOD2_BETA,), metavar="STRATEGIES",
                   help=f"Method 2's beta strategies (default {METHOD2_BETA})")  # fmt: skip
    p.add_argument("--alpha", type=_values(float), default=(0.01,), metavar="GAINS",
                   help="default 0.01")  # fmt: skip
    p.add_argument("--estimator", type=_values(str), default=("matched",), metavar="NAMES",
                   help="Method 2's estimators (default matched)")  # fmt: skip
    p.add_argument("--dropout", type=_values(float), default=(0.0,), metavar="P",
                   help="both directions of every link (default 0)")  # fmt: skip
    p.add_argument("--latency", type=_values(float), default=(0.0,), metavar="SECONDS",
                   help="both directions of every link (default 0)")  # fmt: skip
    p.add_argument("--seeds", default="0-4", help="seeds: 0-19, 3, 0,2,5-7 (default 0-4)")
    p.add_argument("--steps", type=_positive_int, default=STEPS,
                   help=f"steps of every run (default {STEPS}: ten periods)")  # fmt: skip
    p.add_argument(
        "--bus",
        action="store_true",
        help="run each as a swarm of processes on the Zenoh bus (default: in process)",
    )
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="worker processes (default: one per CPU; with --bus, 1)")  # fmt: skip
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    interrupt_on(signal.SIGINT, signal.SIGTERM)  # SIGTERM as Ctrl-C: the finished cells are kept
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        grid = Grid(method=args.method, shape=args.shape, n=args.agents, beta=args.beta,
                    alpha=args.alpha, estimator=args.estimator, dropout=args.dropout,
                    latency=args.latency)  # fmt: skip
        cells = plan(grid, parse_seeds(args.seeds), args.steps, args.bus)
        if args.out.exists() and not args.out.is_dir():
            raise SweepError(f"--out {args.out}: a file, not a folder")
        (args.out / CELLS).mkdir(parents=True, exist_ok=True)
        probe = args.out / CELLS / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except SweepError as exc:
        parser.error(str(exc))
    except OSError as exc:
        parser.error(f"--out {args.out}: cannot write there ({exc.strerror or exc})")
    try:
        sweep = run_sweep(cells, args.out, workers=args.workers, progress=not args.no_progress)
    except KeyboardInterrupt:
        print(f"stopped; the finished runs are kept in {args.out / CELLS} (rerun to go on)",
              file=sys.stderr)  # fmt: skip
        return 130
    done = len(sweep.results)
    print(f"{done} of {len(cells)} runs done ({sweep.skipped} from before) in "
          f"{sweep.wall:.1f} s; results in {args.out}")  # fmt: skip
    for why in sweep.failed.values():
        print(f"failed: {why}", file=sys.stderr)
    return 1 if sweep.failed else 0


if __name__ == "__main__":
    sys.exit(main())
