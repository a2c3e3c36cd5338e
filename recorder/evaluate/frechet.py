"""Discrete Fréchet distance (Eiter and Mannila, 1994) between two point sequences.

The recurrence

    ca(i, j) = max(min(ca(i-1, j), ca(i, j-1), ca(i-1, j-1)), |p_i - q_j|)

with ca(0, 0) = |p_0 - q_0| and the answer ca(n-1, m-1), computed two ways:

- ``frechet_reference``: the plain one, a full table filled in Python; obviously right, slow.
- ``frechet``: the fast exact one, a compiled loop over one rolling row of the table
  (planar points: four rows a sweep). ``frechet_many`` does many pairs in one call.
- ``frechet_pruned``: also exact, for curves that follow each other: it computes only
  the cells that an upper bound (a greedy coupling) leaves possible, a band around the
  diagonal. ``frechet_similar``, ``mean_similar`` and ``nelder_mead`` build on it for
  the transform search of ``recorder.evaluate.similarity``: all agents' distances for a
  candidate similarity transform in one compiled call, and a compiled Nelder-Mead that
  computes each candidate only as far as its comparison needs.

This module checks inputs and calls the kernels of ``recorder.evaluate.frechet_kernels``.
``benchmarks/bench_evaluator.py`` measures their speed against each other, against
``similaritymeasures`` and against a numpy formulation (``benchmarks/antidiagonal.py``).
"""

from __future__ import annotations

import math

import numpy as np

from recorder.errors import CurveError
from recorder.evaluate import frechet_kernels as kernels


def as_curve(points: object, name: str = "curve", dim: int | None = None) -> np.ndarray:
    """``points`` as a C-contiguous float array (n, d), n >= 1; CurveError if it is not one."""
    try:
        array = np.ascontiguousarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CurveError(f"{name}: not an array of points ({exc})") from exc
    if array.ndim != 2 or array.shape[0] < 1 or array.shape[1] < 1:
        raise CurveError(f"{name}: need an array of shape (n, d) with n >= 1, got {array.shape}")
    if dim is not None and array.shape[1] != dim:
        raise CurveError(f"{name}: points have {array.shape[1]} coordinates, need {dim}")
    if not np.all(np.isfinite(array)):
        raise CurveError(f"{name}: holds non-finite coordinates")
    return array


def _pair(p: object, q: object) -> tuple[np.ndarray, np.ndarray]:
    p, q = as_curve(p, "p"), as_curve(q, "q")
    if p.shape[1] != q.shape[1]:
        raise CurveError(f"p has {p.shape[1]}-dimensional points but q {q.shape[1]}-dimensional")
    return p, q


def frechet_reference(p: object, q: object) -> float:
    """The discrete Fréchet distance by the textbook table: O(n m) time and memory, pure Python."""
    p, q = _pair(p, q)
    a, b = p.tolist(), q.tolist()
    n, m = len(a), len(b)
    ca = [[0.0] * m for _ in range(n)]
    for i in range(n):
        for j in range(m):
            d = math.dist(a[i], b[j])
            if i == 0 and j == 0:
                ca[i][j] = d
            elif i == 0:
                ca[i][j] = max(ca[0][j - 1], d)
            elif j == 0:
                ca[i][j] = max(ca[i - 1][0], d)
            else:
                ca[i][j] = max(min(ca[i - 1][j], ca[i][j - 1], ca[i - 1][j - 1]), d)
    return ca[n - 1][m - 1]


def frechet(p: object, q: object) -> float:
    """The discrete Fréchet distance of p (n, d) and q (m, d): compiled, O(nm) time, O(m) memory."""
    p, q = _pair(p, q)
    return float(kernels.frechet_one(p, q))


def frechet_pruned(p: object, q: object) -> float:
    """The discrete Fréchet distance of planar p, q, computing only the cells that can matter.

    Exact (the band of ``kernels.band_sq`` bounded by ``kernels.greedy_sq``); much
    faster than ``frechet`` for curves that follow each other, up to a few times slower
    for unrelated ones.
    """
    p, q = as_curve(p, "p", dim=2), as_curve(q, "q", dim=2)
    return float(kernels.pruned_one(p, q))


def _batch(ps: object, qs: object, dim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    ps = np.ascontiguousarray(ps, dtype=float)
    qs = np.ascontiguousarray(qs, dtype=float)
    if ps.ndim != 3 or qs.ndim != 3 or ps.shape[0] != qs.shape[0] or ps.shape[2] != qs.shape[2]:
        raise CurveError(
            f"need two batches of curves (K, n, d) and (K, m, d), got {ps.shape} and {qs.shape}"
        )
    if min(ps.shape[0], ps.shape[1], qs.shape[1], ps.shape[2]) < 1:
        raise CurveError(f"empty curves in batches {ps.shape} and {qs.shape}")
    if dim is not None and ps.shape[2] != dim:
        raise CurveError(f"points have {ps.shape[2]} coordinates, need {dim}")
    if not (np.all(np.isfinite(ps)) and np.all(np.isfinite(qs))):
        raise CurveError("the curves hold non-finite coordinates")
    return ps, qs


def checked_batches(ps: object, gs: object) -> tuple[np.ndarray, np.ndarray]:
    """Validate and convert two planar batches (K, n, 2), (K, m, 2) for the functions below."""
    return _batch(ps, gs, dim=2)


def frechet_many(ps: object, qs: object) -> np.ndarray:
    """Distances (K,) of the pairs ps[k] (n, d), qs[k] (m, d), in one compiled call."""
    ps, qs = _batch(ps, qs)
    out = np.empty(ps.shape[0])
    kernels.frechet_batch(ps, qs, out)
    return out


def frechet_similar(ps: np.ndarray, gs: np.ndarray, z: object) -> np.ndarray:
    """Distances (K,) of ps[k] to the planar similarity image z(gs[k]), in one compiled call.

    z = (a, b, x, y) maps g to [[a, -b], [b, a]] g + (x, y). No input checks (the search
    calls it thousands of times): ``ps`` (K, n, 2) and ``gs`` (K, m, 2) must be C-contiguous
    finite float arrays, as ``checked_batches`` gives.
    """
    out = np.empty(ps.shape[0])
    kernels.similar(ps, gs, np.asarray(z, dtype=float), out)
    return out


def mean_similar(ps: np.ndarray, gs: np.ndarray, z: object) -> float:
    """The mean of ``frechet_similar``: the objective of ``nelder_mead``."""
    return float(kernels.similar(ps, gs, np.asarray(z, dtype=float), np.empty(ps.shape[0])))


def nelder_mead(
    ps: np.ndarray,
    gs: np.ndarray,
    z0: np.ndarray,
    step: float,
    xatol: float = 1e-8,
    fatol: float = 1e-10,
    maxfev: int = 4000,
) -> tuple[np.ndarray, float, int, int]:
    """Compiled Nelder-Mead minimum of the mean distance of ps[k] to z(gs[k]).

    (z, f, candidates evaluated, table cells computed).

    z = (a, b, x, y) maps g to [[a, -b], [b, a]] g + (x, y). Unchecked inputs, as for
    ``frechet_similar``.
    """
    z, f, nfev, cells = kernels.nelder_mead(
        ps, gs, np.asarray(z0, dtype=float), float(step), float(xatol), float(fatol), int(maxfev)
    )
    return z, float(f), int(nfev), int(cells)
