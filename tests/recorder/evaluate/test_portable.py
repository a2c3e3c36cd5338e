"""d(s) is the same number on any x86-64 CPU.

The evaluator's compiled kernels (recorder.evaluate.frechet_kernels) use no fast-math and no
reduction whose order could follow the vector width, and the Python side calls no BLAS,
LAPACK or numpy vector transcendental (whose kernels differ by CPU): the Umeyama start is
a closed form with correctly rounded sums, the desired points come from Shape.point. The
test that matters, in test_warm_processes.py (it shares that file's compile), warms the
kernels for a generic x86-64 (NUMBA_CPU_NAME=generic, no AVX, no FMA) in a fresh process
and compares their scores of a set of logs with the host's, bit for bit. And the search
is not balanced on a knife's edge: perturbed starts, as a CPU's rounding would make them,
reach the same optimum.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from deploy.inproc import run_inproc
from recorder.evaluate import similarity
from recorder.evaluate.metric import complete_periods, desired_points, period_curves, run_data
from recorder.logfile.log import read_log

SHAPES = ("fourier1", "fourier3", "square", "star", "heart", "circle")


def heart_log(folder: Path) -> Path:
    """Method 2 (achievement-decrease), five agents on the heart, 300 steps."""
    path = folder / "heart.mcap"
    config = RunConfig(run_id="p", n_agents=5, steps=300, method=2, beta="achievement-decrease",
                       alpha=0.1, shape={"kind": "builtin", "name": "heart"})  # fmt: skip
    run_inproc(config, path, viewing=False)
    return path


def test_umeyama_is_the_svd_form():
    rng = np.random.default_rng(3)
    for _ in range(20):
        g = rng.normal(size=(50, 2)) * rng.uniform(0.1, 10)
        x = rng.normal(size=(50, 2)) + g @ rng.normal(size=(2, 2))  # reflections too
        a, b = similarity.umeyama(x, g), similarity.umeyama_svd(x, g)
        for u, v in zip((a.e, a.x_t, a.y_t), (b.e, b.x_t, b.y_t)):
            assert u == pytest.approx(v, rel=1e-10, abs=1e-10)
        assert np.angle(np.exp(1j * (a.theta - b.theta))) == pytest.approx(0.0, abs=1e-10)


def test_desired_points_are_shape_points():
    phases = np.random.default_rng(4).uniform(0.0, 1.0, size=(3, 40))
    for name in SHAPES:
        shape = shape_from_spec({"kind": "builtin", "name": name})
        got = desired_points(shape, phases)
        assert got.shape == (3, 40, 2)
        np.testing.assert_allclose(got, shape.points(phases), rtol=1e-12, atol=1e-12)


def test_perturbed_starts_reach_the_same_optimum(tmp_path):
    """Starts moved by 1e-12 (relative and absolute, in the search's frame: far more than
    a CPU's rounding) end within 1e-6 of the unperturbed search's mean distance (measured:
    up to 2e-7 on 16 periods of four runs; 1e-5 from starts moved by 1e-6)."""
    log = read_log(heart_log(tmp_path))
    run = run_data(log)
    shape = shape_from_spec(log.config.shape)
    rng = np.random.default_rng(5)
    for period in complete_periods(run.ks, run.positions, run.tau, log.config.period):
        idx = list(period.agents)
        traj, gamma = period_curves(shape, period.positions[idx], period.tau[idx])
        start = similarity.umeyama(traj, gamma)
        x_n, g_n, frame = similarity.normalise(traj, gamma, start)
        z0 = frame.to_z(start)
        f0 = similarity.search(x_n, g_n, [z0])[1]
        for _ in range(2):
            z = z0 * (1 + 1e-12 * rng.standard_normal(4)) + 1e-12 * rng.standard_normal(4)
            assert similarity.search(x_n, g_n, [z])[1] == pytest.approx(f0, rel=1e-6)
