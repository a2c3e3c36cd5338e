"""The world node's configuration and the run's status that its parts share."""

from __future__ import annotations

import time
from dataclasses import dataclass

from agents.runconfig import RunConfig
from bus.session import BusConfig

NAME = "world"
PAUSE_POLL = 0.1  # seconds between looks for a stop (or a recorder) while waiting
MAX_PACE = 1e6  # steps a second: a --pace above it is no cap


@dataclass(frozen=True)
class WorldNodeConfig:
    """What ``python -m world`` is told: the run, its bus and its waits."""

    run_config: RunConfig
    bus: BusConfig
    ready_timeout: float = 30.0  # seconds to wait for every agent before step 0
    wait_for_recorder: bool = True
    progress: bool = True  # print "step k/K" lines on stdout for the launcher
    recorder_timeout: float = 10.0  # seconds a run waits, paused, for a lost recorder
    # lockstep: steps the world may run ahead of what the recorder has flushed to disk
    recorder_lead: int = 500
    # lockstep without real rovers: at most this many steps a second (None: as fast as the
    # agents answer); real rovers pace a run at one step a dt
    pace: float | None = None


def pace_problem(pace: float, config: RunConfig) -> str | None:
    """Why ``pace`` (steps a second, ``--pace``) cannot cap ``config``'s run; None if it can."""
    if not 0 < pace <= MAX_PACE:  # also nan
        return f"must lie in (0, {MAX_PACE:g}] steps a second, got {pace:g}"
    if config.clock != "lockstep":
        return f"paces a lockstep run; a {config.clock} run ticks at its rate"
    if config.robots:
        return "a run with real rovers steps once a dt already"
    return None


class RunStatus:
    """How far the run has come: its outcome so far, the steps integrated, and its clock
    (when step 0 and the last step were, how long it was paused; realtime: tick 0)."""

    def __init__(self, realtime: bool) -> None:
        self.realtime = realtime
        self.outcome = "complete"
        self.steps_done = 0  # steps integrated: the final state is state(steps_done)
        self.started_at: float | None = None  # monotonic time of step 0
        self.ended_at: float | None = None  # monotonic time of the last step
        self.paused_seconds = 0.0
        self.t0 = time.monotonic()  # realtime: monotonic time of tick 0

    def run_clock(self) -> float:
        """Realtime: seconds since tick 0, pauses taken out."""
        return time.monotonic() - self.t0 - self.paused_seconds

    def run_seconds(self) -> float:
        """Seconds since step 0 on the world's clock (realtime: its run clock)."""
        if self.realtime:
            return max(0.0, self.run_clock())
        return 0.0 if self.started_at is None else time.monotonic() - self.started_at

    def stepped(self, steps_done: int) -> None:
        """``steps_done`` steps are integrated, the last one now."""
        self.steps_done = steps_done
        self.ended_at = time.monotonic()
