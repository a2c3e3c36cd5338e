"""Message records of the bus contract (docs/protocol.md), msgpack-encoded maps.

Each record has ``to_wire()`` (a plain dict, the msgpack map) and
``from_wire(dict)`` (validating), and ``encode()`` / ``decode(bytes)`` around
them. ``decode`` raises MessageError with a short ``reason`` (``decode``,
``too-large``, ``not-a-map``, ``missing-field``, ``wrong-type``,
``non-finite``, ``out-of-range``) so that a receiver can drop and count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, TypeVar

import msgpack

from bus.errors import MessageError, short_repr

MAX_MESSAGE_BYTES = 1 << 20
MAX_AGENTS = 10_000
MAX_DISPLACEMENT = 1e6  # a command beyond this is no rover's: rejected as out-of-range

# Every event kind a process of this project publishes or logs (``Event.kind``); the
# protocol document describes each one.
EVENT_KINDS = (
    "run-start",  # world: step 0 is next; detail: the clock
    "run-end",  # world: the last step is done; detail: what was lost, "(stopped)" if stopped
    "run-summary",  # world: detail is a JSON object (outcome, steps, links, rejected, ticks)
    "agent-lost",  # world: the agent's liveliness token went away
    "agent-timeout",  # world: no command within the step timeout
    "agent-rejoined",  # world: a lost agent's token is back; its rover moves again
    "agent-refused",  # world: a second process claimed an agent's index and was refused
    "robot-lost",  # world: a real rover's poses stopped for pose_timeout; it is stopped
    "stall",  # world: a lockstep step took longer than the step timeout
    "recorder-lost",  # world: the recorder's token went away; the run pauses
    "recorder-back",  # world: a recorder's token is back; the run goes on
    "world-drops",  # world: rejected messages, by key kind and reason
    "agent-drops",  # agent: rejected readings, by reason
    "controller-error",  # agent: its controller failed (detail: the step, one line); stopped
    "recorder-drops",  # recorder: rejected or quarantined messages, by key kind and reason
    "recorder-segment",  # recorder: a restarted recorder continues the log from here
)

Vec = tuple[float, float]
T = TypeVar("T", bound="Record")

# What msgpack.unpackb raises on bytes it cannot turn into a value: ValueError and its
# subclasses (ExtraData, FormatError, StackError, UnicodeDecodeError, a bad timestamp),
# and TypeError for a map key that Python cannot hash (a list or a map as a key).
_UNPACK_ERRORS = (ValueError, TypeError)

_show = short_repr


def _field(data: dict, name: str) -> Any:
    try:
        return data[name]
    except KeyError:
        raise MessageError("missing-field", f"no field {name!r}") from None


def _int(data: dict, name: str, minimum: int = 0) -> int:
    value = _field(data, name)
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError("wrong-type", f"{name!r} must be an integer, got {_show(value)}")
    if value < minimum:
        raise MessageError("out-of-range", f"{name!r} must be >= {minimum}, got {value}")
    return value


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MessageError("wrong-type", f"{name!r} must be a number, got {_show(value)}")
    try:
        value = float(value)
    except OverflowError:  # an int beyond the float range (a plug-in's; msgpack's fit)
        value = math.inf
    if not math.isfinite(value):
        raise MessageError("non-finite", f"{name!r} is {value}")
    return value


def _float(data: dict, name: str) -> float:
    return _number(_field(data, name), name)


def _optional_float(data: dict, name: str) -> float | None:
    value = data.get(name)
    return None if value is None else _number(value, name)


def _vec(value: Any, name: str) -> Vec:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise MessageError("wrong-type", f"{name!r} must be [x, y], got {_show(value)}")
    return (_number(value[0], name), _number(value[1], name))


def _optional_vec(data: dict, name: str) -> Vec | None:
    value = data.get(name)
    return None if value is None else _vec(value, name)


def _list(data: dict, name: str, length: int | None = None) -> list:
    value = _field(data, name)
    if not isinstance(value, (list, tuple)):
        raise MessageError("wrong-type", f"{name!r} must be a list, got {type(value).__name__}")
    if len(value) > MAX_AGENTS or (length is not None and len(value) != length):
        raise MessageError("out-of-range", f"{name!r} has {len(value)} entries")
    return list(value)


def _bool(data: dict, name: str) -> bool:
    value = _field(data, name)
    if not isinstance(value, bool):
        raise MessageError("wrong-type", f"{name!r} must be true or false, got {_show(value)}")
    return value


def unpack(payload: bytes) -> dict:
    """msgpack bytes to a map, with the size and type checks every record shares."""
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError("too-large", f"{len(payload)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except _UNPACK_ERRORS as exc:
        raise MessageError("decode", f"not msgpack: {_show(str(exc))}") from None
    if not isinstance(data, dict):
        raise MessageError("not-a-map", f"payload is a {type(data).__name__}, not a map")
    return data


def pack(data: dict) -> bytes:
    return msgpack.packb(data, use_bin_type=True)


def _unpack_quietly(payload: bytes) -> Any:
    """The msgpack value of ``payload``, or None where ``unpack`` would raise."""
    if len(payload) > MAX_MESSAGE_BYTES:
        return None
    try:
        return msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except _UNPACK_ERRORS:
        return None


def _finite_or_none(value: Any) -> bool:
    """None or a finite float (``x - x`` is 0 only for finite x)."""
    return value is None or (type(value) is float and value - value == 0.0)


def _finite_pair(value: Any) -> bool:
    """A list of two finite floats, as msgpack decodes ``[x, y]`` (``x - x`` is 0 only
    for finite x)."""
    return (
        type(value) is list
        and len(value) == 2
        and type(value[0]) is float
        and type(value[1]) is float
        and value[0] - value[0] == 0.0
        and value[1] - value[1] == 0.0
    )


class Record:
    """Symmetric encode/decode around ``to_wire`` and ``from_wire``."""

    def to_wire(self) -> dict:
        raise NotImplementedError

    @classmethod
    def from_wire(cls: type[T], data: dict) -> T:
        raise NotImplementedError

    def encode(self) -> bytes:
        return pack(self.to_wire())

    @classmethod
    def decode(cls: type[T], payload: bytes) -> T:
        return cls.from_wire(unpack(payload))


@dataclass(frozen=True, slots=True)
class Sensor(Record):
    """world -> agent i: the relative-position reading of step k, in agent i's body frame."""

    k: int
    t: float
    rel: Vec
    rel_prev: Vec | None
    heading: float | None
    phase0: float

    def to_wire(self) -> dict:
        return {
            "k": self.k,
            "t": self.t,
            "rel": list(self.rel),
            "rel_prev": None if self.rel_prev is None else list(self.rel_prev),
            "heading": self.heading,
            "phase0": self.phase0,
        }

    @classmethod
    def decode(cls, payload: bytes) -> Sensor:
        """``from_wire(unpack(payload))``, with a fast path for a reading as the world
        sends it (every number a finite float, k an int >= 0); anything else, valid or
        not, takes the reference path, which also names what is wrong."""
        data = _unpack_quietly(payload)
        if type(data) is dict:
            k, t, rel, prev = data.get("k"), data.get("t"), data.get("rel"), data.get("rel_prev")
            heading, phase0 = data.get("heading"), data.get("phase0")
            if (
                type(k) is int
                and k >= 0
                and type(t) is float
                and t - t == 0.0
                and type(phase0) is float
                and phase0 - phase0 == 0.0
                and _finite_pair(rel)
                and (prev is None or _finite_pair(prev))
                and (heading is None or (type(heading) is float and heading - heading == 0.0))
            ):
                return cls(
                    k, t, (rel[0], rel[1]), None if prev is None else (prev[0], prev[1]),
                    heading, phase0,
                )  # fmt: skip
        return cls.from_wire(unpack(payload))

    @classmethod
    def from_wire(cls, data: dict) -> Sensor:
        return cls(
            k=_int(data, "k"),
            t=_float(data, "t"),
            rel=_vec(_field(data, "rel"), "rel"),
            rel_prev=_optional_vec(data, "rel_prev"),
            heading=_optional_float(data, "heading"),
            phase0=_float(data, "phase0"),
        )


@dataclass(frozen=True, slots=True)
class Command(Record):
    """agent i -> world: body-frame displacement answering the sensor reading of step k."""

    k: int
    v: Vec

    def to_wire(self) -> dict:
        return {"k": self.k, "v": list(self.v)}

    @classmethod
    def decode(cls, payload: bytes) -> Command:
        """``from_wire(unpack(payload))``, with a fast path for a well-formed command (the
        world decodes N of them a step); anything else takes the reference path."""
        data = _unpack_quietly(payload)
        if type(data) is dict:
            k, v = data.get("k"), data.get("v")
            if (
                type(k) is int
                and k >= 0
                and _finite_pair(v)
                and abs(v[0]) <= MAX_DISPLACEMENT
                and abs(v[1]) <= MAX_DISPLACEMENT
            ):
                return cls(k, (v[0], v[1]))
        return cls.from_wire(unpack(payload))

    @classmethod
    def from_wire(cls, data: dict) -> Command:
        v = _vec(_field(data, "v"), "v")
        if abs(v[0]) > MAX_DISPLACEMENT or abs(v[1]) > MAX_DISPLACEMENT:
            raise MessageError("out-of-range", f"'v' = {list(v)} exceeds {MAX_DISPLACEMENT:g}")
        return cls(k=_int(data, "k"), v=v)


# A controller's telemetry map (Telemetry.fields): at most this many entries, names and
# texts at most this long.
MAX_TELEMETRY_FIELDS = 64
MAX_TELEMETRY_NAME = 64
MAX_TELEMETRY_TEXT = 256
TelemetryValue = float | int | bool | str | None
_RESERVED = frozenset({"k", "tau"})


def check_telemetry(fields: Any) -> dict[str, TelemetryValue]:
    """A controller's telemetry map as a dict: string names (not ``k`` or ``tau``), values
    finite numbers, booleans, text or None; MessageError naming the first bad entry."""
    if not isinstance(fields, dict):
        raise MessageError("wrong-type", f"telemetry must be a map, got {_show(fields)}")
    if len(fields) > MAX_TELEMETRY_FIELDS:
        raise MessageError(
            "out-of-range", f"telemetry has {len(fields)} fields > {MAX_TELEMETRY_FIELDS}"
        )
    for name, value in fields.items():
        if not isinstance(name, str) or not 0 < len(name) <= MAX_TELEMETRY_NAME:
            raise MessageError(
                "wrong-type",
                f"telemetry names are strings of 1 to {MAX_TELEMETRY_NAME} characters, "
                f"got {_show(name)}",
            )
        if name in _RESERVED:
            raise MessageError("wrong-type", f"telemetry field {name!r} is the message's own")
        if value is None or isinstance(value, bool):
            continue
        if isinstance(value, str):
            if len(value) > MAX_TELEMETRY_TEXT:
                raise MessageError(
                    "out-of-range", f"telemetry {name!r}: text of {len(value)} characters"
                )
            continue
        _number(value, f"telemetry {name!r}")
    return dict(fields)


@dataclass(frozen=True, slots=True)
class Telemetry(Record):
    """agent i -> recorder: step k's phase tau and the controller's own telemetry map.

    ``fields`` is whatever the controller reports (``check_telemetry``'s rules); the
    paper's Method 2 reports c, c_est, achievement, beta and rotated. On the wire the map
    is {"k", "tau", then the fields in their order}.
    """

    k: int
    tau: float
    fields: dict[str, TelemetryValue] = field(default_factory=dict)

    def get(self, name: str, default: TelemetryValue = None) -> TelemetryValue:
        """The field ``name``, or ``default`` if the controller did not report it."""
        return self.fields.get(name, default)

    def to_wire(self) -> dict:
        return {"k": self.k, "tau": self.tau, **self.fields}

    @classmethod
    def decode(cls, payload: bytes) -> Telemetry:
        """``from_wire(unpack(payload))``, with a fast path for telemetry whose k is an int
        >= 0, tau a finite float and every field None, a bool or a finite float (the
        recorder decodes N of them a step); anything else takes the reference path."""
        data = _unpack_quietly(payload)
        if type(data) is dict and len(data) <= MAX_TELEMETRY_FIELDS + 2:
            k, tau = data.pop("k", None), data.pop("tau", None)
            if type(k) is int and k >= 0 and type(tau) is float and tau - tau == 0.0:
                for name, value in data.items():
                    if not (
                        type(name) is str
                        and 0 < len(name) <= MAX_TELEMETRY_NAME
                        and (value is None or type(value) is bool or _finite_or_none(value))
                    ):
                        break
                else:
                    return cls(k, tau, data)
        return cls.from_wire(unpack(payload))

    @classmethod
    def from_wire(cls, data: dict) -> Telemetry:
        fields = {name: value for name, value in data.items() if name not in _RESERVED}
        return cls(k=_int(data, "k"), tau=_float(data, "tau"), fields=check_telemetry(fields))


@dataclass(frozen=True, slots=True)
class WorldState(Record):
    """world -> recorder: the state at step k, before the step-k commands are applied.

    ``last_cmd[i]`` is the step whose command moved rover i from step k-1 to k
    (-1: none, it stood still).
    """

    k: int
    t: float
    pos: tuple[Vec, ...]
    psi: tuple[float, ...]
    alive: tuple[bool, ...]
    last_cmd: tuple[int, ...]

    def to_wire(self) -> dict:
        return {
            "k": self.k,
            "t": self.t,
            "pos": [list(p) for p in self.pos],
            "psi": list(self.psi),
            "alive": list(self.alive),
            "last_cmd": list(self.last_cmd),
        }

    @classmethod
    def decode(cls, payload: bytes) -> WorldState:
        """``from_wire(unpack(payload))``, with a fast path for a state as the world sends
        it (k an int >= 0, t a finite float, N positions as pairs of finite floats, N
        finite float headings, N booleans and N integer steps); anything else, valid or
        not, takes the reference path, which also names what is wrong. A log reader
        decodes one a step: 13 us at N = 3 and 52 us at N = 30 by the reference."""
        data = _unpack_quietly(payload)
        if type(data) is dict:
            k, t, pos = data.get("k"), data.get("t"), data.get("pos")
            psi, alive, last = data.get("psi"), data.get("alive"), data.get("last_cmd")
            if (
                type(k) is int
                and k >= 0
                and type(t) is float
                and t - t == 0.0
                and type(pos) is list
                and len(pos) <= MAX_AGENTS
                and type(psi) is list
                and type(alive) is list
                and type(last) is list
                and len(psi) == len(alive) == len(last) == len(pos)
                and all(map(_finite_pair, pos))
                and all(type(a) is float and a - a == 0.0 for a in psi)
                and all(type(a) is bool for a in alive)
                and all(type(c) is int for c in last)
            ):
                return cls(k, t, tuple(map(tuple, pos)), tuple(psi), tuple(alive), tuple(last))
        return cls.from_wire(unpack(payload))

    @classmethod
    def from_wire(cls, data: dict) -> WorldState:
        pos = _list(data, "pos")
        n = len(pos)
        psi = _list(data, "psi", n)
        alive = _list(data, "alive", n)
        last_cmd = data.get("last_cmd", [-1] * n)
        if not isinstance(last_cmd, (list, tuple)) or len(last_cmd) != n:
            raise MessageError("wrong-type", f"'last_cmd' must be a list of {n} integers")
        if not all(isinstance(a, bool) for a in alive):
            raise MessageError("wrong-type", "'alive' must be a list of booleans")
        if not all(isinstance(c, int) and not isinstance(c, bool) for c in last_cmd):
            raise MessageError("wrong-type", "'last_cmd' must be a list of integers")
        return cls(
            k=_int(data, "k"),
            t=_float(data, "t"),
            pos=tuple(_vec(p, "pos") for p in pos),
            psi=tuple(_number(a, "psi") for a in psi),
            alive=tuple(alive),
            last_cmd=tuple(last_cmd),
        )


@dataclass(frozen=True, slots=True)
class Event(Record):
    """any -> recorder: something that happened (an agent lost, a run started or ended)."""

    kind: str
    k: int
    agent: int | None = None
    detail: str = ""

    def to_wire(self) -> dict:
        return {"kind": self.kind, "k": self.k, "agent": self.agent, "detail": self.detail}

    @classmethod
    def from_wire(cls, data: dict) -> Event:
        kind = _field(data, "kind")
        detail = data.get("detail", "")
        agent = data.get("agent")
        if not isinstance(kind, str) or not isinstance(detail, str):
            raise MessageError("wrong-type", "'kind' and 'detail' must be strings")
        if agent is not None and (isinstance(agent, bool) or not isinstance(agent, int)):
            raise MessageError(
                "wrong-type", f"'agent' must be an integer or nil, got {_show(agent)}"
            )
        return cls(kind=kind, k=_int(data, "k", minimum=-1), agent=agent, detail=detail)


def _bounded(data: dict, name: str, bound: float = MAX_DISPLACEMENT) -> float:
    value = _float(data, name)
    if abs(value) > bound:
        raise MessageError("out-of-range", f"{name!r} = {value} exceeds {bound:g}")
    return value


def _time(data: dict, name: str = "t") -> float:
    value = _float(data, name)
    if value < 0.0:
        raise MessageError("out-of-range", f"{name!r} must be >= 0, got {value}")
    return value


@dataclass(frozen=True, slots=True)
class Pose(Record):
    """localisation -> world: a real rover's pose (docs/protocol.md), SI units (REP 103).

    ``t`` seconds on the localisation's clock (only its order matters to the world),
    ``x``, ``y`` metres in the world frame, ``phi`` radians, counter-clockwise from x.
    """

    t: float
    x: float
    y: float
    phi: float

    def to_wire(self) -> dict:
        return {"t": self.t, "x": self.x, "y": self.y, "phi": self.phi}

    @classmethod
    def from_wire(cls, data: dict) -> Pose:
        return cls(
            t=_time(data),
            x=_bounded(data, "x"),
            y=_bounded(data, "y"),
            phi=_bounded(data, "phi"),
        )


@dataclass(frozen=True, slots=True)
class CmdVel(Record):
    """world -> a real rover's driver: the velocity answering step k (docs/protocol.md).

    ``t`` seconds on the world's run clock, ``v`` m/s forward, ``omega`` rad/s
    counter-clockwise; a zero command stops the rover.
    """

    k: int
    t: float
    v: float
    omega: float

    def to_wire(self) -> dict:
        return {"k": self.k, "t": self.t, "v": self.v, "omega": self.omega}

    @classmethod
    def from_wire(cls, data: dict) -> CmdVel:
        return cls(
            k=_int(data, "k"),
            t=_time(data),
            v=_bounded(data, "v"),
            omega=_bounded(data, "omega"),
        )


@dataclass(frozen=True, slots=True)
class Flushed(Record):
    """recorder -> world: every step up to ``k`` is written and flushed to the log file
    (-1: none yet). In lockstep the world keeps at most its recorder lead ahead of it."""

    k: int

    def to_wire(self) -> dict:
        return {"k": self.k}

    @classmethod
    def from_wire(cls, data: dict) -> Flushed:
        return cls(k=_int(data, "k", minimum=-1))
