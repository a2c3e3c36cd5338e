"""The world node's inbox: what Zenoh's threads hand to the step loop (commands, the
agents' and the recorder's tokens, the recorder's flushes), behind one condition."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import zenoh

from bus import keys
from bus.errors import BusError, MessageError
from bus.messages import Command, Flushed
from world.stats import Rejections


class Inbox:
    """Commands and agent losses, filled by Zenoh's threads, taken by the step loop.

    In lockstep the step loop says which reading each agent must answer
    (``expect``); a matching command is kept in ``answered`` and the loop is
    woken once, when the last one is in. In realtime every plausible command is
    queued. Either way a command for a step not yet published to its agent is
    rejected here at once, counted in ``rejected``.
    """

    def __init__(self, n_agents: int, lockstep: bool, rejected: Rejections) -> None:
        self.n_agents = n_agents
        self.lockstep = lockstep
        self.commands: list[list[tuple[float, Command]]] = [[] for _ in range(n_agents)]
        self.published = [-1] * n_agents  # freshest reading step sent to each agent
        self.expected: dict[int, int] = {}
        self.answered: dict[int, Command] = {}
        self.needed = 0  # answers that complete the step: expected agents still present
        self.present: set[int] = set()
        self.gone: set[int] = set()  # tokens gone since the step loop last looked
        self.back: set[int] = set()  # tokens (re)declared since the step loop last looked
        self.recorder = False
        self.recorder_seen = False
        self.recorder_new = False  # a recorder (re)came: the lead counts from this step
        self.flushed = -1  # the newest step the present recorder has flushed
        self.recorder_base = 0  # the step at which the present recorder came
        self.flush_reports = False  # the present recorder reports its flushes
        self.rejected = rejected
        self.changed = threading.Condition()
        self.wake: frozenset[int] = frozenset()  # realtime: agents whose command wakes the loop

    def command_callback(self, agent: int) -> Callable[[zenoh.Sample], None]:
        """The callback of agent ``agent``'s ``cmd`` subscriber."""

        def on_command(sample: zenoh.Sample) -> None:
            received = time.monotonic()
            try:
                command = Command.decode(sample.payload.to_bytes())
            except MessageError as exc:
                self.rejected.add("cmd", exc.reason)
                return
            with self.changed:
                if command.k > self.published[agent]:
                    self.rejected.add("cmd", "future-step")
                elif not self.lockstep:
                    self.commands[agent].append((received, command))
                    if agent in self.wake:
                        self.changed.notify_all()
                elif self.expected.get(agent) == command.k:
                    if agent in self.answered:
                        self.rejected.add("cmd", "duplicate")
                        return
                    self.answered[agent] = command
                    if len(self.answered) >= self.needed:
                        self.changed.notify_all()
                elif agent not in self.expected:
                    self.rejected.add("cmd", "unexpected")
                else:
                    self.rejected.add("cmd", "late")

        return on_command

    def sent(self, agent: int, k: int) -> None:
        """The reading of step k is on its way to ``agent``."""
        with self.changed:
            if k > self.published[agent]:
                self.published[agent] = k

    def expect(self, expected: dict[int, int]) -> None:
        """Lockstep: the step's readings are out; ``expected[agent]`` is the k to answer."""
        with self.changed:
            for agent, k in expected.items():
                self.published[agent] = max(self.published[agent], k)
            self.expected = expected
            self.answered = {}
            self.needed = sum(1 for agent in expected if agent in self.present)

    def on_agent_token(self, sample: zenoh.Sample) -> None:
        """An agent's liveliness token came (a PUT) or went."""
        try:
            agent = keys.parse(str(sample.key_expr)).agent
        except BusError:
            self.rejected.add("agent_token", "bad-key")
            return
        if agent is None or agent >= self.n_agents:
            self.rejected.add("agent_token", "unknown-agent")
            return
        with self.changed:
            if sample.kind == zenoh.SampleKind.PUT:
                self.present.add(agent)
                self.back.add(agent)
            else:
                if agent in self.present and agent in self.expected and agent not in self.answered:
                    self.needed -= 1  # it will not answer this step
                self.present.discard(agent)
                self.gone.add(agent)
                self.back.discard(agent)
            self.changed.notify_all()

    def on_recorder_token(self, sample: zenoh.Sample) -> None:
        """The recorder's liveliness token came (its flushes count from now) or went."""
        with self.changed:
            self.recorder = sample.kind == zenoh.SampleKind.PUT
            self.recorder_seen = self.recorder_seen or self.recorder
            if self.recorder:
                self.recorder_new, self.flush_reports, self.flushed = True, False, -1
            self.changed.notify_all()

    def on_flushed(self, sample: zenoh.Sample) -> None:
        """The recorder's ``recorder/flushed``: how far its log on disk reaches."""
        try:
            flushed = Flushed.decode(sample.payload.to_bytes())
        except MessageError as exc:
            self.rejected.add("recorder_flushed", exc.reason)
            return
        with self.changed:
            self.flush_reports = True
            self.flushed = max(self.flushed, flushed.k)
            self.changed.notify_all()

    def take(self, agent: int) -> list[tuple[float, Command]]:
        """Remove and return what agent ``agent`` sent (call under ``changed``)."""
        taken, self.commands[agent] = self.commands[agent], []
        return taken
