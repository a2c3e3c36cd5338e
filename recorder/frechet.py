"""Discrete Fréchet distance (Eiter and Mannila, 1994) between two point sequences.

Three implementations of the same recurrence

    ca(i, j) = max(min(ca(i-1, j), ca(i, j-1), ca(i-1, j-1)), |p_i - q_j|)

with ca(0, 0) = |p_0 - q_0| and the answer ca(n-1, m-1):

- ``frechet_reference``: the plain one, a full table filled in Python; obviously right, slow.
- ``frechet``: the fast exact one, a numba-compiled loop over one rolling row of the
  table, four rows per sweep (about 1.1 ns a cell). It runs the recurrence on squared
  distances and takes one square root at the end; the square root is monotone and
  correctly rounded, so no comparison changes and the result is the same number.
  ``frechet_many`` does many pairs in one call.
- ``frechet_pruned``: also exact, for curves that follow each other: it computes only
  the cells that an upper bound (a greedy coupling) leaves possible, a band around the
  diagonal. ``frechet_similar``, ``mean_similar`` and ``nelder_mead`` build on it for
  the transform search of ``recorder.metric``: all agents' distances for a candidate
  similarity transform in one compiled call, and a compiled Nelder-Mead that computes
  each candidate only as far as its comparison needs.
- ``frechet_antidiagonal``: a batched numpy formulation (each anti-diagonal of the table
  at once), exact too. It was the other candidate and is kept for the measurement in
  ``benchmarks/bench_evaluator.py``: it pays numpy's per-call overhead n + m times, which
  makes it about 100 times slower than the compiled loop at 100 x 100 points and 20 to
  100 times slower at 5000 x 5000. A transform search evaluates thousands of 100 x 100
  tables per period, so the compiled loop it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

from recorder.errors import CurveError

WIDE_BAND = 0.45  # a band computing more than this share of the table: sweep it all next time
WIDE_COUNT = 0.3  # fewer than this share of cells within the bound: back to the band


def _jit(function: Callable) -> Callable:
    """numba.njit with an on-disk cache where one can be written, else compiled per process."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # numba found no writable cache directory
        return numba.njit(cache=False, nogil=True)(function)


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


@_jit
def _frechet_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray) -> float:
    """Squared discrete Fréchet distance of p (n, d) and q (m, d); ``row`` is scratch (m,).

    ``row`` holds ca(i - 1, .) and is overwritten in place with ca(i, .), left to right.
    """
    n, m, dim = p.shape[0], q.shape[0], p.shape[1]
    acc = 0.0
    for j in range(m):
        s = 0.0
        for c in range(dim):
            t = p[0, c] - q[j, c]
            s += t * t
        acc = max(acc, s)
        row[j] = acc
    for i in range(1, n):
        diag = row[0]
        s = 0.0
        for c in range(dim):
            t = p[i, c] - q[0, c]
            s += t * t
        left = max(row[0], s)
        row[0] = left
        for j in range(1, m):
            up = row[j]
            s = 0.0
            for c in range(dim):
                t = p[i, c] - q[j, c]
                s += t * t
            left = max(min(min(up, diag), left), s)
            row[j] = left
            diag = up
    return row[m - 1]


@_jit
def _frechet_sq_2d(p: np.ndarray, q: np.ndarray, row: np.ndarray) -> float:
    """``_frechet_sq`` for planar points, four rows of the table per sweep.

    Each cell depends on its left neighbour, so a single row is a chain of dependent
    min/max operations that the processor cannot overlap. Sweeping rows i .. i+3 together
    (row r at column j needs row r-1 at columns j-1 and j, both already computed) gives
    four independent chains: about 1.1 ns per cell instead of 4.7 ns. Same operations,
    same order per cell, so the same result to the last bit.
    """
    n, m = p.shape[0], q.shape[0]
    px, py = p[0, 0], p[0, 1]
    acc = 0.0
    for j in range(m):
        dx, dy = px - q[j, 0], py - q[j, 1]
        acc = max(acc, dx * dx + dy * dy)
        row[j] = acc
    i = 1
    while i + 3 < n:
        ax, ay = p[i, 0], p[i, 1]
        bx, by = p[i + 1, 0], p[i + 1, 1]
        cx, cy = p[i + 2, 0], p[i + 2, 1]
        ex, ey = p[i + 3, 0], p[i + 3, 1]
        qx, qy = q[0, 0], q[0, 1]
        a_diag = row[0]
        dx, dy = ax - qx, ay - qy
        a = max(row[0], dx * dx + dy * dy)
        dx, dy = bx - qx, by - qy
        b = max(a, dx * dx + dy * dy)
        dx, dy = cx - qx, cy - qy
        c = max(b, dx * dx + dy * dy)
        dx, dy = ex - qx, ey - qy
        e = max(c, dx * dx + dy * dy)
        b_diag, c_diag, e_diag = a, b, c
        row[0] = e
        for j in range(1, m):
            up = row[j]
            qx, qy = q[j, 0], q[j, 1]
            dx, dy = ax - qx, ay - qy
            sa = dx * dx + dy * dy
            dx, dy = bx - qx, by - qy
            sb = dx * dx + dy * dy
            dx, dy = cx - qx, cy - qy
            sc = dx * dx + dy * dy
            dx, dy = ex - qx, ey - qy
            se = dx * dx + dy * dy
            a = max(min(min(up, a_diag), a), sa)
            b = max(min(min(a, b_diag), b), sb)
            c = max(min(min(b, c_diag), c), sc)
            e = max(min(min(c, e_diag), e), se)
            row[j] = e
            a_diag, b_diag, c_diag, e_diag = up, a, b, c
        i += 4
    while i < n:
        px, py = p[i, 0], p[i, 1]
        diag = row[0]
        dx, dy = px - q[0, 0], py - q[0, 1]
        left = max(row[0], dx * dx + dy * dy)
        row[0] = left
        for j in range(1, m):
            up = row[j]
            dx, dy = px - q[j, 0], py - q[j, 1]
            left = max(min(min(up, diag), left), dx * dx + dy * dy)
            row[j] = left
            diag = up
        i += 1
    return row[m - 1]


@_jit
def _greedy_sq(p: np.ndarray, q: np.ndarray) -> float:
    """An upper bound on the squared distance of planar p, q: the value of one coupling.

    The coupling walks from (0, 0) to (n-1, m-1), each move to the closest of the three
    next pairs; its largest squared distance bounds the optimum from above, O(n + m).
    """
    n, m = p.shape[0], q.shape[0]
    i = j = 0
    dx, dy = p[0, 0] - q[0, 0], p[0, 1] - q[0, 1]
    bound = dx * dx + dy * dy
    while i < n - 1 or j < m - 1:
        if i == n - 1:
            j += 1
        elif j == m - 1:
            i += 1
        else:
            dx, dy = p[i + 1, 0] - q[j + 1, 0], p[i + 1, 1] - q[j + 1, 1]
            both = dx * dx + dy * dy
            dx, dy = p[i + 1, 0] - q[j, 0], p[i + 1, 1] - q[j, 1]
            down = dx * dx + dy * dy
            dx, dy = p[i, 0] - q[j + 1, 0], p[i, 1] - q[j + 1, 1]
            right = dx * dx + dy * dy
            if both <= down and both <= right:
                i += 1
                j += 1
            elif down <= right:
                i += 1
            else:
                j += 1
        dx, dy = p[i, 0] - q[j, 0], p[i, 1] - q[j, 1]
        bound = max(bound, dx * dx + dy * dy)
    return bound


@_jit
def _band_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float) -> tuple[float, int]:
    """(squared distance of planar p, q if it is <= ``bound``, else inf; cells computed).

    Only the cells reachable from (0, 0) through cells <= bound are computed; every
    other cell is > bound or unreachable, so it cannot lie on a coupling of value
    <= bound, and is taken as inf. Row i starts at the first column reachable in row
    i - 1 and ends where its cells stop being reachable. For curves that follow each
    other this is a band of a few cells around the diagonal. With ``bound`` from
    ``_greedy_sq`` (or any upper bound) the answer is finite and exact.
    """
    n, m = p.shape[0], q.shape[0]
    inf = np.inf
    px, py = p[0, 0], p[0, 1]
    acc = 0.0
    hi = -1
    for j in range(m):
        dx, dy = px - q[j, 0], py - q[j, 1]
        acc = max(acc, dx * dx + dy * dy)
        if acc > bound:
            break
        row[j] = acc
        hi = j
    if hi < 0:
        return inf, m
    cells = m
    lo = 0
    for i in range(1, n):
        px, py = p[i, 0], p[i, 1]
        new_lo = m
        new_hi = -1
        left = inf
        diag = inf
        cells += hi + 1 - lo
        for j in range(lo, hi + 1):  # below the reachable stretch of row i - 1
            up = row[j]
            dx, dy = px - q[j, 0], py - q[j, 1]
            v = max(min(min(up, diag), left), dx * dx + dy * dy)
            v = inf if v > bound else v
            row[j] = v
            finite = v < inf
            new_hi = j if finite else new_hi
            new_lo = j if (finite and j < new_lo) else new_lo
            left = v
            diag = up
        j = hi + 1  # beyond it: from the diagonal once, then from the left only
        if j < m:
            dx, dy = px - q[j, 0], py - q[j, 1]
            v = max(min(diag, left), dx * dx + dy * dy)
            while v <= bound:
                row[j] = v
                new_hi = j
                new_lo = min(new_lo, j)
                j += 1
                cells += 1
                if j == m:
                    break
                dx, dy = px - q[j, 0], py - q[j, 1]
                v = max(v, dx * dx + dy * dy)
        if new_hi < 0:
            return inf, cells
        lo, hi = new_lo, new_hi
    return (row[m - 1] if hi == m - 1 else inf), cells


@_jit
def _full_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float) -> tuple[float, int, int]:
    """``_frechet_sq_2d`` that gives up once a whole row exceeds ``bound``.

    (value, count, cells): the value is inf if the distance exceeds ``bound``; count is
    the number of cells <= bound seen, which tells whether the band of ``_band_sq`` would
    be narrow; cells the number computed. For
    curves far apart the band is most of the table and this sweep is the faster one.
    """
    n, m = p.shape[0], q.shape[0]
    inf = np.inf
    px, py = p[0, 0], p[0, 1]
    acc = 0.0
    count = 0
    for j in range(m):
        dx, dy = px - q[j, 0], py - q[j, 1]
        acc = max(acc, dx * dx + dy * dy)
        row[j] = acc
        count += acc <= bound
    i = 1
    while i < n:
        rows = 4 if i + 3 < n else 1
        if rows == 4:
            ax, ay = p[i, 0], p[i, 1]
            bx, by = p[i + 1, 0], p[i + 1, 1]
            cx, cy = p[i + 2, 0], p[i + 2, 1]
            ex, ey = p[i + 3, 0], p[i + 3, 1]
            qx, qy = q[0, 0], q[0, 1]
            a_diag = row[0]
            dx, dy = ax - qx, ay - qy
            a = max(row[0], dx * dx + dy * dy)
            dx, dy = bx - qx, by - qy
            b = max(a, dx * dx + dy * dy)
            dx, dy = cx - qx, cy - qy
            c = max(b, dx * dx + dy * dy)
            dx, dy = ex - qx, ey - qy
            e = max(c, dx * dx + dy * dy)
            b_diag, c_diag, e_diag = a, b, c
            row[0] = e
            low = e
            for j in range(1, m):
                up = row[j]
                qx, qy = q[j, 0], q[j, 1]
                dx, dy = ax - qx, ay - qy
                sa = dx * dx + dy * dy
                dx, dy = bx - qx, by - qy
                sb = dx * dx + dy * dy
                dx, dy = cx - qx, cy - qy
                sc = dx * dx + dy * dy
                dx, dy = ex - qx, ey - qy
                se = dx * dx + dy * dy
                a = max(min(min(up, a_diag), a), sa)
                b = max(min(min(a, b_diag), b), sb)
                c = max(min(min(b, c_diag), c), sc)
                e = max(min(min(c, e_diag), e), se)
                row[j] = e
                count += (a <= bound) + (b <= bound) + (c <= bound) + (e <= bound)
                low = min(low, e)
                a_diag, b_diag, c_diag, e_diag = up, a, b, c
        else:
            px, py = p[i, 0], p[i, 1]
            diag = row[0]
            dx, dy = px - q[0, 0], py - q[0, 1]
            left = max(row[0], dx * dx + dy * dy)
            row[0] = left
            low = left
            for j in range(1, m):
                up = row[j]
                dx, dy = px - q[j, 0], py - q[j, 1]
                left = max(min(min(up, diag), left), dx * dx + dy * dy)
                row[j] = left
                count += left <= bound
                low = min(low, left)
                diag = up
        i += rows
        if low > bound:  # every coupling crosses this row
            return inf, count, i * m
    return (row[m - 1] if row[m - 1] <= bound else inf), count, n * m


@_jit
def _pruned_sq(
    p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float, wide: bool
) -> tuple[float, bool, int]:
    """The squared distance if <= ``bound``, else inf; whether the band is wide; cells.

    ``wide`` (the answer of the previous call for this pair of curves) picks the sweep:
    the band (``_band_sq``, about 2.7 ns a cell) or the whole table (``_full_sq``, about
    1.2 ns a cell); the switch points are where the two cost the same.
    """
    cells = p.shape[0] * q.shape[0]
    if wide:
        d2, count, computed = _full_sq(p, q, row, bound)
        return d2, count > WIDE_COUNT * cells, computed
    d2, computed = _band_sq(p, q, row, bound)
    return d2, computed > WIDE_BAND * cells, computed


@_jit
def _frechet_one(p: np.ndarray, q: np.ndarray) -> float:
    if p.shape[0] < q.shape[0]:  # the distance is symmetric: keep the shorter one in the row
        p, q = q, p
    row = np.empty(q.shape[0])
    if p.shape[1] == 2:
        return math.sqrt(_frechet_sq_2d(p, q, row))
    return math.sqrt(_frechet_sq(p, q, row))


@_jit
def _frechet_many(ps: np.ndarray, qs: np.ndarray, out: np.ndarray) -> None:
    row = np.empty(max(ps.shape[1], qs.shape[1]))
    for k in range(ps.shape[0]):
        if ps.shape[2] == 2:
            out[k] = math.sqrt(_frechet_sq_2d(ps[k], qs[k], row))
        else:
            out[k] = math.sqrt(_frechet_sq(ps[k], qs[k], row))


@_jit
def _frechet_pruned_one(p: np.ndarray, q: np.ndarray) -> float:
    d2, cells = _band_sq(p, q, np.empty(q.shape[0]), _greedy_sq(p, q))
    return math.sqrt(d2)


def frechet(p: object, q: object) -> float:
    """The discrete Fréchet distance of p (n, d) and q (m, d): compiled, O(nm) time, O(m) memory."""
    p, q = _pair(p, q)
    return float(_frechet_one(p, q))


def frechet_pruned(p: object, q: object) -> float:
    """The discrete Fréchet distance of planar p, q, computing only the cells that can matter.

    Exact (``_band_sq`` bounded by ``_greedy_sq``); much faster than ``frechet`` for
    curves that follow each other, up to a few times slower for unrelated ones.
    """
    p, q = as_curve(p, "p", dim=2), as_curve(q, "q", dim=2)
    return float(_frechet_pruned_one(p, q))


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
    _frechet_many(ps, qs, out)
    return out


def frechet_antidiagonal(p: object, q: object) -> float:
    """The discrete Fréchet distance, numpy only: the table filled one anti-diagonal at a time.

    Cell (i, j) depends on the anti-diagonals i + j - 1 and i + j - 2 only, so each
    anti-diagonal is a few vector operations on the previous two.
    """
    p, q = _pair(p, q)
    n, m = len(p), len(q)
    prev2 = np.empty(0)  # anti-diagonal s - 2, indexed by i
    prev1 = np.array([np.sqrt(np.sum((p[0] - q[0]) ** 2))])  # anti-diagonal 0
    lo1 = 0  # smallest i on prev1
    lo2 = 0
    for s in range(1, n + m - 1):
        lo, hi = max(0, s - m + 1), min(n - 1, s)
        i = np.arange(lo, hi + 1)
        d = np.sqrt(np.sum((p[i] - q[s - i]) ** 2, axis=1))
        best = np.full(i.size, np.inf)
        # from (i-1, j) and (i, j-1): on anti-diagonal s-1 at indices i-1 and i
        up_ok = (i - 1 >= lo1) & (i - 1 <= lo1 + prev1.size - 1)
        best[up_ok] = prev1[i[up_ok] - 1 - lo1]
        left_ok = (i >= lo1) & (i <= lo1 + prev1.size - 1)
        best[left_ok] = np.minimum(best[left_ok], prev1[i[left_ok] - lo1])
        # from (i-1, j-1): on anti-diagonal s-2 at index i-1
        diag_ok = (i - 1 >= lo2) & (i - 1 <= lo2 + prev2.size - 1)
        best[diag_ok] = np.minimum(best[diag_ok], prev2[i[diag_ok] - 1 - lo2])
        prev2, lo2 = prev1, lo1
        prev1, lo1 = np.maximum(best, d), lo
    return float(prev1[-1])


# --- the compiled search over similarity transforms (used by recorder.metric) ----------------
#
# It lives here, beside the kernels it calls, because numba's on-disk cache does not notice
# when a function it inlines from another module changes.


@_jit
def _transform_into(g: np.ndarray, z: np.ndarray, q: np.ndarray) -> None:
    a, b, tx, ty = z[0], z[1], z[2], z[3]
    for j in range(g.shape[0]):
        q[j, 0] = a * g[j, 0] - b * g[j, 1] + tx
        q[j, 1] = b * g[j, 0] + a * g[j, 1] + ty


@_jit
def _agents_similar(
    ps: np.ndarray,
    gs: np.ndarray,
    z: np.ndarray,
    q: np.ndarray,
    row: np.ndarray,
    out: np.ndarray,
    ref_z: np.ndarray,
    ref_d: np.ndarray,
    g_max: float,
    threshold: float,
    wide: np.ndarray,
    work: np.ndarray,
) -> float:
    """The mean of d_F(ps[k], z(gs[k])), each agent's distance into ``out``; or inf.

    inf means "certainly above ``threshold``": the computation stops as soon as the
    agents done so far, plus lower bounds for the others, exceed it. ``ref_d`` holds the
    agents' distances at the transform ``ref_z`` (or is empty). Going from ref_z to z
    moves every desired point by at most shift = |dc| g_max + |dt|, and the Fréchet
    distance is 1-Lipschitz in the points, so each distance lies in ref_d +- shift. That
    upper bound (else the greedy coupling's) and the share of the threshold an agent may
    still use bound the pruned table. Every value up to the threshold is exact (to
    1e-12 relative at a tie); a threshold of inf computes all. ``wide[k]`` says whether
    agent k's band was wide last time (then the whole table is swept); it is updated.
    ``work[0]`` counts the table cells computed.
    """
    n_agents = ps.shape[0]
    inf = np.inf
    has_ref = ref_d.shape[0] == n_agents
    limited = threshold < inf
    shift = 0.0
    if has_ref:
        shift = math.hypot(z[0] - ref_z[0], z[1] - ref_z[1]) * g_max + math.hypot(
            z[2] - ref_z[2], z[3] - ref_z[3]
        )
    budget = threshold * n_agents
    lower_rest = 0.0  # lower bounds of the agents not done yet
    if has_ref and limited:
        for k in range(n_agents):
            lower_rest += max(ref_d[k] - shift, 0.0)
    done = 0.0
    for k in range(n_agents):
        if has_ref and limited:
            lower_rest = max(lower_rest - max(ref_d[k] - shift, 0.0), 0.0)
        _transform_into(gs[k], z, q)
        p = ps[k]
        if has_ref:
            upper = (ref_d[k] + shift) * (1.0 + 1e-9) + 1e-300
            bound = upper * upper
        else:
            bound = _greedy_sq(p, q)
        by_threshold = False
        if limited:
            allow = budget - done - lower_rest
            if allow < -1e-12 * budget:
                return inf
            allow = max(allow, 0.0) * (1.0 + 1e-12) + 1e-300
            if allow * allow < bound:
                bound = allow * allow
                by_threshold = True
        d2, wide[k], cells = _pruned_sq(p, q, row, bound, wide[k])
        work[0] += cells
        if d2 == inf and not by_threshold:  # rounding beat the reference bound
            d2, wide[k], cells = _pruned_sq(p, q, row, _greedy_sq(p, q), wide[k])
            work[0] += cells
        if d2 == inf:
            return inf
        d = math.sqrt(d2)
        out[k] = d
        done += d
        if limited and done + lower_rest > budget * (1.0 + 1e-12):
            return inf
    return done / n_agents


@_jit
def _similar(ps: np.ndarray, gs: np.ndarray, z: np.ndarray, out: np.ndarray) -> float:
    """Each d_F(ps[k], [[z0, -z1], [z1, z0]] gs[k] + (z2, z3)) into ``out``; their mean."""
    q = np.empty((gs.shape[1], 2))
    row = np.empty(gs.shape[1])
    wide = np.zeros(ps.shape[0], dtype=np.bool_)
    work = np.zeros(1)
    return _agents_similar(ps, gs, z, q, row, out, z, np.empty(0), 0.0, np.inf, wide, work)


@_jit
def _nelder_mead(
    ps: np.ndarray,
    gs: np.ndarray,
    z0: np.ndarray,
    step: float,
    xatol: float,
    fatol: float,
    maxfev: int,
) -> tuple[np.ndarray, float, int, float]:
    """Nelder-Mead on the mean distance from z0 with an axis simplex of size ``step``.

    The algorithm and stopping rule of ``scipy.optimize.minimize(method="Nelder-Mead")``
    (reflection 1, expansion 2, contraction 1/2, shrink 1/2; stop when every vertex lies
    within ``xatol`` of the best in each coordinate and within ``fatol`` in value),
    compiled so that a candidate costs its Fréchet distances and little else. Each
    candidate is computed only as far as its comparison needs (``_agents_similar``'s
    threshold), with the best vertex as the reference for the bounds.
    """
    dim = 4
    n_agents = ps.shape[0]
    inf = np.inf
    q = np.empty((gs.shape[1], 2))
    row = np.empty(gs.shape[1])
    g_max = 0.0
    for k in range(n_agents):
        for j in range(gs.shape[1]):
            g_max = max(g_max, math.hypot(gs[k, j, 0], gs[k, j, 1]))
    sim = np.empty((dim + 1, dim))
    fsim = np.empty(dim + 1)
    dist = np.empty((dim + 1, n_agents))
    no_ref = np.empty(0)
    wide = np.zeros(n_agents, dtype=np.bool_)
    work = np.zeros(1)
    for v in range(dim + 1):
        sim[v] = z0
        if v > 0:
            sim[v, v - 1] += step
            fsim[v] = _agents_similar(
                ps, gs, sim[v], q, row, dist[v], sim[0], dist[0], g_max, inf, wide, work
            )
        else:
            fsim[v] = _agents_similar(
                ps, gs, sim[v], q, row, dist[v], z0, no_ref, g_max, inf, wide, work
            )
    nfev = dim + 1
    centre = np.empty(dim)
    x_try = np.empty(dim)
    x_alt = np.empty(dim)
    d_try = np.empty(n_agents)
    d_alt = np.empty(n_agents)
    tmp_x = np.empty(dim)
    tmp_d = np.empty(n_agents)
    while nfev < maxfev:
        for v in range(1, dim + 1):  # insertion sort by value (stable, like argsort here)
            w = v
            while w > 0 and fsim[w] < fsim[w - 1]:
                tmp_x[:] = sim[w]
                sim[w] = sim[w - 1]
                sim[w - 1] = tmp_x
                tmp_d[:] = dist[w]
                dist[w] = dist[w - 1]
                dist[w - 1] = tmp_d
                fsim[w], fsim[w - 1] = fsim[w - 1], fsim[w]
                w -= 1
        spread_x = 0.0
        spread_f = 0.0
        for v in range(1, dim + 1):
            spread_f = max(spread_f, abs(fsim[v] - fsim[0]))
            for c in range(dim):
                spread_x = max(spread_x, abs(sim[v, c] - sim[0, c]))
        if spread_x <= xatol and spread_f <= fatol:
            break
        ref, ref_d = sim[0], dist[0]
        for c in range(dim):
            total = 0.0
            for v in range(dim):
                total += sim[v, c]
            centre[c] = total / dim
        worst = sim[dim]
        for c in range(dim):
            x_try[c] = 2.0 * centre[c] - worst[c]
        fr = _agents_similar(ps, gs, x_try, q, row, d_try, ref, ref_d, g_max, fsim[dim], wide, work)
        nfev += 1
        shrink = False
        if fr < fsim[0]:
            for c in range(dim):
                x_alt[c] = 3.0 * centre[c] - 2.0 * worst[c]
            fe = _agents_similar(ps, gs, x_alt, q, row, d_alt, ref, ref_d, g_max, fr, wide, work)
            nfev += 1
            if fe < fr:
                sim[dim], fsim[dim], dist[dim] = x_alt, fe, d_alt
            else:
                sim[dim], fsim[dim], dist[dim] = x_try, fr, d_try
        elif fr < fsim[dim - 1]:
            sim[dim], fsim[dim], dist[dim] = x_try, fr, d_try
        elif fr < fsim[dim]:
            for c in range(dim):
                x_alt[c] = 1.5 * centre[c] - 0.5 * worst[c]
            fc = _agents_similar(ps, gs, x_alt, q, row, d_alt, ref, ref_d, g_max, fr, wide, work)
            nfev += 1
            if fc <= fr:
                sim[dim], fsim[dim], dist[dim] = x_alt, fc, d_alt
            else:
                shrink = True
        else:
            for c in range(dim):
                x_alt[c] = 0.5 * centre[c] + 0.5 * worst[c]
            fcc = _agents_similar(
                ps, gs, x_alt, q, row, d_alt, ref, ref_d, g_max, fsim[dim], wide, work
            )
            nfev += 1
            if fcc < fsim[dim]:
                sim[dim], fsim[dim], dist[dim] = x_alt, fcc, d_alt
            else:
                shrink = True
        if shrink:
            for v in range(1, dim + 1):
                for c in range(dim):
                    sim[v, c] = sim[0, c] + 0.5 * (sim[v, c] - sim[0, c])
                fsim[v] = _agents_similar(
                    ps, gs, sim[v], q, row, dist[v], sim[0], dist[0], g_max, inf, wide, work
                )
            nfev += dim
    best = 0
    for v in range(1, dim + 1):
        if fsim[v] < fsim[best]:
            best = v
    return sim[best].copy(), fsim[best], nfev, work[0]


def frechet_similar(ps: np.ndarray, gs: np.ndarray, z: object) -> np.ndarray:
    """Distances (K,) of ps[k] to the planar similarity image z(gs[k]), in one compiled call.

    z = (a, b, x, y) maps g to [[a, -b], [b, a]] g + (x, y). No input checks (the search
    calls it thousands of times): ``ps`` (K, n, 2) and ``gs`` (K, m, 2) must be C-contiguous
    finite float arrays, as ``checked_batches`` gives.
    """
    out = np.empty(ps.shape[0])
    _similar(ps, gs, np.asarray(z, dtype=float), out)
    return out


def mean_similar(ps: np.ndarray, gs: np.ndarray, z: object) -> float:
    """The mean of ``frechet_similar``: the objective of ``nelder_mead``."""
    return float(_similar(ps, gs, np.asarray(z, dtype=float), np.empty(ps.shape[0])))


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
    z, f, nfev, cells = _nelder_mead(
        ps, gs, np.asarray(z0, dtype=float), float(step), float(xatol), float(fatol), int(maxfev)
    )
    return z, float(f), int(nfev), int(cells)
