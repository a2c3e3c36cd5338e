"""The paper report's plan (docs/methods.md#the-start covered), one scored run, and its options."""

import importlib.util
import math
from pathlib import Path

import pytest

from deploy.paper.experiments import BETAS, FOURIER, SEEDS, Setting, build_plan
from deploy.paper.runner import band, run_one

ROOT = Path(__file__).resolve().parents[2]


def load_script():
    spec = importlib.util.spec_from_file_location(
        "reproduce_paper", ROOT / "deploy" / "reproduce_paper.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_full_plan_holds_every_experiment_of_the_papers_simulations():
    plan = build_plan()
    assert len(plan.seeds) >= 5 and plan.seeds == SEEDS
    groups = plan.groups
    assert [e.setting.shape for e in groups["method1"]] == list(FOURIER)
    for shape in FOURIER:
        entries = groups[f"method2-{shape}"]
        assert [e.setting.beta for e in entries] == list(BETAS)
        assert {e.setting.method for e in entries} == {2}
    agents = {(e.setting.method, e.setting.n, e.setting.alpha) for e in groups["agents"]}
    assert agents == {(m, n, 0.01) for m in (1, 2) for n in (5, 10, 30)} | {
        (1, 30, 0.1),
        (2, 30, 0.1),
    }
    polygons = {(e.setting.method, e.setting.shape) for e in groups["polygons"]}
    assert polygons == {(m, s) for m in (1, 2) for s in ("square", "heart", "star")}
    assert {e.setting.estimator for e in groups["estimator"]} == {"matched", "paper"}
    for name in ("sweep-n", "sweep-alpha", "sweep-dropout", "sweep-latency"):
        for method in (1, 2):
            xs = [e.x for e in groups[name] if e.setting.method == method]
            assert len(xs) >= 4 and xs == sorted(xs), name
    ns = [e.x for e in groups["sweep-n"]]
    assert min(ns) == 3 and max(ns) == 100
    keys = [s.key for s in plan.settings()]
    assert len(keys) == len(set(keys))
    tasks = plan.tasks()
    assert len(tasks) == len(keys) * len(plan.seeds)
    assert tasks[0][0].n == 100  # the longest runs start first


def test_a_setting_names_its_run_configuration():
    s = Setting(method=2, beta="constant", dropout=0.1, latency=0.05)
    config = s.config(seed=3, steps=200)
    assert (config.method, config.beta, config.seed, config.steps) == (2, "constant", 3, 200)
    assert config.links["down"][0] == {"latency": 0.05, "jitter": 0.0, "dropout": 0.1}
    assert s.key == "m2-fourier1-N3-constant-a0.01-drop0.1-lat0.05s"
    assert Setting(method=1, beta="constant").key == Setting(method=1).key


def test_one_run_is_scored_with_its_beta_and_rotations(tmp_path):
    result, evaluation = run_one(Setting(method=2, beta="constant"), 0, 200, str(tmp_path), True)
    assert len(result.d) == 2 and all(d > 0 for d in result.d)
    assert result.beta == (pytest.approx(0.1), pytest.approx(0.1))
    assert all(isinstance(n, int) for n in result.rotations) and sum(result.rotations) > 0
    assert result.outcome == "complete" and result.dropped == 0
    assert evaluation is not None and [s.d for s in evaluation.scores] == list(result.d)
    assert list(tmp_path.iterdir()) == []  # the log is deleted once scored
    method1, kept = run_one(Setting(method=1), 0, 200, str(tmp_path), False)
    assert method1.beta is None and method1.rotations is None and kept is None


def test_band_ignores_missing_values():
    assert band([3.0, None, 1.0, math.nan, 2.0]) == (2.0, 1.0, 3.0)
    assert band([None]) is None


@pytest.mark.parametrize(
    "args, message",
    [(["--workers", "0"], "--workers"), (["--bus", "m9-nothing"], "no setting 'm9-nothing'")],
)
def test_bad_options_exit_2_before_anything_runs(tmp_path, capsys, args, message):
    script = load_script()
    with pytest.raises(SystemExit) as stop:
        script.main(["--out", str(tmp_path / "r"), *args])
    assert stop.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_the_report_names_the_commit_of_its_code_wherever_it_is_written(tmp_path):
    import subprocess

    script = load_script()
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "--short=12", "HEAD"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    outside = script.commit(tmp_path / "r")  # --out outside the repository (issue 23 item 4)
    assert outside.removesuffix("-dirty") == head
    assert script.commit(ROOT / "report").removesuffix("-dirty") == head
