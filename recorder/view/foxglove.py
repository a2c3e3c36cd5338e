"""Viewing channels for Foxglove, built from the run's own messages (docs/log.md).

``ViewBuilder`` takes the messages of a run as they are written to its log (topic, log
time, msgpack payload) and returns the viewing messages they make, each a
``ViewMessage`` (topic, schema, log time, bytes):

- ``/scene``: one ``foxglove.SceneUpdate`` per world state. Each rover is an entity
  ``rover/<i>``: an arrow along its heading (the state's ``heading`` where a kinematic
  model sends one, else the direction of its last displacement), coloured by state
  (alive, lost, real), a trail through its positions of the last lap (1/eta steps,
  sampled at most ``trail_points`` times, at fixed steps so that consecutive messages
  repeat their bytes and compress; a second line from the last sample to the rover),
  and a line to its predecessor. The entity
  ``shape`` (metadata: the step ``k`` and the ``fit``) is the desired shape as a
  closed line: laid over the latest complete period by the closed-form least-squares
  similarity fit (``recorder.evaluate.similarity.umeyama``, the evaluator's starting point, not
  its Fréchet search), or, before a period is complete, faint at the initial frame
  (scale 1/eta, unrotated, centred on the rovers).
- ``/events``: each event as a ``foxglove.Log``.
- ``/metrics``: JSON (schema ``swarm.Metrics``) per step: rovers alive, mean and max
  distance to the predecessor, and where the controllers report them (Method 2) the
  mean achievement and beta. A step's metrics are sent with the next state (its
  telemetry comes after its state), at the step's own log time.

Protobuf messages are the foxglove-sdk's own types with the schemas its ``get_schema()``
gives: ``ReferenceViewBuilder`` builds them as SDK objects and has the SDK encode them;
``ViewBuilder`` (the one runs use) writes the same bytes from pieces the SDK encoded once
(tests/recorder/view/test_foxglove_fast.py holds the two to the same bytes). What both
share, all but the scene's encoding, is their base ``BaseViewBuilder``. Either's
``topics`` are the topics whose messages can make anything; a message that does not
decode makes nothing and is counted in ``rejected``. No I/O here: ``LogWriter`` writes
what this makes, ``recorder.view.live.LiveView`` serves it.
"""

from __future__ import annotations

import json
import math
import struct
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass

import numpy as np
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.errors import MessageError, short_repr
from bus.messages import Event, unpack
from recorder.errors import EvaluationError
from recorder.evaluate.similarity import Similarity, umeyama

SCENE_TOPIC = "/scene"
EVENTS_TOPIC = "/events"
METRICS_TOPIC = "/metrics"
TOPICS = (SCENE_TOPIC, EVENTS_TOPIC, METRICS_TOPIC)
FRAME = "world"
TRAIL_POINTS = 50  # trail samples per rover (plus its current position)
FIT_POINTS = 50  # steps of a period kept for the shape's fit (N each)
SHAPE_POINTS = 128  # points of the desired shape's line

# colours (r, g, b, a)
ALIVE = (0.13, 0.47, 0.71, 1.0)
LOST = (0.6, 0.6, 0.6, 0.8)
REAL = (0.9, 0.45, 0.05, 1.0)
LINK = (0.45, 0.45, 0.45, 0.6)
SHAPE_FITTED = (0.17, 0.63, 0.17, 0.9)
SHAPE_INITIAL = (0.17, 0.63, 0.17, 0.25)
WARNING_EVENTS = frozenset(
    {"agent-lost", "agent-timeout", "stall", "recorder-lost", "world-drops", "agent-drops",
     "recorder-drops", "controller-error"}
)  # fmt: skip

PAPER_METRICS = ("achievement", "beta")  # Method 2's fields that /metrics averages
STATE_METRICS = frozenset({"k", "tau", "alive", "pred_mean", "pred_max"})  # not a plug-in's
METRICS_SCHEMA = {
    "title": "swarm.Metrics",
    "description": "per step: rovers alive, distance to the predecessor, Method 2's means",
    "type": "object",
    "properties": {
        "k": {"type": "integer", "description": "step"},
        "alive": {"type": "integer", "description": "rovers alive"},
        "pred_mean": {"type": "number", "description": "mean distance to the predecessor"},
        "pred_max": {"type": "number", "description": "max distance to the predecessor"},
        "achievement": {"type": "number", "description": "mean achievement A_i (Method 2)"},
        "beta": {"type": "number", "description": "mean rotation probability beta_i (Method 2)"},
    },
    "required": ["k", "alive"],
}


@dataclass(frozen=True, slots=True)
class ViewSchema:
    """A viewing channel's schema and its messages' encoding."""

    name: str
    encoding: str  # of the schema: "protobuf" (a FileDescriptorSet) or "jsonschema"
    data: bytes
    message_encoding: str  # "protobuf" or "json"


def _sdk_schema(message_type: type) -> ViewSchema:
    schema = message_type.get_schema()
    return ViewSchema(schema.name, schema.encoding, bytes(schema.data), "protobuf")


SCENE_SCHEMA = _sdk_schema(SceneUpdate)
LOG_SCHEMA = _sdk_schema(Log)
METRICS_VIEW_SCHEMA = ViewSchema(
    "swarm.Metrics", "jsonschema", json.dumps(METRICS_SCHEMA, sort_keys=True).encode(), "json"
)
SCHEMAS = {SCENE_TOPIC: SCENE_SCHEMA, EVENTS_TOPIC: LOG_SCHEMA, METRICS_TOPIC: METRICS_VIEW_SCHEMA}


@dataclass(frozen=True, slots=True)
class ViewMessage:
    topic: str
    schema: ViewSchema
    log_time: int  # ns
    data: bytes


def _color(rgba: tuple[float, float, float, float]) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


_COLORS = tuple(_color(c) for c in (ALIVE, LOST, REAL))  # by rover state 0, 1, 2
_TRAIL_COLORS = tuple(_color(c[:3] + (0.45,)) for c in (ALIVE, LOST, REAL))
_LINK = _color(LINK)


def _timestamp(ns: int) -> Timestamp:
    sec, nsec = divmod(max(ns, 0), 1_000_000_000)
    return Timestamp(sec=sec, nsec=nsec)


def _points(points: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=0.0) for x, y in np.asarray(points, dtype=float).tolist()]


def _line(points: list[Point3], color: Color, thickness: float,
          kind=LinePrimitiveLineType.LineStrip) -> LinePrimitive:  # fmt: skip
    return LinePrimitive(
        type=kind,
        thickness=thickness,
        scale_invariant=True,  # pixels: readable at any zoom
        points=points,
        color=color,
    )


_JSON_SORTED = json.JSONEncoder(sort_keys=True).encode  # json.dumps(_, sort_keys=True), once


def _finite_float(value: object) -> float | None:
    if type(value) is float and value - value == 0.0:
        return value
    return None


def _state_fields(data: dict, n: int) -> tuple[int, np.ndarray, np.ndarray]:
    """A state's step, positions (n, 2) and alive flags (n,), which the scene is made of;
    MessageError (its reason counts it) where they are not well-formed or not n rovers'
    (another run's). The recorder has checked its states already: only what the scene
    uses is looked at."""
    k, pos, alive = data.get("k"), data.get("pos"), data.get("alive")
    if type(k) is not int:
        raise MessageError("wrong-type", f"'k' must be an integer, got {short_repr(k)}")
    if not (isinstance(pos, list) and len(pos) == n and isinstance(alive, list)
            and len(alive) == n):  # fmt: skip
        raise MessageError("out-of-range", f"'pos' and 'alive' must be lists of {n} entries")
    try:
        xy, flags = np.array(pos), np.array(alive)
    except ValueError:  # lists of different lengths ("an inhomogeneous shape")
        raise MessageError("wrong-type", "'pos' or 'alive' is ragged") from None
    if xy.shape != (n, 2) or xy.dtype.kind not in "iuf":  # not strings, None or maps
        raise MessageError("wrong-type", "'pos' must be a list of [x, y] numbers")
    if flags.dtype.kind != "b":
        raise MessageError("wrong-type", "'alive' must be a list of booleans")
    xy = xy.astype(float, copy=False)
    if not np.isfinite(xy).all():
        raise MessageError("non-finite", "'pos' holds a NaN or an infinity")
    return k, xy, flags


class BaseViewBuilder(ABC):
    """The viewing messages of one run; feed it every logged message with ``take``.

    What both builders share: the routing of the messages, the run as the scene needs it
    (the trail's samples, the headings, the shape's fit), /events and /metrics. A
    subclass encodes the scene (``_here``: each rover's position as its lines take it;
    ``_scene``) and keeps the pieces it caches to itself (``_trail_sampled`` tells it
    that the trail's samples changed)."""

    def __init__(self, config: RunConfig, *, trail_points: int = TRAIL_POINTS) -> None:
        if trail_points < 1:
            raise ValueError(f"trail_points must be >= 1, got {trail_points}")
        self.config = config
        self.n = n = config.n_agents
        run = config.run_id
        self.state_key = keys.world_state(run)
        self.event_key = keys.event(run)
        self.telemetry_keys = {keys.telemetry(run, i): i for i in range(n)}
        # the topics whose messages can make anything: a caller may leave the others out
        self.topics = frozenset((self.state_key, self.event_key, *self.telemetry_keys))
        # topic -> -1 (state), -2 (event) or the agent whose telemetry it is: one look-up
        # turns away the messages that make nothing (commands, readings)
        self._routes: dict[str, int] = dict(self.telemetry_keys)
        self._routes[self.state_key] = -1
        self._routes[self.event_key] = -2
        self._rejected: dict[str, Counter[str]] = {}  # key kind: reason: messages
        self.period = max(1, round(1.0 / config.eta))
        self.trail_stride = max(1, math.ceil(self.period / trail_points))
        self.trail_points = trail_points
        self.fit_stride = max(1, math.ceil(self.period / FIT_POINTS))
        self.shape = shape_from_spec(config.shape)
        self.curve = self.shape.points(np.arange(SHAPE_POINTS) / SHAPE_POINTS)
        extent = float(np.hypot(*np.ptp(self.curve, axis=0))) / config.eta
        self.arrow = max(extent * 0.025, 1e-6)
        self.last_k = -1
        self.prev_pos: np.ndarray | None = None
        self.heading = np.array([2 * math.pi * i / n + math.pi / 2 for i in range(n)])
        self._pred = np.roll(np.arange(n), -1)  # each rover's predecessor i + 1 mod n
        self.trail: list[tuple[int, list]] = []  # (step, each rover's position as _here's)
        self.fit_pos: dict[int, np.ndarray] = {}  # sampled steps of the periods not yet fitted
        self.fit_tau: dict[int, np.ndarray] = {}
        self.fitted_period = 0  # the latest period fitted
        self.fit: Similarity | None = None
        self.initial: Similarity | None = None
        self.fit_text = "initial frame"  # what the shape's line shows
        self.pending: dict | None = None  # the metrics of the latest state's step
        self.pending_time = 0
        # the telemetry fields averaged over the agents into /metrics: those the paper's
        # methods name (the mean of an angle such as c means nothing), or every number
        # a plug-in reports (None)
        self.metric_fields = PAPER_METRICS if config.controller is None else None
        self.means: dict[str, dict[int, float]] = {}  # field: agent: value, this step

    # --- in ------------------------------------------------------------------------------

    def take(self, topic: str, log_time: int, payload: bytes) -> list[ViewMessage]:
        """The viewing messages that ``payload`` on ``topic`` makes (often none). A
        message that does not decode makes none, and is counted in ``rejected``."""
        route = self._routes.get(topic)
        if route is None:
            return []
        try:
            if route >= 0:
                self._telemetry(route, payload)
                return []
            if route == -1:
                return self._state(log_time, payload)
            return [self._event(log_time, Event.decode(payload))]
        except MessageError as exc:
            kind = "telemetry" if route >= 0 else "state" if route == -1 else "event"
            self._rejected.setdefault(kind, Counter())[exc.reason] += 1
            return []

    @property
    def rejected(self) -> dict[str, dict[str, int]]:
        """{key kind: {reason: count}} of the messages that made nothing because they did
        not decode (as ``RunLog.rejected`` counts them)."""
        return {kind: dict(sorted(c.items())) for kind, c in sorted(self._rejected.items())}

    def finish(self) -> list[ViewMessage]:
        """What is still held: the metrics of the last step."""
        out: list[ViewMessage] = []
        self._flush_metrics(out)
        return out

    def _telemetry(self, agent: int, payload: bytes) -> None:
        data = unpack(payload)
        k = data.get("k")
        if type(k) is not int:
            raise MessageError("wrong-type", f"'k' must be an integer, got {short_repr(k)}")
        tau = _finite_float(data.get("tau"))
        if tau is not None and k % self.fit_stride == 0 and k // self.period >= self.fitted_period:
            taus = self.fit_tau.get(k)
            if taus is None:
                taus = self.fit_tau[k] = np.full(self.n, np.nan)
            taus[agent] = tau
        if self.pending is not None and k == self.pending["k"]:
            names = self.metric_fields
            if names is None:  # a plug-in's: its numbers but the state's own metrics
                names = [n for n in data if type(n) is str and n not in STATE_METRICS]
            for name in names:
                value = _finite_float(data.get(name))
                if value is not None:
                    self.means.setdefault(name, {})[agent] = value

    def _state(self, log_time: int, payload: bytes) -> list[ViewMessage]:
        data = unpack(payload)
        k, pos, alive = _state_fields(data, self.n)
        if k <= self.last_k:
            return []  # a state republished after a pause
        out: list[ViewMessage] = []
        self._flush_metrics(out)
        real = data.get("real")
        if not (isinstance(real, list) and len(real) == self.n
                and all(type(r) is bool for r in real)):  # fmt: skip
            real = None
        self._headings(data, pos)
        here = self._here(pos)
        self._keep(k, pos, here)
        if self.initial is None:
            centre = pos.mean(axis=0) - self.curve.mean(axis=0) / self.config.eta
            self.initial = Similarity(1.0 / self.config.eta, 0.0, *map(float, centre))
        scene = self._scene(log_time, k, pos, here, alive.tolist(), real)
        out.append(ViewMessage(SCENE_TOPIC, SCENE_SCHEMA, log_time, scene))
        to_pred = pos[self._pred] - pos  # np.roll(pos, -1, axis=0) - pos, a third the time
        gaps = np.hypot(to_pred[:, 0], to_pred[:, 1])[alive]
        metrics: dict = {"k": k, "alive": len(gaps)}
        if len(gaps):  # gaps.mean() and gaps.max(), the same floats without their wrappers
            metrics["pred_mean"] = float(np.add.reduce(gaps)) / len(gaps)
            metrics["pred_max"] = float(np.maximum.reduce(gaps))
        self.pending, self.pending_time = metrics, log_time
        self.means = {}
        self.last_k = k
        return out

    @abstractmethod
    def _here(self, pos: np.ndarray) -> list:
        """Each rover's position as the scene's lines take it (kept in the trail)."""

    @abstractmethod
    def _trail_sampled(self) -> None:
        """The trail's samples changed: drop what was made of the old ones."""

    @abstractmethod
    def _scene(self, log_time: int, k: int, pos: np.ndarray, here: list,
               alive: list[bool], real: list[bool] | None) -> bytes:  # fmt: skip
        """The encoded ``foxglove.SceneUpdate`` of the state at step ``k``."""

    def _event(self, log_time: int, event: Event) -> ViewMessage:
        level = LogLevel.Warning if event.kind in WARNING_EVENTS else LogLevel.Info
        who = "world" if event.agent is None else f"agent {event.agent}"
        text = f"{event.kind} at step {event.k}" + (f" ({who})" if event.agent is not None else "")
        if event.detail:
            text += f": {event.detail}"
        name = "recorder" if event.kind.startswith("recorder") else who
        message = Log(timestamp=_timestamp(log_time), level=level, message=text, name=name)
        return ViewMessage(EVENTS_TOPIC, LOG_SCHEMA, log_time, message.encode())

    # --- state -> scene --------------------------------------------------------------------

    def _headings(self, data: dict, pos: np.ndarray) -> None:
        heading = data.get("heading")
        if (
            isinstance(heading, list)
            and len(heading) == self.n
            and all(_finite_float(h) is not None for h in heading)
        ):
            self.heading = np.array(heading, dtype=float)
        elif self.prev_pos is not None:
            d = pos - self.prev_pos
            moved = np.hypot(d[:, 0], d[:, 1]) > 1e-12
            self.heading = np.where(moved, np.arctan2(d[:, 1], d[:, 0]), self.heading)
        self.prev_pos = pos

    def _keep(self, k: int, pos: np.ndarray, here: list) -> None:
        """The trail's samples; the fit's samples; a fit once a period is complete."""
        if k % self.trail_stride == 0:  # samples within the last lap until the next one
            self.trail.append((k, here))
            while self.trail[0][0] < k - self.period + self.trail_stride:
                self.trail.pop(0)
            self._trail_sampled()
        if k % self.fit_stride == 0:
            self.fit_pos[k] = pos
        complete = k // self.period  # periods 1 .. complete are over
        if complete > self.fitted_period:
            self._fit_period(complete)

    def _fit_period(self, s: int) -> None:
        first, end = (s - 1) * self.period, s * self.period
        xs, gs = [], []
        for k in range(first, end, self.fit_stride):
            pos, tau = self.fit_pos.get(k), self.fit_tau.get(k)
            if pos is None or tau is None:
                continue
            ok = np.isfinite(tau)
            xs.append(pos[ok])
            gs.append(self.shape.points(tau[ok]))
        self.fitted_period = s
        for table in (self.fit_pos, self.fit_tau):
            for k in [k for k in table if k < end]:
                del table[k]
        if sum(len(x) for x in xs) >= 3:
            try:
                fit = umeyama(np.concatenate(xs), np.concatenate(gs))
            except (EvaluationError, np.linalg.LinAlgError):
                return
            if all(math.isfinite(v) for v in (fit.e, fit.theta, fit.x_t, fit.y_t)):
                self.fit = fit
                self.fit_text = (
                    f"period {s} (Umeyama): e={fit.e:.6g} theta={fit.theta:.6g} "
                    f"x_t={fit.x_t:.6g} y_t={fit.y_t:.6g}"
                )

    def _flush_metrics(self, out: list[ViewMessage]) -> None:
        metrics = self.pending
        if metrics is None:
            return
        for name, values in self.means.items():
            metrics[name] = sum(values.values()) / len(values)
        data = _JSON_SORTED(metrics).encode()
        out.append(ViewMessage(METRICS_TOPIC, METRICS_VIEW_SCHEMA, self.pending_time, data))
        self.pending = None


class ReferenceViewBuilder(BaseViewBuilder):
    """The straightforward builder: each scene made of the SDK's message objects and
    encoded by it. ``ViewBuilder`` makes the same bytes faster; this one is what it is
    tested against (tests/recorder/view/test_foxglove_fast.py)."""

    def __init__(self, config: RunConfig, *, trail_points: int = TRAIL_POINTS) -> None:
        super().__init__(config, trail_points=trail_points)
        # (rover, state) -> its trail's line through the samples: made again only when the
        # samples change (every trail_stride steps), the rover's last stretch apart
        self._trail_lines: dict[tuple[int, int], LinePrimitive] = {}
        self._shape_line: LinePrimitive | None = None  # the shape's line, for _shape_fit
        self._shape_fit: Similarity | None = None

    def _here(self, pos: np.ndarray) -> list[Point3]:
        return _points(pos)

    def _trail_sampled(self) -> None:
        self._trail_lines.clear()

    def _scene(self, log_time: int, k: int, pos: np.ndarray, here: list[Point3],
               alive: list[bool], real: list[bool] | None) -> bytes:  # fmt: skip
        stamp = _timestamp(log_time)
        half = self.arrow / 2
        last = self.trail[-1][1] if self.trail else here
        heading = self.heading.tolist()
        xy = pos.tolist()
        entities = []
        for i in range(self.n):
            state = 2 if real is not None and real[i] else 0 if alive[i] else 1
            yaw = heading[i]
            x, y = xy[i]
            c, s = math.cos(yaw), math.sin(yaw)
            arrow = ArrowPrimitive(
                pose=Pose(
                    position=Vector3(x=x - half * c, y=y - half * s, z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
                ),
                shaft_length=self.arrow * 0.6,
                shaft_diameter=self.arrow * 0.15,
                head_length=self.arrow * 0.4,
                head_diameter=self.arrow * 0.35,
                color=_COLORS[state],
            )
            trail = self._trail_lines.get((i, state))
            if trail is None:
                points = [p[i] for _, p in self.trail] or [here[i]]
                trail = self._trail_lines[(i, state)] = _line(points, _TRAIL_COLORS[state], 1.5)
            lines = [
                trail,  # the samples of the last lap
                _line([last[i], here[i]], _TRAIL_COLORS[state], 1.5),  # the last sample to here
                _line([here[i], here[(i + 1) % self.n]], _LINK, 1.0),  # to the predecessor
            ]
            entities.append(SceneEntity(timestamp=stamp, frame_id=FRAME, id=f"rover/{i}",
                                        arrows=[arrow], lines=lines))  # fmt: skip
        if self._shape_line is None or self._shape_fit is not self.fit:
            fit = self.fit if self.fit is not None else self.initial
            color = _color(SHAPE_FITTED if self.fit is not None else SHAPE_INITIAL)
            self._shape_line = _line(_points(fit.apply(self.curve)), color, 2.0,
                                     LinePrimitiveLineType.LineLoop)  # fmt: skip
            self._shape_fit = self.fit
        metadata = [
            KeyValuePair(key="k", value=str(k)),
            KeyValuePair(key="fit", value=self.fit_text),
        ]
        entities.append(SceneEntity(timestamp=stamp, frame_id=FRAME, id="shape",
                                    lines=[self._shape_line], metadata=metadata))  # fmt: skip
        return SceneUpdate(entities=entities).encode()


# --- the fast builder: the scene's protobuf written directly ---------------------------
#
# Protobuf's wire format (as the SDK's prost encoder writes it): each set field as its tag
# ((number << 3) | wire type) then its value, fields in number order; a double (wire type
# 1) as 8 little-endian bytes, omitted when it is 0.0 (or -0.0); a sub-message or a string
# (wire type 2) as a varint length then its bytes; a repeated field as its elements one
# after another. The constant pieces (colours, arrow sizes, a line's thickness, the rovers'
# ids) are encoded once by the SDK itself; only positions and headings are written here.


def _varint_of(n: int) -> bytes:
    out = bytearray()
    while n >= 0x80:
        out.append((n & 0x7F) | 0x80)
        n >>= 7
    out.append(n)
    return bytes(out)


_VARINTS = tuple(_varint_of(n) for n in range(1 << 14))  # every length a scene's parts have


def _varint(n: int) -> bytes:
    return _VARINTS[n] if n < 16384 else _varint_of(n)


_DOUBLE = struct.Struct("<d").pack
_POINT_BYTES = 20  # a Point3 with x and y nonzero, as a LinePrimitive.points element
# a Point3 (x, y; z = 0.0 left out) as an element of LinePrimitive.points (field 5)
_POINT_XY = struct.Struct("<BBBdBd").pack
# an ArrowPrimitive's pose (field 1): Pose {position Vector3 {x, y}, orientation
# Quaternion {z, w}}, each value nonzero
_POSE_XYZW = struct.Struct("<BBBBBdBdBBBdBd").pack


def _point_field(x: float, y: float) -> bytes:
    """Point3(x, y, 0) as an element of LinePrimitive.points."""
    if x and y:
        return _POINT_XY(0x2A, 18, 0x09, x, 0x11, y)
    body = (b"\x09" + _DOUBLE(x) if x else b"") + (b"\x11" + _DOUBLE(y) if y else b"")
    return b"\x2a" + _varint(len(body)) + body


def _pose_field(x: float, y: float, qz: float, qw: float) -> bytes:
    """ArrowPrimitive.pose: position (x, y, 0), orientation (0, 0, qz, qw)."""
    if x and y and qz and qw:
        return _POSE_XYZW(0x0A, 40, 0x0A, 18, 0x09, x, 0x11, y, 0x12, 18, 0x19, qz, 0x21, qw)
    position = (b"\x09" + _DOUBLE(x) if x else b"") + (b"\x11" + _DOUBLE(y) if y else b"")
    orientation = (b"\x19" + _DOUBLE(qz) if qz else b"") + (b"\x21" + _DOUBLE(qw) if qw else b"")
    pose = (b"\x0a" + _varint(len(position)) + position
            + b"\x12" + _varint(len(orientation)) + orientation)  # fmt: skip
    return b"\x0a" + _varint(len(pose)) + pose


def _line_parts(color: Color, thickness: float,
                kind=LinePrimitiveLineType.LineStrip) -> tuple[bytes, bytes]:  # fmt: skip
    """A line's encoding before its points (type, thickness, scale_invariant) and after
    them (its colour), as ``_line`` makes it."""
    head = LinePrimitive(type=kind, thickness=thickness, scale_invariant=True).encode()
    return head, LinePrimitive(color=color).encode()


def _line_field(parts: tuple[bytes, bytes], points: bytes) -> bytes:
    """SceneEntity.lines (field 11) element: a line through encoded ``points``."""
    head, tail = parts
    return b"\x5a" + _varint(len(head) + len(points) + len(tail)) + head + points + tail


class ViewBuilder(BaseViewBuilder):
    """The same bytes as ``ReferenceViewBuilder``, made faster: each scene's protobuf is
    written from pieces (each rover's position encoded once a step and shared by its
    three lines, a trail's line once a sample, the constant fields once a run) instead of
    some 200 SDK objects a step."""

    def __init__(self, config: RunConfig, *, trail_points: int = TRAIL_POINTS) -> None:
        super().__init__(config, trail_points=trail_points)
        n = self.n
        self._ids = [SceneEntity(id=f"rover/{i}").encode() for i in range(n)]
        self._frame = SceneEntity(frame_id=FRAME).encode()
        self._arrow_heads, self._arrow_tails = [], []
        for color in _COLORS:  # by rover state
            tail = ArrowPrimitive(
                shaft_length=self.arrow * 0.6,
                shaft_diameter=self.arrow * 0.15,
                head_length=self.arrow * 0.4,
                head_diameter=self.arrow * 0.35,
                color=color,
            ).encode()
            self._arrow_tails.append(tail)
            self._arrow_heads.append(b"\x3a" + _varint(42 + len(tail)))  # the usual pose: 42
        self._trail_parts = [_line_parts(c, 1.5) for c in _TRAIL_COLORS]
        self._link_parts = _line_parts(_LINK, 1.0)
        # a rover's entity when each of its points and its pose is nonzero, the trail apart:
        # its arrow, then its lines' pieces around the points (tail: last sample to here;
        # link: here to the predecessor), each of known length
        two = 2 * _POINT_BYTES
        link_head, self._link_close = self._link_parts
        link_open = b"\x5a" + _varint(len(link_head) + two + len(self._link_close)) + link_head
        self._tail_open, self._middle, self._usual_size = [], [], []
        for state, (head, tail) in enumerate(self._trail_parts):
            self._tail_open.append(b"\x5a" + _varint(len(head) + two + len(tail)) + head)
            self._middle.append(tail + link_open)
            arrow = len(self._arrow_heads[state]) + 42 + len(self._arrow_tails[state])
            lines = len(self._tail_open[state]) + len(self._middle[state]) + len(self._link_close)
            self._usual_size.append(arrow + lines + 2 * two)
        self._usual_size = [[len(i) + size for size in self._usual_size] for i in self._ids]
        # self.trail's samples are each rover's point encoded (``_point_field``)
        self._trail_points: list[bytes] = []  # each rover's trail samples, joined
        self._trail_fields: dict[int, bytes] = {}  # rover * 3 + state -> its trail's field
        self._shape_field: bytes | None = None  # the shape's line, for _shape_fit
        self._shape_fit: Similarity | None = None

    def _trail_sampled(self) -> None:
        self._trail_points = [b"".join(rover) for rover in zip(*[p for _, p in self.trail])]
        self._trail_fields.clear()

    def _here(self, pos: np.ndarray) -> list[bytes]:
        """Each rover's position encoded once, as an element of LinePrimitive.points."""
        return [_POINT_XY(0x2A, 18, 0x09, x, 0x11, y) if x and y else _point_field(x, y)
                for x, y in pos.tolist()]  # fmt: skip

    def _scene(self, log_time: int, k: int, pos: np.ndarray, here: list[bytes],
               alive: list[bool], real: list[bool] | None) -> bytes:  # fmt: skip
        """``ReferenceViewBuilder._scene``'s bytes, written from pieces."""
        n = self.n
        stamp = SceneEntity(timestamp=_timestamp(log_time)).encode() + self._frame
        half = self.arrow / 2
        fixed = len(stamp)
        last = self.trail[-1][1] if self.trail else here
        # every point nonzero (the usual): each line's length known beforehand
        usual = sum(map(len, here)) == _POINT_BYTES * n and sum(map(len, last)) == _POINT_BYTES * n
        # the arrows' poses: the same float operations as the reference's, a list at a time
        heading = self.heading.tolist()
        cos, sin = math.cos, math.sin
        halves = [h / 2 for h in heading]
        qzs, qws = list(map(sin, halves)), list(map(cos, halves))
        pxs = (pos[:, 0] - half * np.array(list(map(cos, heading)))).tolist()
        pys = (pos[:, 1] - half * np.array(list(map(sin, heading)))).tolist()
        states = (
            [2 if r else 0 if a else 1 for a, r in zip(alive, real, strict=True)]
            if real is not None
            else [0 if a else 1 for a in alive]
        )
        trails = self._trail_fields  # rover * 3 + state -> its trail's field, until a sample
        trail_points, trail_parts = self._trail_points, self._trail_parts
        ids, heads, tails = self._ids, self._arrow_heads, self._arrow_tails
        tail_open, middle, link_close = self._tail_open, self._middle, self._link_close
        sizes = self._usual_size
        nexts = here[1:] + here[:1]  # each rover's predecessor's point
        varint = _varint
        parts: list[bytes] = []
        for i, state, px, py, qz, qw, to, at, pred in zip(
            range(n), states, pxs, pys, qzs, qws, last, here, nexts
        ):
            trail = trails.get(i * 3 + state)
            if trail is None:
                points = trail_points[i] if self.trail else at
                trail = trails[i * 3 + state] = _line_field(trail_parts[state], points)
            if usual and px and py and qz and qw:
                pose = _POSE_XYZW(0x0A, 40, 0x0A, 18, 0x09, px, 0x11, py,
                                  0x12, 18, 0x19, qz, 0x21, qw)  # fmt: skip
                size = fixed + sizes[i][state] + len(trail)
                parts += (b"\x12", varint(size), stamp, ids[i], heads[state], pose, tails[state],
                          trail, tail_open[state], to, at, middle[state], at, pred,
                          link_close)  # fmt: skip
                continue
            pose = _pose_field(px, py, qz, qw)
            body = b"".join((
                ids[i],
                b"\x3a", varint(len(pose) + len(tails[state])), pose, tails[state],
                trail,
                _line_field(trail_parts[state], to + at),
                _line_field(self._link_parts, at + pred),
            ))  # fmt: skip
            parts += (b"\x12", varint(len(stamp) + len(body)), stamp, body)
        if self._shape_field is None or self._shape_fit is not self.fit:
            fit = self.fit if self.fit is not None else self.initial
            color = _color(SHAPE_FITTED if self.fit is not None else SHAPE_INITIAL)
            points = b"".join(_point_field(x, y) for x, y in fit.apply(self.curve).tolist())
            kind = LinePrimitiveLineType.LineLoop
            self._shape_field = _line_field(_line_parts(color, 2.0, kind), points)
            self._shape_fit = self.fit
        metadata = [
            KeyValuePair(key="k", value=str(k)),
            KeyValuePair(key="fit", value=self.fit_text),
        ]
        shape = SceneEntity(timestamp=_timestamp(log_time), frame_id=FRAME, id="shape",
                            metadata=metadata).encode() + self._shape_field  # fmt: skip
        parts += (b"\x12", varint(len(shape)), shape)
        return b"".join(parts)
