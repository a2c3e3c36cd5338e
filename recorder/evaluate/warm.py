"""Compile the evaluator's kernels into numba's on-disk cache, so that the first evaluation
does not wait for them.

    python -m recorder.evaluate.warm

numba compiles a kernel on its first call and keeps the machine code in
``recorder/evaluate/__pycache__`` (or ``NUMBA_CACHE_DIR``); every later process loads it in a
fraction of a second. The install (``pip install -e .``) runs this once (the build backend
in ``deploy/build/``), so the first d(s) after it costs what the second does. It calls
each kernel with the argument types the evaluator passes (C-contiguous float arrays), on
a small made-up problem.
"""

from __future__ import annotations

import sys
import time

import numpy as np


def compile_kernels() -> None:
    """Call every kernel that ``frechet`` and ``similarity`` (of recorder.evaluate) use, once."""
    from recorder.evaluate.frechet import (
        frechet,
        frechet_many,
        frechet_pruned,
        frechet_similar,
        mean_similar,
    )
    from recorder.evaluate.similarity import fit_similarity

    t = np.linspace(0.0, 1.0, 12)
    gamma = np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], axis=-1)
    traj = np.stack([gamma * (1.0 + 0.01 * i) + 0.05 * i for i in range(3)])
    gammas = np.ascontiguousarray(np.stack([gamma] * 3))
    fit_similarity(traj, gammas, effort=0.01)
    frechet(traj[0], gamma)
    frechet(np.c_[traj[0], t], np.c_[gamma, t])  # d != 2: the one-row table
    frechet_pruned(traj[0], gamma)
    frechet_many(traj, gammas)
    frechet_many(np.dstack([traj, traj[..., :1]]), np.dstack([gammas, gammas[..., :1]]))
    z = np.array([1.0, 0.0, 0.0, 0.0])
    frechet_similar(np.ascontiguousarray(traj), gammas, z)
    mean_similar(np.ascontiguousarray(traj), gammas, z)


def main() -> int:
    start = time.perf_counter()
    compile_kernels()
    print(
        f"recorder.evaluate.warm: the evaluator's kernels are compiled and cached "
        f"({time.perf_counter() - start:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
