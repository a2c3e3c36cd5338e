"""recorder.evaluate.warm (run by the editable install) compiles every specialisation of the
kernels that the evaluator calls: after it, scoring a log compiles nothing. And d(s) is the
same number on any x86-64 CPU (tests/recorder/evaluate/test_portable.py): the kernels
warmed for a generic one score a set of logs as the host's do, bit for bit.

One warm serves both: for a generic x86-64 (NUMBA_CPU_NAME=generic, no AVX, no FMA), into
a fresh cache, in a fresh process (compiling every kernel takes most of this file's time).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[3]

# each log scored at resample 1 and 3 (every number as hex), the kernels the evaluator does
# not call on its own once each, then how often each kernel compiled in this process
SCORE = """
import json, sys
import numba
import numpy as np
from recorder.evaluate import frechet_kernels as kernels
from recorder.evaluate.frechet import frechet, frechet_many, frechet_pruned
from recorder.logfile.log import read_log
from recorder.evaluate.metric import evaluate_log
out = {"cpu": numba.config.CPU_NAME or "host", "scores": {}}
for path in sys.argv[1:]:
    for resample in (1, 3):
        ev = evaluate_log(read_log(path), resample=resample, workers=1)
        out["scores"][f"{path} M={resample}"] = [
            [s.d.hex(), *(v.hex() for v in s.transform.to_dict().values()),
             *(v.hex() for v in s.per_agent.values())]
            for s in ev.scores
        ]
p = np.random.default_rng(0).normal(size=(2, 30, 2))
frechet(p[0], p[1]), frechet_pruned(p[0], p[1]), frechet_many(p, p[::-1])
out["misses"] = {
    name: sum(f.stats.cache_misses.values())
    for name, f in vars(kernels).items()
    if isinstance(f, numba.core.registry.CPUDispatcher)
}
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


def score(paths: list[str], env: dict[str, str]) -> dict:
    done = subprocess.run(
        [sys.executable, "-c", SCORE, *paths],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture(scope="module")
def scored(tmp_path_factory) -> dict:
    """{"warm": warm's output, "host": SCORE's here, "generic": SCORE's after a generic warm}."""
    folder = tmp_path_factory.mktemp("portable")
    paths = []
    for j, case in enumerate(CASES):
        paths.append(str(folder / f"log{j}.mcap"))
        run_inproc(RunConfig(run_id=f"p{j}", steps=300, **case), paths[-1], viewing=False)
    host = {k: v for k, v in os.environ.items() if k != "NUMBA_CPU_NAME"}
    generic = {**host, "NUMBA_CPU_NAME": "generic", "NUMBA_CACHE_DIR": str(folder / "cache")}
    warm = subprocess.run(
        [sys.executable, "-m", "recorder.evaluate.warm"],
        cwd=ROOT, env=generic, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert warm.returncode == 0, warm.stderr
    return {"warm": warm.stdout, "host": score(paths, host), "generic": score(paths, generic)}


def test_after_warm_an_evaluation_compiles_nothing(scored):
    assert "compiled and cached" in scored["warm"]
    misses = scored["generic"]["misses"]
    assert "nelder_mead" in misses and "frechet_one" in misses
    assert misses == dict.fromkeys(misses, 0)


def test_kernels_compiled_for_a_generic_cpu_give_the_same_scores_bit_for_bit(scored):
    host, generic = scored["host"], scored["generic"]
    assert (host["cpu"], generic["cpu"]) == ("host", "generic")
    assert len(host["scores"]) == 6 and all(host["scores"].values())
    for key, value in host["scores"].items():
        assert generic["scores"][key] == value, key
