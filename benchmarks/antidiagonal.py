"""The discrete Fréchet distance in numpy only: the losing candidate of the evaluator.

The table is filled one anti-diagonal at a time: cell (i, j) depends on anti-diagonals
i + j - 1 and i + j - 2 only, so each anti-diagonal is a few vector operations on the
previous two. It is exact, but it pays numpy's per-call overhead n + m times: measured
here, about 100 times slower than the compiled loop of ``recorder.evaluate.frechet`` at
100 x 100 points and 20 to 100 times slower at 5000 x 5000. A transform search
evaluates thousands of 100 x 100 tables per period, so the evaluator uses the compiled
loop; ``bench_evaluator.py`` keeps this one for the comparison (and checks its value).
"""

from __future__ import annotations

import numpy as np

from recorder.errors import CurveError
from recorder.evaluate.frechet import as_curve


def frechet_antidiagonal(p: object, q: object) -> float:
    """The discrete Fréchet distance of p (n, d) and q (m, d), anti-diagonal by anti-diagonal."""
    p, q = as_curve(p, "p"), as_curve(q, "q")
    if p.shape[1] != q.shape[1]:
        raise CurveError(f"p has {p.shape[1]}-dimensional points but q {q.shape[1]}-dimensional")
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
