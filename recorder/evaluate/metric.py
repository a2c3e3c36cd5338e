"""The formation metric d(s) of docs/methods.md#the-metric-ds, computed from a run log alone.

For period s (steps (s-1)P .. sP-1, P = round(1/eta)) and agent i, the trajectory is the
P positions x_i(k) and the desired trajectory the P points e R(theta) gamma(tau_i(k)) + t;
d(s) is the minimum, over one similarity transform (e, theta, t) shared by all agents, of
the mean discrete Fréchet distance between the two (``recorder.evaluate.similarity`` finds it).

Only periods whose P world states are all in the log count: a period with a gap (a
recorder restart loses its states for up to a second) is not scored, and a note says
which periods a gap took, so that d(s) keeps one meaning from period to period. An
agent without a phase tau at some step of a period (a lost rover: ``RunLog.phases``
gives NaN there) is left out of that period's mean, and the score says so. Messages
that do not decode, or cannot belong to the run, are skipped and counted
(``RunLog.rejected``); the recorder's quarantine channel is never read.

With ``resample = M > 1`` both sequences are sampled M times finer between the agents'
samples: the trajectory along its polyline (the straight moves x(k) -> x(k+1) that the
kinematics make) and the desired curve on gamma at the interpolated phases. The discrete
distance between two coarse samplings of the same curve has a floor of about half a step;
refining the desired curve alone does not lift it (each fine desired point must still be
coupled to a coarse trajectory point, and the midway ones are half a step from both), so
both are refined: the floor falls to about a step / (2M), and d approaches the Fréchet
distance between the rover's path and the desired curve. (So even a rover exactly on
gamma at every sample scores the sagitta of its straight moves, which M = 1 hides.)
"""

from __future__ import annotations

import json
import math
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from agents.errors import ShapeError
from agents.runconfig import RunConfig
from agents.shapes import Shape, shape_from_spec
from bus import keys
from bus.stopflag import join
from recorder.errors import EvaluationError, LogError
from recorder.evaluate.frechet import checked_batches
from recorder.evaluate.similarity import DEFAULT_EFFORT, DEFAULT_SEED, Similarity, fit_similarity
from recorder.logfile.log import WRONG_AGENTS, RunLog, quarantine_topic, run_label

MAX_RESAMPLE = 32  # cells of a table grow with M (the band) to M^2 (the whole table)

__all__ = [
    "DEFAULT_EFFORT",
    "DEFAULT_SEED",
    "MAX_RESAMPLE",
    "Evaluation",
    "Period",
    "PeriodScore",
    "RunData",
    "Similarity",
    "complete_periods",
    "desired_points",
    "evaluate_log",
    "ending_notes",
    "gap_periods",
    "gap_ranges",
    "metric_topics",
    "period_curves",
    "refine",
    "run_data",
    "score_period",
    "unwrap_phase",
]


@dataclass(frozen=True)
class Period:
    """One complete period of a log: steps k0 .. k0 + P - 1."""

    index: int  # s, 1-based
    k0: int
    positions: np.ndarray  # (N, P, 2), every agent
    tau: np.ndarray  # (N, P), NaN where an agent sent no telemetry
    agents: tuple[int, ...]  # the agents scored: telemetry and finite positions throughout
    excluded: tuple[int, ...]  # the others (lost, or silent)

    @property
    def k1(self) -> int:
        """The period's last step."""
        return self.k0 + self.tau.shape[1] - 1


def complete_periods(ks: np.ndarray, pos: np.ndarray, tau: np.ndarray, period: int) -> list[Period]:
    """The periods whose ``period`` states all exist: ks (T,), pos (T, N, 2), tau (T, N)."""
    if period < 1:
        raise EvaluationError(f"a period must be at least one step, got {period}")
    row = {int(k): j for j, k in enumerate(ks)}
    held = np.unique(np.asarray(ks, dtype=np.int64) // period)  # the periods holding a state
    out = []
    for s in (int(j) + 1 for j in held if j >= 0):  # never the empty ones (a log's gap)
        k0 = (s - 1) * period
        rows = [row.get(k) for k in range(k0, k0 + period)]
        if any(r is None for r in rows):
            continue
        idx = np.array(rows)
        t = np.ascontiguousarray(tau[idx].T)
        xy = np.ascontiguousarray(pos[idx].transpose(1, 0, 2))
        ok = np.all(np.isfinite(t), axis=1) & np.all(np.isfinite(xy), axis=(1, 2))
        out.append(
            Period(
                index=s,
                k0=k0,
                positions=xy,
                tau=t,
                agents=tuple(int(i) for i in np.flatnonzero(ok)),
                excluded=tuple(int(i) for i in np.flatnonzero(~ok)),
            )
        )
    return out


def gap_periods(ks: np.ndarray, period: int) -> list[tuple[int, int]]:
    """(s, states missing) of each period missing a state of a step between 0 and the
    log's last state: the log's gaps (its end, after the last state, is not one)."""
    if period < 1:
        raise EvaluationError(f"a period must be at least one step, got {period}")
    present = np.unique(np.asarray(ks, dtype=np.int64))
    if not len(present):
        return []
    have = np.zeros(int(present[-1]) + 1, dtype=bool)
    have[present] = True
    missing = np.bincount(np.flatnonzero(~have) // period)
    return [(int(i) + 1, int(n)) for i, n in enumerate(missing) if n]


def gap_ranges(ks: np.ndarray, period: int) -> list[tuple[int, int, int]]:
    """``gap_periods`` with consecutive periods merged: (first s, last s, states missing),
    in time and memory of the number of states, however far apart they lie (a state at
    step 10^9 of a log that holds 300 is one range of 10^7 periods)."""
    if period < 1:
        raise EvaluationError(f"a period must be at least one step, got {period}")
    present = np.unique(np.asarray(ks, dtype=np.int64))
    if not len(present):
        return []
    last = int(present[-1])
    held, counts = np.unique(present // period, return_counts=True)
    runs: list[list[int]] = []

    def add(first: int, end: int, missing: int) -> None:
        if runs and runs[-1][1] == first - 1:
            runs[-1][1], runs[-1][2] = end, runs[-1][2] + missing
        else:
            runs.append([first, end, missing])

    before = -1  # the last period (0-based) that holds a state
    for j, count in zip(held.tolist(), counts.tolist()):
        if j > before + 1:  # periods before+1 .. j-1 hold none
            add(before + 2, j, (j - before - 1) * period)
        expected = period if j < last // period else last - j * period + 1
        if count < expected:
            add(j + 1, j + 1, expected - count)
        before = j
    return [(a, b, n) for a, b, n in runs]


def unwrap_phase(tau: np.ndarray) -> np.ndarray:
    """Phases (..., P) in [0, 1) made continuous along the last axis (steps under half a lap)."""
    step = (np.diff(tau, axis=-1) + 0.5) % 1.0 - 0.5
    return np.concatenate([tau[..., :1], tau[..., :1] + np.cumsum(step, axis=-1)], axis=-1)


def refine(values: np.ndarray, factor: int) -> np.ndarray:
    """Linear interpolation along axis 1 of (N, P, ...): ``factor`` samples a step, (P-1)M+1."""
    steps = values.shape[1] - 1
    if factor == 1 or steps == 0:
        return values
    s = np.arange(steps * factor + 1) / factor
    j = np.minimum(s.astype(int), steps - 1)
    w = (s - j).reshape((1, -1) + (1,) * (values.ndim - 2))
    return values[:, j] * (1.0 - w) + values[:, j + 1] * w


def period_curves(
    shape: Shape, positions: np.ndarray, tau: np.ndarray, resample: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(trajectories, gamma(tau)), (N, P', 2) each, P' = P, or (P-1)M+1 resampled (module doc)."""
    if (
        isinstance(resample, bool)
        or not isinstance(resample, int)
        or not 1 <= resample <= MAX_RESAMPLE
    ):
        raise EvaluationError(
            f"resample must be an integer from 1 to {MAX_RESAMPLE}, got {resample!r}"
        )
    traj = refine(positions, resample)
    phases = refine(unwrap_phase(tau), resample) % 1.0
    return checked_batches(traj, desired_points(shape, phases))


def desired_points(shape: Shape, phases: np.ndarray) -> np.ndarray:
    """gamma(phases), phases.shape + (2,), point by point with ``Shape.point`` (the world's
    and the agents' own arithmetic): ``Shape.points`` goes through numpy's vector sin and
    cos and BLAS, whose kernels round differently on different CPUs, and d(s) must be the
    same on any of them (``tests/recorder/evaluate/test_portable.py``)."""
    flat = [shape.point(t) for t in phases.ravel().tolist()]
    return np.array(flat, dtype=float).reshape(phases.shape + (2,))


ONE_POINT = "every rover stays on one point (a shape shrunk to it fits with d = 0)"
POINT_TOLERANCE = 1e-9  # of the positions' magnitude (at least 1 shape unit)


def on_one_point(positions: np.ndarray) -> bool:
    """True if every position (..., 2) is one point: the fit would shrink the shape to it
    (e = 0) and score d = 0, a perfect score that says nothing of the shape."""
    xy = positions.reshape(-1, 2)
    spread = float(np.max(np.ptp(xy, axis=0)))
    return spread <= POINT_TOLERANCE * max(1.0, float(np.max(np.abs(xy))))


@dataclass(frozen=True)
class PeriodScore:
    """d(s) of one period, with its transform and the agents it covers."""

    period: int
    k0: int
    k1: int  # last step of the period
    d: float | None  # None: no agent could be scored in this period
    transform: Similarity | None
    agents: tuple[int, ...]
    excluded: tuple[int, ...]
    per_agent: dict[int, float] = field(default_factory=dict)
    evaluations: int = 0
    why: str = ""  # why a period of scored agents has no score (d None), where it is known

    def to_dict(self) -> dict:
        """The JSON record: period, d, e, theta, x_t, y_t, then the details."""
        t = self.transform
        return {
            "period": self.period,
            "d": self.d,
            "e": None if t is None else t.e,
            "theta": None if t is None else t.theta,
            "x_t": None if t is None else t.x_t,
            "y_t": None if t is None else t.y_t,
            "k0": self.k0,
            "k1": self.k1,
            "agents": list(self.agents),
            "excluded": list(self.excluded),
            "per_agent": {str(i): v for i, v in self.per_agent.items()},
            "evaluations": self.evaluations,
        }


def score_period(
    shape: Shape,
    period: Period,
    *,
    resample: int = 1,
    effort: float = DEFAULT_EFFORT,
    seed: int = DEFAULT_SEED,
) -> PeriodScore:
    """d(s) of one period over its scored agents (``Period.agents``)."""
    if not period.agents:
        return PeriodScore(period.index, period.k0, period.k1, None, None, (), period.excluded)
    idx = list(period.agents)
    if on_one_point(period.positions[idx]):
        return PeriodScore(
            period.index, period.k0, period.k1, None, None, period.agents, period.excluded,
            why=ONE_POINT,
        )  # fmt: skip
    traj, gamma = period_curves(shape, period.positions[idx], period.tau[idx])
    fit = fit_similarity(traj, gamma, effort=effort, seed=seed)
    evaluations = fit.evaluations
    if resample > 1:
        traj, gamma = period_curves(shape, period.positions[idx], period.tau[idx], resample)
        fit = fit_similarity(traj, gamma, effort=effort, seed=seed, starts=(fit.transform,))
        evaluations += fit.evaluations
    t = fit.transform
    if not all(math.isfinite(v) for v in (fit.d, t.e, t.theta, t.x_t, t.y_t)):
        # no number to report (the log's positions defeat the arithmetic): say so, not 0
        return PeriodScore(
            period.index, period.k0, period.k1, None, None, period.agents, period.excluded
        )
    return PeriodScore(
        period=period.index,
        k0=period.k0,
        k1=period.k1,
        d=fit.d,
        transform=fit.transform,
        agents=period.agents,
        excluded=period.excluded,
        per_agent=dict(zip(period.agents, fit.per_agent)),
        evaluations=evaluations,
    )


@dataclass(frozen=True)
class RunData:
    """What the metric reads from a log: the configuration, states, phases, and notes."""

    path: str
    config: RunConfig
    ks: np.ndarray  # (T,) state steps
    positions: np.ndarray  # (T, N, 2)
    tau: np.ndarray  # (T, N)
    truncated: bool
    silent: tuple[int, ...]  # agents without any telemetry
    cut: str = ""  # where truncated: the error at which the log stops
    rejected: dict[str, dict[str, int]] = field(default_factory=dict)  # skipped messages
    quarantined: int = 0  # messages on the recorder's quarantine channel (never read)
    ending: tuple[str, ...] = ()  # how the run ended, where it did not end complete

    @property
    def label(self) -> str:
        return run_label(self.config)

    @property
    def gaps(self) -> list[tuple[int, int, int]]:
        """(first period, last period, states missing) of each gap in the log."""
        return gap_ranges(self.ks, self.config.period)


def ending_notes(log: RunLog) -> tuple[str, ...]:
    """What the run's events say of its end, where it did not end complete, and of
    recorder restarts."""
    events = log.events()
    notes = []
    ends = [e for e in events if e.kind == "run-end"]
    summaries = [e for e in events if e.kind == "run-summary"]
    summary: dict = {}
    if summaries:
        try:
            loaded = json.loads(summaries[-1].detail)
        except (ValueError, RecursionError):  # not JSON, or nested past the parser's depth
            loaded = None
        if isinstance(loaded, dict):
            summary = loaded
        else:
            notes.append("the run-summary event is not a JSON object: its outcome is unknown")
    restarts = sum(1 for e in events if e.kind == "recorder-segment")
    if restarts:
        notes.append(
            f"the recorder restarted {restarts} time(s): the log holds {restarts + 1} segments"
        )
    if not ends:
        notes.append(
            "no run-end event: the run did not finish (its world stopped, or the log was "
            "cut, before the end)"
        )
    outcome = summary.get("outcome")
    if isinstance(outcome, str) and outcome != "complete":
        steps, planned = summary.get("steps", "?"), summary.get("planned", log.config.steps)
        notes.append(f"the run's summary says it ended {outcome!r}: {steps} of {planned} steps")
    elif outcome is None and ends and "(stopped)" in ends[-1].detail:
        notes.append(f"run-end says the run was stopped: {ends[-1].k} of {log.config.steps} steps")
    return tuple(notes)


def metric_topics(config: RunConfig) -> frozenset[str]:
    """The topics the metric reads (for ``read_log``): the states, the telemetry, the
    events, and the quarantine channel (counted, never read)."""
    run = config.run_id
    agents = (keys.telemetry(run, i) for i in range(config.n_agents))
    return frozenset((keys.world_state(run), keys.event(run), quarantine_topic(run), *agents))


def quarantined(log: RunLog) -> int:
    """The number of messages on the recorder's quarantine channel(s) of the run."""
    return sum(1 for _ in log.on(quarantine_topic(log.config.run_id)))


def run_data(log: RunLog) -> RunData:
    """The states and phases of ``log``; EvaluationError if a channel the metric needs is
    missing (``swarm/<run>/world/state``, or every agent's telemetry), or holds no state
    that can belong to the run."""
    config = log.config
    run = config.run_id
    topics = {m.topic for m in log.messages}
    state_topic = keys.world_state(run)
    cut = " (the log is truncated: read up to its last complete chunk)" if log.truncated else ""
    if state_topic not in topics:
        raise EvaluationError(f"{log.path}: no {state_topic} channel (the rovers' positions){cut}")
    silent = tuple(i for i in range(config.n_agents) if keys.telemetry(run, i) not in topics)
    if len(silent) == config.n_agents:
        raise EvaluationError(
            f"{log.path}: no swarm/{run}/agent/<i>/telemetry channel for any agent "
            f"(the phases tau){cut}"
        )
    if not log.states() and WRONG_AGENTS in log.rejected.get("state", {}):
        raise EvaluationError(
            f"{log.path}: every world state holds another number of rovers than the "
            f"run's {config.n_agents}"
        )
    try:
        ks, pos = log.positions()
    except LogError as exc:
        raise EvaluationError(str(exc)) from exc
    tau = log.phases(ks)
    return RunData(
        path=str(log.path),
        config=config,
        ks=ks,
        positions=pos,
        tau=tau,
        truncated=log.truncated,
        silent=silent,
        cut=log.cut,
        rejected=log.rejected,
        quarantined=quarantined(log),
        ending=ending_notes(log),
    )


def _gap_text(gaps: list[tuple[int, int, int]], period: int) -> str:
    """ "2 (30 of 100), 5..9 (420 of 500)": the ranges of ``gap_ranges``."""
    return ", ".join(
        f"{a} ({n} of {period})" if a == b else f"{a}..{b} ({n} of {(b - a + 1) * period})"
        for a, b, n in gaps
    )


def _counts(rejected: dict[str, dict[str, int]]) -> str:
    return "; ".join(
        f"{kind}: " + ", ".join(f"{reason} {n}" for reason, n in reasons.items())
        for kind, reasons in rejected.items()
    )


@dataclass(frozen=True)
class Evaluation:
    """The scores of one log, with what the figures need."""

    run: RunData
    resample: int
    scores: tuple[PeriodScore, ...]

    @property
    def notes(self) -> tuple[str, ...]:
        """What the reader of the scores must know: how the run ended, truncation, skipped
        messages, gaps, agents left out."""
        run = self.run
        notes = list(run.ending)
        if run.truncated:
            notes.append(f"truncated log: read up to its last complete chunk ({run.cut})")
        if run.rejected:
            total = sum(n for reasons in run.rejected.values() for n in reasons.values())
            notes.append(f"{total} bad messages skipped ({_counts(run.rejected)})")
        if run.quarantined:
            notes.append(
                f"{run.quarantined} messages on the recorder's quarantine channel: not read"
            )
        gaps = run.gaps
        if gaps:
            notes.append(
                f"gaps in the log (states missing): periods {_gap_text(gaps, run.config.period)}"
                " not scored"
            )
        if run.silent:
            notes.append(f"agents {list(run.silent)} sent no telemetry: left out throughout")
        silent = set(run.silent)
        for score in self.scores:
            lost = [i for i in score.excluded if i not in silent]
            if score.why:
                notes.append(f"period {score.period}: {score.why}: no score")
            elif score.d is None and score.agents:
                notes.append(f"period {score.period}: the fit is not finite: no score")
            elif score.d is None:
                notes.append(f"period {score.period}: no agent has telemetry throughout: no score")
            elif lost:
                notes.append(
                    f"period {score.period}: agents {lost} left out (no telemetry at some step)"
                )
        return tuple(notes)


def _in_threads(fn: Callable[[Period], PeriodScore], periods: list[Period], workers: int):
    """``[fn(p) for p in periods]`` in ``workers`` daemon threads, in the order given.

    The caller waits in ``bus.stopflag.join``, which a Ctrl-C interrupts at once and
    cleanly (concurrent.futures' wait, interrupted, once broke its lock: "release
    unlocked lock" in place of the interrupt). Daemon threads do not hold the exit of an
    interrupted process; after an interrupt or a failure no further period is started.
    """
    scores: list[PeriodScore | None] = [None] * len(periods)
    failures: list[BaseException] = []
    jobs = iter(range(len(periods)))
    take = threading.Lock()

    def work() -> None:
        while not failures:
            with take:
                j = next(jobs, None)
            if j is None:
                return
            try:
                scores[j] = fn(periods[j])
            except BaseException as exc:  # handed to the caller below
                failures.append(exc)

    threads = [threading.Thread(target=work, daemon=True, name="d(s)") for _ in range(workers)]
    for thread in threads:
        thread.start()
    try:
        for thread in threads:
            join(thread)
    except BaseException as exc:  # Ctrl-C: the workers start nothing more
        failures.append(exc)
        raise
    if failures:
        raise failures[0]
    return scores


def evaluate_log(
    log: RunLog,
    *,
    resample: int = 1,
    effort: float = DEFAULT_EFFORT,
    seed: int = DEFAULT_SEED,
    workers: int | None = None,
    on_score: Callable[[PeriodScore], None] | None = None,
    on_periods: Callable[[int], None] | None = None,
) -> Evaluation:
    """d(s) for every complete period of ``log``; EvaluationError if it has none.

    Periods are scored in ``workers`` threads (default: one per CPU; the compiled search
    releases the GIL); ``on_periods`` is called with the number of periods to score
    before the first, and ``on_score`` as each one is done (for progress bars). The
    result does not depend on ``workers``.
    """
    run = run_data(log)
    try:
        shape = shape_from_spec(run.config.shape)
    except ShapeError as exc:
        raise EvaluationError(f"{log.path}: the run's shape cannot be built: {exc}") from exc
    periods = complete_periods(run.ks, run.positions, run.tau, run.config.period)
    if not periods:
        raise EvaluationError(
            f"{log.path}: fewer than one complete period: a period is {run.config.period} "
            f"states (1/eta), the log holds {len(run.ks)} "
            f"(steps {int(run.ks.min())}..{int(run.ks.max())})"
            + (" (the log is truncated)" if run.truncated else "")
        )

    if on_periods is not None:
        on_periods(len(periods))

    def one(period: Period) -> PeriodScore:
        score = score_period(shape, period, resample=resample, effort=effort, seed=seed)
        if on_score is not None:
            on_score(score)
        return score

    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(periods) == 1:
        scores = [one(p) for p in periods]
    else:
        scores = _in_threads(one, periods, min(workers, len(periods)))
    return Evaluation(run=run, resample=resample, scores=tuple(scores))
