"""The agent node: one rover's controller on the bus (SPEC sections 8, 9, 11).

It subscribes to its ``sensor`` key, answers every reading fresher than the last
(and not implausibly far ahead of it, see STEP_WINDOW) with a ``cmd`` and a
``telemetry`` message, holds a liveliness token, and
stops on SIGINT or SIGTERM or when the world's token goes away. Nothing here
knows whether the world is emulated: a rover's driver that publishes
``sensor`` and applies ``cmd`` is a world too.

    python -m agents --id 0 --run RUN --connect tcp/127.0.0.1:7447 [--config run.json]
"""

from __future__ import annotations

import json
import math
import resource
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agents.errors import AgentsError
from agents.plugin import PluginController, create_controller, plugin_of
from agents.runconfig import RunConfig
from agents.window import STEP_WINDOW, StepWindow
from bus import keys
from bus.callbacks import direct
from bus.errors import MessageError
from bus.messages import Event, Sensor
from bus.session import BusConfig
from bus.shell import DropCounts, fetch_run_config, log, open_when_ready, reliable_publisher
from bus.stopflag import StopFlag


@dataclass(frozen=True)
class AgentNodeConfig:
    agent: int
    run: str
    bus: BusConfig
    run_config: RunConfig | None = None  # None: ask the world's world/run
    wait: float = 30.0  # seconds to wait for the hub and the world
    controller: str | None = None  # where this host has the run's plug-in (default: its ref)


REPORT_EVERY = 1.0  # seconds: agent-drops events at most this often while drops come


class AgentLoop:
    """What the node does with each reading: in the window only (``agents.window``),
    controller, publish.

    A new loop (last_k = -1, as in a restarted agent) accepts its first reading at any
    step; the controllers compute tau from the reading's k and phase0, so a restarted
    agent rejoins at the right phase.
    """

    def __init__(
        self,
        controller: PluginController,
        cmd: zenoh.Publisher,
        telemetry: zenoh.Publisher,
        report: Callable[[str], None],
        window: int = STEP_WINDOW,
        on_failure: Callable[[str], None] | None = None,
    ) -> None:
        self.controller = controller
        self.cmd = cmd
        self.telemetry = telemetry
        self.report = report  # publishes an agent-drops event with this detail
        self.on_failure = on_failure  # publishes a controller-error event with this detail
        self.failure: str | None = None  # the controller's fault, once reported
        self.drops = DropCounts()
        self._reported_at = -math.inf
        self._reported: dict[str, int] = {}
        self.steps = StepWindow(window)
        self.answered = 0
        self._lock = threading.Lock()

    @property
    def last_k(self) -> int:
        """The step last answered (-1: none yet)."""
        return self.steps.last_k

    def on_sample(self, sample: zenoh.Sample) -> None:
        self.on_payload(sample.payload.to_bytes())

    def on_payload(self, payload: bytes) -> None:
        try:
            reading = Sensor.decode(payload)
        except MessageError as exc:
            self.drop(exc.reason)
            return
        with self._lock:
            refused = self.steps.admit(reading.k)
            if refused == "stale":  # answered already, reordered or repeated
                self.drops.add(refused)
                return
            if refused is not None:
                self.drop(refused)
                return
            try:
                command, telemetry = self.controller(reading)
            except AgentsError:
                self.drop("unusable")
                return
            self.steps.answered(reading.k)
            if self.failure is None and self.controller.failure is not None:
                self.failure = self.controller.failure  # the rover is stopped from now on
                if self.on_failure is not None:
                    self.on_failure(self.failure)
            try:
                # telemetry first: once the world has the command, the step is complete
                self.telemetry.put(telemetry.encode())
                self.cmd.put(command.encode())
            except zenoh.ZError:  # the session is closing under us: the node is stopping
                self.drops.add("session-closed")
                return
            self.answered += 1

    def drop(self, reason: str) -> None:
        """Count a rejected reading; tell the recorder at most once a second."""
        self.drops.add(reason)
        now = time.monotonic()
        if now - self._reported_at >= REPORT_EVERY:
            self._reported_at = now
            self.flush_report()

    def final_report(self) -> None:
        """The counts not reported yet, once no reading comes any more."""
        with self._lock:
            self.flush_report()

    def flush_report(self) -> None:
        """An agent-drops event with the counts since the last one (JSON {reason: n}),
        if there are any: summing every event of an agent gives its totals."""
        counts = self.drops.as_dict()
        new = {r: n - self._reported.get(r, 0) for r, n in counts.items()}
        new = {r: n for r, n in sorted(new.items()) if n > 0}
        if new:
            self._reported = counts
            self.report(json.dumps(new, separators=(",", ":")))


def main(cfg: AgentNodeConfig) -> int:
    name = f"agent {cfg.agent}"
    stop = StopFlag.install()

    def waiting(text: str) -> None:
        log(name, text)

    with open_when_ready(cfg.bus, cfg.wait, stop, on_wait=waiting) as session:
        run_config = cfg.run_config or fetch_run_config(
            session, cfg.run, cfg.wait, stop, on_wait=waiting, decode=RunConfig.decode
        )
        if cfg.agent >= run_config.n_agents:
            log(name, f"no agent {cfg.agent} in a run of {run_config.n_agents}")
            return 2
        try:
            controller = create_controller(
                run_config,
                cfg.agent,
                plugin=plugin_of(run_config, cfg.controller),
                step_timeout=run_config.step_timeout,
            )
        except AgentsError as exc:  # the plug-in is missing, does not load or build
            log(name, str(exc))
            return 1
        events = reliable_publisher(session, keys.event(cfg.run))

        def publish(kind: str, detail: str) -> None:
            event = Event(kind=kind, k=loop.last_k, agent=cfg.agent, detail=detail)
            try:
                events.put(event.encode())
            except zenoh.ZError:  # the session is closing: the counts are in the log line
                pass

        def report(detail: str) -> None:
            publish("agent-drops", detail)

        def failed(detail: str) -> None:
            log(name, f"the controller failed at {detail}: the rover is stopped")
            publish("controller-error", detail)

        loop = AgentLoop(
            controller,
            reliable_publisher(session, keys.cmd(cfg.run, cfg.agent)),
            reliable_publisher(session, keys.telemetry(cfg.run, cfg.agent)),
            report,
            on_failure=failed,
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
        loop.final_report()
        watch.undeclare()
        token.undeclare()
    log(
        name,
        f"answered {loop.answered} readings, last k = {loop.last_k}; dropped: {loop.drops}; "
        f"cpu {time.process_time():.2f} s; "
        f"max rss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.1f} MB",
    )
    return 0
