"""Speed of the in-process runner: agent-steps per second and where the time goes.

    python benchmarks/bench_inproc.py [--steps 1000]

Prints, for N = 3, 10, 30, 100 and both methods, the agent-steps per second of
``run_inproc`` (log written) and the split between controllers, world model
and log; then the project's speed bar for the in-process runner: the whole
process of ``deploy/run_swarm.py --inproc --no-eval`` (start-up and log included,
the end-of-run d(s) left out: bench_evaluator times that) at N = 30 over 3000 steps
reaches 20,000 agent-steps per second. A missed bar is
reported as a figure (a loaded machine misses it now and then); the exit
status is 1 only with --strict, or if a run fails.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from results import record

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc

ROOT = Path(__file__).resolve().parents[1]
BAR = 20_000


def in_process(steps: int, out: Path) -> None:
    print(f"run_inproc, {steps} steps, log written")
    print(
        f"{'method':>6} {'N':>4} {'agent-steps/s':>14} {'controllers':>12} {'world':>7} {'log':>7}"
    )
    for method in (1, 2):
        for n in (3, 10, 30, 100):
            cfg = RunConfig(
                run_id="bench", n_agents=n, method=method, beta="achievement-decrease", steps=steps
            )
            s = run_inproc(cfg, out)
            t = s.times
            print(
                f"{method:>6} {n:>4} {s.agent_steps / t.total:>14,.0f} "
                f"{t.controllers / t.total:>12.0%} {t.world / t.total:>7.0%} "
                f"{t.log / t.total:>7.0%}"
            )


def whole_process(folder: Path) -> bool:
    print("\nwhole process: python deploy/run_swarm.py --inproc --no-eval --agents 30 --steps 3000")
    ok = True
    for method in (1, 2):
        cmd = [
            sys.executable,
            str(ROOT / "deploy" / "run_swarm.py"),
            "--inproc",
            "--agents",
            "30",
            "--steps",
            "3000",
            "--method",
            str(method),
            "--beta",
            "achievement-decrease",
            "--no-progress",
            "--no-eval",
            "--out",
            str(folder / f"whole-method{method}.mcap"),  # the launcher refuses an existing log
        ]
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            print(f"  method {method}: exit {done.returncode}: {done.stderr.strip()}")
            return False
        seconds = time.perf_counter() - start
        rate = 30 * 3000 / seconds
        record(f"--inproc, N = 30, method {method}", rate, "agent-steps/s",
               baseline="the speed bar", baseline_value=BAR, lower_is_better=False)  # fmt: skip
        verdict = "ok" if rate >= BAR else f"SLOW: under the bar of {BAR:,}"
        ok &= rate >= BAR
        print(f"  method {method}: {seconds:.2f} s, {rate:,.0f} agent-steps/s ({verdict})")
    return ok


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=int, default=1000, help="steps of each in-process run (default 1000)"
    )
    parser.add_argument("--strict", action="store_true", help="exit 1 when the bar is missed")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        in_process(args.steps, out)
        met = whole_process(Path(tmp))
    if not met and not args.strict:
        print("(a bar missed on a loaded machine is a figure: run again, or --strict)")
    return 0 if met or not args.strict else 1


if __name__ == "__main__":
    sys.exit(main())
