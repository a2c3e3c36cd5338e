"""Sweeps (deploy.sweep): a small grid of short runs, its tables, figure and resumption."""

import csv
import json

import pytest

from deploy import sweep
from deploy.paper.experiments import Setting
from deploy.paper.runner import run_one
from deploy.sweep import Cell, Grid, SweepError, parse_seeds, plan, run_sweep

STEPS = 200  # two periods: a run and its scoring take a fraction of a second


def test_seeds_are_ranges_and_lists():
    assert parse_seeds("0-3") == (0, 1, 2, 3)
    assert parse_seeds("5, 0-2,1") == (5, 0, 1, 2)
    for bad in ("", "a", "3-1", "-1", "0-", "1,,2", "0-1000000"):
        with pytest.raises(SweepError, match="--seeds"):
            parse_seeds(bad)


def test_the_grid_is_every_combination_once():
    grid = Grid(method=(1, 2), beta=("constant", "time-decrease"), alpha=(0.01, 0.1))
    keys = [s.key for s in grid.settings()]
    # Method 1 has no beta: two settings, not four
    assert keys == [
        "m1-fourier1-N3-a0.01", "m1-fourier1-N3-a0.1",
        "m2-fourier1-N3-constant-a0.01", "m2-fourier1-N3-constant-a0.1",
        "m2-fourier1-N3-time-decrease-a0.01", "m2-fourier1-N3-time-decrease-a0.1",
    ]  # fmt: skip
    cells = plan(grid, (0, 1), STEPS)
    assert len(cells) == 12 and len({c.name for c in cells}) == 12


@pytest.mark.parametrize(
    "grid, seeds, steps, named",
    [
        (Grid(beta=("constant", "fastest")), (0,), STEPS, "beta = 'fastest'"),
        (Grid(method=(3,)), (0,), STEPS, "method"),
        (Grid(shape=("circle9",)), (0,), STEPS, "circle9"),
        (Grid(n=(1,)), (0,), STEPS, "n_agents"),
        (Grid(alpha=(0.01, float("nan"))), (0,), STEPS, "alpha"),
        (Grid(alpha=(3.0,)), (0,), STEPS, "alpha 3"),
        (Grid(dropout=(1.5,)), (0,), STEPS, "dropout"),
        (Grid(latency=(-1.0,)), (0,), STEPS, "latency|delay|>= 0"),
        (Grid(estimator=()), (0,), STEPS, "--estimator"),
        (Grid(), (), STEPS, "no seeds"),
        (Grid(), (2**64,), STEPS, "seed"),
        (Grid(), (0,), 99, "below one period"),
    ],
)
def test_a_bad_value_is_named_before_anything_runs(grid, seeds, steps, named):
    with pytest.raises(SweepError, match=named):
        plan(grid, seeds, steps)


@pytest.mark.parametrize(
    "argv, named",
    [
        (["--beta", "constant,nope"], "nope"),
        (["--alpha", "0.01,x"], "--alpha"),
        (["--agents", "3,"], "--agents"),
        (["--seeds", "4-2"], "--seeds"),
        (["--steps", "0"], "--steps"),
        (["--method", "1,5"], "method"),
    ],
)
def test_bad_options_exit_2_and_write_nothing(tmp_path, capsys, argv, named):
    out = tmp_path / "sweep"
    with pytest.raises(SystemExit) as exit_:
        sweep.main(["--out", str(out), "--no-progress", *argv])
    assert exit_.value.code == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_an_out_that_is_a_file_exits_2(tmp_path, capsys):
    out = tmp_path / "file"
    out.write_text("mine")
    with pytest.raises(SystemExit) as exit_:
        sweep.main(["--out", str(out), "--steps", str(STEPS), "--no-progress"])
    assert exit_.value.code == 2 and "a file, not a folder" in capsys.readouterr().err
    assert out.read_text() == "mine"


def test_a_sweep_writes_its_tables_and_figure_and_a_rerun_skips_what_is_done(tmp_path):
    grid = Grid(beta=("constant", "achievement-decrease"))
    cells = plan(grid, (0, 1), STEPS)
    out = tmp_path / "sweep"
    first = run_sweep(cells, out, workers=1, progress=False)
    assert not first.failed and first.skipped == 0 and len(first.results) == 4
    # the in-process runner's and the evaluator's figures, unchanged
    setting = Setting(method=2, beta="constant")
    direct, _ = run_one(setting, 1, STEPS, str(tmp_path), keep=False)
    assert first.results[Cell(setting, 1, STEPS)].d == direct.d

    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [(r["setting"], r["seed"]) for r in rows] == [
        (c.setting.key, str(c.seed)) for c in cells
    ]
    assert {r["formed"] for r in rows} <= {"True", "False"} and "broke_up" in rows[0]
    assert [float(rows[1]["d1"]), float(rows[1]["d2"])] == list(direct.d)
    data = json.loads((out / "runs.json").read_text())
    assert [s["setting"] for s in data["settings"]] == [s.key for s in grid.settings()]
    constant = data["settings"][0]
    assert constant["runs"] == 2 and len(constant["d_median"]) == 2
    assert constant["d_min"][1] <= constant["d_median"][1] <= constant["d_max"][1]
    assert (out / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    drawn = (out / "d.png").stat().st_mtime_ns

    again = run_sweep(cells, out, workers=1, progress=False)
    assert again.skipped == 4 and again.results == first.results
    assert (out / "d.png").stat().st_mtime_ns == drawn  # the same runs.json: not drawn again
    # a cell whose file went, or holds another configuration, runs again
    (out / "d.png").unlink()  # and a figure that went is drawn again
    sweep.cell_path(out, cells[0]).unlink()
    other = json.loads(sweep.cell_path(out, cells[1]).read_text())
    other["config"]["alpha"] = 0.5
    sweep.cell_path(out, cells[1]).write_text(json.dumps(other))
    third = run_sweep(cells, out, workers=1, progress=False)
    assert third.skipped == 2
    assert {c: r.d for c, r in third.results.items()} == {c: r.d for c, r in first.results.items()}
    assert third.results[cells[2]] == first.results[cells[2]]  # read back, not run again
    assert (out / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
