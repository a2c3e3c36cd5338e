"""benchmarks/run_all.py without running a benchmark: discovery, figures, the page."""

import importlib.util
import json
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def load(name):
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def test_every_script_with_a_main_block_is_found_and_nothing_else(tmp_path):
    run_all = load("run_all")
    (tmp_path / "bench_new.py").write_text(
        '"""A new one."""\nif __name__ == "__main__":\n    pass\n'
    )
    (tmp_path / "helper.py").write_text('"""No main block."""\nX = 1\n')
    assert [p.name for p in run_all.discover(tmp_path)] == ["bench_new.py"]
    found = {p.name for p in run_all.discover()}
    assert {"bench_evaluator.py", "bench_inproc.py", "bench_swarm.py"} <= found
    assert not found & {"run_all.py", "results.py", "antidiagonal.py"}
    assert run_all.summary_line('"""Speed of X.\n\nmore"""') == "Speed of X"


def test_quick_arguments_follow_what_a_script_accepts(tmp_path):
    run_all = load("run_all")
    quick = tmp_path / "a.py"
    quick.write_text('p.add_argument("--quick")\np.add_argument("--steps")\n')
    steps = tmp_path / "b.py"
    steps.write_text('p.add_argument("--steps")\n')
    plain = tmp_path / "c.py"
    plain.write_text("")
    assert run_all.arguments(quick, True) == ["--quick"]
    assert run_all.arguments(steps, True) == ["--steps", "200"]
    assert run_all.arguments(plain, True) == [] == run_all.arguments(quick, False)


def test_a_recorded_figure_gets_its_ratio_and_lands_in_the_page(tmp_path, monkeypatch):
    results, run_all = load("results"), load("run_all")
    monkeypatch.delenv("BENCH_FIGURES", raising=False)  # as under run_all's bench_tests
    results.record("nothing", 1.0, "s")  # no BENCH_FIGURES: nothing happens, no error
    figures = tmp_path / "f.jsonl"
    monkeypatch.setenv("BENCH_FIGURES", str(figures))
    results.record("ours", 0.002, "s", baseline="GA", baseline_value=2.0)
    results.record("swarm", 150.0, "steps/s", baseline="floor", baseline_value=600.0,
                   lower_is_better=False)  # fmt: skip
    lines = [json.loads(line) for line in figures.read_text().splitlines()]
    assert [round(f["ratio"], 6) for f in lines] == [1000.0, 0.25]
    run = run_all.ScriptRun("bench_x.py", "Speed of x", ["--quick"], status=0, wall=3.0,
                            cpu=2.0, output="a 12x speed-up\nplain\n", figures=lines,
                            load=1.5)  # fmt: skip
    page = run_all.compose([run], True, "a machine", "abc123", "2026-01-01 00:00 UTC")
    assert "abc123" in page and "a machine" in page and "2026-01-01" in page
    assert "| bench_x.py | ours | 0.002 s | GA | 2 | 1e+03x |" in page
    assert "load average (1 min) when each script started: 1.5 to 1.5" in page
    assert "| `--quick` | 0 | 3 | 2 | 1.5 |" in page
    assert "| bench_x.py | swarm | 150 steps/s | floor | 600 | 0.25x |" in page
    failed = run_all.ScriptRun("bench_y.py", "y", [], status=1, output="ratio 3x\n", errors="boom")
    page = run_all.compose([failed], False, "m", "c", "d")
    assert "failed: bench_y.py" in page and "boom" in page
    assert "ratio 3x" in page.split("<details>")[0]  # quoted as a ratio line
