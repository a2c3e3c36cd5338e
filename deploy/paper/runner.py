"""Run and score the report's runs: in-process, deterministic, spread over the cores.

Each run is ``deploy.inproc.run_inproc`` into a temporary log, scored by
``recorder.evaluate.metric.evaluate_log`` (one thread: the runs, not the periods, are spread over
the cores), its per-period beta averages and rotations read from the agents' telemetry,
and its log deleted. Worker processes are started with the spawn method (no fork of a
process that holds threads); the main process compiles (or loads) numba's kernels once
before they start, so that they load them from numba's on-disk cache.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import statistics
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from tqdm import tqdm

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from deploy.paper import PaperError
from deploy.paper.experiments import Setting
from recorder.errors import RecorderError
from recorder.evaluate.metric import Evaluation, evaluate_log, metric_topics
from recorder.logfile.log import RunLog, read_log


@dataclass(frozen=True)
class RunResult:
    """The scores of one run: d(s) and e(s) per period, beta and rotations per period
    (Method 2), how it ended, and what it cost."""

    key: str
    seed: int
    d: tuple[float | None, ...]
    e: tuple[float | None, ...]
    beta: tuple[float | None, ...] | None  # mean over the agents' steps with a beta
    rotations: tuple[int, ...] | None  # rotations of every agent in the period
    outcome: str
    dropped: int  # messages the links dropped, both directions
    run_cpu: float  # CPU seconds of the run
    eval_cpu: float  # CPU seconds of the scoring

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunResult:
        return cls(
            key=data["key"],
            seed=data["seed"],
            d=tuple(data["d"]),
            e=tuple(data["e"]),
            beta=None if data["beta"] is None else tuple(data["beta"]),
            rotations=None if data["rotations"] is None else tuple(data["rotations"]),
            outcome=data["outcome"],
            dropped=data["dropped"],
            run_cpu=data["run_cpu"],
            eval_cpu=data["eval_cpu"],
        )


def telemetry_by_period(log: RunLog, config: RunConfig) -> tuple[list, list]:
    """Per period s = 1, 2, ...: the mean beta over every agent's steps that report one
    (None where none does), and the number of rotations of all agents."""
    period = config.period
    periods = config.steps // period
    sums = [0.0] * periods
    counts = [0] * periods
    rotations = [0] * periods
    for i in range(config.n_agents):
        for t in log.telemetry(i):
            s = t.k // period
            if not 0 <= s < periods:
                continue
            step_beta = t.get("beta")  # Method 2's telemetry field
            if isinstance(step_beta, float):
                sums[s] += step_beta
                counts[s] += 1
            rotations[s] += t.get("rotated") is True
    beta = [sums[s] / counts[s] if counts[s] else None for s in range(periods)]
    return beta, rotations


def score_log(path: Path, config: RunConfig) -> tuple[Evaluation, list, list]:
    """The evaluation of the log at ``path``, and its beta and rotations per period."""
    log = read_log(path, metric_topics)
    evaluation = evaluate_log(log, workers=1)
    beta, rotations = telemetry_by_period(log, config)
    return evaluation, beta, rotations


def run_one(
    setting: Setting, seed: int, steps: int, workdir: str, keep: bool
) -> tuple[RunResult, Evaluation | None]:
    """Run ``setting`` with ``seed``, score it, delete its log; the evaluation too if
    ``keep`` (for the trajectory figures)."""
    config = setting.config(seed, steps)
    path = Path(workdir) / f"{setting.key}-s{seed}-{os.getpid()}.mcap"
    try:
        c0 = time.process_time()
        summary = run_inproc(config, path, viewing=False)  # a log only to be scored
        c1 = time.process_time()
        evaluation, beta, rotations = score_log(path, config)
        c2 = time.process_time()
    except RecorderError as exc:
        raise PaperError(f"{setting.key}, seed {seed}: cannot be scored: {exc}") from exc
    finally:
        path.unlink(missing_ok=True)
    links = summary.summary.get("links", {})
    dropped = sum(int(links.get(d, {}).get("dropped", 0)) for d in ("down", "up"))
    scores = {s.period: s for s in evaluation.scores}
    periods = range(1, steps // config.period + 1)
    result = RunResult(
        key=setting.key,
        seed=seed,
        d=tuple(scores[s].d if s in scores else None for s in periods),
        e=tuple(
            scores[s].transform.e if s in scores and scores[s].transform else None for s in periods
        ),
        beta=tuple(beta) if setting.method == 2 else None,
        rotations=tuple(rotations) if setting.method == 2 else None,
        outcome=str(summary.summary.get("outcome", "?")),
        dropped=dropped,
        run_cpu=c1 - c0,
        eval_cpu=c2 - c1,
    )
    return result, (evaluation if keep else None)


def _task(args: tuple) -> tuple[RunResult, Evaluation | None]:
    return run_one(*args)


def warm(workdir: str) -> float:
    """Compile (or load from numba's cache) the evaluator's kernels with a one-period run;
    the seconds it took."""
    start = time.perf_counter()
    run_one(Setting(method=1), 0, 100, workdir, keep=False)
    return time.perf_counter() - start


@dataclass
class Timing:
    """Wall and CPU seconds of a batch of runs."""

    wall: float = 0.0
    cpu: float = 0.0  # this process and its workers, user + system
    warm: float = 0.0  # the main process's warm-up (numba compile or cache load)
    workers: int = 1
    runs: int = 0


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_all(
    tasks: Sequence[tuple[Setting, int]],
    steps: int,
    keep: Callable[[Setting, int], bool],
    workers: int | None = None,
    progress: bool = True,
) -> tuple[dict[str, dict[int, RunResult]], dict[tuple[str, int], Evaluation], Timing]:
    """Every (setting, seed) of ``tasks``, over ``workers`` spawned processes (default:
    one per CPU); results by key and seed, the kept evaluations, and the timing."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(tasks)))
    timing = Timing(workers=workers, runs=len(tasks))
    wall0, cpu0 = time.perf_counter(), _cpu_seconds()
    results: dict[str, dict[int, RunResult]] = {}
    kept: dict[tuple[str, int], Evaluation] = {}
    with tempfile.TemporaryDirectory(prefix="paper-") as workdir:
        timing.warm = warm(workdir)
        args = [(s, seed, steps, workdir, keep(s, seed)) for s, seed in tasks]
        bar = tqdm(total=len(args), unit="run", disable=not progress, mininterval=0.5)
        try:
            for result, evaluation in _map(args, workers):
                results.setdefault(result.key, {})[result.seed] = result
                if evaluation is not None:
                    kept[(result.key, result.seed)] = evaluation
                bar.update()
        finally:
            bar.close()
    timing.wall = time.perf_counter() - wall0
    timing.cpu = _cpu_seconds() - cpu0
    return results, kept, timing


def _map(args: list[tuple], workers: int) -> Iterable[tuple[RunResult, Evaluation | None]]:
    if workers == 1:
        yield from map(_task, args)
        return
    context = multiprocessing.get_context("spawn")
    with context.Pool(processes=workers) as pool:
        try:
            yield from pool.imap_unordered(_task, args)
        except BaseException:  # Ctrl-C or a failed run: stop the workers, then re-raise
            pool.terminate()
            raise
        pool.close()
        pool.join()


def band(values: Iterable[float | None]) -> tuple[float, float, float] | None:
    """(median, min, max) of the finite values, None if there are none."""
    finite = [v for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return None
    return statistics.median(finite), min(finite), max(finite)
