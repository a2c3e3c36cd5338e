"""benchmarks/noise_study.py: its cells, its table and one of its runs."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes  # the --help check starts the script

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "noise_study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("noise_study", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules["noise_study"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_help_and_bad_options():
    done = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--out" in done.stdout
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--seeds", "0"], capture_output=True, text=True
    )
    assert done.returncode == 2 and "--seeds" in done.stderr


def test_cells_cover_the_study_and_the_table_has_every_one(study):
    cells = study.cells((3, 10))
    assert len(cells) == 2 * 2 * 2 * 4  # kinematics, methods, N, levels
    config = cells[-1].config(4)
    assert config.kinematics == "unicycle" and config.seed == 4 and config.dt == 1.0
    assert config.range_noise == study.LEVELS[-1].range_noise
    assert study.summary([3.0, 1.0, 2.5]) == "2.5 (1.0–3.0)"
    assert study.summary([3.0, None]) == "3.0 (3.0–3.0), 1 unscored"
    assert study.summary([None]) == "n/a"
    table = study.table({c: [1.0] for c in cells}, (3, 10), 1)
    assert table.count("\n| ") == len(cells) // 4 + len(study.LEVELS) + 2  # rows and headers


def test_one_run_scores_its_tenth_period(study, tmp_path):
    cell = study.cells((3,))[0]  # single integrator, Method 1, no noise
    _, seed, d = study.run_one((cell, 0, str(tmp_path)))
    assert seed == 0 and d == pytest.approx(10.73, abs=0.01)  # the paper's setting
    assert list(tmp_path.iterdir()) == []  # the log is deleted


def test_one_period_is_scored_as_the_whole_evaluation_scores_it(study, tmp_path):
    """period_d (the study scores only d(10)) against evaluate_log, every period scored."""
    from deploy.inproc import run_inproc
    from recorder.evaluate.metric import evaluate_log
    from recorder.logfile.log import read_log

    cell = study.cells((3,))[-1]  # the unicycle, Method 2, the highest noise
    path = tmp_path / "run.mcap"
    run_inproc(cell.config(1), path, viewing=False)
    whole = {s.period: s.d for s in evaluate_log(read_log(path), workers=1).scores}
    assert [study.period_d(path, s) for s in (1, 7, 10)] == [whole[1], whole[7], whole[10]]
    assert study.period_d(path, 11) is None
