"""Viewing channels: ViewBuilder's microseconds a step against the reference's; run_inproc's rate.

    python benchmarks/bench_foxglove.py [--quick] [--steps 1000] [--repeat 5]

1. The record messages of a Method 2 run (N = 30 and N = 100, written by ``run_inproc``
   without viewing channels, read back) are fed to ``recorder.view.foxglove.ViewBuilder``
   (the scene written from pre-encoded pieces) and to ``ReferenceViewBuilder`` (the SDK's
   objects), in turns, in this process: the CPU microseconds per step of each (the best
   of ``--repeat``) and their ratio. Their viewing messages must be the same bytes (exit
   status 1 otherwise).
2. ``run_inproc`` at N = 30 (3000 steps; 600 with --quick), log written: agent-steps per
   second with the viewing channels (the default, ViewBuilder), with the reference builder
   in its place, and without viewing channels, in turns, the best of ``--repeat``.

The machine is shared and its speed drifts: the figures compared are taken in turns in
the same run, the best of each.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from results import record

import deploy.inproc
from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.logfile.log import LogReader
from recorder.view.foxglove import ReferenceViewBuilder, ViewBuilder

BUILDERS = {"ViewBuilder": ViewBuilder, "ReferenceViewBuilder": ReferenceViewBuilder}


def config(n: int, steps: int) -> RunConfig:
    return RunConfig(run_id="bench", n_agents=n, steps=steps, method=2,
                     beta="achievement-decrease")  # fmt: skip


def feed(builder, messages) -> tuple[float, list]:
    """CPU seconds to take every message (and finish), and the viewing messages made."""
    out: list = []
    take = builder.take
    start = time.process_time()
    for topic, log_time, payload in messages:
        out += take(topic, log_time, payload)
    out += builder.finish()
    return time.process_time() - start, out


def builders(n: int, steps: int, repeat: int, folder: Path) -> bool:
    cfg = config(n, steps)
    log = folder / f"record-{n}.mcap"
    run_inproc(cfg, log, viewing=False)
    messages = [(m.topic, m.log_time, m.data) for m in LogReader(log).messages()]
    best = dict.fromkeys(BUILDERS, float("inf"))
    made: dict[str, list] = {}
    for _ in range(repeat):
        for name, cls in BUILDERS.items():
            seconds, made[name] = feed(cls(cfg), messages)
            best[name] = min(best[name], seconds)
    same = made["ViewBuilder"] == made["ReferenceViewBuilder"]
    fast, ref = (best[name] / (steps + 1) * 1e6 for name in BUILDERS)
    print(f"N = {n:>3}: ViewBuilder {fast:7.1f} us/step, ReferenceViewBuilder {ref:7.1f} "
          f"us/step: {ref / fast:.2f}x; {len(made['ViewBuilder']):,} viewing messages, "
          f"{'the same bytes' if same else 'NOT THE SAME BYTES'}")  # fmt: skip
    record(f"ViewBuilder, N = {n}", fast, "us/step", baseline="ReferenceViewBuilder",
           baseline_value=ref, lower_is_better=True)  # fmt: skip
    return same


def runner(steps: int, repeat: int, folder: Path) -> None:
    cfg = config(30, steps)
    ways = {
        "views (ViewBuilder)": (True, ViewBuilder),
        "views (ReferenceViewBuilder)": (True, ReferenceViewBuilder),
        "no views": (False, ViewBuilder),
    }
    best = dict.fromkeys(ways, 0.0)
    for _ in range(repeat):
        for name, (viewing, cls) in ways.items():
            out = folder / "run.mcap"
            deploy.inproc.ViewBuilder = cls  # the builder run_inproc makes
            try:
                summary = run_inproc(cfg, out, viewing=viewing)
            finally:
                deploy.inproc.ViewBuilder = ViewBuilder
                out.unlink(missing_ok=True)
            best[name] = max(best[name], summary.agent_steps / summary.times.total)
    print(f"\nrun_inproc, N = 30, {steps} steps, log written (best of {repeat}):")
    for name, rate in best.items():
        print(f"  {name:<30} {rate:>9,.0f} agent-steps/s")
    fast, ref = best["views (ViewBuilder)"], best["views (ReferenceViewBuilder)"]
    print(f"  with views: {fast / ref:.2f}x the reference builder's rate; "
          f"{fast / best['no views']:.0%} of the rate without views")  # fmt: skip
    record("run_inproc with views, N = 30", fast, "agent-steps/s",
           baseline="the reference builder", baseline_value=ref, lower_is_better=False)  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--steps", type=int, default=None, help="steps of part 1 (1000)")
    parser.add_argument("--repeat", type=int, default=None, help="passes of each (5; 2 quick)")
    args = parser.parse_args()
    steps = args.steps or (200 if args.quick else 1000)
    repeat = args.repeat or (2 if args.quick else 5)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        same = all([builders(n, steps, repeat, folder) for n in (30, 100)])
        runner(600 if args.quick else 3000, min(repeat, 3), folder)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
