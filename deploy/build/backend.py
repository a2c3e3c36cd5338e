"""setuptools' build backend, and for an editable install the evaluator's kernels compiled.

``pip install -e .`` builds with this backend (pyproject.toml, ``[build-system]``). After
setuptools has built the editable wheel, ``python -m recorder.evaluate.warm`` runs once from the
source tree, so that numba's cache (``recorder/evaluate/__pycache__``, which the editable install
imports from) holds the kernels before the first evaluation: the first d(s) after the
install costs what the second does. It runs with the build environment's numba; if the
install then picks another numba version the cache is not used and the first evaluation
compiles, as it would without this step. A failure here is reported and does not fail the
install (the kernels are then compiled on first use).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from setuptools import build_meta as _setuptools

# setuptools' PEP 517 hooks, as they are; build_editable is wrapped below
build_wheel = _setuptools.build_wheel
build_sdist = _setuptools.build_sdist
get_requires_for_build_wheel = _setuptools.get_requires_for_build_wheel
get_requires_for_build_sdist = _setuptools.get_requires_for_build_sdist
get_requires_for_build_editable = _setuptools.get_requires_for_build_editable
prepare_metadata_for_build_wheel = _setuptools.prepare_metadata_for_build_wheel
prepare_metadata_for_build_editable = _setuptools.prepare_metadata_for_build_editable

ROOT = Path(__file__).resolve().parents[2]


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    """setuptools' editable wheel, then the kernels compiled into the source tree's cache."""
    name = _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}
    done = subprocess.run(
        [sys.executable, "-m", "recorder.evaluate.warm"], cwd=ROOT, env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        print(
            "recorder.evaluate.warm failed (the evaluator compiles on first use instead): "
            + done.stderr.strip()[-2000:],
            file=sys.stderr,
        )
    else:
        print(done.stdout.strip(), file=sys.stderr)
    return name
