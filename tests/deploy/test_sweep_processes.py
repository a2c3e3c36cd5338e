"""Sweeps (deploy.sweep) whose runs start OS processes: the command line's worker
processes, and a run over the bus (the in-process sweeps are in test_sweep.py)."""

import csv
import json

import pytest

from deploy import sweep
from deploy.paper.experiments import Setting
from deploy.paper.runner import run_one
from deploy.sweep import Grid, plan, run_sweep

pytestmark = pytest.mark.processes

STEPS = 200  # two periods: a run and its scoring take a fraction of a second


def test_the_command_line_runs_the_grid_over_worker_processes(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["--method", "1,2", "--beta", "constant", "--seeds", "0-1", "--steps", str(STEPS),
            "--workers", "2", "--no-progress", "--out", str(out)]  # fmt: skip
    assert sweep.main(argv) == 0
    assert "4 of 4 runs done (0 from before)" in capsys.readouterr().out
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted((r["method"], r["seed"]) for r in rows) == [
        ("1", "0"), ("1", "1"), ("2", "0"), ("2", "1"),
    ]  # fmt: skip
    assert sweep.main(argv) == 0
    assert "4 of 4 runs done (4 from before)" in capsys.readouterr().out


def test_a_bus_sweep_gives_the_in_process_figures(tmp_path):
    """A lockstep swarm over Zenoh makes the in-process trajectory bit for bit: the same d."""
    cells = plan(Grid(method=(1,)), (3,), STEPS, bus=True)
    done = run_sweep(cells, tmp_path / "bus", progress=False)
    assert not done.failed, done.failed
    inproc, _ = run_one(Setting(method=1), 3, STEPS, str(tmp_path), keep=False)
    result = done.results[cells[0]]
    assert result.d == inproc.d and result.outcome == "complete"
    rows = json.loads((tmp_path / "bus" / "runs.json").read_text())["runs"]
    assert rows[0]["bus"] is True and cells[0].name.endswith("-bus")
    assert not (tmp_path / "bus" / sweep.BUS_RUNS).exists()  # a run that did not fail: gone
