"""What the end-of-run summary's d(s) adds to a run, and the first evaluation against the second.

    python benchmarks/bench_summary.py            # in-process and swarm, N = 30, 3000 steps
    python benchmarks/bench_summary.py --quick    # 1000 steps, one pair each; no "first"
    python benchmarks/bench_summary.py --cases inproc,first

``inproc`` and ``swarm``: ``deploy/run_swarm.py`` (Method 2, achievement-decrease, whole
process: start-up, run, log, summary) with the summary's d(s) and with ``--no-eval``, in
back-to-back pairs (the order alternating), numba's cache warm; the ratio with / without
of each pair and their median. Bars: at most 1.25 for in-process and 1.10 for the swarm.
Beside it the ratio of CPU seconds (the process and all it waited for), which a loaded
machine disturbs less: on a machine whose load exceeds its cores the wall-clock ratio
is mostly noise.
``first``: the README's install (``pip install -e ".[test]"``) on a fresh clone of HEAD
(committed work only), then ``python -m recorder.evaluate`` on a 30-agent, 1000-step log
in a fresh process, then again; the ratio first / second. Bar: at most 1.5. Beside it, the
first evaluation with an empty numba cache (``NUMBA_CACHE_DIR``): what it cost before the
install compiled the kernels.
``--against REV`` (inproc and swarm): each pair also run with a clone of this repository at
REV (its committed files, run with ``PYTHONPATH`` set to it), the pairs of REV and of this
checkout taking turns, so that both meet the same load; the median of each.
A missed bar is a figure (a loaded machine misses it now and then): the exit status is 1
only if a run fails, or with --strict.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import checkout, children_cpu, record

ROOT = Path(__file__).resolve().parents[1]
BARS = {"inproc": 1.25, "swarm": 1.10, "first": 1.5}


def timed(cmd: list[str], env: dict[str, str] | None = None, cwd: Path = ROOT) -> float:
    """Wall seconds of ``cmd``; RuntimeError naming its exit status and stderr if it fails."""
    return timed_cpu(cmd, env, cwd)[0]


def timed_cpu(
    cmd: list[str], env: dict[str, str] | None = None, cwd: Path = ROOT
) -> tuple[float, float, float | None]:
    """(wall, CPU, tail) seconds of ``cmd`` and every process it waited for; the tail: from
    the launcher's ``done:`` line (the run is over) to its exit, None without that line.
    RuntimeError naming its exit status and output if it fails."""
    cpu0 = children_cpu()
    start = time.perf_counter()
    done_at = None
    lines = []
    with tempfile.TemporaryFile("w+") as err:
        with subprocess.Popen(
            cmd, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=err, text=True
        ) as process:
            for line in process.stdout:
                if done_at is None and line.startswith("done:"):
                    done_at = time.perf_counter()
                lines.append(line)
        end = time.perf_counter()
        if process.returncode != 0:
            err.seek(0)
            said = ("".join(lines).strip() + "\n" + err.read().strip()).strip()[-800:]
            raise RuntimeError(f"{' '.join(cmd[1:])}: exit {process.returncode}: {said}")
    tail = None if done_at is None else end - done_at
    return end - start, children_cpu() - cpu0, tail


def run_cmd(
    folder: Path, name: str, inproc: bool, steps: int, evaluate: bool, root: Path = ROOT
) -> list[str]:
    cmd = [sys.executable, str(root / "deploy" / "run_swarm.py"), "--agents", "30"]
    cmd += ["--steps", str(steps), "--method", "2", "--beta", "achievement-decrease"]
    cmd += ["--no-progress", "--out", str(folder / f"{name}.mcap")]
    return cmd + (["--inproc"] if inproc else []) + ([] if evaluate else ["--no-eval"])


def summary_cost(case: str, folder: Path, steps: int, pairs: int, roots: dict[str, Path]) -> float:
    """The median ratio (with d(s)) / (--no-eval) over ``pairs`` back-to-back pairs, here
    (``roots["here"]``) and in each other checkout of ``roots``, taking turns; here's."""
    inproc = case == "inproc"
    ratios: dict[str, list[float]] = {where: [] for where in roots}
    cpu_ratios: dict[str, list[float]] = {where: [] for where in roots}
    tails: dict[str, list[float]] = {where: [] for where in roots}  # d(s)'s, after the run
    tags = {where: n for n, where in enumerate(roots)}  # in the logs' names
    for where, root in roots.items():  # numba's cache in place
        warm = run_cmd(folder, f"{case}-warm-{tags[where]}", inproc, 300, True, root)
        timed(warm, env=_env(root), cwd=root)
    print(f"{case}: N = 30, {steps} steps, Method 2, whole process; load {os.getloadavg()[0]:.1f}")
    for j in range(pairs):
        order = (True, False) if j % 2 == 0 else (False, True)
        places = list(roots.items()) if j % 2 == 0 else list(roots.items())[::-1]
        for where, root in places:
            took = {
                e: timed_cpu(
                    run_cmd(folder, f"{case}-{tags[where]}-{j}-{int(e)}", inproc, steps, e, root),
                    _env(root),
                    root,
                )
                for e in order
            }
            ratios[where].append(took[True][0] / took[False][0])
            cpu_ratios[where].append(took[True][1] / took[False][1])
            with_eval, without = took[True][2], took[False][2]
            tails[where].append(
                math.nan if with_eval is None or without is None else with_eval - without
            )
            label = "" if len(roots) == 1 else f" {where}"
            print(
                f"  pair {j + 1}{label}: {took[True][0]:.2f} s with d(s), {took[False][0]:.2f} s "
                f"without: {ratios[where][-1]:.2f}x; CPU {took[True][1]:.2f} s against "
                f"{took[False][1]:.2f} s: {cpu_ratios[where][-1]:.2f}x; after the run "
                f"{tails[where][-1]:.2f} s more (load {os.getloadavg()[0]:.1f})"
            )
    ratio = statistics.median(ratios["here"])
    record(
        f"{case} run with d(s), N = 30, {steps} steps",
        ratio,
        "x the run without",
        baseline="the bar",
        baseline_value=BARS[case],
    )
    record(
        f"{case} run: what d(s) adds after the run's done line, N = 30, {steps} steps",
        statistics.median(tails["here"]),
        "s",
    )
    for where in roots:
        if where != "here":
            print(
                f"  {where}: median {statistics.median(ratios[where]):.2f}x; CPU time "
                f"{statistics.median(cpu_ratios[where]):.2f}x; after the run "
                f"{statistics.median(tails[where]):.2f} s"
            )
    verdict = "ok" if ratio <= BARS[case] else "SLOW"
    print(
        f"  median {ratio:.2f}x ({verdict}: the bar is {BARS[case]:.2f}x); CPU time "
        f"{statistics.median(cpu_ratios['here']):.2f}x (what the wall-clock ratio tends to on "
        "an idle machine, less what the thread overlaps); after the run "
        f"{statistics.median(tails['here']):.2f} s"
    )
    return ratio


def _env(root: Path) -> dict[str, str] | None:
    """Another checkout's packages for its launcher and every process it starts."""
    return None if root == ROOT else {**os.environ, "PYTHONPATH": str(root)}


def first_evaluation(folder: Path) -> float:
    """First / second ``recorder.evaluate`` of a 1000-step, 30-agent log after the README's
    install on a fresh clone of this checkout's HEAD; also the first with an empty cache
    (what the first evaluation cost before the install compiled the kernels)."""
    clone = folder / "clone"
    subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
    start = time.perf_counter()
    install = f'{sys.executable} -m venv .venv && .venv/bin/pip install -q -e ".[test]"'
    done = subprocess.run(install, shell=True, cwd=clone, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"the README's install failed: {done.stderr[-800:]}")
    print(
        f"first: the README's install on a fresh clone of HEAD: {time.perf_counter() - start:.0f} s"
    )
    python = str(clone / ".venv" / "bin" / "python")
    log = folder / "first.mcap"
    timed(
        [
            python,
            "deploy/run_swarm.py",
            "--inproc",
            "--agents",
            "30",
            "--steps",
            "1000",
            "--method",
            "2",
            "--no-progress",
            "--no-eval",
            "--out",
            str(log),
        ],
        cwd=clone,
    )
    cmd = [python, "-m", "recorder.evaluate", str(log)]
    print(f"  python -m recorder.evaluate on N = 30, 1000 steps; load {os.getloadavg()[0]:.1f}")
    first = timed(cmd, cwd=clone)
    second = timed(cmd, cwd=clone)
    empty = {**os.environ, "NUMBA_CACHE_DIR": str(folder / "empty-cache")}
    cold = timed(cmd, env=empty, cwd=clone)
    ratio = first / second
    record(
        "first evaluation after install", first, "s", baseline="the second", baseline_value=second
    )
    print(
        f"  first {first:.2f} s, second {second:.2f} s: {ratio:.2f}x "
        f"({'ok' if ratio <= BARS['first'] else 'SLOW'}: the bar is {BARS['first']}x); "
        f"with an empty cache (no kernels compiled at install) {cold:.2f} s, "
        f"{cold / second:.2f}x"
    )
    return ratio


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="1000 steps, one pair a case, no 'first' by default"
    )
    parser.add_argument("--steps", type=int, default=3000, help="steps a run (default 3000)")
    parser.add_argument("--pairs", type=int, default=3, help="pairs a case (default 3)")
    parser.add_argument(
        "--cases", default=None, help="inproc, swarm, first (default: all; --quick: inproc,swarm)"
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 when a bar is missed")
    parser.add_argument("--against", metavar="REV", help="inproc, swarm: also at REV, in turns")
    args = parser.parse_args(argv)
    default = "inproc,swarm" if args.quick else "inproc,swarm,first"
    cases = [c for c in (args.cases or default).split(",") if c]
    unknown = set(cases) - set(BARS)
    if unknown:
        parser.error(f"--cases: unknown {', '.join(sorted(unknown))}; there are {', '.join(BARS)}")
    steps, pairs = (1000, 1) if args.quick else (args.steps, args.pairs)
    missed = []
    with tempfile.TemporaryDirectory(prefix="bench-summary-") as tmp:
        folder = Path(tmp)
        try:
            roots = {"here": ROOT}
            if args.against:
                roots[args.against] = checkout(args.against, folder)
            for case in cases:
                if case == "first":
                    ratio = first_evaluation(folder)
                else:
                    ratio = summary_cost(case, folder, steps, pairs, roots)
                if ratio > BARS[case]:
                    missed.append(case)
        except (RuntimeError, subprocess.CalledProcessError) as exc:
            print(f"failed: {exc}", file=sys.stderr)
            return 1
    if missed and not args.strict:
        print("(a bar missed on a loaded machine is a figure: run again, or --strict)")
    return 1 if missed and args.strict else 0


if __name__ == "__main__":
    sys.exit(main())
