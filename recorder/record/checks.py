"""What the recorder accepts: each message decoded and checked, a bad one rejected
with its key kind and reason, counted, and kept (rate-limited) for a look.

A malformed message, one on a key outside the scheme, or (with a world secret) a world
message without the world's tag is rejected; nothing here writes a log.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

from agents.runconfig import RunConfig
from bus import keys
from bus.errors import BusError, MessageError
from bus.messages import (
    EVENT_KINDS,
    CmdVel,
    Command,
    Event,
    Pose,
    Sensor,
    Telemetry,
    WorldState,
    pack,
)
from bus.signing import Signer

DATA_KINDS = ("sensor", "cmd", "telemetry", "state", "run", "event", "pose", "cmd_vel")
# kept whatever --record says: the positions, the run's configuration and what happened
ALWAYS_RECORDED = frozenset({"state", "run", "event"})
VIEWING = "viewing"  # --record's name for the viewing channels (view.foxglove), no key kind
RECORDABLE = (*DATA_KINDS, VIEWING)  # what --record may name
AGENT_EVENT_KINDS = frozenset({"agent-drops", "controller-error"})
OWN_EVENT_KINDS = frozenset({"recorder-drops", "recorder-segment"})  # never on the bus
WORLD_EVENT_KINDS = frozenset(EVENT_KINDS) - AGENT_EVENT_KINDS - OWN_EVENT_KINDS

QUARANTINE_PAYLOAD_BYTES = 1024  # of a rejected payload, kept for a look
QUARANTINE_KEY_CHARS = 200
QUARANTINE_RATE = 64 * 1024  # bytes a second of quarantine records; more are only counted
QUARANTINE_BURST = 64 * 1024


class Rejected(Exception):
    """A message the recorder keeps out of the run's channels."""

    def __init__(self, kind: str, reason: str) -> None:
        super().__init__(f"{kind}: {reason}")
        self.kind = kind
        self.reason = reason


@dataclass(frozen=True, slots=True)
class Checked:
    """An accepted message: its key kind, agent, step field and (events) the event."""

    kind: str
    agent: int | None
    k: int
    event: Event | None = None


class Checker:
    """Decodes and checks a message on a run key; raises Rejected for a bad one."""

    def __init__(self, config: RunConfig, signer: Signer | None) -> None:
        self.config = config
        self.run = config.run_id
        self.signer = signer
        self._keys: dict[str, tuple[str, int | None]] = {}

    def _signed(self, kind: str, topic: str, payload: bytes, tag: bytes | None) -> None:
        if self.signer is not None and not self.signer.verify(topic, payload, tag):
            raise Rejected(kind, "unsigned" if tag is None else "bad-signature")

    def _step(self, kind: str, k: int) -> int:
        if k > self.config.steps:
            raise Rejected(kind, "beyond-run")
        return k

    def _key(self, topic: str) -> tuple[str, int | None]:
        """(kind, agent) of a run key; Rejected for any other. Valid keys are remembered
        (there are 3 N + 3 of them), others parsed each time."""
        known = self._keys.get(topic)
        if known is not None:
            return known
        try:
            info = keys.parse(topic)
        except BusError:
            raise Rejected("unknown", "unknown-key") from None
        kind, agent = info.kind, info.agent
        if info.run != self.run:
            raise Rejected("unknown", "unknown-key")
        if kind not in DATA_KINDS:
            raise Rejected(kind, "token-key")  # a put on a liveliness key
        if agent is not None and agent >= self.config.n_agents:
            raise Rejected(kind, "unknown-agent")
        self._keys[topic] = (kind, agent)
        return kind, agent

    def check(self, topic: str, payload: bytes, tag: bytes | None) -> Checked:
        kind, agent = self._key(topic)
        try:
            if kind == "sensor":
                return Checked(kind, agent, self._step(kind, Sensor.decode(payload).k))
            if kind == "cmd":
                return Checked(kind, agent, self._step(kind, Command.decode(payload).k))
            if kind == "telemetry":
                return Checked(kind, agent, self._step(kind, Telemetry.decode(payload).k))
            if kind == "pose":  # a real rover's (docs/protocol.md): no step of its own
                Pose.decode(payload)
                return Checked(kind, agent, -1)
            if kind == "cmd_vel":
                return Checked(kind, agent, self._step(kind, CmdVel.decode(payload).k))
            if kind == "state":
                self._signed(kind, topic, payload, tag)
                state = WorldState.decode(payload)
                if len(state.pos) != self.config.n_agents:
                    raise Rejected(kind, "wrong-agents")
                return Checked(kind, None, self._step(kind, state.k))
            if kind == "run":
                self._signed(kind, topic, payload, tag)
                try:
                    run_config = RunConfig.decode(payload)
                except MessageError:
                    raise
                except (BusError, TypeError, ValueError):
                    raise Rejected(kind, "not-a-run-config") from None
                if run_config.run_id != self.run:
                    raise Rejected(kind, "wrong-run")
                return Checked(kind, None, -1)
            event = Event.decode(payload)
        except MessageError as exc:
            raise Rejected(kind, exc.reason) from None
        if event.kind not in EVENT_KINDS:
            raise Rejected(kind, "unknown-kind")
        if event.kind in OWN_EVENT_KINDS:
            raise Rejected(kind, "not-on-bus")
        if event.kind in WORLD_EVENT_KINDS:
            self._signed(kind, topic, payload, tag)
        if event.agent is not None and not 0 <= event.agent < self.config.n_agents:
            raise Rejected(kind, "unknown-agent")
        return Checked(kind, event.agent, event.k, event)


class DropTable:
    """Rejected messages by key kind and reason."""

    def __init__(self) -> None:
        self.counts: dict[str, collections.Counter[str]] = {}

    def add(self, kind: str, reason: str) -> None:
        self.counts.setdefault(kind, collections.Counter())[reason] += 1

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {kind: dict(sorted(c.items())) for kind, c in sorted(self.counts.items())}

    @property
    def total(self) -> int:
        return sum(sum(c.values()) for c in self.counts.values())

    def __str__(self) -> str:
        parts = [f"{k} {r}: {n}" for k, c in self.as_dict().items() for r, n in c.items()]
        return ", ".join(parts) or "none"


class TokenBucket:
    """At most ``rate`` bytes a second, in bursts of ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self.tokens, self.last = burst, None

    def take(self, size: int, now: float) -> bool:
        if self.last is not None:
            self.tokens = min(self.burst, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if size > self.tokens:
            return False
        self.tokens -= size
        return True


def quarantine_record(topic: str, payload: bytes, reason: str) -> bytes:
    """A rejected message's quarantine record: its key, the reason, its size and head."""
    return pack(
        {
            "key": topic[:QUARANTINE_KEY_CHARS],
            "reason": reason,
            "size": len(payload),
            "payload": payload[:QUARANTINE_PAYLOAD_BYTES],
        }
    )
