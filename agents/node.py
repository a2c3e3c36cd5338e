"""The agent node: one rover's controller on the bus (docs/protocol.md and docs/configuration.md).

It subscribes to its ``sensor`` key, answers every reading fresher than the last
(and not implausibly far ahead of it, see STEP_WINDOW) with a ``cmd`` and a
``telemetry`` message, holds a liveliness token, and
stops on SIGINT or SIGTERM or when the world's token goes after its ``run-end`` (one
that goes before it is waited for: WorldWatch). Exit status: 0, 1 bus error, 2 not this
run's agent (no such index, or a --config that is not the world's: EXIT_WRONG_RUN), 3 no
world (EXIT_NO_WORLD), 4 its index taken (EXIT_ID_TAKEN). Nothing here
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
from dataclasses import dataclass, replace

import zenoh

from agents.errors import AgentsError
from agents.plugin import PluginController, create_controller, plugin_of
from agents.runconfig import RunConfig, config_difference
from agents.window import STEP_WINDOW, StepWindow
from bus import keys
from bus.callbacks import direct
from bus.errors import BusError, MessageError
from bus.messages import Event, Sensor
from bus.session import BusConfig, SessionError, describe, node_zid, open_session
from bus.shell import DropCounts, fetch_run_config, log, open_when_ready, reliable_publisher
from bus.stopflag import StopFlag, Stopped


@dataclass(frozen=True)
class AgentNodeConfig:
    agent: int
    run: str
    bus: BusConfig
    run_config: RunConfig | None = None  # None: ask the world's world/run
    wait: float = 30.0  # seconds to wait for the hub and the world
    controller: str | None = None  # where this host has the run's plug-in (default: its ref)


EXIT_WRONG_RUN = 2  # not this run's agent: no such index, or another configuration
REPORT_EVERY = 1.0  # seconds: agent-drops events at most this often while drops come
EXIT_DONE, EXIT_NO_WORLD = 0, 3  # the run ended (or a stop came); the world was lost
EXIT_ID_TAKEN = 4  # another process holds this agent's index (its node id)
# seconds an agent whose node id the hub refuses keeps trying before it tells the world and
# gives up: more than a link lease (10 s), so that a restarted agent outlasts the transport
# of a predecessor that froze before it died
ID_TAKEN_WAIT = 12.0
# seconds an agent with --config waits for the world's world/run to compare it with: the
# emulated world answers at once; a rover's driver, which need not, costs this much
CONFIG_CHECK_WAIT = 3.0


def open_agent_session(
    cfg: AgentNodeConfig, stop: StopFlag, waiting: Callable[[str], None]
) -> zenoh.Session | None:
    """The agent's session with its node id; None when the hub refuses the id for
    ID_TAKEN_WAIT seconds while it admits a session without it (another process is this
    agent): the world is told (keys.claim) before None is returned. SessionError after
    ``cfg.wait`` seconds without a hub."""
    bus = replace(cfg.bus, zid=node_zid(cfg.run, f"agent-{cfg.agent}"))
    deadline = time.monotonic() + cfg.wait
    taken_since: float | None = None
    told = False
    while True:
        try:
            return open_when_ready(bus, 0.0, stop)  # one try
        except SessionError as exc:
            now = time.monotonic()
            try:
                probe = open_session(cfg.bus)  # a random id: does the hub listen?
            except SessionError:
                probe = None
            if probe is None:
                taken_since = None
                if now >= deadline:
                    where = " ".join(cfg.bus.connect) or describe(cfg.bus)
                    raise SessionError(
                        f"cannot connect to {where} within {cfg.wait:g} s (is the world "
                        f"running?): {exc.reason}",
                        exc.reason,
                    ) from None
                if not told:
                    told = True
                    waiting(f"waiting for the bus ({describe(cfg.bus)}), up to {cfg.wait:g} s")
            else:
                with probe:
                    taken_since = now if taken_since is None else taken_since
                    if now - taken_since >= ID_TAKEN_WAIT:
                        key = keys.claim(cfg.run, cfg.agent)
                        replies = list(probe.get(key, timeout=5.0))
                        heard = "the world counted it" if replies else "no world answered"
                        waiting(f"the bus refuses agent {cfg.agent}'s id: another process "
                                f"is agent {cfg.agent} ({heard}); giving up")  # fmt: skip
                        return None
        if stop.wait(0.2):
            raise Stopped(f"waiting for the bus ({describe(cfg.bus)})", stop.signal)


class WorldWatch:
    """What the agent knows of the world: its liveliness token and its ``run-end`` event.

    A token that goes after ``run-end`` is the run's end. One that goes before it is a lost
    link (a frozen or unreachable world, a lease that expired): Zenoh reconnects by
    itself, and the agent waits for the token to come back, at most ``wait`` seconds,
    before it gives up (EXIT_NO_WORLD). It reads no clock: the node passes the time."""

    def __init__(self) -> None:
        self.seen = False  # the token was there once
        self.ended = False  # run-end came
        self.gone_at: float | None = None  # the token went before run-end, at this time
        self._lock = threading.Lock()

    def token(self, present: bool, now: float) -> str | None:
        """The token came (``present``) or went: "end" when it went after run-end, "gone"
        before it, "back" when it came back after that."""
        with self._lock:
            if present:
                back = self.gone_at is not None
                self.seen, self.gone_at = True, None
                return "back" if back else None
            if self.seen and self.gone_at is None:
                self.gone_at = now
                return "end" if self.ended else "gone"
            return None

    def on_event(self, sample: zenoh.Sample) -> None:
        try:
            kind = Event.decode(sample.payload.to_bytes()).kind
        except MessageError:
            return
        if kind == "run-end":
            with self._lock:
                self.ended = True

    def verdict(self, now: float, start: float, wait: float) -> tuple[int, str] | None:
        """None while the agent goes on; else its exit status and why it stops."""
        with self._lock:
            if not self.seen:
                if now - start > wait:
                    return EXIT_NO_WORLD, f"no world within {wait:g} s"
                return None
            if self.gone_at is None:
                return None
            if self.ended:
                return EXIT_DONE, "the run has ended: stopping"
            if now - self.gone_at > wait:
                return EXIT_NO_WORLD, (
                    f"the world's token stayed away {wait:g} s before its run-end: giving up"
                )
            return None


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


def world_difference(session: zenoh.Session, cfg: AgentNodeConfig, stop: StopFlag) -> str | None:
    """How ``cfg.run_config`` differs from the configuration the world answers on
    ``world/run``; None where it is the same, or where nothing answers within
    CONFIG_CHECK_WAIT (a rover's driver is a world that need not serve it)."""
    try:
        worlds = fetch_run_config(
            session, cfg.run, min(cfg.wait, CONFIG_CHECK_WAIT), stop, decode=RunConfig.decode
        )
    except Stopped:
        raise
    except BusError:
        return None
    return config_difference(cfg.run_config, worlds, "the world's")


def main(cfg: AgentNodeConfig) -> int:
    name = f"agent {cfg.agent}"
    stop = StopFlag.install()
    status = EXIT_DONE

    def waiting(text: str) -> None:
        log(name, text)

    session = open_agent_session(cfg, stop, waiting)
    if session is None:
        return EXIT_ID_TAKEN
    with session:
        if cfg.run_config is None:
            run_config = fetch_run_config(
                session, cfg.run, cfg.wait, stop, on_wait=waiting, decode=RunConfig.decode
            )
        else:
            run_config = cfg.run_config
            differs = world_difference(session, cfg, stop)
            if differs:  # a changed --config file: not the run the world runs
                log(name, f"refused: --config is not the world's run configuration: {differs}")
                return EXIT_WRONG_RUN
        if cfg.agent >= run_config.n_agents:
            log(name, f"no agent {cfg.agent} in a run of {run_config.n_agents}")
            return EXIT_WRONG_RUN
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
        world = WorldWatch()

        def on_world_token(sample: zenoh.Sample) -> None:
            change = world.token(sample.kind == zenoh.SampleKind.PUT, time.monotonic())
            if change == "gone":
                log(name, f"the world's liveliness token is gone before its run-end: waiting "
                          f"up to {cfg.wait:g} s for it to come back")  # fmt: skip
            elif change == "back":
                log(name, "the world's liveliness token is back: going on")

        watch = session.liveliness().declare_subscriber(
            keys.world_token(cfg.run), on_world_token, history=True
        )
        ends = session.declare_subscriber(keys.event(cfg.run), direct(world.on_event))
        sensor = session.declare_subscriber(keys.sensor(cfg.run, cfg.agent), direct(loop.on_sample))
        # declared last: whoever sees the token knows the subscriber is there
        token = session.liveliness().declare_token(keys.agent_token(cfg.run, cfg.agent))
        start = time.monotonic()
        while not stop.wait(0.2):
            verdict = world.verdict(time.monotonic(), start, cfg.wait)
            if verdict is not None:
                status, text = verdict
                log(name, text)
                break
        sensor.undeclare()
        loop.final_report()
        ends.undeclare()
        watch.undeclare()
        token.undeclare()
    log(
        name,
        f"answered {loop.answered} readings, last k = {loop.last_k}; dropped: {loop.drops}; "
        f"cpu {time.process_time():.2f} s; "
        f"max rss {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.1f} MB",
    )
    return status
