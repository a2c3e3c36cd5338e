"""The world node's outbox: every put the world makes on the run's keys (signed where the
run is), and its progress lines to the launcher."""

from __future__ import annotations

import json
import time

import zenoh

from agents.runconfig import RunConfig
from bus import keys
from bus.cli import print_quietly
from bus.messages import Event, Sensor, WorldState
from bus.shell import log, reliable_publisher
from bus.signing import Signer, secret_from_env
from world.node.config import NAME
from world.stats import Rejections
from world.stdout import step_line

DROPS_INTERVAL = 1.0  # seconds between two world-drops events, at most
PROGRESS_INTERVAL = 0.25  # seconds between two "step k/K" lines, at least


class Outbox:
    """The world's publishers: the state, each agent's readings, the events and the run
    configuration (``world/run``, put at the start and answered to queries)."""

    def __init__(
        self, session: zenoh.Session, config: RunConfig, rejected: Rejections, *, progress: bool
    ) -> None:
        run = config.run_id
        self.session = session
        self.steps = config.steps
        self.rejected = rejected
        self.progress_lines = progress
        secret = secret_from_env()
        self.signer = Signer(secret) if secret is not None else None
        self.state_key, self.event_key = keys.world_state(run), keys.event(run)
        self.run_key = keys.world_run(run)
        self.run_payload = config.encode()
        self.state_pub = reliable_publisher(session, self.state_key)
        self.event_pub = reliable_publisher(session, self.event_key)
        self.sensor_pubs = [
            reliable_publisher(session, keys.sensor(run, i)) for i in range(config.n_agents)
        ]
        self.last_state_k = -1  # the step of the last state published
        self._last_progress = 0.0
        self._drops_reported = (0, -DROPS_INTERVAL)  # (total, monotonic time) of the last event

    def attachment(self, key: str, payload: bytes) -> bytes | None:
        """The signature of ``payload`` on ``key``, where the run signs its messages."""
        return None if self.signer is None else self.signer.sign(key, payload)

    def event(self, kind: str, k: int, agent: int | None = None, detail: str = "") -> None:
        """An event of the world's; one about an agent is also a line of its log."""
        payload = Event(kind=kind, k=k, agent=agent, detail=detail).encode()
        self.event_pub.put(payload, attachment=self.attachment(self.event_key, payload))
        if agent is not None:
            log(NAME, f"step {k}: {kind} agent {agent} {detail}")

    def state(self, state: WorldState) -> None:
        """Publish the world state."""
        payload = state.encode()
        self.state_pub.put(payload, attachment=self.attachment(self.state_key, payload))
        self.last_state_k = state.k

    def reading(self, agent: int, reading: Sensor) -> None:
        """Publish ``agent``'s reading (the inbox has been told it is on its way)."""
        self.sensor_pubs[agent].put(reading.encode())

    def put_run(self) -> None:
        """The run configuration on ``world/run``, as the run starts."""
        payload = self.run_payload
        self.session.put(self.run_key, payload, attachment=self.attachment(self.run_key, payload))

    def reply_run(self, query: zenoh.Query) -> None:
        """The ``world/run`` queryable: the run configuration."""
        payload = self.run_payload
        query.reply(self.run_key, payload, attachment=self.attachment(self.run_key, payload))

    def progress(self, k: int, force: bool = False) -> None:
        """A ``step k/K`` line for the launcher, at most four a second unless ``force``."""
        now = time.monotonic()
        if self.progress_lines and (force or now - self._last_progress > PROGRESS_INTERVAL):
            self._last_progress = now
            print_quietly(step_line(k, self.steps))

    def report_drops(self, k: int, final: bool = False) -> None:
        """A ``world-drops`` event with every count so far: at most once a second, and once
        at the end if anything was rejected."""
        total = self.rejected.total
        last_total, last_time = self._drops_reported
        now = time.monotonic()
        if total == 0 or (not final and (total == last_total or now - last_time < DROPS_INTERVAL)):
            return
        self._drops_reported = (total, now)
        self.event("world-drops", k, detail=json.dumps(self.rejected.as_dict()))
