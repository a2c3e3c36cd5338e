"""The formation metric d(s) of SPEC section 7, computed from a run log alone.

For period s (steps (s-1)P .. sP-1, P = round(1/eta)) and agent i, the trajectory is the
P positions x_i(k) and the desired trajectory the P points e R(theta) gamma(tau_i(k)) + t;
d(s) is the minimum, over one similarity transform (e, theta, t) shared by all agents, of
the mean discrete Fréchet distance between the two. Only periods whose P world states are
all in the log count; an agent without a phase tau at some step of a period (a lost
rover: ``RunLog.phases`` gives NaN there) is left out of that period's mean, and the
score says so.

The minimum is found by:

1. the closed-form least-squares similarity fit of every trajectory point to its desired
   point (Umeyama, 1991): the exact minimiser of the mean *squared* distance, a start
   that makes no assumption on the scale (the formed shape is gamma enlarged about
   1/eta times);
2. Nelder-Mead from there (the Fréchet distance is a min over couplings of a max over
   coupled pairs: continuous, piecewise smooth, with kinks, so derivative-free), on the
   transform written as z = (a, b, x, y) with e R(theta) = [[a, -b], [b, a]], in
   coordinates where the fitted shape has unit size;
3. restarts at two scales and a polish, within a budget (``search``).

Each candidate transform costs one compiled call for all agents together
(``recorder.frechet``). ``benchmarks/bench_evaluator.py`` checks the result against a
genetic algorithm of the paper's kind.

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

import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from agents.errors import ShapeError
from agents.shapes import Shape, shape_from_spec
from bus import keys
from bus.runconfig import RunConfig
from recorder.errors import EvaluationError
from recorder.frechet import checked_batches, frechet_similar, mean_similar, nelder_mead
from recorder.log import RunLog

DEFAULT_EFFORT = 1.0
DEFAULT_SEED = 0
# the search schedule (see ``search``); steps and tolerances in units of the shape's size
BUDGET_CELLS = 1.45e7  # table cells computed per period at effort 1 (see ``search``)
COARSE_SHARE = 0.4
COARSE_SPREAD = 0.1
COARSE_STEP = 0.05
COARSE_TOL = 1e-4
MAX_COARSE = 8
FINE_SPREAD = 0.01
FINE_STEP = 0.01
FINE_TOL = 1e-6
MAX_FINE = 40
POLISH_STEP = 1e-3
POLISH_TOL = 1e-8
POLISH_GAIN = 1e-9  # relative; a polish round that gains less ends the search
MAX_POLISH = 3


@dataclass(frozen=True)
class Similarity:
    """x -> e R(theta) x + (x_t, y_t), e >= 0."""

    e: float
    theta: float
    x_t: float
    y_t: float

    @property
    def a(self) -> float:
        return self.e * math.cos(self.theta)

    @property
    def b(self) -> float:
        return self.e * math.sin(self.theta)

    @classmethod
    def from_linear(cls, a: float, b: float, x_t: float, y_t: float) -> Similarity:
        """From [[a, -b], [b, a]] x + (x_t, y_t); theta in [-pi, pi]."""
        return cls(math.hypot(a, b), math.atan2(b, a), float(x_t), float(y_t))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """The image of ``points`` (..., 2)."""
        points = np.asarray(points, dtype=float)
        a, b = self.a, self.b
        x = a * points[..., 0] - b * points[..., 1] + self.x_t
        y = b * points[..., 0] + a * points[..., 1] + self.y_t
        return np.stack([x, y], axis=-1)

    def to_dict(self) -> dict[str, float]:
        return {"e": self.e, "theta": self.theta, "x_t": self.x_t, "y_t": self.y_t}


def umeyama(x: np.ndarray, g: np.ndarray) -> Similarity:
    """The least-squares similarity (no reflection) taking points g (K, 2) onto x (K, 2).

    Umeyama (1991), "Least-squares estimation of transformation parameters between two
    point patterns", eqs. 40-42, for d = 2.
    """
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    g = np.asarray(g, dtype=float).reshape(-1, 2)
    mu_x, mu_g = x.mean(axis=0), g.mean(axis=0)
    xc, gc = x - mu_x, g - mu_g
    var_g = float(np.mean(np.sum(gc * gc, axis=1)))
    if var_g <= 0.0:
        raise EvaluationError("the desired points of a period are all one point: no fit")
    u, d, vt = np.linalg.svd(xc.T @ gc / len(x))
    s = np.diag([1.0, 1.0 if np.linalg.det(u) * np.linalg.det(vt) >= 0 else -1.0])
    rotation = u @ s @ vt
    scale = float(np.trace(np.diag(d) @ s)) / var_g
    t = mu_x - scale * rotation @ mu_g
    return Similarity(scale, math.atan2(rotation[1, 0], rotation[0, 0]), float(t[0]), float(t[1]))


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
    last = int(np.max(ks)) if len(ks) else -1
    out = []
    for s in range(1, last // period + 2):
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
    if isinstance(resample, bool) or not isinstance(resample, int) or resample < 1:
        raise EvaluationError(f"resample must be an integer >= 1, got {resample!r}")
    traj = refine(positions, resample)
    phases = refine(unwrap_phase(tau), resample) % 1.0
    return checked_batches(traj, shape.points(phases))


@dataclass(frozen=True)
class Fit:
    """The minimum found: d, the transform, each agent's distance, and what it cost."""

    d: float
    transform: Similarity
    per_agent: tuple[float, ...]
    evaluations: int
    start: Similarity  # the Umeyama fit
    d_start: float  # the mean distance at the Umeyama fit


def mean_distance(traj: np.ndarray, gamma: np.ndarray, transform: Similarity) -> float:
    """(1/N) sum_i d_F(traj_i, transform(gamma_i)), traj and gamma (N, m, 2)."""
    return float(np.mean(agent_distances(traj, gamma, transform)))


def agent_distances(traj: np.ndarray, gamma: np.ndarray, transform: Similarity) -> np.ndarray:
    """d_F(traj_i, transform(gamma_i)) for each agent i, (N,)."""
    traj, gamma = checked_batches(traj, gamma)
    return frechet_similar(traj, gamma, (transform.a, transform.b, transform.x_t, transform.y_t))


@dataclass(frozen=True)
class Frame:
    """Normalised coordinates for the search, in which the Umeyama fit is z = (1, 0, 0, 0).

    gamma is centred on its mean ``mu_g`` and scaled to unit RMS radius ``r_g``; the
    trajectories are centred on the fitted image of ``mu_g`` and divided by the fitted
    shape's size. A transform z = (a, b, x, y) there maps g to [[a, -b], [b, a]] g + (x, y);
    the mean distance in original units is ``size`` times the one in normalised units.
    """

    mu_g: complex
    r_g: float
    centre: complex
    size: float

    def to_z(self, t: Similarity) -> np.ndarray:
        c = complex(t.a, t.b) * self.r_g / self.size
        shift = (c * self.size / self.r_g * self.mu_g + complex(t.x_t, t.y_t) - self.centre) / (
            self.size
        )
        return np.array([c.real, c.imag, shift.real, shift.imag])

    def from_z(self, z: np.ndarray) -> Similarity:
        c = complex(z[0], z[1]) * self.size / self.r_g
        t = self.centre + self.size * complex(z[2], z[3]) - c * self.mu_g
        return Similarity.from_linear(c.real, c.imag, t.real, t.imag)


def normalise(
    traj: np.ndarray, gamma: np.ndarray, start: Similarity
) -> tuple[np.ndarray, np.ndarray, Frame]:
    """(traj, gamma) in the search frame of ``start`` (see ``Frame``)."""
    flat = gamma.reshape(-1, 2)
    mu = flat.mean(axis=0)
    r_g = math.sqrt(float(np.mean(np.sum((flat - mu) ** 2, axis=1))))
    size = start.e * r_g
    spread = math.sqrt(float(np.mean(np.sum((traj - traj.mean(axis=(0, 1))) ** 2, axis=-1))))
    if not size > 1e-9 * max(spread, float(np.abs(traj).max()), 1e-300):
        size = spread if spread > 0 else 1.0  # a swarm that did not move: no scale to go by
    centre_xy = start.apply(mu)
    frame = Frame(complex(*mu), r_g, complex(*centre_xy), size)
    g_n = np.ascontiguousarray((gamma - mu) / r_g)
    x_n = np.ascontiguousarray((traj - centre_xy) / size)
    return x_n, g_n, frame


def fit_similarity(
    traj: np.ndarray,
    gamma: np.ndarray,
    *,
    effort: float = DEFAULT_EFFORT,
    seed: int = DEFAULT_SEED,
    starts: tuple[Similarity, ...] = (),
) -> Fit:
    """The similarity minimising the mean Fréchet distance of traj_i to T(gamma_i) (module doc).

    ``starts``: more start points besides the Umeyama fit (e.g. the fit of a coarser
    resampling). ``effort`` scales the search budget (``search``); ``seed`` makes the
    restarts reproducible.
    """
    traj, gamma = checked_batches(traj, gamma)
    start = umeyama(traj, gamma)
    x_n, g_n, frame = normalise(traj, gamma, start)
    z_start = frame.to_z(start)
    d_start = mean_similar(x_n, g_n, z_start) * frame.size
    z, f, evaluations = search(
        x_n, g_n, [z_start, *(frame.to_z(t) for t in starts)], effort=effort, seed=seed
    )
    transform = frame.from_z(z)
    per_agent = agent_distances(traj, gamma, transform)
    return Fit(
        d=float(np.mean(per_agent)),
        transform=transform,
        per_agent=tuple(float(v) for v in per_agent),
        evaluations=evaluations + 1,
        start=start,
        d_start=d_start,
    )


def search(
    x_n: np.ndarray,
    g_n: np.ndarray,
    starts: list[np.ndarray],
    *,
    effort: float = DEFAULT_EFFORT,
    seed: int = DEFAULT_SEED,
) -> tuple[np.ndarray, float, int]:
    """Multi-start Nelder-Mead in the normalised frame: (z, f, evaluations).

    The landscape has two scales (measured on 120 periods of 3-agent runs): basins about
    a tenth of the shape's size apart, in which one agent is matched badly so that the
    others match well, and, at the bottom of the right one, a cluster of sharp local
    minima a few thousandths apart that differ by up to 0.3 % in value. So: Nelder-Mead
    from each start; coarse restarts (perturbation 0.1, in units of the shape's size)
    from the best point so far for 40 % of the budget; fine restarts (0.01) for the rest;
    then a polish (restarts at the best point with a small simplex) until it gains
    nothing. The budget is work: ``effort`` x BUDGET_CELLS table cells computed, about
    12,000 candidates for 3 agents of a converged formation, fewer where each costs more
    (more agents, or curves far apart, whose landscape is also smoother). Restarts stop
    when the next would overrun it, keeping one descent's worth for each of two polish
    rounds; the first descent and one polish are always done. Measured against much
    longer searches (and a differential evolution of 20,000 candidates): at effort 1,
    118 of 120 periods of 3-agent runs (five shapes, both methods) came within 1e-6 of
    the best value known, the others within 3e-6; 20 periods of 10- and 30-agent runs
    within 7e-5. Deterministic for a given seed.
    """
    if not effort > 0:
        raise EvaluationError(f"effort must be > 0, got {effort}")
    if not starts:
        raise EvaluationError("the search needs at least one start")
    budget = effort * BUDGET_CELLS
    rng = np.random.default_rng(seed)
    used = 0
    best_z, best_f = starts[0], math.inf
    evaluations = 0

    def local(z0: np.ndarray, step: float, tol: float) -> int:
        nonlocal used, evaluations, best_z, best_f
        z, f, n, cells = nelder_mead(x_n, g_n, z0, step, tol, tol * 1e-2)
        used += cells
        evaluations += n
        if f < best_f:
            best_z, best_f = z, f
        return cells

    for z0 in starts:
        first = local(z0, COARSE_STEP, COARSE_TOL)
    reserve = 2 * first  # for two polish rounds, each about one descent
    cost = first
    for _ in range(MAX_COARSE):
        if used + cost > COARSE_SHARE * budget:
            break
        cost = local(best_z + rng.normal(0.0, COARSE_SPREAD, 4), COARSE_STEP, COARSE_TOL)
    for _ in range(MAX_FINE):
        if used + cost + reserve > budget:
            break
        cost = local(best_z + rng.normal(0.0, FINE_SPREAD, 4), FINE_STEP, FINE_TOL)
    for polish in range(MAX_POLISH):
        if polish > 0 and used > budget:
            break  # one polish always; more only within the budget
        before = best_f
        local(best_z, POLISH_STEP, POLISH_TOL)
        if not before - best_f > POLISH_GAIN * before:
            break
    return best_z, best_f, evaluations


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
    traj, gamma = period_curves(shape, period.positions[idx], period.tau[idx])
    fit = fit_similarity(traj, gamma, effort=effort, seed=seed)
    evaluations = fit.evaluations
    if resample > 1:
        traj, gamma = period_curves(shape, period.positions[idx], period.tau[idx], resample)
        fit = fit_similarity(traj, gamma, effort=effort, seed=seed, starts=(fit.transform,))
        evaluations += fit.evaluations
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

    @property
    def label(self) -> str:
        return run_label(self.config)


def run_label(config: RunConfig) -> str:
    """A short label of a run's configuration, for tables and legends."""
    shape = config.shape.get("name", config.shape.get("kind", "shape"))
    text = f"method {config.method}, N={config.n_agents}, {shape}"
    if config.method == 2:
        text += f", {config.beta}"
    return text + f", alpha={config.alpha:g}, seed={config.seed}"


def run_data(log: RunLog) -> RunData:
    """The states and phases of ``log``; EvaluationError if a channel the metric needs is
    missing (``swarm/<run>/world/state``, or every agent's telemetry)."""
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
    ks, pos = log.positions()
    if pos.ndim != 3 or pos.shape[1:] != (config.n_agents, 2):
        raise EvaluationError(
            f"{log.path}: world states hold positions of shape {pos.shape[1:]}, "
            f"the run has {config.n_agents} rovers"
        )
    return RunData(
        path=str(log.path),
        config=config,
        ks=ks,
        positions=pos,
        tau=log.phases(ks),
        truncated=log.truncated,
        silent=silent,
    )


@dataclass(frozen=True)
class Evaluation:
    """The scores of one log, with what the figures need."""

    run: RunData
    resample: int
    scores: tuple[PeriodScore, ...]

    @property
    def notes(self) -> tuple[str, ...]:
        """What the reader of the scores must know: truncation, agents left out."""
        notes = []
        if self.run.truncated:
            notes.append("truncated log: read up to its last complete chunk")
        if self.run.silent:
            notes.append(f"agents {list(self.run.silent)} sent no telemetry: left out throughout")
        silent = set(self.run.silent)
        for score in self.scores:
            lost = [i for i in score.excluded if i not in silent]
            if score.d is None:
                notes.append(f"period {score.period}: no agent has telemetry throughout: no score")
            elif lost:
                notes.append(
                    f"period {score.period}: agents {lost} left out (no telemetry at some step)"
                )
        return tuple(notes)


def evaluate_log(
    log: RunLog,
    *,
    resample: int = 1,
    effort: float = DEFAULT_EFFORT,
    seed: int = DEFAULT_SEED,
    workers: int | None = None,
    on_score: Callable[[PeriodScore], None] | None = None,
) -> Evaluation:
    """d(s) for every complete period of ``log``; EvaluationError if it has none.

    Periods are scored in ``workers`` threads (default: one per CPU; the compiled search
    releases the GIL); ``on_score`` is called as each one is done (for progress bars).
    The result does not depend on ``workers``.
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

    def one(period: Period) -> PeriodScore:
        score = score_period(shape, period, resample=resample, effort=effort, seed=seed)
        if on_score is not None:
            on_score(score)
        return score

    workers = workers or os.cpu_count() or 1
    if workers == 1 or len(periods) == 1:
        scores = [one(p) for p in periods]
    else:
        with ThreadPoolExecutor(max_workers=min(workers, len(periods))) as pool:
            scores = list(pool.map(one, periods))
    return Evaluation(run=run, resample=resample, scores=tuple(scores))
