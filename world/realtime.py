"""The realtime step clock's link emulation (docs/configuration.md#link-files, wall-clock time).

Times here are seconds of the run clock: 0 at tick 0, pauses taken out, so that
tick j is due at ``j * period``. Readings leave at their tick and reach their
agent after their sampled delay (a ``DelayQueue`` releases them between ticks).
A command received at time t with delay d arrives at t + d and applies at the
first tick at or after it: tick j moves the rovers from step j - 1 to j, so the
engine (which counts in steps only) gets arrival step j - 1. Delays and drops are
the same seeded fates as in lockstep, only in seconds.
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import Any

from bus.messages import Command, Sensor
from world.engine import StepEngine
from world.errors import WorldError

_TICK_TOLERANCE = 1e-9  # an arrival this close (relative) to a tick is at that tick


def tick_at_or_after(t: float, period: float) -> int:
    """The first tick j >= 0 with j * period >= t (robust at exact multiples)."""
    q = t / period
    n = round(q)
    if abs(q - n) <= _TICK_TOLERANCE * max(1.0, abs(q)):
        return max(0, int(n))
    return max(0, math.ceil(q))


class DelayQueue:
    """Items due at times; ties leave in push order."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Any]] = []
        self._counter = itertools.count()

    def push(self, due: float, item: Any) -> None:
        """Queue ``item`` for time ``due``."""
        if isinstance(due, bool) or not isinstance(due, int | float) or not math.isfinite(due):
            raise WorldError(f"due must be a finite number, got {due!r}")
        heapq.heappush(self._heap, (float(due), next(self._counter), item))

    def pop_due(self, now: float) -> list[Any]:
        """Remove and return the items due at or before ``now``, in due order."""
        heap, out = self._heap, []
        while heap and heap[0][0] <= now:
            out.append(heapq.heappop(heap)[2])
        return out

    def next_due(self) -> float | None:
        """The earliest due time, or None when empty."""
        return self._heap[0][0] if self._heap else None

    def __len__(self) -> int:
        return len(self._heap)


class RealtimeClock:
    """Delays readings and commands by run-clock seconds around a step engine."""

    def __init__(self, engine: StepEngine) -> None:
        self.engine = engine
        self.links = engine.links
        self.period = engine.step_seconds
        self.horizon = (engine.config.steps + 1) * self.period  # later arrivals never matter
        self._readings = DelayQueue()

    def command(self, agent: int, cmd: Command, received: float) -> None:
        """``cmd`` was received at run-clock time ``received``."""
        engine = self.engine
        if not engine.take(agent, cmd):
            return
        sent = tick_at_or_after(received, self.period) - 1  # its step, were there no delay
        delay = 0.0 if self.links is None else self.links.fate(agent, "up", cmd.k)
        if delay is None:
            engine.drop_command(agent)
            return
        arrival = received + delay
        if not arrival <= self.horizon:  # also inf, from a huge latency
            engine.queue_command(agent, cmd, None, sent)
            return
        arrives = tick_at_or_after(arrival, self.period) - 1
        engine.queue_command(agent, cmd, max(sent, arrives), sent)

    def advance(self, k: int) -> None:
        """Tick k + 1: the rovers go from step k to k + 1."""
        self.engine.advance(k)

    def readings(self, k: int, now: float) -> list[tuple[int, Sensor]]:
        """The readings of tick k that arrive at once; the others wait in the queue."""
        engine = self.engine
        out = []
        for agent, reading in enumerate(engine.model.observe(k)):
            if reading is None or not engine.alive[agent]:  # None: beyond the sensor's range
                continue
            counts = engine.link_stats[agent]["down"]
            counts.sent += 1
            delay = 0.0 if self.links is None else self.links.fate(agent, "down", k)
            if delay is None:
                counts.dropped += 1
                continue
            if delay == 0.0:
                if engine.released(agent, reading):
                    out.append((agent, reading))
                continue
            due = now + delay
            if not due <= self.horizon:
                counts.delayed += 1  # arrives after the run
                continue
            if tick_at_or_after(due, self.period) > k + 1:
                counts.delayed += 1
            self._readings.push(due, (agent, reading))
        return out

    def next_reading_due(self) -> float | None:
        return self._readings.next_due()

    def due_readings(self, now: float) -> list[tuple[int, Sensor]]:
        """Readings that have arrived by ``now``, freshest only (older ones are merged)."""
        engine = self.engine
        return [
            (a, r)
            for a, r in self._readings.pop_due(now)
            if engine.alive[a] and engine.released(a, r)
        ]
