"""The world node's shell: ``WorldNode`` composes the parts (inbox, outbox, presence,
real rovers, recorder gate, a clock), runs them and ends the run; ``main`` opens the
session and declares what the parts listen to."""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace

import zenoh

from bus import keys
from bus.callbacks import direct
from bus.cli import print_quietly
from bus.session import GUEST, BusConfig, Guard, node_zid, open_session
from bus.shell import log
from bus.stopflag import StopFlag, signal_status
from world.engine import StepEngine
from world.node.clocks import Clock, Lockstep, Parts, Realtime
from world.node.config import NAME, RunStatus, WorldNodeConfig
from world.node.inbox import Inbox
from world.node.outbox import Outbox
from world.node.presence import Presence
from world.node.recorder_gate import RecorderGate
from world.node.rovers import RealRovers
from world.stdout import READY, summary_line

STEP_PRIORITY = 10  # SCHED_FIFO priority of the step thread, where the system allows it
EXIT_COMPLETE, EXIT_BUS, EXIT_FAILED = 0, 1, 3


def _step_thread_priority() -> None:
    """The step thread is the run's critical path (a late tick, a lockstep step that waits
    for the CPU): it asks for a real-time priority (SCHED_FIFO, as robot control loops do),
    else stays as it is, and says so. It blocks between steps, so it starves no one."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(STEP_PRIORITY))
    except (OSError, AttributeError) as exc:
        log(NAME, f"step thread at normal priority: SCHED_FIFO refused ({exc})")


def exit_status(outcome: str, signum: int | None) -> int:
    """The world's exit status for a run's outcome (docs/protocol.md)."""
    if outcome == "complete":
        return EXIT_COMPLETE
    if outcome == "stopped":
        return signal_status(signum)
    if outcome in ("recorder-lost", "all-agents-lost"):
        return EXIT_FAILED
    return EXIT_BUS


class WorldNode:
    """One run of the world on an open session: wait for the nodes, step, finish."""

    def __init__(self, cfg: WorldNodeConfig, session: zenoh.Session, stop: StopFlag) -> None:
        self.cfg = cfg
        self.config = config = cfg.run_config
        self.session = session
        self.stop = stop
        self.engine = engine = StepEngine(config)
        self.status = status = RunStatus(realtime=config.clock == "realtime")
        self.inbox = inbox = Inbox(config.n_agents, config.clock == "lockstep", engine.rejected)
        self.outbox = outbox = Outbox(session, config, engine.rejected, progress=cfg.progress)
        self.rovers = rovers = RealRovers(session, config, engine, status, stop)
        if rovers.drive_on_arrival:
            inbox.wake = frozenset(rovers.robots)
        self.presence = presence = Presence(engine, inbox, outbox, rovers, status, stop)
        self.gate = gate = RecorderGate(
            inbox,
            outbox,
            rovers,
            status,
            stop,
            enabled=cfg.wait_for_recorder,
            timeout=cfg.recorder_timeout,
            lead=cfg.recorder_lead,
        )
        parts = Parts(config, engine, inbox, outbox, presence, rovers, gate, status, stop)
        self.clock: Clock = (
            Lockstep(parts, cfg.pace) if config.clock == "lockstep" else Realtime(parts)
        )

    def summary(self) -> dict:
        """The world's summary (docs/protocol.md#the-run-summary), its wall-clock figures
        included."""
        status = self.status
        run_seconds = None
        if status.started_at is not None and status.ended_at is not None:
            run_seconds = status.ended_at - status.started_at
        out = self.engine.summary(status.outcome, status.steps_done, run_seconds)
        out["paused_seconds"] = round(status.paused_seconds, 6)
        self.presence.add_losses(out)
        out.update(self.clock.figures())
        return out

    def logged_summary(self) -> dict:
        """The summary as the log keeps it: in lockstep without the wall-clock figures, as
        the in-process runner logs it, so that two runs of one configuration log the same
        bytes; the ``summary`` line on stdout keeps them."""
        if self.config.clock != "lockstep":
            return self.summary()
        status = self.status
        return self.presence.add_losses(
            self.engine.summary(status.outcome, status.steps_done, None)
        )

    def finish(self) -> None:
        """The final state, the drop counts, ``run-summary``, ``run-end`` and the summary line."""
        status, outbox = self.status, self.outbox
        steps = status.steps_done
        self.rovers.stop_all(steps)
        if outbox.last_state_k < steps:
            t = self.clock.final_time
            if t is None and status.realtime and status.started_at is not None:
                t = status.run_clock()  # stopped between ticks
            outbox.state(self.engine.state(steps, t=t))
        outbox.report_drops(steps, final=True)
        summary = self.summary()
        logged = json.dumps(self.logged_summary(), sort_keys=True)
        outbox.event("run-summary", steps, detail=logged)
        lost = sorted(self.presence.lost)
        stopped = " (stopped)" if status.outcome == "stopped" else ""
        outbox.event("run-end", steps, detail=f"lost {lost}{stopped}")
        if status.started_at is not None:
            outbox.progress(steps, force=True)
        print_quietly(summary_line(summary))
        log(
            NAME,
            f"run {self.config.run_id} ended: {status.outcome}; lost agents {lost}; "
            f"rejected messages: {self.engine.rejected}; cpu {time.process_time():.2f} s",
        )
        figures = self.clock.describe()
        if figures is not None:
            log(NAME, figures)

    def run(self) -> int:
        """The whole run; the world's exit status."""
        status = self.status
        if not self.presence.wait_until_ready(self.cfg.ready_timeout, self.cfg.wait_for_recorder):
            status.outcome = "stopped" if self.stop.is_set() else "not-ready"
            print_quietly(summary_line(self.summary()))
            return exit_status(status.outcome, self.stop.signal)
        print_quietly(READY)
        self.outbox.put_run()
        self.outbox.event("run-start", 0, detail=self.config.clock)
        _step_thread_priority()
        status.started_at = time.monotonic()
        self.clock.run()
        if self.stop.is_set():
            status.outcome = "stopped"
        self.finish()
        return exit_status(status.outcome, self.stop.signal)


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
    """The world node: its session, its subscribers and queryables, the run."""
    stop = StopFlag.install()
    run = cfg.run_config.run_id
    with open_session(node_bus(cfg)) as session:
        node = WorldNode(cfg, session, stop)
        inbox = node.inbox
        queryable = session.declare_queryable(keys.world_run(run), node.outbox.reply_run)
        claims = session.declare_queryable(keys.claims(run), node.presence.on_claim)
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
            session.declare_subscriber(keys.event(run), node.presence.on_event),
            *(
                session.declare_subscriber(keys.pose(run, i), direct(node.rovers.poses.callback(i)))
                for i in cfg.run_config.robots
            ),
        ]
        token = session.liveliness().declare_token(keys.world_token(run))
        try:
            status = node.run()
            if node.status.started_at is not None and node.status.outcome != "recorder-lost":
                node.gate.wait_to_finish(timeout=5.0)
        finally:
            token.undeclare()
            for sub in subscribers:
                sub.undeclare()
            claims.undeclare()
            queryable.undeclare()
    return status
