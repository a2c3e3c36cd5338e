"""The world node: the emulated rovers on the bus (docs/protocol.md and docs/configuration.md).

It is the hub of the star: it listens, holds the world's liveliness token,
answers ``world/run``, waits until every agent (and the recorder) is there,
then steps the world. In ``lockstep`` it publishes the readings of step k,
waits for the commands that answer them (at most ``step_timeout``),
integrates, and goes on. In ``realtime`` it ticks at ``rate`` Hz by the wall
clock and applies whatever commands have arrived. An agent whose token goes
away, or that misses the step timeout, is lost: an event is published and
its rover stops; the rest run on. A lost agent whose token comes back (a
restarted process) rejoins. When the recorder's token goes, the run pauses
(at most ``recorder_timeout``) until a recorder is back.

At the end it prints one ``summary <json>`` line and publishes the same JSON
as a ``run-summary`` event before ``run-end``. Exit status: 0 complete, 1 bus
error or not ready, 3 recorder lost or every agent lost, 130/143 stopped by
SIGINT/SIGTERM.

    python -m world --config run.json --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from dataclasses import dataclass, replace

import zenoh

from agents.runconfig import RunConfig
from bus import keys
from bus.callbacks import direct
from bus.cli import print_quietly
from bus.errors import BusError, MessageError
from bus.messages import CmdVel, Command, Event, Flushed
from bus.session import GUEST, BusConfig, Guard, node_zid, open_session
from bus.shell import log, reliable_publisher
from bus.signing import Signer, secret_from_env
from bus.stopflag import StopFlag, signal_status
from world.engine import StepEngine
from world.realtime import RealtimeClock
from world.robots import RobotPoses, early_velocity
from world.stats import Rejections, nearest_rank, step_ms, tick_stats
from world.stdout import PAUSED, READY, RESUMED, step_line, summary_line

NAME = "world"
STEP_PRIORITY = 10  # SCHED_FIFO priority of the step thread, where the system allows it
STALL_LIMIT = 30.0  # seconds a lockstep step waits on a slow bus before agents time out
PROGRESS_POLL = 0.05  # seconds between looks at a step's answers while it waits
DROPS_INTERVAL = 1.0  # seconds between two world-drops events, at most
PAUSE_POLL = 0.1  # seconds between looks for stop while paused

EXIT_COMPLETE, EXIT_BUS, EXIT_FAILED = 0, 1, 3


def _step_thread_priority() -> None:
    """The step thread is the run's critical path (a late tick, a lockstep step that waits
    for the CPU): it asks for a real-time priority (SCHED_FIFO, as robot control loops do),
    else stays as it is, and says so. It blocks between steps, so it starves no one."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(STEP_PRIORITY))
    except (OSError, AttributeError) as exc:
        log(NAME, f"step thread at normal priority: SCHED_FIFO refused ({exc})")


def step_time_summary(seconds: list[float]) -> str:
    """``p50 X ms p99 Y ms max Z ms`` of a run's step times (nearest rank)."""
    ordered = sorted(seconds)
    p50, p99 = nearest_rank(ordered, 0.5) * 1e3, nearest_rank(ordered, 0.99) * 1e3
    return f"p50 {p50:.2f} ms p99 {p99:.2f} ms max {ordered[-1] * 1e3:.2f} ms"


def exit_status(outcome: str, signum: int | None) -> int:
    """The world's exit status for a run's outcome (docs/protocol.md)."""
    if outcome == "complete":
        return EXIT_COMPLETE
    if outcome == "stopped":
        return signal_status(signum)
    if outcome in ("recorder-lost", "all-agents-lost"):
        return EXIT_FAILED
    return EXIT_BUS


@dataclass(frozen=True)
class WorldNodeConfig:
    run_config: RunConfig
    bus: BusConfig
    ready_timeout: float = 30.0  # seconds to wait for every agent before step 0
    wait_for_recorder: bool = True
    progress: bool = True  # print "step k/K" lines on stdout for the launcher
    recorder_timeout: float = 10.0  # seconds a run waits, paused, for a lost recorder
    # lockstep: steps the world may run ahead of what the recorder has flushed to disk
    recorder_lead: int = 500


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

    def command_callback(self, agent: int):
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


class WorldNode:
    def on_event(self, sample: zenoh.Sample) -> None:
        """An agent's controller-error event: the summary names the agent and the fault
        (other events, the world's own among them, are the recorder's)."""
        try:
            event = Event.decode(sample.payload.to_bytes())
        except MessageError:
            return  # the recorder counts it
        if event.kind == "controller-error" and event.agent is not None:
            self.engine.controller_error(event.agent, event.detail[:300])

    def __init__(self, cfg: WorldNodeConfig, session: zenoh.Session, stop: StopFlag) -> None:
        self.cfg = cfg
        self.config = cfg.run_config
        self.session = session
        self.stop = stop
        run = self.config.run_id
        self.engine = StepEngine(self.config)
        self.inbox = Inbox(
            self.config.n_agents, self.config.clock == "lockstep", self.engine.rejected
        )
        secret = secret_from_env()
        self.signer = Signer(secret) if secret is not None else None
        self.state_key, self.event_key = keys.world_state(run), keys.event(run)
        self.run_key = keys.world_run(run)
        self.run_payload = self.config.encode()
        self.state_pub = reliable_publisher(session, self.state_key)
        self.event_pub = reliable_publisher(session, self.event_key)
        self.sensor_pubs = [
            reliable_publisher(session, keys.sensor(run, i)) for i in range(self.config.n_agents)
        ]
        self.lost: set[int] = set()
        self.losses: list[dict] = []  # every loss: agent, step, kind, the step it rejoined at
        self.refused: dict[int, int] = {}  # agent: second processes refused its index
        self._refused_lock = threading.Lock()
        self._last_progress = 0.0
        self.final_time: float | None = None  # realtime: the run-clock time of the last tick
        self.steps_done = 0  # steps integrated: the final state is state(steps_done)
        self.step_seconds: list[float] = []  # lockstep: wall time of each step, as the world saw it
        self.tick_starts: list[float] = []  # realtime: run-clock time each tick started
        self.last_state_k = -1
        self.outcome = "complete"
        self.started_at: float | None = None  # monotonic time of step 0
        self.ended_at: float | None = None  # monotonic time of the last step
        self.paused_seconds = 0.0
        self._drops_reported = (0, -DROPS_INTERVAL)  # (total, monotonic time) of the last event
        self.t0 = time.monotonic()  # realtime: monotonic time of tick 0
        # real rovers (docs/protocol.md#writing-a-rover-driver): their poses in, their cmd_vel out
        self.robots = tuple(self.config.robots)
        self.poses = RobotPoses(self.robots, self.config.scale, self.engine.rejected)
        self.cmd_vel_pubs = {
            i: reliable_publisher(session, keys.cmd_vel(run, i)) for i in self.robots
        }
        self.cmd_vel_sent = dict.fromkeys(self.robots, -math.inf)  # monotonic time
        self.placed: dict[int, float] = {}  # the heading (rad) last set into the engine
        self.early: dict[int, int] = {}  # realtime: the command k last driven on arrival
        # realtime, ideal uplinks: a real rover drives its command as it arrives (see
        # drive_early), so that it is where the tick puts it one tick later, as an
        # emulated rover is
        self.drive_on_arrival = (
            bool(self.robots) and self.config.clock == "realtime" and self.engine.links is None
        )
        if self.drive_on_arrival:
            self.inbox.wake = frozenset(self.robots)

    # --- publishing ---------------------------------------------------------------------

    def attachment(self, key: str, payload: bytes) -> bytes | None:
        return None if self.signer is None else self.signer.sign(key, payload)

    def event(self, kind: str, k: int, agent: int | None = None, detail: str = "") -> None:
        payload = Event(kind=kind, k=k, agent=agent, detail=detail).encode()
        self.event_pub.put(payload, attachment=self.attachment(self.event_key, payload))
        if agent is not None:
            log(NAME, f"step {k}: {kind} agent {agent} {detail}")

    def publish_state(self, k: int, t: float | None = None) -> None:
        payload = self.engine.state(k, t).encode()
        self.state_pub.put(payload, attachment=self.attachment(self.state_key, payload))
        self.last_state_k = k

    def publish_reading(self, agent: int, reading) -> None:
        self.inbox.sent(agent, reading.k)
        self.sensor_pubs[agent].put(reading.encode())

    def reply_run(self, query: zenoh.Query) -> None:
        payload = self.run_payload
        query.reply(self.run_key, payload, attachment=self.attachment(self.run_key, payload))

    def on_claim(self, query: zenoh.Query) -> None:
        """A process that Zenoh refused agent i's node id (another holds it) says so: it is
        counted, named in an event and in the summary, and told."""
        tail = str(query.key_expr).split("/")
        agent = int(tail[-2]) if len(tail) > 2 and tail[-2].isdecimal() else -1
        if not 0 <= agent < self.config.n_agents:
            self.engine.rejected.add("claim", "unknown-agent")
            return
        with self._refused_lock:
            self.refused[agent] = self.refused.get(agent, 0) + 1
        k = max(self.steps_done, 0)
        self.event("agent-refused", k, agent, "a second process claimed this index: refused")
        query.reply(query.key_expr, b"refused")

    def progress(self, k: int, force: bool = False) -> None:
        now = time.monotonic()
        if self.cfg.progress and (force or now - self._last_progress > 0.25):
            self._last_progress = now
            print_quietly(step_line(k, self.config.steps))

    def report_drops(self, k: int, final: bool = False) -> None:
        """A ``world-drops`` event with every count so far: at most once a second, and once
        at the end if anything was rejected."""
        total = self.engine.rejected.total
        last_total, last_time = self._drops_reported
        now = time.monotonic()
        if total == 0 or (not final and (total == last_total or now - last_time < DROPS_INTERVAL)):
            return
        self._drops_reported = (total, now)
        self.event("world-drops", k, detail=json.dumps(self.engine.rejected.as_dict()))

    # --- agents and the recorder --------------------------------------------------------

    def wait_until_ready(self) -> bool:
        deadline = time.monotonic() + self.cfg.ready_timeout
        inbox = self.inbox
        with inbox.changed:
            while not self.stop.is_set():
                agents_in = len(inbox.present) == self.config.n_agents
                robots_in = not self.poses.missing(self.robots)
                # the recorder's first report: its log's header is on disk
                recorder_in = inbox.recorder and inbox.flush_reports
                if agents_in and robots_in and (recorder_in or not self.cfg.wait_for_recorder):
                    inbox.back.clear()
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(set(range(self.config.n_agents)) - inbox.present)
                    no_pose = self.poses.missing(self.robots)
                    log(
                        NAME,
                        f"not ready after {self.cfg.ready_timeout:g} s: agents {missing} "
                        f"missing, recorder {'in' if inbox.recorder else 'missing'}"
                        + (f", no pose from real rovers {no_pose}" if no_pose else ""),
                    )
                    return False
                inbox.changed.wait(min(left, 0.2))
        return False

    def lose(self, agent: int, k: int, kind: str, detail: str) -> None:
        if agent not in self.lost:
            self.lost.add(agent)
            self.losses.append({"agent": agent, "k": k, "kind": kind, "rejoined": None})
            self.engine.lose(agent)
            self.event(kind, k, agent, detail)
            if agent in self.cmd_vel_pubs:
                self.send_cmd_vel(agent, k, 0.0, 0.0)  # a real rover: stop it now

    # --- real rovers --------------------------------------------------------------------

    def run_seconds(self) -> float:
        """Seconds since step 0 on the world's clock (realtime: its run clock)."""
        if self.config.clock == "realtime":
            return max(0.0, self.run_clock())
        return 0.0 if self.started_at is None else time.monotonic() - self.started_at

    def send_cmd_vel(self, agent: int, k: int, v: float, omega: float) -> None:
        self.cmd_vel_pubs[agent].put(CmdVel(k, self.run_seconds(), v, omega).encode())
        self.cmd_vel_sent[agent] = time.monotonic()

    def place_robots(self, k: int) -> None:
        """Each live real rover's freshest pose into the engine, before step k's readings.

        Lockstep waits (at most ``pose_timeout``) for a pose that arrived after the
        rover's last ``cmd_vel``; realtime takes the freshest. A rover without one (in
        realtime: with none for ``pose_timeout``) is lost and stopped."""
        live = [i for i in self.robots if i not in self.lost]
        if not live:
            return
        timeout = self.config.pose_timeout
        if self.config.clock == "lockstep":
            since = {i: self.cmd_vel_sent[i] for i in live}
            late = self.poses.wait_newer(since, timeout, self.stop.is_set)
            if self.stop.is_set():
                return
        else:
            late = self.poses.stale(live, timeout)
        for i in live:
            if i in late:
                self.lose(i, k, "robot-lost", f"no new pose for {timeout:g} s")
                continue
            fix = self.poses.freshest(i)
            self.engine.set_pose(i, fix.x, fix.y, fix.phi)
            self.placed[i] = fix.phi

    def drive_robots(self, k: int) -> None:
        """After step k: each live real rover's velocity command, from the engine's tracker."""
        for i in self.robots:
            if i not in self.lost:
                v, omega = self.engine.velocity_command(i)
                self.send_cmd_vel(i, k, v, omega)

    def drive_early(self, k: int) -> None:
        """Realtime: a real rover's command that answers its latest reading is driven as it
        arrives, with the tracker command the next tick will compute from the same pose
        (world.robots.early_velocity); the tick sends it again. Without this a real rover
        would start each command a tick late, where an emulated one jumps at the tick."""
        with self.inbox.changed:
            latest = {
                i: self.inbox.commands[i][-1][1]
                for i in self.robots
                if self.inbox.commands[i] and i not in self.lost
            }
        for i, cmd in latest.items():
            if self.early.get(i) == cmd.k or i not in self.placed:
                continue
            if cmd.k != self.engine.delivered(i) or self.engine.check(i, cmd) is not None:
                continue
            self.early[i] = cmd.k
            v0, w0 = self.engine.velocity_command(i)
            psi = float(self.engine.model.psi[i])
            v, omega = early_velocity(self.config, psi, self.placed[i], (v0, w0), cmd.v)
            self.send_cmd_vel(i, k, v, omega)

    def stop_robots(self, k: int) -> None:
        """The run is over: a zero cmd_vel to every real rover."""
        for i in self.robots:
            self.send_cmd_vel(i, k, 0.0, 0.0)

    def pace(self, k: int) -> bool:
        """Lockstep with real rovers: step k starts no earlier than k * dt after step 0,
        so that a real rover drives each command for dt, as the tracker planned it.
        False if a stop came."""
        if not self.robots or self.started_at is None:
            return not self.stop.is_set()
        due = self.started_at + self.paused_seconds + k * self.config.dt
        while not self.stop.is_set():
            left = due - time.monotonic()
            if left <= 0:
                return True
            time.sleep(min(left, PAUSE_POLL))
        return False

    def look_at_agents(self, k: int) -> None:
        """Agents whose token went away since the last look are lost; lost ones whose
        token is back rejoin (from this step's reading)."""
        with self.inbox.changed:
            gone, self.inbox.gone = self.inbox.gone, set()
            back, self.inbox.back = self.inbox.back, set()
            back &= self.inbox.present
        for agent in sorted(gone):
            self.lose(agent, k, "agent-lost", "liveliness token gone")
        for agent in sorted(back):
            if agent in self.lost:
                self.lost.discard(agent)
                for loss in self.losses:
                    if loss["agent"] == agent and loss["rejoined"] is None:
                        loss["rejoined"] = k
                self.engine.rejoin(agent)
                self.event("agent-rejoined", k, agent, "liveliness token back")

    def hold_for_recorder(self, k: int) -> bool:
        """Pause while the recorder is gone; False when it stayed away too long (the run
        failed) or a stop came. The time paused is added to ``paused_seconds``."""
        if not self.cfg.wait_for_recorder:
            return True
        inbox = self.inbox
        with inbox.changed:
            if inbox.recorder:
                return True
        began = time.monotonic()
        self.event("recorder-lost", k, detail="recorder token gone: paused")
        print_quietly(PAUSED)
        self.stop_robots(k)  # real rovers stand still while nothing records them
        log(NAME, f"step {k}: recorder lost; paused for at most {self.cfg.recorder_timeout:g} s")
        deadline = began + self.cfg.recorder_timeout
        with inbox.changed:
            while not inbox.recorder and not self.stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                inbox.changed.wait(min(left, PAUSE_POLL))
            back = inbox.recorder
        paused = time.monotonic() - began
        self.paused_seconds += paused
        if self.stop.is_set():
            return False
        if not back:
            self.outcome = "recorder-lost"
            log(NAME, f"step {k}: no recorder for {self.cfg.recorder_timeout:g} s: run failed")
            return False
        self.event("recorder-back", k, detail=f"paused {paused:.2f} s at step {k}")
        print_quietly(RESUMED)
        log(NAME, f"step {k}: a recorder is back after {paused:.2f} s; resumed")
        return True

    def keep_recorder_lead(self, k: int) -> bool:
        """Lockstep: wait before step k while it would be more than ``recorder_lead`` steps
        ahead of what the recorder has flushed (or of the step before it came, -1 at the
        start), so that a killed recorder loses at most that many steps. False if a stop
        came (the caller holds for a recorder that went meanwhile), or if the recorder's
        flushed step stood still for ``recorder_timeout`` (a recorder that is there but
        does not record: the run fails as for a lost one)."""
        inbox, lead = self.inbox, self.cfg.recorder_lead
        with inbox.changed:
            if inbox.recorder_new:
                inbox.recorder_new, inbox.recorder_base = False, k
            flushed, deadline = inbox.flushed, time.monotonic() + self.cfg.recorder_timeout
            while (
                inbox.recorder
                and k - max(inbox.flushed, inbox.recorder_base - 1) > lead
                and not self.stop.is_set()
            ):
                if inbox.flushed != flushed:
                    flushed, deadline = inbox.flushed, time.monotonic() + self.cfg.recorder_timeout
                elif time.monotonic() >= deadline:
                    break
                inbox.changed.wait(PAUSE_POLL)
            else:
                return not self.stop.is_set()
        self.outcome = "recorder-lost"  # the event outside the lock: a put may wait
        detail = f"no flush past step {flushed} in {self.cfg.recorder_timeout:g} s"
        self.event("recorder-lost", k, detail=f"recorder stuck: {detail}")
        log(NAME, f"step {k}: recorder stuck, {detail}: run failed")
        return False

    # --- the two clocks -----------------------------------------------------------------

    def lockstep(self) -> None:
        engine, inbox = self.engine, self.inbox
        step_timeout = self.config.step_timeout
        step_end = time.monotonic()
        for k in range(self.config.steps):
            if self.stop.is_set():
                return
            while self.cfg.wait_for_recorder:  # again if the recorder went while waited for
                if not inbox.recorder:
                    if not self.hold_for_recorder(k):
                        return
                    self.publish_state(k)  # what the returning recorder missed
                    step_end = time.monotonic()
                waited = time.monotonic()
                if not self.keep_recorder_lead(k):
                    return
                step_end += time.monotonic() - waited  # a wait for the disk is no stall
                if inbox.recorder:
                    break
            self.look_at_agents(k)
            if not self.pace(k):
                return
            self.place_robots(k)
            if engine.all_lost:
                self.outcome = "all-agents-lost"
                return
            if self.last_state_k != k:
                self.publish_state(k)
            readings = engine.readings(k)
            expected = {agent: reading.k for agent, reading in readings}
            inbox.expect(expected)
            for agent, reading in readings:
                self.sensor_pubs[agent].put(reading.encode())
            answered = self.await_answers(step_timeout)
            if self.stop.is_set():
                return  # stopped mid-step: the missing commands are not the agents' fault
            now = time.monotonic()
            took, step_end = now - step_end, now  # since the last step's answers: all of it
            self.step_seconds.append(took)
            if took > step_timeout:
                self.event("stall", k, detail=f"step took {took:.1f} s")
                log(NAME, f"step {k} took {took:.1f} s, more than the step timeout")
            self.look_at_agents(k)
            for agent in sorted(expected):
                if agent in answered:
                    engine.command(agent, answered[agent], k)
                elif agent not in self.lost:
                    self.lose(
                        agent,
                        k,
                        "agent-timeout",
                        f"no command for step {expected[agent]} within {step_timeout:g} s",
                    )
            engine.advance(k)
            self.drive_robots(k)
            self.steps_done = k + 1
            self.ended_at = time.monotonic()
            self.report_drops(k)
            self.progress(k)
            if engine.all_lost:
                self.outcome = "all-agents-lost"
                return

    def await_answers(self, step_timeout: float) -> dict[int, Command]:
        """Lockstep: the commands answering this step's readings, by agent.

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

    def realtime(self) -> None:
        """Tick k at k * period of the run clock: apply what has arrived (x(k-1) -> x(k)),
        publish step k. The run clock is monotonic time since t0 with pauses taken out."""
        clock = RealtimeClock(self.engine)
        period = clock.period
        self.t0 = time.monotonic()
        for k in range(self.config.steps + 1):
            if not self._sleep_releasing_readings(clock, k * period, k):
                return
            now = self.run_clock()
            self.tick_starts.append(now)
            if k > 0:
                with self.inbox.changed:
                    arrived = [(a, self.inbox.take(a)) for a in range(self.config.n_agents)]
                floor = (k - 1) * period  # received after the last take (a pause aside)
                for agent, commands in arrived:
                    for received, cmd in commands:
                        clock.command(
                            agent, cmd, max(floor, received - self.t0 - self.paused_seconds)
                        )
                clock.advance(k - 1)
                self.drive_robots(k - 1)
                self.steps_done = k
                self.ended_at = time.monotonic()
            if k == self.config.steps:
                self.final_time = now
                return
            self.look_at_agents(k)
            self.place_robots(k)
            if self.engine.all_lost:
                self.outcome = "all-agents-lost"
                self.final_time = now
                return
            self.publish_state(k, t=now)
            for agent, reading in clock.readings(k, now):
                self.publish_reading(agent, reading)
            self.report_drops(k)
            self.progress(k)

    def run_clock(self) -> float:
        """Realtime: seconds since tick 0, pauses taken out."""
        return time.monotonic() - self.t0 - self.paused_seconds

    def _sleep_releasing_readings(self, clock: RealtimeClock, until: float, k: int) -> bool:
        """Sleep until run-clock time ``until``, publishing delayed readings as they fall
        due, pausing while the recorder is gone; False when the run must end."""
        while True:
            if self.stop.is_set():
                return False
            if self.cfg.wait_for_recorder and not self.inbox.recorder:
                if not self.hold_for_recorder(k):
                    return False
                if self.last_state_k >= 0:
                    self.publish_state(self.last_state_k, t=self.run_clock())
            due = clock.next_reading_due()
            wake = until if due is None else min(due, until)
            left = wake - self.run_clock()
            if left > 0:
                # short naps: a stop or a lost recorder is seen within PAUSE_POLL
                if self.drive_on_arrival:
                    with self.inbox.changed:
                        self.inbox.changed.wait(min(left, PAUSE_POLL))
                    self.drive_early(max(k - 1, 0))
                else:
                    time.sleep(min(left, PAUSE_POLL))
                if self.run_clock() < wake:
                    continue
            if due is None or due > until:
                return True
            for agent, reading in clock.due_readings(self.run_clock()):
                self.publish_reading(agent, reading)

    # --- the run ------------------------------------------------------------------------

    def summary(self) -> dict:
        run_seconds = None
        if self.started_at is not None and self.ended_at is not None:
            run_seconds = self.ended_at - self.started_at
        out = self.engine.summary(self.outcome, self.steps_done, run_seconds)
        out["paused_seconds"] = round(self.paused_seconds, 6)
        self.add_losses(out)
        if self.config.clock == "lockstep":
            out["step_ms"] = step_ms(self.step_seconds)
        else:
            out["ticks"] = tick_stats(self.tick_starts, 1.0 / self.config.rate, 0.0)
        return out

    def logged_summary(self) -> dict:
        """The summary as the log keeps it: in lockstep without the wall-clock figures, as
        the in-process runner logs it, so that two runs of one configuration log the same
        bytes; the ``summary`` line on stdout keeps them."""
        if self.config.clock != "lockstep":
            return self.summary()
        return self.add_losses(self.engine.summary(self.outcome, self.steps_done, None))

    def add_losses(self, out: dict) -> dict:
        """``losses`` where the world lost an agent, ``refused`` where it refused a second
        process claiming an agent's index (a clean run's summary has neither)."""
        if self.losses:
            out["losses"] = [dict(loss) for loss in self.losses]
        with self._refused_lock:
            if self.refused:
                out["refused"] = {str(i): n for i, n in sorted(self.refused.items())}
        return out

    def finish(self) -> None:
        """The final state, the drop counts, ``run-summary``, ``run-end`` and the summary line."""
        steps = self.steps_done
        self.stop_robots(steps)
        if self.last_state_k < steps:
            t = self.final_time
            if t is None and self.config.clock == "realtime" and self.started_at is not None:
                t = self.run_clock()  # stopped between ticks
            self.publish_state(steps, t=t)
        self.report_drops(steps, final=True)
        summary = self.summary()
        self.event("run-summary", steps, detail=json.dumps(self.logged_summary(), sort_keys=True))
        stopped = " (stopped)" if self.outcome == "stopped" else ""
        self.event("run-end", steps, detail=f"lost {sorted(self.lost)}{stopped}")
        if self.started_at is not None:
            self.progress(steps, force=True)
        print_quietly(summary_line(summary))
        log(
            NAME,
            f"run {self.config.run_id} ended: {self.outcome}; lost agents {sorted(self.lost)}; "
            f"rejected messages: {self.engine.rejected}; cpu {time.process_time():.2f} s",
        )
        if self.step_seconds:
            log(NAME, f"step times: {step_time_summary(self.step_seconds)}")
        ticks = summary.get("ticks")
        if ticks:
            log(NAME, f"ticks: {json.dumps(ticks)}")

    def run(self) -> int:
        if not self.wait_until_ready():
            self.outcome = "stopped" if self.stop.is_set() else "not-ready"
            print_quietly(summary_line(self.summary()))
            return exit_status(self.outcome, self.stop.signal)
        print_quietly(READY)
        payload = self.run_payload
        self.session.put(self.run_key, payload, attachment=self.attachment(self.run_key, payload))
        self.event("run-start", 0, detail=self.config.clock)
        _step_thread_priority()
        self.started_at = time.monotonic()
        if self.config.clock == "lockstep":
            self.lockstep()
        else:
            self.realtime()
        if self.stop.is_set():
            self.outcome = "stopped"
        self.finish()
        return exit_status(self.outcome, self.stop.signal)

    def wait_for_recorder_to_finish(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self.inbox.changed:
            while self.inbox.recorder and time.monotonic() < deadline:
                self.inbox.changed.wait(deadline - time.monotonic())


def node_bus(cfg: WorldNodeConfig) -> BusConfig:
    """The world's session: its node id and, where it is the hub (it listens), the Guard of
    the run's nodes against every other client (docs/architecture.md, Isolation)."""
    config, bus = cfg.run_config, cfg.bus
    run = config.run_id
    bus = replace(bus, zid=node_zid(run, "world"))
    if not bus.listen:
        return bus
    nodes = [
        node_zid(run, "recorder"),
        node_zid(run, GUEST),
        *(node_zid(run, f"agent-{i}") for i in range(config.n_agents)),
    ]
    guard = Guard(
        nodes=tuple(nodes),
        protected=(keys.everything(run),),
        open_puts=tuple(keys.pose(run, i) for i in config.robots),
        admission=bus.config_file is None,  # a Zenoh config file keeps its access control
    )
    return replace(bus, guard=guard)


def main(cfg: WorldNodeConfig) -> int:
    stop = StopFlag.install()
    run = cfg.run_config.run_id
    with open_session(node_bus(cfg)) as session:
        node = WorldNode(cfg, session, stop)
        inbox = node.inbox
        queryable = session.declare_queryable(keys.world_run(run), node.reply_run)
        claims = session.declare_queryable(keys.claims(run), node.on_claim)
        subscribers = [
            *(
                session.declare_subscriber(keys.cmd(run, i), direct(inbox.command_callback(i)))
                for i in range(cfg.run_config.n_agents)
            ),
            session.liveliness().declare_subscriber(
                keys.agent_tokens(run), inbox.on_agent_token, history=True
            ),
            session.liveliness().declare_subscriber(
                keys.recorder_token(run), inbox.on_recorder_token, history=True
            ),
            session.declare_subscriber(keys.recorder_flushed(run), inbox.on_flushed),
            session.declare_subscriber(keys.event(run), node.on_event),
            *(
                session.declare_subscriber(keys.pose(run, i), direct(node.poses.callback(i)))
                for i in cfg.run_config.robots
            ),
        ]
        token = session.liveliness().declare_token(keys.world_token(run))
        try:
            status = node.run()
            if node.started_at is not None and node.outcome != "recorder-lost":
                node.wait_for_recorder_to_finish(timeout=5.0)
        finally:
            token.undeclare()
            for sub in subscribers:
                sub.undeclare()
            claims.undeclare()
            queryable.undeclare()
    return status
