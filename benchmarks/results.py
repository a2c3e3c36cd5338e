"""How a benchmark script hands a figure to ``benchmarks/run_all.py``, and the CPU seconds
that its subprocesses used (``children_cpu``).

    from results import record
    record("evaluator, one period", 0.004, "s", baseline="paper-style GA",
           baseline_value=1.9, lower_is_better=True)

Run by ``run_all.py``, the figure is appended as one JSON line to the file named by the
environment variable ``BENCH_FIGURES``; run by hand (no such variable) ``record`` does
nothing, and the script prints what it always printed. The ratio is the figure's
advantage over its baseline (> 1: better than the baseline).
"""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path

ENV = "BENCH_FIGURES"


def record(
    name: str,
    value: float,
    unit: str,
    *,
    baseline: str | None = None,
    baseline_value: float | None = None,
    lower_is_better: bool = True,
) -> None:
    """Hand one figure (and the baseline measured beside it in the same run) to run_all."""
    path = os.environ.get(ENV)
    if not path:
        return
    ratio = None
    if baseline_value is not None and value and math.isfinite(value):
        ratio = baseline_value / value if lower_is_better else value / baseline_value
    line = {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "ratio": ratio,
        "lower_is_better": lower_is_better,
    }
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(line) + "\n")


def children_cpu() -> float:
    """CPU seconds (user + system) of every child process waited for so far, and of theirs
    that they waited for: the difference around a ``subprocess.run`` is its CPU time."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def checkout(rev: str, folder: Path) -> Path:
    """A clone of this repository at REV in ``folder`` (its committed files; some tests
    read its commit), the evaluator's kernels compiled there as the install does (where
    REV has ``recorder.evaluate.warm``); the clone's folder. ``python -m`` run in it, or a
    script run with ``PYTHONPATH`` set to it, imports its packages, not this checkout's."""
    root = Path(__file__).resolve().parents[1]
    tree = folder / "tree"
    subprocess.run(["git", "clone", "-q", "--shared", "--no-checkout", str(root), str(tree)],
                   check=True)  # fmt: skip
    subprocess.run(["git", "-C", str(tree), "checkout", "-q", "--detach", rev], check=True)
    found = subprocess.run(
        [sys.executable, "-c", "import world; print(world.__file__)"],
        cwd=tree, capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    if not Path(found).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"in the copy of {rev}, world imports from {found}, not the copy")
    if (tree / "recorder" / "evaluate" / "warm.py").exists():  # older trees: on first use
        print(f"{rev}: compiling the evaluator's kernels in {tree} ...", flush=True)
        subprocess.run([sys.executable, "-m", "recorder.evaluate.warm"], cwd=tree, check=True,
                       capture_output=True)  # fmt: skip
    return tree
