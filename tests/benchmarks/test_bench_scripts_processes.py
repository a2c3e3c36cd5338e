"""The benchmark scripts' command lines: help without the bench extra, and the verdicts."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.processes

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


@pytest.fixture
def without_bench_extra(tmp_path):
    """A PYTHONPATH on which ``import similaritymeasures`` fails, as without the extra."""
    blocker = tmp_path / "similaritymeasures"
    blocker.mkdir()
    (blocker / "__init__.py").write_text("raise ImportError('not installed (test)')\n")
    return {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin"}


def bench(script, *args, env=None):
    return subprocess.run(
        [sys.executable, str(BENCH / script), *args],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )


def test_bench_evaluator_help_works_without_the_extra_and_says_what_to_install(
    without_bench_extra,
):
    done = bench("bench_evaluator.py", "--help", env=without_bench_extra)
    assert done.returncode == 0, done.stderr
    assert 'pip install -e ".[bench]"' in done.stdout
    done = bench("bench_evaluator.py", "--skip", "3,4,5", env=without_bench_extra)
    assert done.returncode == 0, done.stderr  # parts 1 and 2 skipped, the rest would run
    assert "parts 1 and 2 skipped" in done.stdout and 'pip install -e ".[bench]"' in done.stdout
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    "script", ["bench_inproc.py", "bench_swarm.py", "zenoh_floor.py", "bench_summary.py"]
)
def test_every_benchmark_has_help_and_no_issue_numbers(script):
    done = bench(script, "--help")
    assert done.returncode == 0, done.stderr
    assert "issue" not in (BENCH / script).read_text().lower()


def load_bench_evaluator():
    sys.path.insert(0, str(BENCH))
    try:
        path = BENCH / "bench_evaluator.py"
        spec = importlib.util.spec_from_file_location("bench_evaluator", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules["bench_evaluator"] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def test_a_missed_speed_bar_is_a_figure_a_wrong_value_a_failure(capsys):
    b = load_bench_evaluator()
    slow = b.Bar("fast enough", False, "3x", speed=True)
    wrong = b.Bar("identical values", False, "1.0 vs 1.1")
    good = b.Bar("identical values", True, "1.0")
    assert b.report([good, slow], strict=False) == 0
    assert "SLOW  fast enough: 3x" in capsys.readouterr().out
    assert b.report([good, slow], strict=True) == 1
    assert b.report([good, wrong], strict=False) == 1
    assert "FAIL  identical values" in capsys.readouterr().out


def test_every_missed_speed_bar_says_slow_as_the_docs_do():
    """docs/speed.md: "A missed speed bar prints `SLOW`". Each script with --strict (its
    bars) prints SLOW for a missed one, and no other word for it (BELOW, MISSED, over the
    bar)."""
    page = (BENCH.parent / "docs" / "speed.md").read_text()
    assert "A missed speed bar prints `SLOW`" in page
    with_bars = [p for p in sorted(BENCH.glob("*.py")) if '"--strict"' in p.read_text()]
    assert len(with_bars) >= 5, with_bars
    for path in with_bars:
        text = path.read_text()
        assert "SLOW" in text, path.name
        for other in ("BELOW", "MISSED", "over the bar", "OVER the bar"):
            assert other not in text, (path.name, other)
