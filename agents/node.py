"""The agent node: one rover's controller on the bus (SPEC sections 8, 9, 11).

It subscribes to its ``sensor`` key, answers every reading fresher than the
last with a ``cmd`` and a ``telemetry`` message, holds a liveliness token, and
stops on SIGINT or SIGTERM or when the world's token goes away. Nothing here
knows whether the world is emulated: a rover's driver that publishes
``sensor`` and applies ``cmd`` is a world too.

    python -m agents --id 0 --run RUN --connect tcp/127.0.0.1:7447 [--config run.json]
"""

from __future__ import annotations

import math
import resource
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.controllers import Controller, ControllerConfig, agent_rng, create_controller
from agents.errors import AgentsError
from agents.shapes import shape_from_spec
from bus import keys
from bus.errors import MessageError
from bus.messages import Event, Sensor
from bus.runconfig import RunConfig
from bus.session import BusConfig
from bus.shell import (
    DropCounts,
    StopFlag,
    direct,
    fetch_run_config,
    log,
    open_when_ready,
    reliable_publisher,
)


@dataclass(frozen=True)
class AgentNodeConfig:
    agent: int
    run: str
    bus: BusConfig
    run_config: RunConfig | None = None  # None: ask the world's world/run
    wait: float = 30.0  # seconds to wait for the hub and the world


class AgentLoop:
    """What the node does with each reading: freshest only, controller, publish."""

    def __init__(
        self,
        controller: Controller,
        cmd: zenoh.Publisher,
        telemetry: zenoh.Publisher,
        report: Callable[[str], None],
    ) -> None:
        self.controller = controller
        self.cmd = cmd
        self.telemetry = telemetry
        self.report = report  # publishes an agent-drops event
        self.drops = DropCounts()
        self._reported = -math.inf
        self.last_k = -1
        self.answered = 0
        self._lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            reading = Sensor.decode(sample.payload.to_bytes())
        except MessageError as exc:
            self.drop(exc.reason)
            return
        with self._lock:
            if reading.k <= self.last_k:
                self.drops.add("stale")
                return
            try:
                command, telemetry = self.controller(reading)
            except AgentsError:
                self.drop("unusable")
                return
            self.last_k = reading.k
            try:
                # telemetry first: once the world has the command, the step is complete
                self.telemetry.put(telemetry.encode())
                self.cmd.put(command.encode())
            except zenoh.ZError:  # the session is closing under us: the node is stopping
                self.drops.add("session-closed")
                return
            self.answered += 1

    def drop(self, reason: str) -> None:
        """Count a malformed reading; tell the recorder at most once a second."""
        self.drops.add(reason)
        now = time.monotonic()
        if now - self._reported >= 1.0:
            self._reported = now
            self.report(str(self.drops))


def main(cfg: AgentNodeConfig) -> int:
    name = f"agent {cfg.agent}"
    stop = StopFlag.install()
    with open_when_ready(cfg.bus, cfg.wait) as session:
        run_config = cfg.run_config or fetch_run_config(session, cfg.run, cfg.wait)
        if cfg.agent >= run_config.n_agents:
            log(name, f"no agent {cfg.agent} in a run of {run_config.n_agents}")
            return 2
        controller = create_controller(
            ControllerConfig.from_run(run_config),
            shape_from_spec(run_config.shape),
            rng=agent_rng(run_config.seed, cfg.agent),
        )
        events = reliable_publisher(session, keys.event(cfg.run))

        def report(detail: str) -> None:
            events.put(
                Event(kind="agent-drops", k=loop.last_k, agent=cfg.agent, detail=detail).encode()
            )

        loop = AgentLoop(
            controller,
            reliable_publisher(session, keys.cmd(cfg.run, cfg.agent)),
            reliable_publisher(session, keys.telemetry(cfg.run, cfg.agent)),
            report,
        )
        world_seen = threading.Event()

        def on_world_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                world_seen.set()
            elif world_seen.is_set():
                log(name, "the world's liveliness token is gone: stopping")
                stop.set()

        watch = session.liveliness().declare_subscriber(
            keys.world_token(cfg.run), on_world_token, history=True
        )
        sensor = session.declare_subscriber(keys.sensor(cfg.run, cfg.agent), direct(loop.on_sample))
        # declared last: whoever sees the token knows the subscriber is there
        token = session.liveliness().declare_token(keys.agent_token(cfg.run, cfg.agent))
        start = time.monotonic()
        while not stop.wait(0.2):
            if not world_seen.is_set() and time.monotonic() - start > cfg.wait:
                log(name, f"no world on {keys.world_token(cfg.run)} within {cfg.wait:g} s")
                break
        sensor.undeclare()
        watch.undeclare()
        token.undeclare()
    log(
        name,
        f"answered {loop.answered} readings, last k = {loop.last_k}; dropped: {loop.drops}; "
        f"cpu {time.process_time():.2f} s; "
        f"max rss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.1f} MB",
    )
    return 0
