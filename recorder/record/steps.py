"""Lockstep log times and order: which step each message belongs to, and when a step
is complete and written, in one canonical order, at its emulated time ``k * dt``.

The world's states delimit the steps; a reading belongs to the step whose state came
before it, a command or telemetry to the step in which the reading it answers was
published. Each step is written in the order: world/run, events before the state, the
state, per agent its readings, commands and telemetry, the world's events, the agents'
events, quarantine, once it is complete: ``hold`` seconds after a later state came (or
``max_hold`` after its first message, where no state comes: a stalled world, or one
that publishes none). The log is flushed as soon as step 0 is written, then after each
block of ``flush_steps`` steps (steps 1 .. flush_steps - 1, then flush_steps ..
2 flush_steps - 1, ...), so the chunks, and the file, depend only on what was published.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass

from recorder.record.checks import AGENT_EVENT_KINDS, Checked

# canonical order of a lockstep step's messages
_RUN, _EARLY_EVENT, _STATE, _AGENT, _WORLD_EVENT, _AGENT_EVENT, _QUARANTINE = range(7)
_SUB = {"sensor": 0, "cmd": 1, "telemetry": 2}
_ROBOT = {"pose": 3, "cmd_vel": 4}  # a real rover's: in the step they came in

Write = Callable[[str, int, bytes], None]  # (topic, log time ns, payload)


def step_ns(step: int, dt: float) -> int:
    """The log time of lockstep step ``step``: k * dt in nanoseconds, as in-process runs log it."""
    return round(step * dt * 1e9)


@dataclass(slots=True)
class _Entry:
    order: tuple
    topic: str
    payload: bytes
    step: int


class StepOrder:
    """Holds a lockstep run's messages by step and writes each complete step in order.

    ``place`` takes an accepted message, ``quarantine`` a quarantine record, ``poll``
    writes the steps that are complete, ``write_all`` the rest. Writing goes through
    ``write`` and ``flush`` (the recorder's log).
    """

    def __init__(
        self,
        dt: float,
        write: Write,
        flush: Callable[[], None],
        *,
        hold: float = 0.1,
        max_hold: float = 5.0,
        flush_steps: int = 100,
        start_step: int = -1,
    ) -> None:
        self.dt = dt
        self.write, self.flush = write, flush
        self.hold, self.max_hold, self.flush_steps = hold, max_hold, flush_steps
        self.current = start_step  # the newest state's step
        self.steps: dict[int, list[_Entry]] = {}
        self.written = -1  # the newest step written
        self.block = -1  # flush block (self._block) of the newest step written
        self.block_flushed = True  # the newest step written is on file
        self.arrivals: collections.deque[tuple[int, float]] = collections.deque()
        self.opened: collections.deque[tuple[int, float]] = collections.deque()  # (step, when)
        self.confirmed = -1  # steps below this are complete
        self.published: dict[tuple[int, int], int] = {}  # (agent, reading k) -> its step
        self.published_order: collections.deque[tuple[int, int, int]] = collections.deque()
        self.waiting: dict[tuple[int, int], list[_Entry]] = {}  # answers before their reading
        self.sequence = 0
        self.late = 0  # messages that came after their step was written

    def place(self, checked: Checked, topic: str, payload: bytes, keep: bool, now: float) -> None:
        """Put an accepted message in its step (``keep`` False: only its step counts)."""
        kind, agent, k = checked.kind, checked.agent, checked.k
        current = max(self.current, 0)
        if kind == "state":
            if k > self.current:
                self.current = k
                self.arrivals.append((k, now))
            if keep:
                self._add(k, (_STATE,), topic, payload, now)
        elif kind == "sensor":
            self._published(agent, k, current)
            if keep:
                self._add(current, (_AGENT, agent, 0), topic, payload, now)
        elif kind in _SUB:  # cmd, telemetry: the step of the reading they answer
            step = self.published.get((agent, k))
            entry = self._add(step if step is not None else current, (_AGENT, agent, _SUB[kind]),
                              topic, payload, now) if keep else None  # fmt: skip
            if step is None and entry is not None and entry.step > self.written:
                self.waiting.setdefault((agent, k), []).append(entry)
        elif kind in _ROBOT:
            if keep:
                self._add(current, (_AGENT, agent, _ROBOT[kind]), topic, payload, now)
        elif kind == "run":
            self._add(current, (_RUN,), topic, payload, now)
        else:  # event: its own k where that is the current or the next step
            event = checked.event
            step = min(max(event.k, current), current + 1)
            if event.kind in AGENT_EVENT_KINDS:
                order = (_AGENT_EVENT, -1 if agent is None else agent)
            elif step > self.current:
                order = (_EARLY_EVENT,)  # before its step's state: run-start, agent-lost
            else:
                order = (_WORLD_EVENT,)
            self._add(step, order, topic, payload, now)

    def quarantine(self, topic: str, record: bytes, now: float) -> None:
        """A quarantine record, last in the current step."""
        self._add(max(self.current, 0), (_QUARANTINE,), topic, record, now)

    def _published(self, agent: int, k: int, step: int) -> None:
        """Reading k reached the bus for ``agent`` in ``step``; answers that came first move."""
        self.published[(agent, k)] = step
        self.published_order.append((step, agent, k))
        for entry in self.waiting.pop((agent, k), ()):
            entries = self.steps.get(entry.step)
            if entries is not None and entry.step > self.written and step > self.written:
                entries.remove(entry)
                entry.step = step
                self.steps.setdefault(step, []).append(entry)

    def _add(self, step: int, order: tuple, topic: str, payload: bytes, now: float) -> _Entry:
        self.sequence += 1
        entry = _Entry((*order, self.sequence), topic, payload, step)
        if step <= self.written:  # later than the hold: logged now, at its step's time
            self.late += 1
            self.write(topic, step_ns(step, self.dt), payload)
        else:
            entries = self.steps.get(step)
            if entries is None:
                entries = self.steps[step] = []
                self.opened.append((step, now))
            entries.append(entry)
        return entry

    def poll(self, now: float) -> None:
        """Write the steps that are complete at ``now``."""
        arrivals = self.arrivals
        while arrivals and arrivals[0][1] <= now - self.hold:
            self.confirmed = max(self.confirmed, arrivals.popleft()[0])
        opened = self.opened
        while opened and opened[0][1] <= now - self.max_hold:  # no later state: a world
            self.confirmed = max(self.confirmed, opened.popleft()[0] + 1)  # stalled, or none
        if self.steps and min(self.steps) < self.confirmed:
            self._write_steps(self.confirmed)

    def write_all(self) -> None:
        """Write every step held."""
        self._write_steps(None)

    def _block(self, step: int) -> int:
        """Step 0 is a flush block of its own (on file at once), then ``flush_steps`` a block."""
        return 0 if step <= 0 else 1 + step // self.flush_steps

    def _write_steps(self, below: int | None) -> None:
        for step in sorted(s for s in self.steps if below is None or s < below):
            block = self._block(step)
            if block != self.block:
                if not self.block_flushed:
                    self.flush()  # a block whose last step never came: it ends here
                self.block = block
            t = step_ns(step, self.dt)
            for entry in sorted(self.steps.pop(step), key=lambda e: e.order):
                self.write(entry.topic, t, entry.payload)
            self.written = max(self.written, step)
            self.block_flushed = self._block(step + 1) != block
            if self.block_flushed:  # the block's last step: on file before the next comes
                self.flush()
        self._forget()

    def _forget(self) -> None:
        """Readings' steps are kept for 1000 steps after they were written (late answers)."""
        order, published = self.published_order, self.published
        while order and order[0][0] < self.written - 1000:
            step, agent, k = order.popleft()
            if published.get((agent, k)) == step:
                del published[(agent, k)]
        if len(self.waiting) > 4096:  # answers to readings never seen: nothing moves them
            self.waiting = {key: v for key, v in self.waiting.items() if v[0].step > self.written}
