"""The in-process runner: N controllers and the world in one process, no bus.

It drives the same ``StepEngine`` and the same controllers as the
multi-process swarm, and logs the same messages under the same keys, so its
log is what a lockstep run over Zenoh would record (emulated time, bit for bit),
``world/run`` (the run configuration, at log time 0) included.
It ends its log as the world node does: the final state, a ``run-summary`` event
(the world's summary without its wall-clock figures, which would make two logs of
one configuration differ) and ``run-end``. Ctrl-C (or SIGTERM) stops it after the
step in progress, with a complete log and a summary marked interrupted.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from agents.plugin import create_controller, plugin_of
from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.messages import Command, Event, Sensor, Telemetry, WorldState
from deploy.signals import SignalFlag, flagging
from recorder.logfile.log import LogWriter
from recorder.view.foxglove import ViewBuilder
from recorder.view.live import LiveView, Tap
from world.engine import StepEngine
from world.model import WorldModel
from world.stats import step_ms


@dataclass
class RunTimes:
    """Seconds spent in each part of a run."""

    controllers: float = 0.0
    world: float = 0.0
    log: float = 0.0
    total: float = 0.0


@dataclass
class RunSummary:
    path: Path
    steps: int  # steps integrated (fewer than planned when interrupted)
    agent_steps: int
    times: RunTimes = field(default_factory=RunTimes)
    interrupted: bool = False  # stopped by Ctrl-C or SIGTERM; the log is complete
    summary: dict[str, Any] = field(default_factory=dict)  # the world's summary fields


class _Agents:
    """The controllers as the engine's ``answer``: each step's readings answered in
    process; the step's state, readings, results and controller time kept for the log."""

    def __init__(self, controllers: list, clock: Callable[[], float]) -> None:
        self.controllers = controllers
        self.clock = clock
        self.state: WorldState | None = None
        self.readings: list[tuple[int, Sensor]] = []
        self.results: list[tuple[Command, Telemetry]] = []
        self.started = self.ended = 0.0

    def __call__(self, state: WorldState, readings: list[tuple[int, Sensor]]) -> dict[int, Command]:
        self.state, self.readings = state, readings
        self.started = self.clock()
        self.results = [self.controllers[i](reading) for i, reading in readings]
        self.ended = self.clock()
        return {i: cmd for (i, _), (cmd, _) in zip(readings, self.results)}


def _ns(seconds: float) -> int:
    return round(seconds * 1e9)


def run_inproc(
    config: RunConfig,
    out: str | Path,
    *,
    model: WorldModel | None = None,
    progress: bool = False,
    viewing: bool = True,
    live: LiveView | None = None,
    watch: Callable[[str, int, bytes], None] | None = None,
) -> RunSummary:
    """Run ``config`` for ``config.steps`` steps and write its log to ``out``.

    ``model`` replaces the initial world of ``config`` (e.g. a rotated one). ``viewing``:
    the log has the Foxglove viewing channels (``recorder.view.foxglove``), also served on
    ``live`` if given. ``watch`` is called with each message written (``LogWriter``).
    """
    start = time.perf_counter()
    clock = time.perf_counter
    plugin, shape = plugin_of(config), shape_from_spec(config.shape)
    controllers = [
        create_controller(config, i, plugin=plugin, step_timeout=config.step_timeout, shape=shape)
        for i in range(config.n_agents)
    ]
    engine = StepEngine(config, model)
    agents = _Agents(controllers, clock)
    run = config.run_id
    sensor_keys = [keys.sensor(run, i) for i in range(config.n_agents)]
    cmd_keys = [keys.cmd(run, i) for i in range(config.n_agents)]
    telemetry_keys = [keys.telemetry(run, i) for i in range(config.n_agents)]
    state_key, event_key = keys.world_state(run), keys.event(run)
    times = RunTimes()
    agent_steps = 0
    steps_done = 0
    interrupted = False
    step_seconds: list[float] = []
    views = Tap(ViewBuilder(config), live, log=viewing) if viewing or live is not None else None
    with LogWriter(out, config, views=views, watch=watch) as log, flagging(SignalFlag()) as stop:
        log.write(keys.world_run(run), 0, config.encode())  # as the world publishes it
        log.write(event_key, 0, Event(kind="run-start", k=0, detail="inproc").encode())
        bar = tqdm(total=config.steps, disable=not progress, unit="step", mininterval=0.5)
        try:
            for k in range(config.steps):
                if stop.signal is not None:
                    interrupted = True
                    break
                t0 = clock()
                engine.step(k, agents)
                state = agents.state.encode()
                steps_done = k + 1
                t3 = clock()
                readings, results = agents.readings, agents.results
                t1, t2 = agents.started, agents.ended
                t_ns = _ns(k * config.dt)
                log.write(state_key, t_ns, state)
                for (i, reading), (cmd, telemetry) in zip(readings, results):
                    log.write(sensor_keys[i], t_ns, reading.encode())
                    log.write(cmd_keys[i], t_ns, cmd.encode())
                    log.write(telemetry_keys[i], t_ns, telemetry.encode())
                    failure = controllers[i].failure
                    if failure is not None and i not in engine.controller_errors:
                        engine.controller_error(i, failure)  # the rover is stopped from now on
                        error = Event("controller-error", k, agent=i, detail=failure)
                        log.write(event_key, t_ns, error.encode())
                agent_steps += len(readings)
                times.world += (t1 - t0) + (t3 - t2)
                times.controllers += t2 - t1
                t4 = clock()
                times.log += t4 - t3
                step_seconds.append(t4 - t0)
                bar.update()
        except KeyboardInterrupt:  # outside the main thread: the step in progress may be lost
            interrupted = True
        finally:
            bar.close()
        outcome = "stopped" if interrupted else "complete"
        t_end = _ns(steps_done * config.dt)
        log.write(state_key, t_end, engine.state(steps_done).encode())
        logged = engine.summary(outcome, steps_done, None)  # no wall-clock figures
        if engine.rejected.total:
            detail = json.dumps(logged["rejected"])
            log.write(event_key, t_end, Event("world-drops", steps_done, detail=detail).encode())
        detail = json.dumps(logged, sort_keys=True)
        log.write(event_key, t_end, Event("run-summary", steps_done, detail=detail).encode())
        end = Event("run-end", steps_done, detail=" (stopped)" if interrupted else "")
        log.write(event_key, t_end, end.encode())
    times.total = time.perf_counter() - start
    summary = engine.summary(outcome, steps_done, sum(step_seconds))
    summary["step_ms"] = step_ms(step_seconds)
    return RunSummary(Path(out), steps_done, agent_steps, times, interrupted, summary)
