"""Method 1 and Method 2 (docs/methods.md) as pure controllers.

They are the first two plug-ins (agents/plugin.py; ``method1`` and ``method2`` are their
factories). A controller is built once from a validated ``ControllerConfig`` and a
shape, then called once a step: a ``Sensor`` reading in, the body-frame displacement
and the telemetry map out. Method 2 keeps its frame correction c_i between calls
and draws its rotations from the ``random.Random`` it is given; nothing else is
hidden. All arithmetic is plain Python floats, so one agent's step costs a few
microseconds and gives the same bits in every process.
"""

from __future__ import annotations

import hashlib
import math
import random
from dataclasses import dataclass, field

from agents.angles import wrap
from agents.beta import BetaStrategy, create_beta
from agents.context import Context
from agents.errors import ConfigError, ObservationError
from agents.phase import phase
from agents.runconfig import (
    RunConfig,
    RunConfigError,
    check_controller,
    controller_fields,
    pursuit_terms,
)
from agents.shapes import Shape
from bus.messages import Sensor, TelemetryValue

# Below this length (in the units of the shape's derivative) a displacement or a
# tangent has no usable direction, and Method 2 makes no estimate that step.
MIN_DIRECTION_LENGTH = 1e-9

# Method 1's telemetry map: Method 2's fields, not applicable (as the paper's logs have
# always carried them, so that both methods' telemetry has one layout).
METHOD1_TELEMETRY = {"c": None, "c_est": None, "achievement": None, "beta": None, "rotated": False}
Vec = tuple[float, float]


@dataclass(frozen=True)
class ControllerConfig:
    """The parameters every agent of a run shares."""

    method: int
    n_agents: int
    eta: float = 0.01
    alpha: float = 0.01
    beta: str = "constant"
    beta_params: dict[str, float] = field(default_factory=dict)
    estimator: str = "matched"

    def __post_init__(self) -> None:
        try:  # the run configuration's own checks of these fields: one set of rules
            check_controller(**controller_fields(self))
        except RunConfigError as exc:
            raise ConfigError(str(exc)) from None

    @classmethod
    def from_run(cls, run: RunConfig, method: int | None = None) -> ControllerConfig:
        """The run's controller fields; ``method`` overrides the run's."""
        fields = controller_fields(run)
        if method is not None:
            fields["method"] = method
        return cls(**{**fields, "beta_params": dict(fields["beta_params"])})

    @property
    def lead(self) -> float:
        """1 / N: the phase by which the predecessor is ahead."""
        return 1.0 / self.n_agents

    @property
    def pursuit_terms(self) -> int:
        """L = floor(1 / (N eta)) (``agents.runconfig.pursuit_terms``)."""
        return pursuit_terms(self.n_agents, self.eta)


def agent_rng(seed: int, index: int) -> random.Random:
    """Agent ``index``'s own generator, derived from the run seed (same in every process)."""
    digest = hashlib.sha256(f"cyclic-pursuit/seed={seed}/agent={index}".encode()).digest()
    return random.Random(int.from_bytes(digest[:16], "big"))


class Method1Controller:
    """Shared heading: the agent knows psi_i (the reading's ``heading``)."""

    def __init__(self, config: ControllerConfig, shape: Shape) -> None:
        if config.method != 1:
            raise ConfigError(f"Method1Controller built with method = {config.method}")
        self.config = config
        self.shape = shape
        # read once a step: kept as plain attributes, not derived again each call
        self._eta, self._alpha = config.eta, config.alpha
        self._sum_args = (config.lead, config.eta, config.pursuit_terms)

    def __call__(self, obs: Sensor) -> tuple[Vec, dict[str, TelemetryValue]]:
        heading = obs.heading
        if heading is None:
            raise ObservationError(f"step {obs.k}: Method 1 needs the reading's heading, got nil")
        alpha = self._alpha
        tau = phase(obs.phase0, obs.k, self._eta)
        gx, gy, sx, sy = self.shape.tangent_and_sum(tau, *self._sum_args)
        ch, sh = math.cos(heading), math.sin(heading)
        bx, by = obs.rel
        rx, ry = ch * bx - sh * by, sh * bx + ch * by  # x_n - x_i in the world frame
        vx = gx + alpha * (rx - sx)
        vy = gy + alpha * (ry - sy)
        body = (ch * vx + sh * vy, -sh * vx + ch * vy)
        return body, dict(METHOD1_TELEMETRY)


class Method2Controller:
    """No shared frame: the agent keeps and rotates its own frame correction c_i."""

    def __init__(self, config: ControllerConfig, shape: Shape, rng: random.Random) -> None:
        if config.method != 2:
            raise ConfigError(f"Method2Controller built with method = {config.method}")
        self.config = config
        self.shape = shape
        self.rng = rng
        self.beta: BetaStrategy = create_beta(config.beta, config.beta_params)
        self.estimate_lag = config.eta if config.estimator == "matched" else 0.0
        self.correction = 0.0  # c_i(k)
        self.last_achievement: float | None = None
        self._eta, self._alpha, self._lead = config.eta, config.alpha, config.lead
        self._sum_args = (config.lead, config.eta, config.pursuit_terms)

    def __call__(self, obs: Sensor) -> tuple[Vec, dict[str, TelemetryValue]]:
        alpha = self._alpha
        tau = phase(obs.phase0, obs.k, self._eta)
        c = self.correction
        cc, sc = math.cos(c), math.sin(c)
        gx, gy, sx, sy = self.shape.tangent_and_sum(tau, *self._sum_args)
        rx, ry = obs.rel
        # u = R(c) gamma' + alpha (r - R(c) S), all in the body frame
        ux = cc * gx - sc * gy + alpha * (rx - (cc * sx - sc * sy))
        uy = sc * gx + cc * gy + alpha * (ry - (sc * sx + cc * sy))

        c_est = achievement = None
        if obs.rel_prev is not None:
            dx, dy = rx - obs.rel_prev[0], ry - obs.rel_prev[1]
            tx, ty = self.shape.tangent(tau + self._lead - self.estimate_lag)
            if (
                math.hypot(dx, dy) > MIN_DIRECTION_LENGTH
                and math.hypot(tx, ty) > MIN_DIRECTION_LENGTH
            ):
                c_est = wrap(math.atan2(dy, dx) - math.atan2(ty, tx))
                achievement = abs(wrap(c - c_est))
                self.last_achievement = achievement
        beta = self.beta(obs.k, self.last_achievement)
        rotated = False
        if c_est is not None:
            rotated = self.rng.random() < beta
            if rotated:
                self.correction = c_est
        telemetry = {
            "c": c, "c_est": c_est, "achievement": achievement, "beta": beta, "rotated": rotated
        }  # fmt: skip
        return (ux, uy), telemetry


def no_params(context: Context, name: str) -> None:
    if context.params:
        raise ConfigError(
            f"{name} takes no --controller-param (got {', '.join(sorted(context.params))}): "
            "its parameters are the run's (--alpha, --beta, --estimator, ...)"
        )


def method1(context: Context) -> Method1Controller:
    """The plug-in factory of Method 1 (``agents.controllers:method1``)."""
    no_params(context, "method1")
    return Method1Controller(ControllerConfig.from_run(context.config, 1), context.shape)


def method2(context: Context) -> Method2Controller:
    """The plug-in factory of Method 2 (``agents.controllers:method2``), drawing its
    rotations from the agent's own generator."""
    no_params(context, "method2")
    config = ControllerConfig.from_run(context.config, 2)
    return Method2Controller(config, context.shape, context.rng)
