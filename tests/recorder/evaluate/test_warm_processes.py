"""recorder.evaluate.warm (run by the editable install) compiles every specialisation of the kernels
that the evaluator calls: after it, scoring a log compiles nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc

pytestmark = pytest.mark.processes  # compiles the kernels in a fresh cache: about a minute

ROOT = Path(__file__).resolve().parents[3]

SCORE = """
import json, sys
import numba
from recorder.evaluate import frechet_kernels as kernels
from recorder.evaluate.frechet import frechet, frechet_many, frechet_pruned
from recorder.logfile.log import read_log
from recorder.evaluate.metric import evaluate_log
import numpy as np
evaluate_log(read_log(sys.argv[1]), resample=2, workers=1)
p = np.random.default_rng(0).normal(size=(2, 30, 2))
frechet(p[0], p[1]), frechet_pruned(p[0], p[1]), frechet_many(p, p[::-1])
misses = {
    name: sum(f.stats.cache_misses.values())
    for name, f in vars(kernels).items()
    if isinstance(f, numba.core.registry.CPUDispatcher)
}
print(json.dumps(misses))
"""


def test_after_warm_an_evaluation_compiles_nothing(tmp_path):
    log = tmp_path / "run.mcap"
    run_inproc(RunConfig(run_id="w", n_agents=3, steps=250), log, viewing=False)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    warm = subprocess.run(
        [sys.executable, "-m", "recorder.evaluate.warm"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert warm.returncode == 0, warm.stderr
    assert "compiled and cached" in warm.stdout
    done = subprocess.run(
        [sys.executable, "-c", SCORE, str(log)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    misses = json.loads(done.stdout)
    assert "nelder_mead" in misses and "frechet_one" in misses
    assert misses == dict.fromkeys(misses, 0)
