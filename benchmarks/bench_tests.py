"""The fast test set's wall time, collection included, and its collection alone.

    python benchmarks/bench_tests.py                  # 3 runs of each
    python benchmarks/bench_tests.py --quick          # 1 run of each
    python benchmarks/bench_tests.py --against main   # beside a committed revision, alternating

``fast``: ``python -m pytest -q -m "not processes" -n auto -p no:cacheprovider`` (the
README's fast set, on every core) in a subprocess from the repository root; ``collect``:
the same with ``--collect-only`` and no ``-n``. For each, wall and CPU seconds (the
pytest process and every process it waited for: its xdist workers), the median over the
runs, the 1-minute load average before each run (on a machine whose load exceeds its
cores the wall clock is mostly noise, the CPU seconds less so) and the machine's speed
before each run: the CPU seconds of a fixed pure-Python loop (``machine_speed``), a hint
only. On the 2-core machine, on the evening of 2026-12-22, the same code's fast set took
54-66 CPU-s with this loop at 0.43-0.67 s, and 40 CPU-s with it at 0.36-0.38 s: the tests
moved by half, the loop by a fifth. Only ``--against``, in turns, compares two revisions.
Bar: the fast set under 20 s of wall time on a 2-core machine.

``--against REV``: a clone of this repository at REV (its committed files) in a temporary
folder, the evaluator's kernels compiled there (``python -m recorder.evaluate.warm``, as
the install does), the fast set run once in each place first (the bytecode caches of
every module the tests import, warm in both), and each command run there and here in
turn, the order alternating,
with the same interpreter (``python -m`` finds the packages of the folder it runs in);
the ratio REV / here of each median. A missed bar is a figure: the exit status is 1 only
if a test run fails, or with --strict if the bar is missed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import ENV, checkout, children_cpu, record

ROOT = Path(__file__).resolve().parents[1]
BAR = 20.0  # seconds of wall time for the fast set (2 cores)
BASE = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "not processes"]
COMMANDS = {"fast": [*BASE, "-n", "auto"], "collect": [*BASE, "--collect-only"]}


def machine_speed() -> float:
    """CPU seconds of five million additions of squares in pure Python (lower is faster):
    a hint of this machine's speed right now, which the tests' CPU does not follow in
    proportion (module doc)."""
    start, total = time.process_time(), 0
    for i in range(5_000_000):
        total += i * i
    return time.process_time() - start


def timed(cmd: list[str], cwd: Path) -> tuple[float, float, float, float]:
    """(wall, CPU seconds, load before, machine_speed before) of ``cmd`` in ``cwd``;
    RuntimeError naming its exit status and the end of its output if it fails."""
    load, speed = os.getloadavg()[0], machine_speed()
    cpu0, start = children_cpu(), time.perf_counter()
    tests_env = {k: v for k, v in os.environ.items() if k != ENV}  # their figures are not ours
    done = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=tests_env)
    wall, cpu = time.perf_counter() - start, children_cpu() - cpu0
    if done.returncode != 0:
        said = (done.stdout.strip() + "\n" + done.stderr.strip()).strip()[-1500:]
        raise RuntimeError(f"{' '.join(cmd[2:])} in {cwd}: exit {done.returncode}:\n{said}")
    return wall, cpu, load, speed


def show(name: str, where: str, rows: list[tuple[float, ...]]) -> tuple[float, float]:
    wall = statistics.median(r[0] for r in rows)
    cpu = statistics.median(r[1] for r in rows)
    runs = ", ".join(f"{w:.1f} s (CPU {c:.1f}, load {ld:.1f}, speed {sp:.2f} s)"
                     for w, c, ld, sp in rows)  # fmt: skip
    print(f"{name:8s}{where:>10s}: median {wall:.1f} s wall, {cpu:.1f} s CPU   [{runs}]")
    return wall, cpu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=3, help="runs of each command (default 3)")
    parser.add_argument("--quick", action="store_true", help="one run of each")
    parser.add_argument("--against", metavar="REV", help="also time REV's committed files")
    parser.add_argument("--strict", action="store_true", help="exit 1 if the bar is missed")
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error("--runs: at least 1")
    runs = 1 if args.quick else args.runs
    print(f"{os.cpu_count()} cores; load {os.getloadavg()[0]:.1f}; {runs} run(s) of each")
    with tempfile.TemporaryDirectory(prefix="bench-tests-") as tmp:
        places = {"here": ROOT}
        try:
            if args.against:
                # a commit, not a name: a clone has no local branch "main" to detach at
                rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--verify",
                                      f"{args.against}^{{commit}}"], capture_output=True,
                                     text=True, check=True).stdout.strip()  # fmt: skip
                places[args.against] = checkout(rev, Path(tmp))
            for cwd in places.values():  # bytecode caches (the modules tests import too), warm
                timed(COMMANDS["fast"], cwd)
            results: dict[tuple[str, str], list] = {}
            for name, cmd in COMMANDS.items():
                for j in range(runs):
                    order = list(places.items()) if j % 2 == 0 else list(places.items())[::-1]
                    for where, cwd in order:
                        results.setdefault((name, where), []).append(timed(cmd, cwd))
        except (RuntimeError, subprocess.CalledProcessError) as exc:
            print(f"bench_tests: {exc}", file=sys.stderr)
            return 1
    medians = {key: show(*key, rows) for key, rows in results.items()}
    fast = medians[("fast", "here")][0]
    for name, label in (("fast", "fast test set, -n auto"), ("collect", "collection alone")):
        for i, unit in ((0, "s"), (1, "CPU s")):
            base = medians.get((name, args.against)) if args.against else None
            record(f"{label} ({'wall' if i == 0 else 'CPU'})", medians[(name, "here")][i], unit,
                   baseline=args.against, baseline_value=base[i] if base else None)  # fmt: skip
            if base:
                print(f"{label}, {'wall' if i == 0 else 'CPU'}: {args.against} / here = "
                      f"{base[i] / medians[(name, 'here')][i]:.2f}x")  # fmt: skip
    verdict = "ok" if fast < BAR else "SLOW"
    print(f"the fast set: {fast:.1f} s ({verdict}: the bar is {BAR:g} s on 2 cores; "
          f"{os.cpu_count()} here)")  # fmt: skip
    return 1 if args.strict and fast >= BAR else 0


if __name__ == "__main__":
    sys.exit(main())
