"""The realtime step clock's link emulation (SPEC section 9, wall-clock time).

Readings leave at their tick and arrive after their sampled delay; commands
arrive after theirs and then apply at the first tick at or after their
arrival (``LockstepEngine.deliver`` / ``advance`` with ``now`` in seconds).
Delays and drops are the same seeded fates as in lockstep, only in seconds.
"""

from __future__ import annotations

from bus.links import DelayQueue
from bus.messages import Command, Sensor
from world.engine import LockstepEngine


class RealtimeClock:
    """Delays readings and commands by wall-clock seconds around a world engine."""

    def __init__(self, engine: LockstepEngine) -> None:
        self.engine = engine
        self.links = engine.links
        self._readings = DelayQueue()

    def command(self, agent: int, cmd: Command, received: float) -> None:
        """``cmd`` was received at ``received`` (monotonic seconds)."""
        delay = 0.0 if self.links is None else self.links.fate(agent, "up", cmd.k)
        if delay is not None:
            self.engine.deliver(agent, cmd, received + delay)

    def advance(self, k: int, now: float) -> None:
        self.engine.advance(k, now)

    def readings(self, k: int, now: float) -> list[tuple[int, Sensor]]:
        """The readings of tick k that arrive at once; the others wait in the queue."""
        out = []
        for agent, reading in enumerate(self.engine.model.observe(k)):
            if not self.engine.alive[agent]:
                continue
            delay = 0.0 if self.links is None else self.links.fate(agent, "down", k)
            if delay is None:
                continue
            if delay == 0.0:
                out.append((agent, reading))
            else:
                self._readings.push(now + delay, (agent, reading))
        return out

    def next_reading_due(self) -> float | None:
        return self._readings.next_due()

    def due_readings(self, now: float) -> list[tuple[int, Sensor]]:
        return [(a, r) for a, r in self._readings.pop_due(now) if self.engine.alive[a]]
