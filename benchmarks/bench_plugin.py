"""The cost of the plug-in path: agent-steps per second in process at N = 30, through
``agents.plugin.PluginController`` (what every run uses) against a direct call of the
same pure controller that makes the command and telemetry records itself (what the
runner did before controllers were plug-ins), measured in one run.

    python benchmarks/bench_plugin.py [--steps 2000] [--repeat 5]

Prints, for Method 1 and Method 2: the controllers alone over the same recorded
readings (best of --repeat), and whole ``run_inproc`` runs (log and viewing channels
written) with each path. The plug-in path adds its checks of what a step returns (a
finite pair, a valid telemetry map) and the step's clock.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from functools import partial
from pathlib import Path
from unittest import mock

from results import record

from agents.context import Context
from agents.phase import phase
from agents.plugin import context_of, create_controller, plugin_of
from agents.runconfig import RunConfig
from bus.messages import Command, Telemetry, WorldState
from deploy import inproc
from world.engine import StepEngine

N = 30


class DirectCall:
    """A pure controller called as the runner called it before plug-ins: its output made
    into the Command and Telemetry records, nothing checked."""

    failure = None

    def __init__(self, step, context: Context) -> None:
        self.step = step
        self.eta = context.eta

    def __call__(self, reading):
        v, fields = self.step(reading)
        return Command(reading.k, v), Telemetry(
            reading.k, phase(reading.phase0, reading.k, self.eta), fields
        )


def direct(config: RunConfig, index: int, **_: object) -> DirectCall:
    context = context_of(config, index)
    return DirectCall(plugin_of(config).factory(context), context)


def recorded_readings(config: RunConfig) -> list:
    """Every reading of a run of ``config`` (the plug-in path's), step by step."""
    engine = StepEngine(config)
    controllers = [create_controller(config, i) for i in range(config.n_agents)]
    steps = []

    def answer(_state: WorldState, readings: list) -> dict:
        steps.append(readings)
        return {i: controllers[i](reading)[0] for i, reading in readings}

    for k in range(config.steps):
        engine.step(k, answer)
    return steps


def controllers_only(config: RunConfig, make, steps: list) -> float:
    """Agent-steps per second of the controllers alone over the recorded readings."""
    controllers = [make(config, i) for i in range(config.n_agents)]
    start = time.perf_counter()
    for readings in steps:
        for i, reading in readings:
            controllers[i](reading)
    return sum(len(r) for r in steps) / (time.perf_counter() - start)


def whole_run(config: RunConfig, make, out: Path) -> float:
    """Agent-steps per second of run_inproc with controllers made by ``make``."""
    with mock.patch.object(inproc, "create_controller", make):
        s = inproc.run_inproc(config, out)
    return s.agent_steps / s.times.total


def best_of(measure, repeat: int) -> tuple[float, float]:
    """The best rate of each path, the two measured in turn (a load that comes and goes
    then falls on both)."""
    best = {direct: 0.0, create_controller: 0.0}
    for _ in range(repeat):
        for make in best:
            best[make] = max(best[make], measure(make))
    return best[direct], best[create_controller]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps of each run (default 2000)")
    parser.add_argument("--repeat", type=int, default=5, help="runs of each path (default 5)")
    args = parser.parse_args(argv)
    print(f"N = {N}, {args.steps} steps, best of {args.repeat}; agent-steps/s")
    print(f"{'method':>6} {'part':>12} {'direct':>10} {'plug-in':>10} {'plug-in/direct':>15}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        for method in (1, 2):
            config = RunConfig(run_id="bench", n_agents=N, method=method, steps=args.steps)
            steps = recorded_readings(config)
            for part, measure in (
                ("controllers", partial(controllers_only, config, steps=steps)),
                ("run_inproc", partial(whole_run, config, out=out)),
            ):
                plain, plugin = best_of(measure, args.repeat)
                ratio = plugin / plain
                print(f"{method:>6} {part:>12} {plain:>10,.0f} {plugin:>10,.0f} {ratio:>15.2f}")
                name = f"plug-in path, {part}, N = 30, method {method}"
                record(name, plugin, "agent-steps/s", baseline="direct call",
                       baseline_value=plain, lower_is_better=False)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
