"""The world node's two clocks (docs/architecture.md#the-two-clocks): ``Lockstep`` runs
the engine's step (``StepEngine.step``) with the agents over the bus; ``Realtime`` ticks
by the wall clock and applies whatever commands have arrived."""

from __future__ import annotations

import json
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from agents.runconfig import RunConfig
from bus.messages import Command, Sensor, WorldState
from bus.shell import log
from bus.stopflag import StopFlag
from world.engine import Readings, StepEngine
from world.node.config import NAME, PAUSE_POLL, RunStatus
from world.node.inbox import Inbox
from world.node.outbox import Outbox
from world.node.presence import Presence
from world.node.recorder_gate import RecorderGate
from world.node.rovers import RealRovers
from world.realtime import RealtimeClock
from world.stats import nearest_rank, step_ms, tick_stats

STALL_LIMIT = 30.0  # seconds a lockstep step waits on a slow bus before agents time out
PROGRESS_POLL = 0.05  # seconds between looks at a step's answers while it waits


def step_time_summary(seconds: list[float]) -> str:
    """``p50 X ms p99 Y ms max Z ms`` of a run's step times (nearest rank)."""
    ordered = sorted(seconds)
    p50, p99 = nearest_rank(ordered, 0.5) * 1e3, nearest_rank(ordered, 0.99) * 1e3
    return f"p50 {p50:.2f} ms p99 {p99:.2f} ms max {ordered[-1] * 1e3:.2f} ms"


@dataclass(frozen=True)
class Parts:
    """The world node's parts, as its clocks drive them."""

    config: RunConfig
    engine: StepEngine
    inbox: Inbox
    outbox: Outbox
    presence: Presence
    rovers: RealRovers
    gate: RecorderGate
    status: RunStatus
    stop: StopFlag


class Clock(ABC):
    """What both clocks share: the parts, the end of the run, its figures."""

    def __init__(self, parts: Parts) -> None:
        self.config = parts.config
        self.engine = parts.engine
        self.inbox = parts.inbox
        self.outbox = parts.outbox
        self.presence = parts.presence
        self.rovers = parts.rovers
        self.gate = parts.gate
        self.status = parts.status
        self.stop = parts.stop
        self.final_time: float | None = None  # realtime: the run-clock time of the last tick

    @abstractmethod
    def run(self) -> None:
        """Step the run until its end, a stop, or an outcome that ends it."""

    @abstractmethod
    def figures(self) -> dict[str, Any]:
        """The clock's own fields of the summary (wall-clock figures)."""

    @abstractmethod
    def describe(self) -> str | None:
        """The clock's figures as a line of the world's log, if it has any."""

    def _place_robots(self, k: int) -> None:
        timeout = self.config.pose_timeout
        for i in self.rovers.place(k, self.presence.lost):
            self.presence.lose(i, k, "robot-lost", f"no new pose for {timeout:g} s")

    def _all_lost(self) -> bool:
        if self.engine.all_lost:
            self.status.outcome = "all-agents-lost"
        return self.engine.all_lost


def late_agents(
    expected: dict[int, int], answered: dict, lost: set[int], rejoined: set[int]
) -> list[int]:
    """The agents that a step's wait ends without an answer from, and that are lost for
    it: not those lost already, nor those that rejoined during the wait (their process
    is a new one, which never had this step's reading: it answers from the next step)."""
    excused = lost | rejoined
    return [a for a in sorted(expected) if a not in answered and a not in excused]


class Lockstep(Clock):
    """Step k: the readings out, every live agent's answer in (at most ``step_timeout``),
    then the advance; the recorder kept within its lead. ``pace``: at most this many
    steps a second (None: as fast as the agents answer)."""

    def __init__(self, parts: Parts, pace: float | None = None) -> None:
        super().__init__(parts)
        self.step_seconds: list[float] = []  # wall time of each step, as the world saw it
        self._step_end = time.monotonic()
        # the least wall time from one step's start to the next's: with real rovers dt, so
        # that a rover drives each command for dt, as the tracker planned it
        self.period = self.config.dt if self.rovers.robots else None if pace is None else 1 / pace

    def run(self) -> None:
        engine, status = self.engine, self.status
        self._step_end = time.monotonic()
        for k in range(self.config.steps):
            if self.stop.is_set() or not self._wait_for_recorder(k):
                return
            self.presence.look(k)
            if not self._pace(k):
                return
            self._place_robots(k)
            if self._all_lost():
                return
            if not engine.step(k, self._exchange):
                return  # stopped mid-step: the missing commands are not the agents' fault
            self.rovers.drive(k, self.presence.lost)
            status.stepped(k + 1)
            self.outbox.report_drops(k)
            self.outbox.progress(k)
            if self._all_lost():
                return

    def _pace(self, k: int) -> bool:
        """Step k starts no earlier than k periods after step 0, pauses not counted (a
        late step is caught up); False if a stop came."""
        status = self.status
        if self.period is None or status.started_at is None:
            return not self.stop.is_set()
        due = status.started_at + status.paused_seconds + k * self.period
        while not self.stop.is_set():
            left = due - time.monotonic()
            if left <= 0:
                return True
            time.sleep(min(left, PAUSE_POLL))
        return False

    def _wait_for_recorder(self, k: int) -> bool:
        """Before step k: a recorder there, and within its lead; False if the run ends."""
        gate, inbox = self.gate, self.inbox
        while gate.enabled:  # again if the recorder went while waited for
            if not inbox.recorder:
                if not gate.hold(k):
                    return False
                self.outbox.state(self.engine.state(k))  # what the returning recorder missed
                self._step_end = time.monotonic()
            waited = time.monotonic()
            if not gate.keep_lead(k):
                return False
            self._step_end += time.monotonic() - waited  # a wait for the disk is no stall
            if inbox.recorder:
                break
        return True

    def _exchange(self, state: WorldState, readings: Readings) -> dict[int, Command] | None:
        """The bus side of a step (the engine's ``answer``): the state and the readings
        out, the answers in; the agents that did not answer in time are lost. None if a
        stop came meanwhile."""
        k, outbox, inbox = state.k, self.outbox, self.inbox
        step_timeout = self.config.step_timeout
        if outbox.last_state_k != k:
            outbox.state(state)
        expected = {agent: reading.k for agent, reading in readings}
        inbox.expect(expected)
        for agent, reading in readings:
            outbox.reading(agent, reading)
        answered = self._await_answers(step_timeout)
        if self.stop.is_set():
            return None
        now = time.monotonic()
        took, self._step_end = now - self._step_end, now  # since the last step's answers
        self.step_seconds.append(took)
        if took > step_timeout:
            outbox.event("stall", k, detail=f"step took {took:.1f} s")
            log(NAME, f"step {k} took {took:.1f} s, more than the step timeout")
        rejoined = self.presence.look(k)
        for agent in late_agents(expected, answered, self.presence.lost, rejoined):
            self.presence.lose(
                agent,
                k,
                "agent-timeout",
                f"no command for step {expected[agent]} within {step_timeout:g} s",
            )
        return answered

    def _await_answers(self, step_timeout: float) -> dict[int, Command]:
        """The commands answering this step's readings, by agent.

        An agent is late when no answer at all has come for ``step_timeout`` and it has
        not answered. While answers keep coming, or before the first one, the bus is
        slow (a recorder that cannot keep up holds the hub back), not the agents: the
        world waits, for at most STALL_LIMIT. A dead agent's token goes at once and a
        frozen one's after the lease, so neither holds a step for long.
        """
        inbox = self.inbox
        start = last = time.monotonic()
        count = 0
        with inbox.changed:
            while len(inbox.answered) < inbox.needed and not self.stop.is_set():
                now = time.monotonic()
                if len(inbox.answered) > count:  # progress: the timeout starts again
                    count, last = len(inbox.answered), now
                deadline = start + STALL_LIMIT
                if count:
                    deadline = min(deadline, last + step_timeout)
                if now >= deadline:
                    break
                # the callbacks wake this loop only at the last answer: look now and then
                inbox.changed.wait(min(deadline - now, PROGRESS_POLL))
            answered, inbox.expected = inbox.answered, {}
        return answered

    def figures(self) -> dict[str, Any]:
        return {"step_ms": step_ms(self.step_seconds)}

    def describe(self) -> str | None:
        if not self.step_seconds:
            return None
        return f"step times: {step_time_summary(self.step_seconds)}"


class Realtime(Clock):
    """Tick k at k * period of the run clock: apply what has arrived (x(k-1) -> x(k)),
    publish step k. The run clock is monotonic time since t0 with pauses taken out."""

    def __init__(self, parts: Parts) -> None:
        super().__init__(parts)
        self.tick_starts: list[float] = []  # run-clock time each tick started
        self.links = RealtimeClock(self.engine)

    def run(self) -> None:
        clock, status, inbox = self.links, self.status, self.inbox
        period = clock.period
        status.t0 = time.monotonic()
        for k in range(self.config.steps + 1):
            if not self._sleep_releasing_readings(k * period, k):
                return
            now = status.run_clock()
            self.tick_starts.append(now)
            if k > 0:
                with inbox.changed:
                    arrived = [(a, inbox.take(a)) for a in range(self.config.n_agents)]
                floor = (k - 1) * period  # received after the last take (a pause aside)
                for agent, commands in arrived:
                    for received, cmd in commands:
                        at = received - status.t0 - status.paused_seconds
                        clock.command(agent, cmd, max(floor, at))
                clock.advance(k - 1)
                self.rovers.drive(k - 1, self.presence.lost)
                status.stepped(k)
            if k == self.config.steps:
                self.final_time = now
                return
            self.presence.look(k)
            self._place_robots(k)
            if self._all_lost():
                self.final_time = now
                return
            self.outbox.state(self.engine.state(k, t=now))
            for agent, reading in clock.readings(k, now):
                self._publish(agent, reading)
            self.outbox.report_drops(k)
            self.outbox.progress(k)

    def _publish(self, agent: int, reading: Sensor) -> None:
        self.inbox.sent(agent, reading.k)  # first: an answer is never from the future
        self.outbox.reading(agent, reading)

    def _sleep_releasing_readings(self, until: float, k: int) -> bool:
        """Sleep until run-clock time ``until``, publishing delayed readings as they fall
        due, pausing while the recorder is gone; False when the run must end."""
        clock, status, inbox = self.links, self.status, self.inbox
        while True:
            if self.stop.is_set():
                return False
            if self.gate.missing:
                if not self.gate.hold(k):
                    return False
                if self.outbox.last_state_k >= 0:
                    state = self.engine.state(self.outbox.last_state_k, t=status.run_clock())
                    self.outbox.state(state)
            due = clock.next_reading_due()
            wake = until if due is None else min(due, until)
            left = wake - status.run_clock()
            if left > 0:
                # short naps: a stop or a lost recorder is seen within PAUSE_POLL
                if self.rovers.drive_on_arrival:
                    with inbox.changed:
                        inbox.changed.wait(min(left, PAUSE_POLL))
                    self.rovers.drive_early(max(k - 1, 0), self.presence.lost, inbox)
                else:
                    time.sleep(min(left, PAUSE_POLL))
                if status.run_clock() < wake:
                    continue
            if due is None or due > until:
                return True
            for agent, reading in clock.due_readings(status.run_clock()):
                self._publish(agent, reading)

    def figures(self) -> dict[str, Any]:
        return {"ticks": tick_stats(self.tick_starts, 1.0 / self.config.rate, 0.0)}

    def describe(self) -> str | None:
        ticks = self.figures()["ticks"]
        return f"ticks: {json.dumps(ticks)}" if ticks else None
