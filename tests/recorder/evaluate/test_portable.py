"""d(s) is the same number on any x86-64 CPU.

The evaluator's compiled kernels (recorder.evaluate.frechet_kernels) use no fast-math and no
reduction whose order could follow the vector width, and the Python side calls no BLAS,
LAPACK or numpy vector transcendental (whose kernels differ by CPU): the Umeyama start is
a closed form with correctly rounded sums, the desired points come from Shape.point. The
test that matters compiles the kernels for a generic x86-64 (NUMBA_CPU_NAME=generic, no
AVX, no FMA) in a fresh process and compares its scores of a set of logs with the host's,
bit for bit. And the search is not balanced on a knife's edge: perturbed starts, as a
CPU's rounding would make them, reach the same optimum.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from deploy.inproc import run_inproc
from recorder.evaluate import similarity
from recorder.evaluate.metric import complete_periods, desired_points, period_curves, run_data
from recorder.logfile.log import read_log

ROOT = Path(__file__).resolve().parents[3]
SHAPES = ("fourier1", "fourier3", "square", "star", "heart", "circle")

SCORE = """
import json, sys
import numba
from recorder.logfile.log import read_log
from recorder.evaluate.metric import evaluate_log
out = {"cpu": numba.config.CPU_NAME or "host"}
for path in sys.argv[1:]:
    for resample in (1, 3):
        ev = evaluate_log(read_log(path), resample=resample, workers=1)
        out[f"{path} M={resample}"] = [
            [s.d.hex(), *(v.hex() for v in s.transform.to_dict().values()),
             *(v.hex() for v in s.per_agent.values())]
            for s in ev.scores
        ]
print(json.dumps(out))
"""


CASES = [
    dict(method=1, n_agents=4, shape={"kind": "builtin", "name": "fourier1"}),
    dict(
        method=2,
        n_agents=5,
        beta="achievement-decrease",
        alpha=0.1,
        shape={"kind": "builtin", "name": "heart"},
    ),  # fmt: skip
    dict(method=2, n_agents=3, beta="constant", shape={"kind": "builtin", "name": "square"}),
]


def _log(folder: Path, j: int) -> Path:
    path = folder / f"log{j}.mcap"
    run_inproc(RunConfig(run_id=f"p{j}", steps=300, **CASES[j]), path, viewing=False)
    return path


def _logs(folder: Path) -> list[Path]:
    return [_log(folder, j) for j in range(len(CASES))]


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
    log = read_log(_log(tmp_path, 1))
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


@pytest.mark.processes  # compiles the kernels for another CPU in a subprocess: about a minute
def test_kernels_compiled_for_a_generic_cpu_give_the_same_scores_bit_for_bit(tmp_path):
    paths = [str(p) for p in _logs(tmp_path)]
    results = []
    for cpu in (None, "generic"):
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_NAME"}
        if cpu:  # its own cache: the host's stays as it is
            env.update(NUMBA_CPU_NAME=cpu, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
        done = subprocess.run(
            [sys.executable, "-c", SCORE, *paths],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        results.append(json.loads(done.stdout))
    host, generic = results
    assert (host.pop("cpu"), generic.pop("cpu")) == ("host", "generic")
    assert len(host) == 6 and all(host.values())
    for key in host:
        assert host[key] == generic[key], key
