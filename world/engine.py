"""The world's step logic, without a transport (docs/protocol.md and docs/configuration.md).

``StepEngine`` counts in steps only. It decides, step by step, which sensor
readings reach which agent, which commands reach the world, and what every
rover does: it applies the freshest command that has arrived, stops a rover
whose commands stopped for longer than ``cmd_timeout`` (its watchdog, in
steps), and stops a lost rover. In lockstep, link latency, jitter and dropout
act in whole steps and are a pure function of the run seed, so a run is
deterministic. The in-process runner calls the controllers directly; the
world node carries the same messages over Zenoh. Both drive this class, which
is why they agree bit for bit. In realtime, ``world.realtime`` turns
wall-clock arrivals into steps (the first tick at or after them) and hands
them to ``queue_command``.

A step of the engine is ``dt`` of emulated time in lockstep and one tick
(``1 / rate`` seconds) in realtime.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from agents.runconfig import RunConfig
from bus.links import LinkTable
from bus.messages import MAX_DISPLACEMENT, Command, Sensor, WorldState
from world.links import LinkEmulator, steps_of
from world.model import WorldModel, config_step_seconds
from world.stats import LinkStats, Rejections

Readings = list[tuple[int, Sensor]]
# the agents' side of a lockstep step: the commands (by agent) that answer the readings,
# or None when the step is called off (a stop came while waiting)
Answer = Callable[[WorldState, Readings], Mapping[int, Command] | None]


def step_seconds(config: RunConfig) -> float:
    """Seconds of one engine step: ``dt`` in lockstep, one tick in realtime."""
    return config_step_seconds(config)


class StepEngine:
    """One run's world state and link queues, advanced one step at a time."""

    def __init__(self, config: RunConfig, model: WorldModel | None = None) -> None:
        self.config = config
        self.model = model if model is not None else WorldModel.from_config(config)
        n = self.model.n_agents
        table = LinkTable.from_wire(config.links) if config.links is not None else None
        self.links = None if table is None or table.is_ideal else LinkEmulator(table, config.seed)
        self.step_seconds = step_seconds(config)
        self.alive = [True] * n
        self._pending_down: list[list[tuple[int, Sensor]]] = [[] for _ in range(n)]
        self._pending_up: list[list[tuple[int, Command]]] = [[] for _ in range(n)]
        self._delivered = [-1] * n  # freshest reading step each agent has been given
        self._accepted = [-1] * n  # freshest command step accepted from each agent
        self._command: list[Command | None] = [None] * n  # freshest command arrived
        self._arrived_at = [-math.inf] * n  # step at which that command arrived
        self._last_cmd = [-1] * n
        # steps without a command after which a rover stops (its watchdog)
        self._watchdog = config.cmd_timeout / self.step_seconds
        self.link_stats = LinkStats(n)
        self._down = [self.link_stats[i]["down"] for i in range(n)]  # the counters, at hand
        self._up = [self.link_stats[i]["up"] for i in range(n)]
        self.rejected = Rejections()
        self.moved = False  # whether any rover has moved
        self.controller_errors: dict[int, str] = {}  # agent: its controller's fault
        # the longest displacement of a step taken (None: only MAX_DISPLACEMENT's bound)
        self._max_step_sq = None if config.max_step is None else config.max_step**2

    @property
    def n_agents(self) -> int:
        return self.model.n_agents

    @property
    def robots(self) -> frozenset[int]:
        """The real rovers: their poses come from ``set_pose``, not from integration."""
        return self.model.real

    def set_pose(self, i: int, x: float, y: float, phi: float) -> None:
        """Real rover i's pose from its localisation: world frame, shape units, rad.

        The next reading (``readings``) and the next ``advance`` see it. WorldError for a
        rover that is not real or a pose that is not finite.
        """
        self.model.set_pose(i, x, y, phi)

    def velocity_command(self, i: int) -> tuple[float, float]:
        """(v, omega), m/s and rad/s, that real rover i's driver applies after ``advance(k)``:
        the tracker's answer (world.kinematics.track) to the command applied at k, within
        the run's limits; (0, 0) before the first step and when the rover is stopped."""
        return self.model.velocity_command(i)

    def delivered(self, agent: int) -> int:
        """The freshest reading step given to ``agent`` (-1: none yet)."""
        return self._delivered[agent]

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

    def delay_steps(self, delay: float) -> int | None:
        """Whole steps of a link delay in seconds; None for one that ends after the run."""
        if not delay / self.step_seconds <= self.config.steps:  # also inf, from a huge delay
            return None
        return steps_of(delay, self.step_seconds)

    def step(self, k: int, answer: Answer) -> bool:
        """Lockstep step k, in the order every runner shares (docs/architecture.md#one-step):
        the state at k, the readings that arrive at k, ``answer(state, readings)`` (the
        agents, in process or over the bus), their commands in agent order, the advance
        to k + 1. False, with no command applied, when ``answer`` calls the step off."""
        state = self.state(k)
        readings = self.readings(k)
        commands = answer(state, readings)
        if commands is None:
            return False
        for agent in sorted(commands):
            self.command(agent, commands[agent], k)
        self.advance(k)
        return True

    def readings(self, k: int) -> Readings:
        """Lockstep: (agent, reading) for every reading that arrives at step k, freshest only.

        Each agent gets at most one reading a step: of those due, the freshest,
        and only if it is fresher than what it already has (docs/configuration.md#link-files).
        """
        sensors = self.model.observe(k)
        out = []
        for i, reading in enumerate(sensors):
            if reading is None or not self.alive[i]:  # None: beyond the sensor's range
                continue
            counts = self._down[i]
            counts.sent += 1
            if self.links is None:
                self._delivered[i] = k
                counts.delivered += 1
                out.append((i, reading))
                continue
            delay = self.links.fate(i, "down", k)
            if delay is None:
                counts.dropped += 1
            else:
                steps = self.delay_steps(delay)
                if steps is None or steps > 0:
                    counts.delayed += 1
                if steps is not None:
                    self._pending_down[i].append((k + steps, reading))
            due = [r for a, r in self._pending_down[i] if a <= k]
            if not due:
                continue
            self._pending_down[i] = [(a, r) for a, r in self._pending_down[i] if a > k]
            freshest = max(due, key=lambda r: r.k)
            if freshest.k > self._delivered[i]:
                self._delivered[i] = freshest.k
                counts.delivered += 1
                counts.merged += len(due) - 1
                out.append((i, freshest))
            else:
                counts.merged += len(due)
        return out

    def released(self, agent: int, reading: Sensor) -> bool:
        """Realtime: ``reading`` reaches ``agent`` now; False (merged) if it is not fresher."""
        counts = self._down[agent]
        if reading.k <= self._delivered[agent]:
            counts.merged += 1
            return False
        self._delivered[agent] = reading.k
        counts.delivered += 1
        return True

    def check(self, agent: int, cmd: Command) -> str | None:
        """Why ``cmd`` from ``agent`` cannot be taken (a rejection reason), or None.

        A command must answer a reading that was given to that agent, be newer than the
        last one taken from it, and be a finite displacement a rover can make.
        """
        k, accepted = cmd.k, self._accepted[agent]
        vx, vy = cmd.v
        if (
            accepted < k <= self._delivered[agent]
            and self.alive[agent]
            and -MAX_DISPLACEMENT <= vx <= MAX_DISPLACEMENT  # also false for nan
            and -MAX_DISPLACEMENT <= vy <= MAX_DISPLACEMENT
            and (self._max_step_sq is None or vx * vx + vy * vy <= self._max_step_sq)
        ):
            return None
        if not self.alive[agent]:
            return "lost-agent"
        if cmd.k > self._delivered[agent]:
            return "future-step"
        if cmd.k < self._accepted[agent]:
            return "stale"
        if cmd.k == self._accepted[agent]:
            return "duplicate"
        if not (math.isfinite(vx) and math.isfinite(vy)):
            return "non-finite"
        return "out-of-range"

    def take(self, agent: int, cmd: Command) -> bool:
        """Check ``cmd``; count it as rejected (key kind ``cmd``) or as sent on its link."""
        reason = self.check(agent, cmd)
        if reason is not None:
            self.rejected.add("cmd", reason)
            return False
        self._accepted[agent] = cmd.k
        self._up[agent].sent += 1
        return True

    def command(self, agent: int, cmd: Command, k: int) -> None:
        """Lockstep: agent ``agent`` sent ``cmd`` at step k; it arrives now or later, or never."""
        if not self.take(agent, cmd):
            return
        if self.links is None:
            self.queue_command(agent, cmd, k, k)
            return
        delay = self.links.fate(agent, "up", cmd.k)
        if delay is None:
            self._up[agent].dropped += 1
            return
        steps = self.delay_steps(delay)
        self.queue_command(agent, cmd, None if steps is None else k + steps, k)

    def queue_command(self, agent: int, cmd: Command, arrival: int | None, sent: int) -> None:
        """A taken ``cmd`` sent at step ``sent`` arrives at step ``arrival`` (None: never)."""
        counts = self._up[agent]
        if arrival is None or arrival > sent:
            counts.delayed += 1
        if arrival is not None and self.alive[agent]:
            self._pending_up[agent].append((arrival, cmd))

    def drop_command(self, agent: int) -> None:
        """A taken command from ``agent`` that its link dropped."""
        self._up[agent].dropped += 1

    def advance(self, k: int) -> None:
        """Apply, for every rover, the freshest command arrived by step k; go to step k + 1."""
        n = self.n_agents
        u: list[tuple[float, float]] = [(0.0, 0.0)] * n
        for i in range(n):
            pending = self._pending_up[i]
            if pending:
                keep = []
                due = 0
                fresher = False
                for arrival, cmd in pending:
                    if arrival > k:
                        keep.append((arrival, cmd))
                        continue
                    due += 1
                    if self._command[i] is None or cmd.k > self._command[i].k:
                        self._command[i] = cmd
                        self._arrived_at[i] = arrival
                        fresher = True
                self._pending_up[i] = keep
                if due:
                    counts = self._up[i]
                    counts.delivered += fresher
                    counts.merged += due - fresher
            cmd = self._command[i]
            if self.alive[i] and cmd is not None and k - self._arrived_at[i] <= self._watchdog:
                u[i] = cmd.v
                self._last_cmd[i] = cmd.k
            else:
                self._last_cmd[i] = -1
        for i in self.model.apply(u):
            self.rejected.add("cmd", "non-finite-position")
            self._last_cmd[i] = -1
        if not self.moved:
            self.moved = any(v != (0.0, 0.0) for v in u)

    def lose(self, agent: int) -> None:
        """Agent ``agent`` is gone: its rover stops until it rejoins."""
        self.alive[agent] = False
        self._pending_up[agent] = []
        self._pending_down[agent] = []
        self._command[agent] = None

    def rejoin(self, agent: int) -> None:
        """A lost agent is back (a restarted process): it gets readings from the next step."""
        self.alive[agent] = True

    @property
    def all_lost(self) -> bool:
        return not any(self.alive)

    def summary(self, outcome: str, steps: int, run_seconds: float | None) -> dict[str, Any]:
        """The fields of the world's ``summary`` that the engine knows (docs/protocol.md)."""
        out = {
            "outcome": outcome,
            "steps": steps,
            "planned": self.config.steps,
            "lost": [i for i, alive in enumerate(self.alive) if not alive],
            "rejected": self.rejected.as_dict(),
            "links": self.link_stats.as_dict(),
            "run_seconds": None if run_seconds is None else round(run_seconds, 6),
            "moved": self.moved,
            "clock": self.config.clock,
        }
        if self.model.sensors.max_range is not None:
            out["sensors"] = self.sensor_counts()
        if self.controller_errors:
            out["controller_errors"] = {
                str(i): detail for i, detail in sorted(self.controller_errors.items())
            }
        return out

    def controller_error(self, agent: int, detail: str) -> None:
        """Agent ``agent``'s controller failed (its controller-error event): its rover is
        stopped; the summary names it. The first report of an agent counts."""
        if 0 <= agent < self.n_agents:
            self.controller_errors.setdefault(agent, detail)

    def sensor_counts(self) -> dict[str, Any]:
        """Readings lost beyond the sensors' range: ``lost`` (no reading sent) and
        ``prev_lost`` (rel_prev sent as nil), in total and per agent."""
        lost, prev = self.model.lost_readings, self.model.lost_prev
        return {
            "lost": sum(lost),
            "prev_lost": sum(prev),
            "per_agent": {
                str(i): {"lost": lost[i], "prev_lost": prev[i]} for i in range(len(lost))
            },
        }
