"""The estimator study (deploy/paper/study.py, deploy/estimator_study.py) on made-up scores."""

import importlib.util
from pathlib import Path

import pytest

from deploy.paper.experiments import BETAS, METHOD2_BETA
from deploy.paper.report import diameter
from deploy.paper.runner import RunResult
from deploy.paper.study import CANDIDATES, Candidate, beta_rows, finding, outcome, outcome_table

ROOT = Path(__file__).resolve().parents[2]
HOLDS = (0.2, 0.1, 0.04, 0.03) + (0.02,) * 6  # of the diameter: formed at s = 3, kept
BREAKS = (0.2, 0.04, 0.03, 0.02, 0.02, 0.3, 0.3, 0.2, 0.2, 0.2)  # formed, then broke up


def results(candidate, shape_of, seeds=20):
    size = diameter("fourier1")
    return {
        e.setting.key: {
            s: RunResult(e.setting.key, s, tuple(f * size for f in shape_of(e.label, s)),
                         (100.0,) * 10, (0.01,) * 10, (1,) * 10, "complete", 0, 0.0, 0.0)
            for s in range(seeds)
        }
        for e in candidate.entries()
    }  # fmt: skip


def test_the_candidates_are_distinct_readings_with_both_starts():
    labels = [c.label for c in CANDIDATES]
    assert len(labels) == len(set(labels))
    assert {c.frames for c in CANDIDATES} == {"random", "aligned"}
    keys = [e.setting.key for c in CANDIDATES for e in c.entries()]
    assert len(keys) == len(set(keys)) == 5 * len(CANDIDATES)
    assert Candidate("matched", "aligned").entries()[0].setting.config(0).frame_spread == 0.0


def test_the_papers_picture_is_told_from_the_breakups():
    c = Candidate("matched-body", "aligned")
    picture = outcome(c, results(c, lambda b, s: HOLDS if b == METHOD2_BETA else BREAKS))
    assert picture.picture
    assert picture.per_beta["constant"]["broke_up"] == 20
    assert picture.per_beta[METHOD2_BETA]["formed_by_3_kept"] == 20
    steady = outcome(c, results(c, lambda b, s: HOLDS))
    assert not steady.picture  # every strategy holds: no breakup, not the paper's picture
    # half of achievement-decrease's runs break up too: not the picture either
    half = outcome(c, results(c, lambda b, s: BREAKS if b != METHOD2_BETA or s % 2 else HOLDS))
    assert not half.picture
    lines = outcome_table([picture, steady])
    assert lines[2].startswith("| matched-body, frames aligned | 20/20 (0) |")
    assert lines[2].endswith("| **yes** |") and lines[3].endswith("| no |")
    assert "matched-body, frames aligned show the paper's picture" in finding([picture, steady])
    assert finding([steady]).startswith("None of 1 readings")
    text = finding([steady, half])
    assert "The nearest, matched-body, frames aligned, keeps achievement-decrease" in text
    assert text.count(". ") == 1  # two sentences
    rows = beta_rows([picture])
    assert rows[2].startswith("| Table 3 (tab:beta), achievement-decrease | 0.02 | 0.004 |")
    assert len(rows) == 2 + 2 * 2 and set(BETAS) >= {"achievement-increase"}


def test_bad_options_exit_2_before_anything_runs(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("study", ROOT / "deploy" / "estimator_study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit) as stop:
        module.main(["--out", str(tmp_path / "s"), "--seeds", "0"])
    assert stop.value.code == 2 and "--seeds" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
