"""The run configuration: what `swarm/<run>/world/run` carries and the log stores as `run`.

It lives in agents/ because what makes a configuration valid is mostly the agents':
the controller's parameters (``check_controller``, which ``ControllerConfig`` shares),
the beta strategies (agents/beta.py) and the shapes (agents/shapes.py). It uses bus/
for the message format, the key rules and the link table; bus/ never imports it, and
world/, recorder/ and deploy/ take it from here.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents import beta as beta_strategies
from agents.errors import AgentsError
from agents.shapes import MAX_EXTENT, check_scale, shape_from_spec
from bus import keys
from bus.errors import short_repr
from bus.jsonfile import JsonFileError, read_json
from bus.links import LinkError, LinkTable
from bus.messages import MAX_AGENTS, MAX_DISPLACEMENT, pack, unpack

METHODS = (1, 2)
BETA_STRATEGIES = tuple(beta_strategies.STRATEGIES)  # named once, in agents/beta.py
# matched and paper (agents.controllers), then the estimator study's other readings of the
# paper's Method 2 (agents.estimators_study.READINGS, docs/methods.md)
ESTIMATORS = (
    "matched",
    "paper",
    "matched-body",
    "matched-abs-after",
    "matched-abs-after-body",
    "matched-rel-before",
    "matched-rel-before-body",
    "matched-rel-after",
    "matched-rel-after-body",
    "paper-body",
    "paper-abs-after",
    "paper-abs-after-body",
    "paper-rel-before",
    "paper-rel-before-body",
    "paper-rel-after",
    "paper-rel-after-body",
)
CLOCKS = ("lockstep", "realtime")
INITIAL_LAYOUTS = ("circle", "random")
KINEMATICS = ("single-integrator", "unicycle")  # world.kinematics has the unicycle's law
# A TurtleBot3 Burger's limits (its specification; accelerations: turtlebot3_navigation2's
# burger.yaml, acc_lim_x and acc_lim_theta)
DEFAULT_MAX_SPEED = 0.22  # m/s
DEFAULT_MAX_TURN_RATE = 2.84  # rad/s
DEFAULT_MAX_ACCEL = 2.5  # m/s^2
DEFAULT_MAX_TURN_ACCEL = 3.2  # rad/s^2
# The unicycle's defaults: with them Method 1 forms fourier1 with N = 3 at TurtleBot3
# limits; the formation (about 4.2 x 3.6 units of the shape, scaled by 1/eta) is then
# about 2 m across, and the fastest step of fourier1 (41 units) needs 0.94 s at 0.22 m/s.
DEFAULT_SCALE = 0.005  # metres per unit of the shape
DEFAULT_DT = 0.05  # s, the single integrator's step
UNICYCLE_DT = 1.0  # s, the unicycle's step
MAX_SCALE = 1e3  # metres per unit
MAX_LIMIT = 1e6  # speeds and accelerations, SI
MAX_ANGLE_NOISE = 10.0  # rad, standard deviation of bearing and heading noise
RUN_ID_PATTERN = keys.RUN_ID_PATTERN  # ``.match`` or ``.fullmatch``: the whole id
MAX_RUN_ID = keys.MAX_RUN_ID

# Bounds beyond the ranges of the model, so that no value overflows later. Also:
# MAX_AGENTS (bus.messages): rovers, the message format's bound (world/state lists N of each);
# MAX_EXTENT (agents.shapes): paper units, the radius and the shape scaled by 1/eta.
MAX_STEPS = 10**9  # steps of a run: 1.6 years at 20 Hz
MAX_SEED = 2**64 - 1  # seeds are 64-bit
MIN_ETA = 1e-5  # one lap of the shape in at most 100,000 steps
MAX_RATE = 1e4  # Hz, realtime ticks
MAX_SECONDS = 1e6  # dt, cmd_timeout, step_timeout (a timeout must fit threading's waits)
# A command is at most |gamma'| (1 + alpha L) + 2 alpha radius (L = floor(1 / (N eta)), the
# pursuit terms); a configuration whose bound exceeds what the world accepts
# (MAX_DISPLACEMENT) would have its first commands rejected and its rovers never move.
MAX_COMMAND = MAX_DISPLACEMENT
# The plug-in's record: its reference, file name and parameters
CONTROLLER_SPEC_FIELDS = ("file", "params", "ref", "sha256")
SHA256_PATTERN = re.compile(r"[0-9a-f]{64}")
MAX_REF = 256
MAX_PARAMS = 64


class RunConfigError(AgentsError, ValueError):
    """A run configuration value out of its range; ``field`` names it where one field is
    at fault (None for a file that does not read, or unknown fields)."""

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


def _default_shape() -> dict[str, Any]:
    return {"kind": "builtin", "name": "fourier1"}


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_finite(value: object) -> bool:
    """A finite int or float (not a bool; an int beyond the float range is not finite)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def pursuit_terms(n_agents: int, eta: float) -> int:
    """L = floor(1 / (N eta)); the small epsilon keeps e.g. 1 / (10 * 0.01) at 10."""
    return math.floor(1.0 / (n_agents * eta) + 1e-9)


# The fields a controller is built from (agents.controllers.ControllerConfig has these).
CONTROLLER_FIELDS = ("method", "n_agents", "eta", "alpha", "beta", "beta_params", "estimator")


def controller_fields(config: object) -> dict[str, Any]:
    """The CONTROLLER_FIELDS of a RunConfig or ControllerConfig, by name."""
    return {name: getattr(config, name) for name in CONTROLLER_FIELDS}


def check_controller(
    *,
    method: object,
    n_agents: object,
    eta: object,
    alpha: object,
    beta: object,
    beta_params: object,
    estimator: object,
) -> None:
    """The checks of what a controller is built from (RunConfig and ControllerConfig
    share them); RunConfigError naming the field."""

    def bad(name: str, value: object, why: str) -> RunConfigError:
        return RunConfigError(f"run configuration: {name} = {short_repr(value)}: {why}", name)

    if not _is_int(method) or method not in METHODS:
        raise bad("method", method, "must be 1 or 2")
    if not _is_int(n_agents) or not 2 <= n_agents <= MAX_AGENTS:
        raise bad("n_agents", n_agents, f"must be an integer in [2, {MAX_AGENTS}]")
    for name, value in (("eta", eta), ("alpha", alpha)):
        if not _is_finite(value):
            raise bad(name, value, "must be a finite number")
    if not MIN_ETA <= eta < 1.0:
        raise bad("eta", eta, f"must lie in [{MIN_ETA:g}, 1)")
    if not alpha > 0.0:
        raise bad("alpha", alpha, "must be > 0")
    if not isinstance(beta, str) or beta not in BETA_STRATEGIES:
        raise bad("beta", beta, f"must be one of {', '.join(BETA_STRATEGIES)}")
    if not isinstance(estimator, str) or estimator not in ESTIMATORS:
        raise bad("estimator", estimator, f"must be one of {', '.join(ESTIMATORS)}")
    if not isinstance(beta_params, dict) or not all(
        isinstance(k, str) and _is_finite(v) for k, v in beta_params.items()
    ):
        raise bad("beta_params", beta_params, "must map parameter names to finite numbers")
    try:
        beta_strategies.create_beta(beta, beta_params)
    except AgentsError as exc:
        raise bad("beta_params", beta_params, str(exc)) from None


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run. Defaults are the paper's settings (docs/methods.md#the-start).

    Every value is checked here, shape, beta constants and link table included, against
    the model's ranges and against bounds that keep every later computation finite (see
    the ``MAX_*`` constants): a configuration that constructs runs.
    """

    run_id: str = "run"
    n_agents: int = 3
    shape: dict[str, Any] = field(default_factory=_default_shape)
    method: int = 1
    beta: str = "constant"
    beta_params: dict[str, float] = field(default_factory=dict)
    estimator: str = "matched"
    eta: float = 0.01
    alpha: float = 0.01
    steps: int = 1000
    seed: int = 0
    frame_spread: float = math.pi
    radius: float = 15.0
    clock: str = "lockstep"
    dt: float | None = None  # None: DEFAULT_DT, or UNICYCLE_DT for unicycles
    rate: float = 20.0
    cmd_timeout: float = 0.5
    step_timeout: float = 1.0
    links: dict[str, Any] | None = None
    # Fields below are left out of to_wire at their defaults (WIRE_OPTIONAL), so that the
    # wire form and the logs of a configuration that does not use them stay as before.
    kinematics: str = "single-integrator"
    scale: float = DEFAULT_SCALE
    max_speed: float = DEFAULT_MAX_SPEED
    max_turn_rate: float = DEFAULT_MAX_TURN_RATE
    max_accel: float = DEFAULT_MAX_ACCEL
    max_turn_accel: float = DEFAULT_MAX_TURN_ACCEL
    range_noise: float = 0.0
    bearing_noise: float = 0.0
    heading_noise: float = 0.0
    max_range: float | None = None
    robots: tuple[int, ...] = ()
    pose_timeout: float = 1.0  # s: a real rover without a new pose for this long is lost
    # The plug-in controller (agents.plugin.controller_spec: ref, file, sha256, params);
    # None: the paper's method ``method`` names.
    controller: dict[str, Any] | None = None
    max_step: float | None = None  # the longest displacement of a step the world takes
    # where the rovers start: "circle" (the paper's, of ``radius``), "random" (uniform in
    # the disc of ``radius``, from the seed) or per agent [x, y] or [x, y, heading]
    initial: str | list[list[float]] = "circle"

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> RunConfigError:
            value = short_repr(getattr(self, name))
            return RunConfigError(f"run configuration: {name} = {value}: {why}", name)

        if not isinstance(self.kinematics, str) or self.kinematics not in KINEMATICS:
            raise bad("kinematics", f"must be one of {', '.join(KINEMATICS)}")
        if self.dt is None:
            dt = UNICYCLE_DT if self.kinematics == "unicycle" else DEFAULT_DT
            object.__setattr__(self, "dt", dt)

        if not isinstance(self.run_id, str) or not RUN_ID_PATTERN.fullmatch(self.run_id):
            raise bad(
                "run_id",
                f"at most {MAX_RUN_ID} letters, digits, '_', '.' and '-', "
                "starting with a letter or digit",
            )
        check_controller(**controller_fields(self))
        if not _is_int(self.steps) or not 1 <= self.steps <= MAX_STEPS:
            raise bad("steps", f"must be an integer in [1, {MAX_STEPS}]")
        if not _is_int(self.seed) or not 0 <= self.seed <= MAX_SEED:
            raise bad("seed", "must be an integer in [0, 2**64 - 1]")
        if not isinstance(self.clock, str) or self.clock not in CLOCKS:
            raise bad("clock", f"must be one of {', '.join(CLOCKS)}")
        for name in ("frame_spread", "radius", "dt", "rate", "cmd_timeout", "step_timeout"):
            if not _is_finite(getattr(self, name)):
                raise bad(name, "must be a finite number")
        for name, high in (
            ("radius", MAX_EXTENT),
            ("dt", MAX_SECONDS),
            ("rate", MAX_RATE),
            ("cmd_timeout", MAX_SECONDS),
            ("step_timeout", MAX_SECONDS),
        ):
            if not 0.0 < getattr(self, name) <= high:
                raise bad(name, f"must lie in (0, {high:g}]")
        if not 0.0 <= self.frame_spread <= math.pi:
            raise bad("frame_spread", "must lie in [0, pi]")
        self._check_rovers(bad)
        self._check_shape(bad)
        self._check_links(bad)
        self._check_plugin(bad)

    def _check_plugin(self, bad: Callable[[str, str], RunConfigError]) -> None:
        """The plug-in's record (not its code: the agents load and check that) and the
        world's bound on a step."""
        if self.max_step is not None and not (
            _is_finite(self.max_step) and 0.0 < self.max_step <= MAX_COMMAND
        ):
            raise bad("max_step", f"must be None (no bound) or a number in (0, {MAX_COMMAND:g}]")
        self._check_initial(bad)
        spec = self.controller
        if spec is None:
            return
        if not isinstance(spec, dict) or set(spec) != set(CONTROLLER_SPEC_FIELDS):
            raise bad("controller", f"must be a map of {', '.join(CONTROLLER_SPEC_FIELDS)}")
        for name in ("ref", "file"):
            if not isinstance(spec[name], str) or not 0 < len(spec[name]) <= MAX_REF:
                raise bad("controller", f"{name} must be text of 1 to {MAX_REF} characters")
        digest = spec["sha256"]
        if not isinstance(digest, str) or not SHA256_PATTERN.fullmatch(digest):
            raise bad("controller", "sha256 must be 64 lower-case hexadecimal digits")
        params = spec["params"]
        if not isinstance(params, dict) or len(params) > MAX_PARAMS:
            raise bad("controller", f"params must be a map of at most {MAX_PARAMS} entries")
        for key, value in params.items():
            if not isinstance(key, str) or not 0 < len(key) <= MAX_REF:
                raise bad("controller", f"params: {short_repr(key)} is no parameter name")
            if not (_is_finite(value) or (isinstance(value, str) and len(value) <= MAX_REF)):
                raise bad("controller", f"params: {key} must be a finite number or text")
        # in sorted order, as a configuration file has it: the same bytes on the wire and
        # in the log whether the configuration came through a file or not
        canonical = {name: spec[name] for name in sorted(spec)}
        canonical["params"] = {key: params[key] for key in sorted(params)}
        object.__setattr__(self, "controller", canonical)

    def _check_rovers(self, bad: Callable[[str, str], RunConfigError]) -> None:
        """Kinematic limits, sensor noise and range, real rovers."""
        for name, high in (
            ("scale", MAX_SCALE),
            ("max_speed", MAX_LIMIT),
            ("max_turn_rate", MAX_LIMIT),
            ("max_accel", MAX_LIMIT),
            ("max_turn_accel", MAX_LIMIT),
        ):
            value = getattr(self, name)
            if not _is_finite(value) or not 0.0 < value <= high:
                raise bad(name, f"must be a number in (0, {high:g}]")
        for name, high in (
            ("range_noise", MAX_EXTENT),
            ("bearing_noise", MAX_ANGLE_NOISE),
            ("heading_noise", MAX_ANGLE_NOISE),
        ):
            value = getattr(self, name)
            if not _is_finite(value) or not 0.0 <= value <= high:
                raise bad(name, f"must be a number in [0, {high:g}]")
        if self.max_range is not None and not (
            _is_finite(self.max_range) and 0.0 < self.max_range <= MAX_EXTENT
        ):
            raise bad("max_range", f"must be None (unlimited) or a number in (0, {MAX_EXTENT:g}]")
        robots = self.robots
        if isinstance(robots, list):  # the wire form
            robots = tuple(robots)
        if (
            not isinstance(robots, tuple)
            or not all(_is_int(i) and 0 <= i < self.n_agents for i in robots)
            or len(set(robots)) != len(robots)
        ):
            raise bad("robots", f"must be distinct agent indices in [0, {self.n_agents})")
        if not _is_finite(self.pose_timeout) or not 0.0 < self.pose_timeout <= MAX_SECONDS:
            raise bad("pose_timeout", f"must be a number in (0, {MAX_SECONDS:g}]")
        object.__setattr__(self, "robots", tuple(sorted(robots)))

    def _check_shape(self, bad: Callable[[str, str], RunConfigError]) -> None:
        """A shape that builds, whose formation (scaled by 1/eta) and commands stay finite."""
        if not isinstance(self.shape, dict) or "kind" not in self.shape:
            raise bad("shape", "must be a shape spec dict with a 'kind'")
        try:
            shape = shape_from_spec(self.shape)
            tangent_bound = check_scale(shape, self.eta)[1] * self.eta
        except AgentsError as exc:
            raise bad("shape", str(exc)) from None
        terms = pursuit_terms(self.n_agents, self.eta)
        command = tangent_bound * (1.0 + self.alpha * terms) + 2.0 * self.alpha * self.radius
        if not command <= MAX_COMMAND:
            raise bad(
                "alpha",
                f"with eta = {self.eta:g}, N = {self.n_agents}, radius = {self.radius:g} and "
                f"this shape, commands may reach {command:.3g}, beyond the {MAX_COMMAND:g} "
                "the world accepts: lower alpha or the radius, or raise eta",
            )

    def _check_initial(self, bad: Callable[[str, str], RunConfigError]) -> None:
        initial = self.initial
        if isinstance(initial, str):
            if initial not in INITIAL_LAYOUTS:
                raise bad("initial", f"must be one of {', '.join(INITIAL_LAYOUTS)} or poses")
            return
        if isinstance(initial, tuple):
            initial = list(initial)
        if not isinstance(initial, list) or len(initial) != self.n_agents:
            raise bad(
                "initial", f"must list one [x, y] or [x, y, heading] per agent ({self.n_agents})"
            )
        poses = []
        for i, pose in enumerate(initial):
            if (
                not isinstance(pose, list | tuple)
                or len(pose) not in (2, 3)
                or len({len(p) for p in initial if isinstance(p, list | tuple)}) != 1
                or not all(_is_finite(v) and abs(v) <= MAX_EXTENT for v in pose)
            ):
                raise bad(
                    "initial",
                    f"agent {i}: a pose is [x, y] or [x, y, heading] of finite numbers within "
                    f"{MAX_EXTENT:g}, the same form for every agent",
                )
            poses.append([float(v) for v in pose])
        object.__setattr__(self, "initial", poses)

    def _check_links(self, bad: Callable[[str, str], RunConfigError]) -> None:
        if self.links is None:
            return
        if not isinstance(self.links, dict):
            raise bad("links", "must be a link table (dict) or None")
        try:
            table = LinkTable.from_wire(self.links)
        except LinkError as exc:
            raise bad("links", short_repr(str(exc))) from None
        if table.n_agents != self.n_agents:
            raise bad("links", f"{table.n_agents} links for {self.n_agents} agents")

    @property
    def period(self) -> int:
        """P = round(1 / eta) steps make one lap of the shape (docs/methods.md#the-metric-ds)."""
        return round(1.0 / self.eta)

    def replace(self, **changes: Any) -> RunConfig:
        return dataclasses.replace(self, **changes)

    def to_wire(self) -> dict[str, Any]:
        """Every field, but those of WIRE_OPTIONAL at their defaults (from_wire fills them)."""
        wire = dataclasses.asdict(self)
        for name, default in WIRE_OPTIONAL.items():
            if wire[name] == default:
                del wire[name]
        if "robots" in wire:
            wire["robots"] = list(wire["robots"])
        return wire

    @classmethod
    def from_wire(cls, data: dict[str, Any]) -> RunConfig:
        if not isinstance(data, dict):
            raise RunConfigError(f"run configuration must be a map, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(
            key if isinstance(key, str) and len(key) <= 40 else short_repr(key)
            for key in data
            if key not in known
        )
        if unknown:
            raise RunConfigError(f"run configuration: unknown fields {', '.join(unknown)}")
        return cls(**data)

    def encode(self) -> bytes:
        """The ``world/run`` payload: the msgpack map of ``to_wire``."""
        return pack(self.to_wire())

    @classmethod
    def decode(cls, payload: bytes) -> RunConfig:
        """Inverse of ``encode``: MessageError (with its reason) for bytes that are no
        msgpack map, RunConfigError for a map that is no valid configuration."""
        return cls.from_wire(unpack(payload))

    def to_file(self, path: str | Path) -> None:
        """The ``--config FILE`` format of the nodes: JSON of ``to_wire``."""
        text = json.dumps(self.to_wire(), indent=1, sort_keys=True)
        Path(path).write_text(text, encoding="utf-8")

    @classmethod
    def from_file(cls, path: str | Path) -> RunConfig:
        """Read ``to_file``'s JSON; RunConfigError naming the file and the problem."""
        try:
            data = read_json(path, "run configuration")
        except JsonFileError as exc:
            raise RunConfigError(str(exc)) from None
        try:
            return cls.from_wire(data)
        except RunConfigError as exc:
            raise RunConfigError(f"{path}: {exc}") from None


# The fields to_wire leaves out at their defaults: those added after the paper's runs.
WIRE_OPTIONAL = {
    f.name: f.default
    for f in dataclasses.fields(RunConfig)
    if f.name
    in (
        "kinematics",
        "scale",
        "max_speed",
        "max_turn_rate",
        "max_accel",
        "max_turn_accel",
        "range_noise",
        "bearing_noise",
        "heading_noise",
        "max_range",
        "robots",
        "pose_timeout",
        "controller",
        "max_step",
        "initial",
    )
}


def config_difference(ours: RunConfig, theirs: RunConfig, whose: str) -> str | None:
    """None where two run configurations are the same run, else the fields that differ
    (the first three, by name) in one phrase: ``alpha 1.5 (the world's 0.01)``."""
    a, b = (json.loads(json.dumps(c.to_wire(), sort_keys=True)) for c in (ours, theirs))
    names = sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))
    if not names:
        return None
    return ", ".join(
        f"{k} {_short(a.get(k, 'default'))} ({whose} {_short(b.get(k, 'default'))})"
        for k in names[:3]
    ) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def _short(value: object) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return text if len(text) <= 40 else text[:37] + "..."
