"""Readings of the paper's Method 2 estimate, for the estimator study (docs/methods.md).

The paper's Section 3.2 (``subsc:method2``) leaves open where its equations admit more
than one implementation:

- the **phase** of the predecessor's tangent that its displacement is compared with:
  tau_{n(i)}(k) as Eq. (theta_ni) is printed (``paper``), or tau_{n(i)}(k) - eta, the
  phase of the command that moved it from k-1 to k (``matched``);
- what the **displacement** measures: the predecessor's own move,
  x_{n(i)}(k) - x_{n(i)}(k-1), both seen from x_i(k) as the text says (``abs``), or the
  change of the relative position between two readings, which also holds the agent's
  own move (``rel``);
- **when** the achievement rate A_i is taken: against the correction the agent draws
  with at step k, before it decides to rotate (``before``), or after that decision, so
  that a rotation leaves A = 0 for the next step's beta (``after``).

A ``Reading`` fixes one choice of each; ``READINGS`` names them (``matched`` and
``paper`` are the two of ``agents.controllers``; the others are the study's). Where the
agents' frames start (aligned or not, the paper's assumption A5) is the run
configuration's ``frame_spread``, not a reading.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from itertools import product

from agents.angles import wrap
from agents.beta import BetaStrategy, create_beta
from agents.context import Context
from agents.controllers import MIN_DIRECTION_LENGTH, ControllerConfig, no_params
from agents.errors import ConfigError
from agents.phase import phase
from agents.shapes import Shape
from bus.messages import Sensor, TelemetryValue


@dataclass(frozen=True)
class Reading:
    """One implementation of the paper's Method 2 estimate and achievement rate."""

    phase: str  # "matched": tau_n(k) - eta; "paper": tau_n(k)
    displacement: str  # "abs": r(k) - p(k); "rel": r(k) - r(k-1)
    achievement: str  # "before" or "after" the step's rotation
    pursuit: str = "corrected"  # the pursuit sum S turned by c_i ("corrected") or not ("body")

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("phase", self.phase, ("matched", "paper")),
            ("displacement", self.displacement, ("abs", "rel")),
            ("achievement", self.achievement, ("before", "after")),
            ("pursuit", self.pursuit, ("corrected", "body")),
        ):
            if value not in allowed:
                raise ConfigError(f"reading: {name} = {value!r}, not one of {allowed}")

    @property
    def name(self) -> str:
        """``paper-rel-after`` etc.; the two readings of agents.controllers keep theirs."""
        body = "-body" if self.pursuit == "body" else ""
        if self.displacement == "abs" and self.achievement == "before":
            return self.phase + body
        return f"{self.phase}-{self.displacement}-{self.achievement}{body}"


READINGS: dict[str, Reading] = {
    r.name: r
    for r in (Reading(*c) for c in product(("matched", "paper"), ("abs", "rel"),
                                           ("before", "after"), ("corrected", "body")))
}  # fmt: skip
STUDY_ESTIMATORS = tuple(name for name in READINGS if name not in ("matched", "paper"))


class ReadingController:
    """Method 2 (as ``agents.controllers.Method2Controller``) under one ``Reading``.

    Under ``READINGS["matched"]`` and ``READINGS["paper"]`` it gives the same commands
    and telemetry as Method2Controller, bit for bit (tests/agents/test_estimators_study.py):
    it is the slow, plain reference for the study's other readings.
    """

    def __init__(
        self, config: ControllerConfig, shape: Shape, rng: random.Random, reading: Reading
    ) -> None:
        if config.method != 2:
            raise ConfigError(f"ReadingController built with method = {config.method}")
        self.config, self.shape, self.rng, self.reading = config, shape, rng, reading
        self.beta: BetaStrategy = create_beta(config.beta, config.beta_params)
        self.lag = config.eta if reading.phase == "matched" else 0.0
        self.correction = 0.0
        self.last_achievement: float | None = None
        self._last_rel: tuple[float, float] | None = None

    def _displacement(self, obs: Sensor) -> tuple[float, float] | None:
        rx, ry = obs.rel
        if self.reading.displacement == "abs":
            prev = obs.rel_prev
        else:
            prev, self._last_rel = self._last_rel, (rx, ry)
        return None if prev is None else (rx - prev[0], ry - prev[1])

    def __call__(self, obs: Sensor) -> tuple[tuple[float, float], dict[str, TelemetryValue]]:
        cfg = self.config
        alpha, lead = cfg.alpha, cfg.lead
        tau = phase(obs.phase0, obs.k, cfg.eta)
        c = self.correction
        cc, sc = math.cos(c), math.sin(c)
        gx, gy, sx, sy = self.shape.tangent_and_sum(tau, lead, cfg.eta, cfg.pursuit_terms)
        rx, ry = obs.rel
        if self.reading.pursuit == "body":
            ux = cc * gx - sc * gy + alpha * (rx - sx)
            uy = sc * gx + cc * gy + alpha * (ry - sy)
        else:
            ux = cc * gx - sc * gy + alpha * (rx - (cc * sx - sc * sy))
            uy = sc * gx + cc * gy + alpha * (ry - (sc * sx + cc * sy))

        c_est = achievement = None
        moved = self._displacement(obs)
        if moved is not None:
            dx, dy = moved
            tx, ty = self.shape.tangent(tau + lead - self.lag)
            if (
                math.hypot(dx, dy) > MIN_DIRECTION_LENGTH
                and math.hypot(tx, ty) > MIN_DIRECTION_LENGTH
            ):
                c_est = wrap(math.atan2(dy, dx) - math.atan2(ty, tx))
                achievement = abs(wrap(c - c_est))
                if self.reading.achievement == "before":
                    self.last_achievement = achievement
        beta = self.beta(obs.k, self.last_achievement)
        rotated = False
        if c_est is not None:
            rotated = self.rng.random() < beta
            if rotated:
                self.correction = c_est
            if self.reading.achievement == "after":
                self.last_achievement = abs(wrap(self.correction - c_est))
        telemetry = {
            "c": c, "c_est": c_est, "achievement": achievement, "beta": beta, "rotated": rotated
        }  # fmt: skip
        return (ux, uy), telemetry


def method2_reading(context: Context) -> ReadingController:
    """The plug-in factory of the study's readings of Method 2
    (``agents.estimators_study:method2_reading``): the run's ``--estimator`` names one."""
    no_params(context, "method2")
    config = ControllerConfig.from_run(context.config, 2)
    return ReadingController(config, context.shape, context.rng, READINGS[config.estimator])
