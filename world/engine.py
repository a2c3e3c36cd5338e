"""The world's step logic, without a transport (SPEC sections 8 and 9).

``LockstepEngine`` decides, step by step, which sensor readings reach which
agent, which commands reach the world, and what every rover does: it applies
the freshest command that has arrived, stops a rover whose commands stopped
for longer than ``cmd_timeout`` (its watchdog), and stops a lost rover for
good. Link latency, jitter and dropout act in whole steps and are a pure
function of the run seed, so a run is deterministic. The in-process runner
calls the controllers directly; the world node carries the same messages over
Zenoh. Both drive this class, which is why they agree bit for bit.
"""

from __future__ import annotations

import math

from bus.links import LinkEmulator, LinkTable
from bus.messages import Command, Sensor, WorldState
from bus.runconfig import RunConfig
from world.model import WorldModel


class LockstepEngine:
    """One run's world state and link queues, advanced one step at a time."""

    def __init__(self, config: RunConfig, model: WorldModel | None = None) -> None:
        self.config = config
        self.model = model if model is not None else WorldModel.from_config(config)
        n = self.model.n_agents
        table = LinkTable.from_wire(config.links) if config.links is not None else None
        self.links = None if table is None or table.is_ideal else LinkEmulator(table, config.seed)
        self.alive = [True] * n
        self._pending_down: list[list[tuple[int, Sensor]]] = [[] for _ in range(n)]
        self._pending_up: list[list[tuple[int, Command]]] = [[] for _ in range(n)]
        self._delivered = [-1] * n  # freshest reading step each agent has been given
        self._command: list[Command | None] = [None] * n  # freshest command arrived
        self._arrived_at = [-math.inf] * n  # step at which that command arrived
        self._last_cmd = [-1] * n
        # time without a command after which a rover stops: steps, or seconds in realtime
        realtime = config.clock == "realtime"
        self._watchdog = config.cmd_timeout if realtime else config.cmd_timeout / config.dt

    @property
    def n_agents(self) -> int:
        return self.model.n_agents

    def state(self, k: int, t: float | None = None) -> WorldState:
        """The state at step k, before the step-k commands are applied.

        ``t`` is the emulated time k * dt unless given (realtime: seconds since start).
        """
        return WorldState(
            k=k,
            t=k * self.model.dt if t is None else t,
            pos=self.model.position_pairs(),
            psi=tuple(self.model.psi.tolist()),
            alive=tuple(self.alive),
            last_cmd=tuple(self._last_cmd),
        )

    def readings(self, k: int) -> list[tuple[int, Sensor]]:
        """(agent, reading) for every reading that arrives at step k, freshest only.

        Each agent gets at most one reading a step: of those due, the freshest,
        and only if it is fresher than what it already has (SPEC section 9).
        """
        sensors = self.model.observe(k)
        out = []
        for i, reading in enumerate(sensors):
            if not self.alive[i]:
                continue
            if self.links is None:
                self._delivered[i] = k
                out.append((i, reading))
                continue
            arrival = self.links.arrival_step(i, "down", k, self.model.dt)
            if arrival is not None:
                self._pending_down[i].append((arrival, reading))
            due = [r for a, r in self._pending_down[i] if a <= k]
            if not due:
                continue
            self._pending_down[i] = [(a, r) for a, r in self._pending_down[i] if a > k]
            freshest = max(due, key=lambda r: r.k)
            if freshest.k > self._delivered[i]:
                self._delivered[i] = freshest.k
                out.append((i, freshest))
        return out

    def command(self, agent: int, cmd: Command, k: int) -> None:
        """Agent ``agent`` sent ``cmd`` at step k; it arrives now or later, or never."""
        if cmd.k > k:
            return  # answers a reading not sent yet
        if self.links is None:
            self.deliver(agent, cmd, k)
            return
        lagged = self.links.arrival_step(agent, "up", cmd.k, self.model.dt)
        if lagged is not None:
            self.deliver(agent, cmd, k + (lagged - cmd.k))

    def deliver(self, agent: int, cmd: Command, arrival: float) -> None:
        """``cmd`` reaches the world at ``arrival`` (a step, or seconds in realtime)."""
        if self.alive[agent]:
            self._pending_up[agent].append((arrival, cmd))

    def advance(self, k: int, now: float | None = None) -> None:
        """Apply, for every rover, the freshest command arrived by ``now``; go to step k + 1.

        ``now`` is step k in lockstep; in realtime it is the wall-clock time in
        seconds, and arrivals and the watchdog are in seconds too.
        """
        if now is None:
            now = k
        n = self.n_agents
        u: list[tuple[float, float]] = [(0.0, 0.0)] * n
        for i in range(n):
            pending = self._pending_up[i]
            if pending:
                keep = []
                for arrival, cmd in pending:
                    if arrival > now:
                        keep.append((arrival, cmd))
                    elif self._command[i] is None or cmd.k > self._command[i].k:
                        self._command[i] = cmd
                        self._arrived_at[i] = arrival
                self._pending_up[i] = keep
            cmd = self._command[i]
            if self.alive[i] and cmd is not None and now - self._arrived_at[i] <= self._watchdog:
                u[i] = cmd.v
                self._last_cmd[i] = cmd.k
            else:
                self._last_cmd[i] = -1
        self.model.apply(u)

    def lose(self, agent: int) -> None:
        """Agent ``agent`` is gone: its rover stops for good."""
        self.alive[agent] = False
        self._pending_up[agent] = []
        self._pending_down[agent] = []
        self._command[agent] = None
