"""How sensor noise degrades the formation: d(10) over seeds, both methods, both kinematics.

    python benchmarks/noise_study.py [--out noise.md] [--seeds 5] [--workers 2] [--quick]

For Method 1 and Method 2 (achievement-decrease), N = 3 and N = 10, the single
integrator and the unicycle (its defaults: docs/kinematics.md), at four noise levels
from none to clearly harmful, it runs every seed in-process (fourier1, the paper's
settings, 1000 steps), scores the tenth period of the log with the evaluator (that
period alone: d(10) as the whole evaluation gives it) and tables d(10), the formation
error of the tenth period, as the median and the spread (min-max) over the seeds. The
runs are spread over ``--workers`` processes (multiprocessing, spawn). The table is
printed as Markdown and, with --out, written to that file.
--quick: 2 seeds, N = 3 only (a smoke run; the table is not the study).
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from deploy.inproc import run_inproc
from recorder.evaluate.metric import complete_periods, metric_topics, run_data, score_period
from recorder.logfile.log import read_log


@dataclass(frozen=True)
class Level:
    """One noise level: standard deviations of the range (u), bearing and heading (rad)."""

    name: str
    range_noise: float
    bearing_noise: float
    heading_noise: float


# A ladder of factors of 8: Method 2 degrades at "low" and breaks at "medium", where
# Method 1 is untouched; "high" harms Method 1 too.
LEVELS = (
    Level("none", 0.0, 0.0, 0.0),
    Level("low", 0.25, 0.00125, 0.00125),
    Level("medium", 2.0, 0.01, 0.01),
    Level("high", 16.0, 0.08, 0.08),
)
METHODS = ((1, "constant", "Method 1"), (2, "achievement-decrease", "Method 2 (ach.-decrease)"))
KINEMATICS = ("single-integrator", "unicycle")
STEPS = 1000  # ten periods at eta = 0.01
PERIOD = 10  # d(10)


@dataclass(frozen=True)
class Cell:
    kinematics: str
    method: int
    n_agents: int
    level: Level

    def config(self, seed: int) -> RunConfig:
        beta = next(b for m, b, _ in METHODS if m == self.method)
        return RunConfig(
            run_id=f"noise-{self.method}-{self.n_agents}-{self.level.name}-{seed}",
            n_agents=self.n_agents,
            method=self.method,
            beta=beta,
            steps=STEPS,
            seed=seed,
            kinematics=self.kinematics,
            range_noise=self.level.range_noise,
            bearing_noise=self.level.bearing_noise,
            heading_noise=self.level.heading_noise,
        )


def _quiet_worker() -> None:
    """The runner's (disabled) progress bars take tqdm's lock: a thread lock here, since
    a multiprocessing one would be left to the resource tracker when the pool ends."""
    tqdm.set_lock(threading.RLock())


def period_d(path: Path, s: int = PERIOD) -> float | None:
    """d(s) of the log at ``path`` as ``evaluate_log`` scores it (its defaults), the other
    periods not scored; None if period s is not complete or cannot be scored."""
    run = run_data(read_log(path, metric_topics))
    periods = complete_periods(run.ks, run.positions, run.tau, run.config.period)
    period = next((p for p in periods if p.index == s), None)
    return None if period is None else score_period(shape_from_spec(run.config.shape), period).d


def run_one(task: tuple[Cell, int, str]) -> tuple[Cell, int, float | None]:
    """d(PERIOD) of one cell and seed (None: that period could not be scored)."""
    cell, seed, workdir = task
    path = (
        Path(workdir)
        / f"{cell.kinematics}-{cell.method}-{cell.n_agents}-{cell.level.name}-s{seed}.mcap"
    )
    try:
        run_inproc(cell.config(seed), path, viewing=False)  # a log only to be scored
        d = period_d(path)
    finally:
        path.unlink(missing_ok=True)
    return cell, seed, d


def cells(agents: tuple[int, ...]) -> list[Cell]:
    return [
        Cell(kinematics, method, n, level)
        for kinematics in KINEMATICS
        for method, _, _ in METHODS
        for n in agents
        for level in LEVELS
    ]


def summary(values: list[float | None]) -> str:
    """'median (min-max)' of the scored values, and how many seeds could not be scored."""
    scored = sorted(v for v in values if v is not None)
    if not scored:
        return "n/a"
    text = f"{statistics.median(scored):.1f} ({scored[0]:.1f}–{scored[-1]:.1f})"
    missing = len(values) - len(scored)
    return text + (f", {missing} unscored" if missing else "")


def table(results: dict[Cell, list[float | None]], agents: tuple[int, ...], seeds: int) -> str:
    lines = [
        f"d({PERIOD}) of fourier1 (the paper's settings, {STEPS} steps): median (min–max) "
        f"over {seeds} seeds; lower is better.",
        "",
        "| kinematics | method | N | " + " | ".join(level.name for level in LEVELS) + " |",
        "|---|---|---|" + "---|" * len(LEVELS),
    ]
    for kinematics in KINEMATICS:
        for method, _, label in METHODS:
            for n in agents:
                row = [summary(results[Cell(kinematics, method, n, lv)]) for lv in LEVELS]
                lines.append(f"| {kinematics} | {label} | {n} | " + " | ".join(row) + " |")
    lines += [
        "",
        "Noise levels (standard deviations; range in units of the shape, angles in rad; "
        "the same on `rel` and `rel_prev`):",
        "",
        "| level | range_noise | bearing_noise | heading_noise (Method 1) |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {lv.name} | {lv.range_noise:g} | {lv.bearing_noise:g} | {lv.heading_noise:g} |"
        for lv in LEVELS
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="noise_study.py", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the table here")
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..S-1 (default 5)")
    parser.add_argument(
        "--workers", type=int, default=2, help="processes to run in (default 2, the cores)"
    )
    parser.add_argument("--quick", action="store_true", help="2 seeds, N = 3 only")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.workers < 1:
        parser.error("--seeds and --workers must be at least 1")
    if args.out is not None and not args.out.parent.is_dir():
        parser.error(f"--out {args.out}: {args.out.parent} is not a folder")
    seeds = 2 if args.quick else args.seeds
    agents = (3,) if args.quick else (3, 10)
    todo = cells(agents)
    results: dict[Cell, list[float | None]] = {cell: [] for cell in todo}
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="noise-study-") as workdir:
        tasks = [(cell, seed, workdir) for cell in todo for seed in range(seeds)]
        # the slow runs (N = 10) first, so that the workers finish together
        tasks.sort(key=lambda t: -t[0].n_agents)
        context = multiprocessing.get_context("spawn")
        with context.Pool(args.workers, initializer=_quiet_worker) as pool:
            bar = tqdm(total=len(tasks), unit="run", disable=args.no_progress, mininterval=0.5)
            for cell, _seed, d in pool.imap_unordered(run_one, tasks):
                results[cell].append(d)
                bar.update()
            bar.close()
    text = table(results, agents, seeds)
    wall = time.perf_counter() - start
    text += f"\n{len(todo) * seeds} runs in {wall:.0f} s on {args.workers} workers.\n"
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
