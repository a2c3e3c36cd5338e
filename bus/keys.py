"""Key expressions of the bus (docs/protocol.md), built and parsed in one place."""

from __future__ import annotations

import re
from dataclasses import dataclass

from bus.errors import BusError, short_repr

PREFIX = "swarm"

MAX_RUN_ID = 64  # characters: a key expression segment and a file name, with room to spare
# A run id: letters, digits, '_', '.', '-', starting with a letter or digit (so that it is
# never an option on a command line, nor "." or ".."). ``\Z``: ``match`` takes the whole id.
RUN_ID_PATTERN = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_.-]{{0,{MAX_RUN_ID - 1}}}\Z")

_AGENT_RE = re.compile(r"0|[1-9][0-9]*")

KINDS = frozenset(
    {
        "sensor",
        "cmd",
        "telemetry",
        "state",
        "run",
        "event",
        "agent_token",
        "world_token",
        "recorder_token",
        "recorder_flushed",
        "pose",
        "cmd_vel",
    }
)
AGENT_KINDS = frozenset({"sensor", "cmd", "telemetry", "agent_token", "pose", "cmd_vel"})


class KeyExprError(BusError, ValueError):
    """A run id, agent index or key expression outside the scheme."""


def check_run(run: str) -> str:
    """Return ``run`` if it is a valid run id, else raise KeyExprError."""
    if not isinstance(run, str) or RUN_ID_PATTERN.fullmatch(run) is None:
        raise KeyExprError(
            f"run id must be 1 to {MAX_RUN_ID} characters of [A-Za-z0-9_.-], starting with a "
            f"letter or digit, got {short_repr(run)}"
        )
    return run


def check_agent(agent: int) -> int:
    """Return ``agent`` if it is a valid agent index (int >= 0), else raise KeyExprError."""
    if isinstance(agent, bool) or not isinstance(agent, int) or agent < 0:
        raise KeyExprError(f"agent index must be an int >= 0, got {agent!r}")
    return agent


def _agent_key(run: str, agent: int, leaf: str) -> str:
    return f"{PREFIX}/{check_run(run)}/agent/{check_agent(agent)}/{leaf}"


def sensor(run: str, agent: int) -> str:
    """World -> agent ``agent``: sensor reading."""
    return _agent_key(run, agent, "sensor")


def cmd(run: str, agent: int) -> str:
    """Agent ``agent`` -> world: command."""
    return _agent_key(run, agent, "cmd")


def telemetry(run: str, agent: int) -> str:
    """Agent ``agent`` -> recorder: telemetry."""
    return _agent_key(run, agent, "telemetry")


def pose(run: str, agent: int) -> str:
    """Localisation -> world: the pose of real rover ``agent`` (docs/protocol.md)."""
    return _agent_key(run, agent, "pose")


def cmd_vel(run: str, agent: int) -> str:
    """World -> the driver of real rover ``agent``: its velocity command (docs/protocol.md)."""
    return _agent_key(run, agent, "cmd_vel")


def claim(run: str, agent: int) -> str:
    """A query to the world from a process refused agent ``agent``'s node id (another
    process holds it): the world counts it (``refused``) and replies (docs/architecture.md)."""
    return _agent_key(run, agent, "claim")


def claims(run: str) -> str:
    """Every agent's ``claim`` key, for the world's queryable."""
    return f"{PREFIX}/{check_run(run)}/agent/*/claim"


def world_state(run: str) -> str:
    """World -> recorder: state of every rover."""
    return f"{PREFIX}/{check_run(run)}/world/state"


def world_run(run: str) -> str:
    """World -> all: the run configuration."""
    return f"{PREFIX}/{check_run(run)}/world/run"


def event(run: str) -> str:
    """Any -> recorder: events."""
    return f"{PREFIX}/{check_run(run)}/event"


def everything(run: str) -> str:
    """Every key of the run (data and liveliness), for subscribing."""
    return f"{PREFIX}/{check_run(run)}/**"


def agent_token(run: str, agent: int) -> str:
    """Liveliness token of agent ``agent``."""
    return f"{PREFIX}/{check_run(run)}/alive/agent/{check_agent(agent)}"


def world_token(run: str) -> str:
    """Liveliness token of the world."""
    return f"{PREFIX}/{check_run(run)}/alive/world"


def recorder_token(run: str) -> str:
    """Liveliness token of the recorder: ``swarm/<run>/alive/recorder``."""
    return f"{PREFIX}/{check_run(run)}/alive/recorder"


def recorder_flushed(run: str) -> str:
    """Recorder -> world: how far the log on disk reaches (the world's lockstep lead)."""
    return f"{PREFIX}/{check_run(run)}/recorder/flushed"


def agent_tokens(run: str) -> str:
    """Liveliness tokens of all agents of the run, for get / subscribe."""
    return f"{PREFIX}/{check_run(run)}/alive/agent/*"


@dataclass(frozen=True)
class KeyInfo:
    """What a concrete key expression of the scheme names."""

    run: str
    kind: str
    agent: int | None = None

    def __post_init__(self) -> None:
        check_run(self.run)
        if self.kind not in KINDS:
            raise KeyExprError(f"kind must be one of {sorted(KINDS)}, got {self.kind!r}")
        if self.kind in AGENT_KINDS:
            if self.agent is None:
                raise KeyExprError(f"agent is required for kind {self.kind!r}")
            check_agent(self.agent)
        elif self.agent is not None:
            raise KeyExprError(f"agent must be None for kind {self.kind!r}, got {self.agent!r}")

    def key(self) -> str:
        """The key expression this describes (inverse of ``parse``)."""
        return _BUILDERS[self.kind](self.run, self.agent)


_BUILDERS = {
    "sensor": lambda r, a: sensor(r, a),
    "cmd": lambda r, a: cmd(r, a),
    "telemetry": lambda r, a: telemetry(r, a),
    "pose": lambda r, a: pose(r, a),
    "cmd_vel": lambda r, a: cmd_vel(r, a),
    "agent_token": lambda r, a: agent_token(r, a),
    "state": lambda r, a: world_state(r),
    "run": lambda r, a: world_run(r),
    "event": lambda r, a: event(r),
    "world_token": lambda r, a: world_token(r),
    "recorder_token": lambda r, a: recorder_token(r),
    "recorder_flushed": lambda r, a: recorder_flushed(r),
}

_AGENT_LEAVES = {"sensor", "cmd", "telemetry", "pose", "cmd_vel"}
_WORLD_LEAVES = {"state": "state", "run": "run"}


def parse(key: str) -> KeyInfo:
    """Parse a concrete key of the scheme; raise KeyExprError for anything else.

    ``key`` may also be a ``zenoh.KeyExpr`` (anything whose ``str()`` is the key).
    """
    text = key if isinstance(key, str) else str(key)
    parts = text.split("/")
    bad = KeyExprError(f"not a key of the swarm scheme: {text!r}")
    if len(parts) < 3 or parts[0] != PREFIX or RUN_ID_PATTERN.fullmatch(parts[1]) is None:
        raise bad
    run, rest = parts[1], parts[2:]
    if len(rest) == 3 and rest[0] == "agent" and rest[2] in _AGENT_LEAVES:
        return KeyInfo(run, rest[2], _parse_agent(rest[1], bad))
    if len(rest) == 2 and rest[0] == "world" and rest[1] in _WORLD_LEAVES:
        return KeyInfo(run, _WORLD_LEAVES[rest[1]])
    if rest == ["event"]:
        return KeyInfo(run, "event")
    if len(rest) == 3 and rest[:2] == ["alive", "agent"]:
        return KeyInfo(run, "agent_token", _parse_agent(rest[2], bad))
    if rest == ["alive", "world"]:
        return KeyInfo(run, "world_token")
    if rest == ["alive", "recorder"]:
        return KeyInfo(run, "recorder_token")
    if rest == ["recorder", "flushed"]:
        return KeyInfo(run, "recorder_flushed")
    raise bad


def _parse_agent(text: str, bad: KeyExprError) -> int:
    if _AGENT_RE.fullmatch(text) is None:
        raise bad
    return int(text)
