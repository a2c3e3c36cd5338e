"""`deploy/reproduce_paper.py --quick --bus`: the report's structure and known numbers.

It starts worker processes (spawn) and a swarm over Zenoh on loopback.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = (
    "## Summary: the paper's claims",
    "## 1. The desired shapes",
    "## 2. Trajectory snapshots on fourier1 (seed 0)",
    "## 3. d(s) against the period, N = 3",
    "## 4. Per-period average of beta, Method 2 on fourier1",
    "## 5. More agents, and alpha at the largest N",
    "## 6. Square, heart, star",
    "## 7. Method 2: the paper's estimator beside the matched one",
    "## 8. Beyond the paper",
    "### Sensor noise",
    "## Over the bus",
)
FIGURES = (
    "shapes.png", "trajectories.png", "ds_method1.png", "ds_method2.png", "ds_agents.png",
    "ds_polygons.png", "ds_estimator.png", "sweeps.png", "bus.png",
)  # fmt: skip
# Method 1, fourier1, N = 3, seed 0 (its seed sets only the body frames it undoes):
# d(1), d(3) and d(10) as the evaluator scores them (resample 1, effort 1, seed 0).
METHOD1_D = {1: 60.0023, 3: 12.0116, 10: 10.7299}


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    done = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "reproduce_paper.py"), "--out", str(out),
         "--quick", "--bus", "--no-progress"],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def runs(out):
    data = json.loads((out / "results.json").read_text())
    return data, {(r["key"], r["seed"]): r for r in data["runs"]}


def test_the_report_has_every_section_and_figure(report):
    text = (report / "README.md").read_text()
    for section in SECTIONS:
        assert section in text, section
    positions = [text.index(s) for s in SECTIONS]
    assert positions == sorted(positions)
    for name in FIGURES:
        assert f"]({name})" in text, name
        data = (report / name).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000, name
    assert "`--quick` report" in text
    verdicts = [line for line in text.splitlines() if line.endswith(("**held** |",
                "**partly** |", "**not held** |"))]  # fmt: skip
    assert len(verdicts) == 10  # the quick plan has no achievement-increase, no study


def test_every_run_is_scored_and_complete(report):
    data, by_key = runs(report)
    assert data["seeds"] == [0, 1] and data["steps"] == 1000
    assert len(data["runs"]) == 17 * 2 == data["timing"]["runs"]
    for run in data["runs"]:
        assert run["outcome"] == "complete", run["key"]
        assert len(run["d"]) == 10 and all(d is not None and d > 0 for d in run["d"])


def test_known_numbers(report):
    _, by_key = runs(report)
    for seed in (0, 1):
        d = by_key[("m1-fourier1-N3-a0.01", seed)]["d"]
        for s, value in METHOD1_D.items():
            assert math.isclose(d[s - 1], value, rel_tol=1e-5), (seed, s, d[s - 1])
    constant = by_key[("m2-fourier1-N3-constant-a0.01", 0)]
    assert constant["beta"] == [pytest.approx(0.1)] * 10
    decrease = by_key[("m2-fourier1-N3-achievement-decrease-a0.01", 0)]
    assert decrease["beta"][-1] < decrease["beta"][0] < 0.1  # it calms once formed
    assert sum(decrease["rotations"][5:]) < sum(constant["rotations"][5:])
    # the paper's estimator forms no shape (docs/methods.md); the matched one does
    paper = by_key[("m2-fourier1-N3-achievement-decrease-est-paper-a0.01", 0)]
    assert paper["d"][-1] > 5 * decrease["d"][-1]
    # 10 % dropout costs Method 1 some accuracy, but it still holds the shape
    drop = by_key[("m1-fourier1-N3-a0.01-drop0.1", 0)]
    assert METHOD1_D[10] < drop["d"][-1] < 50
    assert drop["dropped"] > 0


def test_over_the_bus_equals_in_process(report):
    text = (report / "README.md").read_text()
    rows = text.split("## Over the bus", 1)[1].split("## Reproduce", 1)[0]
    table = [line for line in rows.splitlines() if line.startswith("| Method")]
    assert len(table) == 2
    for line in table:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == cells[2] and cells[3] == "0", line
