"""Speed and quality of the offline evaluator (recorder.evaluate: frechet, similarity).

    pip install -e ".[bench]"                       # similaritymeasures, the baseline
                                                    # (without it parts 1 and 2 are skipped)
    python benchmarks/bench_evaluator.py            # the full run: several minutes
    python benchmarks/bench_evaluator.py --quick    # a smoke check: a reduced baseline

Each measurement has a bar. A speed bar missed is reported as a figure (this machine is
shared and its speed drifts by up to a factor of two within minutes), and the exit
status stays 0 unless --strict; a wrong value (a distance that differs from the
reference, a d(s) worse than the baseline's) always exits 1.

1. d(s) on recorded periods of a 3-agent run (one early, one converged): a genetic
   algorithm of the paper's kind (population 50, 100 generations, distance
   ``similaritymeasures.frechet_dist``) against our evaluator. Bars: our d(s) is no
   larger on every period (both transforms re-scored with similaritymeasures), and our
   evaluator is at least 1,000 times faster per period. With --quick the baseline runs
   10 x 10 and its time per candidate is extrapolated to 50 x 100.
2. Our Fréchet distance against ``similaritymeasures.frechet_dist``, our reference and
   the numpy anti-diagonal formulation (``antidiagonal.py``, the candidate that lost:
   it pays numpy's per-call overhead n + m times, about 100 times slower than the
   compiled loop at 100 x 100 and 20 to 100 times at 5000 x 5000) at 100 x 100,
   1000 x 1000 and 5000 x 5000 points. Bars: identical values (1e-12 relative), and at
   least 100 times faster than similaritymeasures at 1000 x 1000.
3. ``python -m recorder.evaluate`` on a 1000-step, 30-agent log, end to end (a fresh
   interpreter: imports, reading, scoring, printing). Bar: under 5 seconds with numba's
   cache in place; the first run on a machine, which compiles, is reported beside it.
4. The kernels' cost a table cell (``recorder.evaluate.frechet_kernels``): one row a sweep, four
   rows a sweep (each cell waits on its left neighbour, so four rows give four
   independent chains: measured 4.7 against 1.1 ns a cell when it was written), and
   the pruned band on curves that follow each other (when written: 2.7 ns a cell of
   the band against 1.2 for the whole table; ``WIDE_BAND`` and ``WIDE_COUNT`` sit where
   the two cost the same). No bar: the figures that the kernels' comments rest on.
5. The transform search's quality at effort 1 (``recorder.evaluate.similarity.search``): every
   period of the 3-agent run scored at effort 1 and at effort 8, the relative excess of
   effort 1 over the better of the two. When the schedule was chosen (against much
   longer searches and a differential evolution of 20,000 candidates), 118 of 120
   periods of 3-agent runs (five shapes, both methods) came within 1e-6 of the best
   value known, the others within 3e-6, and 20 periods of 10- and 30-agent runs within
   7e-5. Bar: within 1e-4 on every period.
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
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
from antidiagonal import frechet_antidiagonal
from results import record

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from deploy.inproc import run_inproc
from recorder.evaluate import frechet_kernels as kernels
from recorder.evaluate.frechet import frechet, frechet_pruned, frechet_reference
from recorder.evaluate.metric import complete_periods, period_curves, run_data, score_period
from recorder.evaluate.similarity import Similarity
from recorder.logfile.log import read_log

INSTALL = 'pip install -e ".[bench]"'

GA_POPULATION, GA_GENERATIONS = 50, 100
QUICK_POPULATION, QUICK_GENERATIONS = 10, 10
RATIO_BAR = 1000.0
FRECHET_RATIO_BAR = 100.0
END_TO_END_BAR = 5.0
SAME = 1e-12


@dataclass
class Bar:
    name: str
    passed: bool
    detail: str
    speed: bool = False  # a speed bar: a machine under load may miss it


def similaritymeasures() -> ModuleType:
    """The baseline's package, imported when first needed (the bench extra)."""
    import similaritymeasures as module

    return module


# --- 1. the genetic-algorithm baseline -----------------------------------------------------


def baseline_distance(params: np.ndarray, traj: np.ndarray, gamma: np.ndarray) -> float:
    """The paper's objective with similaritymeasures: mean over agents of d_F."""
    desired = Similarity(*map(float, params)).apply(gamma)
    return float(np.mean([similaritymeasures().frechet_dist(t, q) for t, q in zip(traj, desired)]))


def genetic_algorithm(
    traj: np.ndarray,
    gamma: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    population: int,
    generations: int,
    seed: int,
) -> tuple[np.ndarray, float, int]:
    """A real-coded GA: tournament selection (3), blend crossover (BLX-0.5, rate 0.9),
    Gaussian mutation (rate 0.1 a gene, 10 % of the range), two elites. (x, f, evaluations)."""
    rng = np.random.default_rng(seed)
    span = high - low
    pop = rng.uniform(low, high, size=(population, 4))
    fit = np.array([baseline_distance(x, traj, gamma) for x in pop])
    evaluations = population

    def tournament() -> np.ndarray:
        pick = rng.integers(0, population, 3)
        return pop[pick[np.argmin(fit[pick])]]

    for _ in range(generations):
        order = np.argsort(fit)
        children = [pop[order[0]], pop[order[1]]]
        child_fit = [fit[order[0]], fit[order[1]]]
        while len(children) < population:
            a, b = tournament(), tournament()
            if rng.random() < 0.9:
                lo, hi = np.minimum(a, b), np.maximum(a, b)
                child = rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo))
            else:
                child = a.copy()
            mutate = rng.random(4) < 0.1
            child = child + mutate * rng.normal(0.0, 0.1 * span)
            child[1] = math.remainder(child[1], 2 * math.pi)  # theta wraps
            child = np.clip(child, low, high)
            children.append(child)
            child_fit.append(baseline_distance(child, traj, gamma))
            evaluations += 1
        pop, fit = np.array(children), np.array(child_fit)
    best = int(np.argmin(fit))
    return pop[best], float(fit[best]), evaluations


def ga_bounds(traj: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """What a paper-style GA is told: e within half to one and a half of 1/eta (the formed
    shape is gamma enlarged about 1/eta times), any rotation, the translation within the
    trajectories' bounding box."""
    lo_xy, hi_xy = traj.reshape(-1, 2).min(axis=0), traj.reshape(-1, 2).max(axis=0)
    low = np.array([0.5 / eta, -math.pi, lo_xy[0], lo_xy[1]])
    high = np.array([1.5 / eta, math.pi, hi_xy[0], hi_xy[1]])
    return low, high


def bench_baseline(workdir: Path, quick: bool, periods: list[int]) -> list[Bar]:
    population, generations = (
        (QUICK_POPULATION, QUICK_GENERATIONS) if quick else (GA_POPULATION, GA_GENERATIONS)
    )
    config = RunConfig(run_id="ga", n_agents=3, method=1, steps=1000, seed=1)
    path = run_inproc(config, workdir / "n3.mcap").path
    run = run_data(read_log(path))
    shape = shape_from_spec(run.config.shape)
    by_index = {p.index: p for p in complete_periods(run.ks, run.positions, run.tau, config.period)}
    start = time.perf_counter()
    score_period(shape, by_index[periods[0]])  # loads (or compiles) the kernels
    first = time.perf_counter() - start
    print(f"\n1. d(s) of a 3-agent run ({path.name}), GA {population} x {generations} vs ours")
    print(f"   our first call in this process (numba cache load or compile): {first:.2f} s")
    head = f"   {'period':>6} {'GA d':>11} {'GA time':>10} {'GA evals':>9} "
    print(head + f"{'our d':>11} {'our time':>10} {'our evals':>9} {'ratio':>9}")
    bars = []
    for s in periods:
        period = by_index[s]
        traj, gamma = period_curves(shape, period.positions, period.tau)
        low, high = ga_bounds(traj, run.config.eta)
        t0 = time.perf_counter()
        x, ga_d, ga_evals = genetic_algorithm(traj, gamma, low, high, population, generations, s)
        ga_time = time.perf_counter() - t0
        if quick:  # extrapolate to the full baseline's candidates
            full = GA_POPULATION + GA_GENERATIONS * (GA_POPULATION - 2)
            ga_time = ga_time / ga_evals * full
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            ours = score_period(shape, period)
            times.append(time.perf_counter() - t0)
        our_time = statistics.median(times)
        t = ours.transform
        our_d = baseline_distance(np.array([t.e, t.theta, t.x_t, t.y_t]), traj, gamma)
        ratio = ga_time / our_time
        note = " (GA time extrapolated)" if quick else ""
        ga = "paper-style GA" + (" (extrapolated)" if quick else "")
        record(f"d(s), period {s}", our_time, "s", baseline=ga, baseline_value=ga_time)
        print(
            f"   {s:>6} {ga_d:>11.6f} {ga_time:>9.1f}s {ga_evals:>9} "
            f"{our_d:>11.6f} {our_time * 1e3:>8.1f}ms {ours.evaluations:>9} {ratio:>8.0f}x{note}"
        )
        print(
            f"   {'':>6} GA transform e={x[0]:.4f} theta={x[1]:.5f} t=({x[2]:.4f}, {x[3]:.4f}); "
            f"ours e={t.e:.4f} theta={t.theta:.5f} t=({t.x_t:.4f}, {t.y_t:.4f}); "
            f"our own kernel's d = {ours.d:.9f}"
        )
        bars.append(
            Bar(
                f"period {s}: our d(s) <= the GA's",
                our_d <= ga_d * (1 + SAME),
                f"{our_d:.6f} vs {ga_d:.6f}",
            )
        )
        bars.append(
            Bar(
                f"period {s}: >= {RATIO_BAR:.0f}x faster than the GA",
                ratio >= RATIO_BAR,
                f"{ratio:.0f}x",
                speed=True,
            )
        )
    return bars


# --- 2. the Fréchet distance itself ----------------------------------------------------------


def timed(function, *args, repeat: int = 1) -> tuple[float, float]:
    """(value, best time of ``repeat`` runs)."""
    best, value = math.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        value = function(*args)
        best = min(best, time.perf_counter() - t0)
    return value, best


def bench_frechet(quick: bool) -> list[Bar]:
    sizes = (100, 1000) if quick else (100, 1000, 5000)
    rng = np.random.default_rng(0)
    frechet(np.zeros((2, 2)), np.ones((3, 2)))  # load the kernel
    print("\n2. discrete Fréchet distance of random point sequences (times: best of runs)")
    print(
        f"   {'n x n':>11} {'ours':>10} {'pruned':>10} {'numpy anti-diag':>15} "
        f"{'similaritymeasures':>18} {'reference':>10} {'vs sm':>8} {'|ours - sm|':>12} "
        f"{'|ours - ref|':>12}"
    )
    bars = []
    for n in sizes:
        p, q = rng.random((n, 2)), rng.random((n, 2))
        repeat = 20 if n <= 100 else 3
        ours, t_ours = timed(frechet, p, q, repeat=repeat)
        pruned, t_pruned = timed(frechet_pruned, p, q, repeat=repeat)
        diag, t_diag = timed(frechet_antidiagonal, p, q, repeat=1 if n > 1000 else 3)
        sm, t_sm = timed(similaritymeasures().frechet_dist, p, q, repeat=3 if n <= 100 else 1)
        ref, t_ref = timed(frechet_reference, p, q, repeat=3 if n <= 100 else 1)
        ratio = t_sm / t_ours
        record(f"Fréchet {n} x {n}", t_ours, "s", baseline="similaritymeasures",
               baseline_value=t_sm)  # fmt: skip
        print(
            f"   {f'{n} x {n}':>11} {t_ours * 1e3:>8.3f}ms {t_pruned * 1e3:>8.3f}ms "
            f"{t_diag * 1e3:>13.1f}ms {t_sm:>17.3f}s {t_ref:>9.3f}s {ratio:>7.0f}x "
            f"{abs(ours - sm):>12.1e} {abs(ours - ref):>12.1e}"
        )
        same = all(abs(v - ref) <= SAME * max(ref, 1.0) for v in (ours, pruned, diag, sm))
        bars.append(Bar(f"{n} x {n}: identical values", same, f"ours {ours!r}, sm {sm!r}"))
        if n == 1000:
            bars.append(
                Bar(
                    f"1000 x 1000: >= {FRECHET_RATIO_BAR:.0f}x faster than similaritymeasures",
                    ratio >= FRECHET_RATIO_BAR,
                    f"{ratio:.0f}x",
                    speed=True,
                )
            )
    return bars


# --- 3. a 30-agent log, end to end -------------------------------------------------------------


def evaluate_command(log: Path, env: dict[str, str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "recorder.evaluate", str(log), "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    elapsed = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"recorder.evaluate failed ({done.returncode}): {done.stderr}")
    return elapsed, done.stdout


def bench_end_to_end(workdir: Path) -> list[Bar]:
    config = RunConfig(run_id="n30", n_agents=30, method=1, steps=1000, seed=1)
    log = run_inproc(config, workdir / "n30.mcap").path
    print(f"\n3. python -m recorder.evaluate on a 1000-step, 30-agent log ({log.name})")
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as cold_cache:
        cold, _ = evaluate_command(log, {**env, "NUMBA_CACHE_DIR": cold_cache})
    evaluate_command(log, env)  # make sure the default cache is filled
    warm = []
    for _ in range(3):
        elapsed, out = evaluate_command(log, env)
        warm.append(elapsed)
    rows = [line for line in out.splitlines() if line[:6].strip().isdigit()]
    t0 = time.perf_counter()
    read_log(log)
    reading = time.perf_counter() - t0
    print(f"   {len(rows)} periods; d(1) = {rows[0].split()[1]}, d(10) = {rows[-1].split()[1]}")
    print(
        f"   end to end, numba cache in place: {min(warm):.2f} s best, "
        f"{statistics.median(warm):.2f} s median of {len(warm)}"
    )
    print(f"   of which reading the log (recorder.logfile.log.read_log): {reading:.2f} s")
    print(f"   first run on a machine (empty numba cache: compiles the kernels): {cold:.2f} s")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"   ({os.cpu_count()} CPUs, load average {load:.2f})")
    return [
        Bar(
            f"30 agents x 1000 steps end to end < {END_TO_END_BAR:.0f} s",
            statistics.median(warm) < END_TO_END_BAR,
            f"{statistics.median(warm):.2f} s (cold cache {cold:.2f} s)",
            speed=True,
        )
    ]


# --- 4. the kernels' cost a cell -----------------------------------------------------------


def ns_per_cell(function, cells: int, repeat: int = 5) -> float:
    _, best = timed(function, repeat=repeat)
    return best / cells * 1e9


def bench_kernels() -> list[Bar]:
    rng = np.random.default_rng(1)
    n = 2000
    p, q = rng.random((n, 2)), rng.random((n, 2))
    t = np.linspace(0, 3 * np.pi, n)  # an open spiral, steps of about 0.5
    curve = np.c_[np.cos(t), np.sin(t)] * (50 + 10 * t)[:, None]
    near = curve + rng.normal(scale=0.2, size=curve.shape)  # a rover near its desired points
    row = np.empty(n)
    kernels.frechet_sq(p[:3], q[:3], row)  # load the kernels
    kernels.full_sq(p[:8], q[:8], row, np.inf)
    kernels.band_sq(curve[:8], near[:8], row, kernels.greedy_sq(curve[:8], near[:8]))
    one_row = ns_per_cell(lambda: kernels.frechet_sq(p, q, row), n * n)
    four_rows = ns_per_cell(lambda: kernels.full_sq(p, q, row, np.inf), n * n)
    # the bound the search mostly has: a neighbour candidate's distance, near the answer
    bound = kernels.full_sq(curve, near, row, np.inf)[0] * (1 + 1e-6)
    _, band_cells = kernels.band_sq(curve, near, row, bound)
    band = ns_per_cell(lambda: kernels.band_sq(curve, near, row, bound), band_cells)
    whole = ns_per_cell(lambda: kernels.full_sq(curve, near, row, bound), n * n)
    print(f"\n4. the kernels' cost a table cell, {n} x {n} planar points (best of 5)")
    print(f"   whole table, one row a sweep (frechet_sq):   {one_row:6.2f} ns a cell")
    print(f"   whole table, four rows a sweep (full_sq):    {four_rows:6.2f} ns a cell")
    print(
        f"   pruned band of close curves (band_sq):       {band:6.2f} ns a cell "
        f"({band_cells / (n * n):.1%} of the table computed)"
    )
    print(f"   the same pair, whole table (full_sq):        {whole:6.2f} ns a cell")
    return []


# --- 5. the search's quality at effort 1 -----------------------------------------------------


QUALITY_BAR = 1e-4
QUALITY_EFFORT = 8.0


def bench_quality(workdir: Path, quick: bool) -> list[Bar]:
    config = RunConfig(run_id="quality", n_agents=3, method=2, steps=1000, seed=2)
    path = run_inproc(config, workdir / "quality.mcap").path
    run = run_data(read_log(path))
    shape = shape_from_spec(run.config.shape)
    periods = complete_periods(run.ks, run.positions, run.tau, config.period)
    if quick:
        periods = periods[:3]
    print(f"\n5. the search at effort 1 against effort {QUALITY_EFFORT:g} ({path.name})")
    long_head = f"d, effort {QUALITY_EFFORT:g}"
    print(f"   {'period':>6} {'d, effort 1':>14} {long_head:>14} {'excess':>9}")
    worst = 0.0
    for period in periods:
        one = score_period(shape, period).d
        long = score_period(shape, period, effort=QUALITY_EFFORT).d
        excess = max(one - min(one, long), 0.0) / min(one, long)
        worst = max(worst, excess)
        print(f"   {period.index:>6} {one:>14.9f} {long:>14.9f} {excess:>9.1e}")
    return [
        Bar(
            f"effort 1 within {QUALITY_BAR:g} of effort {QUALITY_EFFORT:g} on every period",
            worst <= QUALITY_BAR,
            f"worst {worst:.1e}",
        )
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog=f"Parts 1 and 2 need similaritymeasures: {INSTALL}",
    )
    parser.add_argument("--quick", action="store_true", help="a reduced GA baseline (10 x 10)")
    parser.add_argument(
        "--periods", default="1,10", help="periods of the 3-agent run to compare (default 1,10)"
    )
    parser.add_argument("--skip", default="", help="parts to skip, e.g. 1,3 (default: none)")
    parser.add_argument(
        "--strict", action="store_true", help="exit 1 when a speed bar is missed too"
    )
    args = parser.parse_args(argv)
    periods = [int(s) for s in args.periods.split(",")]
    skip = {s for s in args.skip.split(",") if s}
    if {"1", "2"} - skip:
        try:
            similaritymeasures()
        except ImportError:  # a Quick-start install: say what is missing, run the rest
            print(
                f"bench_evaluator: parts 1 and 2 skipped: they need similaritymeasures, "
                f"the baseline: {INSTALL}"
            )
            skip |= {"1", "2"}
    bars: list[Bar] = []
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        if "1" not in skip:
            bars += bench_baseline(workdir, args.quick, periods)
        if "2" not in skip:
            bars += bench_frechet(args.quick)
        if "3" not in skip:
            bars += bench_end_to_end(workdir)
        if "4" not in skip:
            bars += bench_kernels()
        if "5" not in skip:
            bars += bench_quality(workdir, args.quick)
    return report(bars, args.strict)


def report(bars: list[Bar], strict: bool) -> int:
    """Print the bars; 1 if a value is wrong, or (``strict``) a speed bar is missed."""
    print("\nbars:")
    for bar in bars:
        verdict = "PASS" if bar.passed else ("SLOW" if bar.speed else "FAIL")
        print(f"   {verdict}  {bar.name}: {bar.detail}")
    missed = [bar for bar in bars if not bar.passed]
    if any(bar.speed for bar in missed) and not strict:
        print("   (a speed bar missed on a loaded machine is a figure: run again, or --strict)")
    failed = [bar for bar in missed if strict or not bar.speed]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
