"""Method 1 and Method 2 (SPEC sections 4 and 5) as pure controllers.

A controller is built once from a validated ``ControllerConfig`` and a shape,
then called once a step: a ``Sensor`` reading in, a body-frame ``Command`` and
its ``Telemetry`` out. Method 2 keeps its frame correction c_i between calls
and draws its rotations from the ``random.Random`` it is given; nothing else is
hidden. All arithmetic is plain Python floats, so one agent's step costs a few
microseconds and gives the same bits in every process.
"""

from __future__ import annotations

import hashlib
import math
import random
from dataclasses import dataclass, field

from agents.beta import BetaStrategy, create_beta
from agents.errors import ConfigError, ObservationError
from agents.estimators_study import READINGS, STUDY_ESTIMATORS, ReadingController
from agents.phase import phase
from agents.shapes import Shape
from bus.messages import Command, Sensor, Telemetry
from bus.runconfig import (
    RunConfig,
    RunConfigError,
    check_controller,
    controller_fields,
    pursuit_terms,
)

# Below this length (in the units of the shape's derivative) a displacement or a
# tangent has no usable direction, and Method 2 makes no estimate that step.
MIN_DIRECTION_LENGTH = 1e-9


def wrap(angle: float) -> float:
    """The angle mapped into [-pi, pi)."""
    wrapped = (angle + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if wrapped >= math.pi else wrapped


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
    def from_run(cls, run: RunConfig) -> ControllerConfig:
        fields = controller_fields(run)
        return cls(**{**fields, "beta_params": dict(fields["beta_params"])})

    @property
    def lead(self) -> float:
        """1 / N: the phase by which the predecessor is ahead."""
        return 1.0 / self.n_agents

    @property
    def pursuit_terms(self) -> int:
        """L = floor(1 / (N eta)) (``bus.runconfig.pursuit_terms``)."""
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

    def __call__(self, obs: Sensor) -> tuple[Command, Telemetry]:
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
        return Command(obs.k, body), Telemetry(obs.k, tau)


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

    def __call__(self, obs: Sensor) -> tuple[Command, Telemetry]:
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
        telemetry = Telemetry(
            k=obs.k, tau=tau, c=c, c_est=c_est, achievement=achievement, beta=beta, rotated=rotated
        )
        return Command(k=obs.k, v=(ux, uy)), telemetry


Controller = Method1Controller | Method2Controller | ReadingController


def create_controller(
    config: ControllerConfig, shape: Shape, *, rng: random.Random | None = None
) -> Controller:
    """Agent i's controller; Method 2 needs the agent's generator (see ``agent_rng``)."""
    if config.method == 1:
        return Method1Controller(config, shape)
    if rng is None:
        raise ConfigError("Method 2 needs a random generator (agent_rng(seed, index))")
    if config.estimator in STUDY_ESTIMATORS:  # the estimator study's readings
        return ReadingController(config, shape, rng, READINGS[config.estimator])
    return Method2Controller(config, shape, rng)
