"""The launcher's runs that start the summary's scoring process (deploy.scorer, an OS process
of its own; the other --inproc runs of tests/deploy/test_launcher.py give --no-eval or
--plot, which start none): d(s) is the evaluator's, in process and from a swarm's log
followed as the recorder writes it, and a run whose rovers cannot move is a failed run."""

import pytest
from launcher_run import run

from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("where", [["--inproc"], ["--agents", "3"]], ids=["inproc", "swarm"])
def test_the_summary_says_it_scores_and_gives_the_evaluators_numbers(here, capsys, where):
    code, out, err = run([*where, "--steps", "300", "--no-progress"], capsys)
    assert code == 0, err
    assert "d(s): scoring the first and the last two complete periods" in err
    log = next(here.glob("runs/*.mcap"))
    scores = evaluate_log(read_log(log)).scores
    d_line = next(line for line in out.splitlines() if line.startswith("d(s): "))
    assert d_line.startswith(f"d(s): period 1: {scores[0].d:.2f}, period 3: {scores[2].d:.2f}")


@pytest.mark.parametrize("links", [["--dropout", "1"], ["--latency", "2,3,4"]])
def test_rovers_that_cannot_move_are_a_failed_run(here, capsys, links):
    code, out, err = run(["--inproc", *links, "--steps", "40", "--no-progress"], capsys)
    assert "no rover can move" in err  # said before the run, and after it
    assert code == 1 and out.startswith("failed: the rovers never moved"), out
