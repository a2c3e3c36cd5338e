"""The similarity transform that best lays the desired curves over the trajectories.

Given each agent's trajectory traj_i (m points) and its desired points gamma_i (m
points), find the transform T(g) = e R(theta) g + t, one for all agents, that minimises
the mean discrete Fréchet distance (1/N) sum_i d_F(traj_i, T(gamma_i)). The minimum is
found by:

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
(``recorder.evaluate.frechet``). ``benchmarks/bench_evaluator.py`` checks the result against a
genetic algorithm of the paper's kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from recorder.errors import EvaluationError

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


def _fsum_mean(values: np.ndarray) -> float:
    """The mean of ``values``, its sum correctly rounded (``math.fsum``): the same number
    whatever the order, so on any CPU."""
    return math.fsum(values.ravel().tolist()) / values.size


def umeyama(x: np.ndarray, g: np.ndarray) -> Similarity:
    """The least-squares similarity (no reflection) taking points g (K, 2) onto x (K, 2).

    Umeyama (1991), "Least-squares estimation of transformation parameters between two
    point patterns", eqs. 40-42, for d = 2, where it has a closed form: with the centred
    points as complex numbers, e exp(i theta) = sum conj(g_k) x_k / sum |g_k|^2 (the
    rotation that maximises tr(R^T S) of the cross-covariance S = [[a, b], [c, d]] turns
    by atan2(c - b, a + d), and its value hypot(a + d, c - b) is Umeyama's tr(D S), the
    sum or difference of S's singular values by the sign of det S). Every sum is
    correctly rounded and there is no BLAS or LAPACK call (whose kernels differ by CPU),
    so the start of the search, and with it d(s), is the same on any CPU
    (``tests/recorder/evaluate/test_portable.py``); ``umeyama_svd`` is the textbook form.
    """
    x = np.asarray(x, dtype=float).reshape(-1, 2)
    g = np.asarray(g, dtype=float).reshape(-1, 2)
    mu_x = np.array([_fsum_mean(x[:, 0]), _fsum_mean(x[:, 1])])
    mu_g = np.array([_fsum_mean(g[:, 0]), _fsum_mean(g[:, 1])])
    xc, gc = x - mu_x, g - mu_g
    var_g = _fsum_mean(gc * gc) * 2  # the mean over points of |g - mu_g|^2
    if var_g <= 0.0:
        raise EvaluationError("the desired points of a period are all one point: no fit")
    re = _fsum_mean(xc * gc) * 2  # a + d
    im = _fsum_mean(np.concatenate([xc[:, 1] * gc[:, 0], -(xc[:, 0] * gc[:, 1])]))  # (c - b)/2
    a, b = re / var_g, 2 * im / var_g  # e cos(theta), e sin(theta)
    tx = mu_x[0] - (a * mu_g[0] - b * mu_g[1])
    ty = mu_x[1] - (b * mu_g[0] + a * mu_g[1])
    return Similarity.from_linear(a, b, tx, ty)


def umeyama_svd(x: np.ndarray, g: np.ndarray) -> Similarity:
    """``umeyama`` by the SVD of the cross-covariance (Umeyama's eqs. 40-42 as printed): the
    reference that ``umeyama`` is tested against (to rounding: its BLAS and LAPACK calls
    round differently on different CPUs)."""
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
class Fit:
    """The minimum found: d, the transform, each agent's distance, and what it cost."""

    d: float
    transform: Similarity
    per_agent: tuple[float, ...]
    evaluations: int
    start: Similarity  # the Umeyama fit
    d_start: float  # the mean distance at the Umeyama fit


def agent_distances(traj: np.ndarray, gamma: np.ndarray, transform: Similarity) -> np.ndarray:
    """d_F(traj_i, transform(gamma_i)) for each agent i, (N,)."""
    from recorder.evaluate.frechet import checked_batches, frechet_similar  # numba: when scoring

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
    mu = np.array([_fsum_mean(flat[:, 0]), _fsum_mean(flat[:, 1])])
    r_g = math.sqrt(_fsum_mean((flat - mu) ** 2) * 2)
    size = start.e * r_g
    points = traj.reshape(-1, 2)
    centroid = np.array([_fsum_mean(points[:, 0]), _fsum_mean(points[:, 1])])
    spread = math.sqrt(_fsum_mean((points - centroid) ** 2) * 2)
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
    from recorder.evaluate.frechet import checked_batches, mean_similar  # numba: when scoring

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

    The landscape has two scales: basins about a tenth of the shape's size apart, in
    which one agent is matched badly so that the others match well, and, at the bottom
    of the right one, a cluster of sharp local minima a few thousandths apart that differ
    by up to 0.3 % in value. So: Nelder-Mead from each start; coarse restarts
    (perturbation COARSE_SPREAD, in units of the shape's size) from the best point so
    far for COARSE_SHARE of the budget; fine restarts (FINE_SPREAD) for the rest; then a
    polish (restarts at the best point with a small simplex) until it gains nothing.
    The budget is work: ``effort`` x BUDGET_CELLS table cells computed, so that a period
    whose candidates cost more (more agents, curves far apart, whose landscape is also
    smoother) gets fewer of them. Restarts stop when the next would overrun it, keeping
    one descent's worth for each of two polish rounds; the first descent and one polish
    are always done. How close effort 1 comes to the best value known is measured in
    ``benchmarks/bench_evaluator.py``. Deterministic for a given seed.
    """
    from recorder.evaluate.frechet import nelder_mead  # numba: when scoring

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
