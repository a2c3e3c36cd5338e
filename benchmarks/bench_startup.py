"""Start-up of the multi-process swarm: agents exec'd one by one against agents forked
from a warm parent (``deploy.warmstart``), side by side in one run.

    python benchmarks/bench_startup.py [--agents 30,100,200] [--pairs 1] [--steps 300]

For each N and pair: a lockstep swarm (recorder on) started the old way
(``SwarmOptions(warm_start=False)``: every agent its own interpreter that imports
everything) and the new way, one right after the other; the seconds from the launch
until the world saw every process ready, the steps per second of the run, and the load
average before each. The goals (issue 22): ready at N = 100 in under 2 s and at N = 200
in under 4 s; lockstep N = 100 at 60 steps/s or more. A loaded machine misses them now
and then: the ratio of the two starts drifts less than either.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

from results import record

from agents.runconfig import RunConfig
from deploy.swarm import SwarmOptions, run_swarm

GOALS = {100: 2.0, 200: 4.0}  # N: ready within this many seconds
GOAL_RATE = 60.0  # steps/s at N = 100


def one(n: int, steps: int, warm: bool, folder: Path, tag: str) -> tuple[float, float, float]:
    """(ready seconds, steps/s, 1-minute load average before) of one swarm."""
    load = os.getloadavg()[0]
    config = RunConfig(run_id=f"start{n}{tag}", n_agents=n, steps=steps)
    options = SwarmOptions(progress=False, warm_start=warm, ready_timeout=120.0)
    result = run_swarm(config, folder / f"{config.run_id}.mcap", options)
    if result.world_status != 0 or not result.ready_seconds or not result.run_seconds:
        raise SystemExit(f"N = {n} ({tag}): the run failed: {result.failure}; see {result.logs}")
    if result.notes:
        print(f"     ({tag}: {'; '.join(result.notes)})")
    return result.ready_seconds, steps / result.run_seconds, load


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default="30,100,200", help="N, comma-separated")
    parser.add_argument("--pairs", type=int, default=1, help="old/new pairs per N (default 1)")
    parser.add_argument("--steps", type=int, default=300, help="lockstep steps (default 300)")
    args = parser.parse_args()
    try:
        sizes = [int(n) for n in args.agents.split(",") if n.strip()]
    except ValueError:
        parser.error(f"--agents: not a list of integers: {args.agents!r}")
    if not sizes or min(sizes) < 1 or args.pairs < 1 or args.steps < 2:
        parser.error("--agents must be >= 1, --pairs >= 1 and --steps >= 2")
    print(f"start-up, lockstep, recorder on, {args.steps} steps; {os.cpu_count()} CPUs")
    print(f"{'N':>4} {'start':>6} {'ready s':>8} {'steps/s':>8} {'load':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            got: dict[str, list[tuple[float, float, float]]] = {"exec": [], "warm": []}
            for pair in range(args.pairs):
                for tag, warm in (("exec", False), ("warm", True)):
                    ready, rate, load = one(n, args.steps, warm, Path(tmp), f"{tag}{pair}")
                    got[tag].append((ready, rate, load))
                    print(f"{n:>4} {tag:>6} {ready:>8.2f} {rate:>8.0f} {load:>6.1f}", flush=True)
            old, new = (statistics.median(r for r, _, _ in got[t]) for t in ("exec", "warm"))
            rate = statistics.median(r for _, r, _ in got["warm"])
            record(f"swarm N = {n}, ready", new, "s", baseline="agents exec'd one by one",
                   baseline_value=old, lower_is_better=True)  # fmt: skip
            goal = GOALS.get(n)
            verdict = "" if goal is None else (
                f"; goal {goal:g} s: {'met' if new < goal else 'MISSED'}")  # fmt: skip
            print(f"     N = {n}: ready {old:.2f} s exec'd, {new:.2f} s warm "
                  f"({old / new:.1f}x){verdict}")  # fmt: skip
            if n == 100:
                print(f"     N = 100: {rate:.0f} steps/s; goal {GOAL_RATE:g}: "
                      f"{'met' if rate >= GOAL_RATE else 'MISSED'}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
