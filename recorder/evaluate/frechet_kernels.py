"""The compiled kernels of the discrete Fréchet distance and of the transform search.

Every numba function of the evaluator lives in this one module: numba's on-disk cache
does not notice when a function it inlines from another module changes, so kernels
that call each other must be compiled from the same file. ``recorder.evaluate.frechet`` holds
the checked Python entry points; nothing here checks its inputs.

All of them run the recurrence of ``recorder.evaluate.frechet`` on squared distances and take
one square root at the end (the square root is monotone and correctly rounded, so no
comparison changes and the result is the same number). Speeds are measured in
``benchmarks/bench_evaluator.py``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np

# ``pruned_sq`` switches between the band and the whole table where the two cost the same
WIDE_BAND = 0.45  # a band computing more than this share of the table: sweep it all next time
WIDE_COUNT = 0.3  # fewer than this share of cells within the bound: back to the band


def _jit(function: Callable) -> Callable:
    """numba.njit with an on-disk cache where one can be written, else compiled per process."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # numba found no writable cache directory
        return numba.njit(cache=False, nogil=True)(function)


@_jit
def frechet_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray) -> float:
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
def greedy_sq(p: np.ndarray, q: np.ndarray) -> float:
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
def band_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float) -> tuple[float, int]:
    """(squared distance of planar p, q if it is <= ``bound``, else inf; cells computed).

    Only the cells reachable from (0, 0) through cells <= bound are computed; every
    other cell is > bound or unreachable, so it cannot lie on a coupling of value
    <= bound, and is taken as inf. Row i starts at the first column reachable in row
    i - 1 and ends where its cells stop being reachable. For curves that follow each
    other this is a band of a few cells around the diagonal. With ``bound`` from
    ``greedy_sq`` (or any upper bound) the answer is finite and exact.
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
def full_sq(p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float) -> tuple[float, int, int]:
    """The whole table of planar p, q, four rows a sweep; gives up once a row exceeds ``bound``.

    (value, count, cells): the value is inf if the distance exceeds ``bound`` (with
    bound = inf, the exact squared distance); count is the number of cells <= bound
    seen, which tells whether the band of ``band_sq`` would be narrow; cells the number
    computed. For curves far apart the band is most of the table and this sweep is the
    faster one.

    Each cell depends on its left neighbour, so one row is a chain of dependent min/max
    operations that the processor cannot overlap. Sweeping rows i .. i+3 together (row
    r at column j needs row r-1 at columns j-1 and j, both already computed) gives four
    independent chains, several times faster a cell than ``frechet_sq``. Same operations
    in the same order per cell, so the same result to the last bit.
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
def pruned_sq(
    p: np.ndarray, q: np.ndarray, row: np.ndarray, bound: float, wide: bool
) -> tuple[float, bool, int]:
    """The squared distance if <= ``bound``, else inf; whether the band is wide; cells.

    ``wide`` (the answer of the previous call for this pair of curves) picks the sweep:
    the band (``band_sq``, about twice the cost a cell) or the whole table
    (``full_sq``); WIDE_BAND and WIDE_COUNT are where the two cost the same.
    """
    cells = p.shape[0] * q.shape[0]
    if wide:
        d2, count, computed = full_sq(p, q, row, bound)
        return d2, count > WIDE_COUNT * cells, computed
    d2, computed = band_sq(p, q, row, bound)
    return d2, computed > WIDE_BAND * cells, computed


@_jit
def frechet_one(p: np.ndarray, q: np.ndarray) -> float:
    """The distance of p (n, d) and q (m, d): the whole table, one rolling row."""
    if p.shape[0] < q.shape[0]:  # the distance is symmetric: keep the shorter one in the row
        p, q = q, p
    row = np.empty(q.shape[0])
    if p.shape[1] == 2:
        return math.sqrt(full_sq(p, q, row, np.inf)[0])
    return math.sqrt(frechet_sq(p, q, row))


@_jit
def frechet_batch(ps: np.ndarray, qs: np.ndarray, out: np.ndarray) -> None:
    """The distances of the pairs ps[k], qs[k] into ``out``."""
    row = np.empty(max(ps.shape[1], qs.shape[1]))
    for k in range(ps.shape[0]):
        if ps.shape[2] == 2:
            out[k] = math.sqrt(full_sq(ps[k], qs[k], row, np.inf)[0])
        else:
            out[k] = math.sqrt(frechet_sq(ps[k], qs[k], row))


@_jit
def pruned_one(p: np.ndarray, q: np.ndarray) -> float:
    """The distance of planar p, q: the band that the greedy coupling's bound leaves."""
    d2, cells = band_sq(p, q, np.empty(q.shape[0]), greedy_sq(p, q))
    return math.sqrt(d2)


@_jit
def transform_into(g: np.ndarray, z: np.ndarray, q: np.ndarray) -> None:
    """q = [[z0, -z1], [z1, z0]] g + (z2, z3), row by row."""
    a, b, tx, ty = z[0], z[1], z[2], z[3]
    for j in range(g.shape[0]):
        q[j, 0] = a * g[j, 0] - b * g[j, 1] + tx
        q[j, 1] = b * g[j, 0] + a * g[j, 1] + ty


@_jit
def agents_similar(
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
        transform_into(gs[k], z, q)
        p = ps[k]
        if has_ref:
            upper = (ref_d[k] + shift) * (1.0 + 1e-9) + 1e-300
            bound = upper * upper
        else:
            bound = greedy_sq(p, q)
        by_threshold = False
        if limited:
            allow = budget - done - lower_rest
            if allow < -1e-12 * budget:
                return inf
            allow = max(allow, 0.0) * (1.0 + 1e-12) + 1e-300
            if allow * allow < bound:
                bound = allow * allow
                by_threshold = True
        d2, wide[k], cells = pruned_sq(p, q, row, bound, wide[k])
        work[0] += cells
        if d2 == inf and not by_threshold:  # rounding beat the reference bound
            d2, wide[k], cells = pruned_sq(p, q, row, greedy_sq(p, q), wide[k])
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
def similar(ps: np.ndarray, gs: np.ndarray, z: np.ndarray, out: np.ndarray) -> float:
    """Each d_F(ps[k], [[z0, -z1], [z1, z0]] gs[k] + (z2, z3)) into ``out``; their mean."""
    q = np.empty((gs.shape[1], 2))
    row = np.empty(gs.shape[1])
    wide = np.zeros(ps.shape[0], dtype=np.bool_)
    work = np.zeros(1)
    return agents_similar(ps, gs, z, q, row, out, z, np.empty(0), 0.0, np.inf, wide, work)


@_jit
def nelder_mead(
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
    candidate is computed only as far as its comparison needs (``agents_similar``'s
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
            fsim[v] = agents_similar(
                ps, gs, sim[v], q, row, dist[v], sim[0], dist[0], g_max, inf, wide, work
            )
        else:
            fsim[v] = agents_similar(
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
        fr = agents_similar(ps, gs, x_try, q, row, d_try, ref, ref_d, g_max, fsim[dim], wide, work)
        nfev += 1
        shrink = False
        if fr < fsim[0]:
            for c in range(dim):
                x_alt[c] = 3.0 * centre[c] - 2.0 * worst[c]
            fe = agents_similar(ps, gs, x_alt, q, row, d_alt, ref, ref_d, g_max, fr, wide, work)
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
            fc = agents_similar(ps, gs, x_alt, q, row, d_alt, ref, ref_d, g_max, fr, wide, work)
            nfev += 1
            if fc <= fr:
                sim[dim], fsim[dim], dist[dim] = x_alt, fc, d_alt
            else:
                shrink = True
        else:
            for c in range(dim):
                x_alt[c] = 0.5 * centre[c] + 0.5 * worst[c]
            fcc = agents_similar(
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
                fsim[v] = agents_similar(
                    ps, gs, sim[v], q, row, dist[v], sim[0], dist[0], g_max, inf, wide, work
                )
            nfev += dim
    best = 0
    for v in range(1, dim + 1):
        if fsim[v] < fsim[best]:
            best = v
    return sim[best].copy(), fsim[best], nfev, work[0]
