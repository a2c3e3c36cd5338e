"""Differential-drive (unicycle) rovers: the tracker and the exact step (docs/kinematics.md).

Pure functions on floats, SI units (metres, radians, seconds; REP 103: x forward,
y left, angles counter-clockwise). The world converts shape units with ``scale``
(metres per unit) before calling them.

The tracker's law (``track``), for a commanded displacement (dx, dy) in the rover's
body frame, to be made in one step of ``dt`` seconds, from the previous command
(v0, w0):

1. a = atan2(dy, dx), the bearing of the target, rho = hypot(dx, dy).
2. Ahead (|a| <= pi/2): the circular arc from the rover's pose through the target,
   tangent to its heading: w* = 2 a / dt, v* = rho (a / sin a) / dt (v* = rho / dt on
   a straight line). Unlimited, this reaches the target exactly in one step.
   Behind (|a| > pi/2): turn in place towards it, v* = 0, w* = a / dt. The rover
   never drives backwards.
3. Speed limits, keeping the arc's curvature: (v, w) = lam (v*, w*) with
   lam = min(1, v_max / |v*|, w_max / |w*|): the rover follows the same arc, less far.
4. Acceleration limits, each on its own: v within v0 +- a_max dt, w within
   w0 +- alpha_max dt, then the speed limits again.

``step`` integrates constant (v, w) over dt exactly (a circular arc).
The defaults are a TurtleBot3 Burger's: 0.22 m/s and 2.84 rad/s (its specification),
and the acceleration limits its navigation stack is tuned with (turtlebot3_navigation2,
burger.yaml: acc_lim_x 2.5 m/s^2, acc_lim_theta 3.2 rad/s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agents import runconfig
from agents.angles import wrap
from world.errors import WorldError

KINEMATICS = runconfig.KINEMATICS
MAX_SPEED = runconfig.DEFAULT_MAX_SPEED
MAX_TURN_RATE = runconfig.DEFAULT_MAX_TURN_RATE
MAX_ACCEL = runconfig.DEFAULT_MAX_ACCEL
MAX_TURN_ACCEL = runconfig.DEFAULT_MAX_TURN_ACCEL


@dataclass(frozen=True)
class Limits:
    """A differential-drive rover's limits: speeds and their accelerations (SI)."""

    max_speed: float = MAX_SPEED
    max_turn_rate: float = MAX_TURN_RATE
    max_accel: float = MAX_ACCEL
    max_turn_accel: float = MAX_TURN_ACCEL

    def __post_init__(self) -> None:
        for name in ("max_speed", "max_turn_rate", "max_accel", "max_turn_accel"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise WorldError(f"{name} must be a number, got {value!r}")
            if not (math.isfinite(value) and value > 0.0):
                raise WorldError(f"{name} must be finite and > 0, got {value!r}")


def _clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


def track(
    dx: float, dy: float, v0: float, w0: float, dt: float, limits: Limits
) -> tuple[float, float]:
    """(v, w) that moves a rover by the body-frame displacement (dx, dy) in ``dt``,
    within ``limits``, from the previous command (v0, w0) (the module's law)."""
    a = math.atan2(dy, dx)
    rho = math.hypot(dx, dy)
    if rho == 0.0:
        v, w = 0.0, 0.0
    elif abs(a) <= 0.5 * math.pi:
        w = 2.0 * a / dt
        v = rho / dt if a == 0.0 else rho * (a / math.sin(a)) / dt
    else:
        v, w = 0.0, a / dt
    lam = 1.0
    if v > limits.max_speed:
        lam = limits.max_speed / v
    if abs(w) * lam > limits.max_turn_rate:
        lam = limits.max_turn_rate / abs(w)
    v, w = v * lam, w * lam
    dv, dw = limits.max_accel * dt, limits.max_turn_accel * dt
    v = _clamp(v, v0 - dv, v0 + dv)
    w = _clamp(w, w0 - dw, w0 + dw)
    v = _clamp(v, -limits.max_speed, limits.max_speed)
    w = _clamp(w, -limits.max_turn_rate, limits.max_turn_rate)
    return v, w


def step(
    x: float, y: float, phi: float, v: float, w: float, dt: float
) -> tuple[float, float, float]:
    """The pose after driving (v, w) for ``dt`` from (x, y, phi): exact, a circular arc.

    The chord has length v dt sin(h) / h at angle phi + h, h = w dt / 2; this form has
    no cancellation as w goes to 0.
    """
    h = 0.5 * w * dt
    chord = v * dt * (1.0 if h == 0.0 else math.sin(h) / h)  # sin(h) / h first: h may be tiny
    heading = phi + h
    return x + chord * math.cos(heading), y + chord * math.sin(heading), wrap(phi + 2.0 * h)


def step_reference(
    x: float, y: float, phi: float, v: float, w: float, dt: float, substeps: int = 10_000
) -> tuple[float, float, float]:
    """``step`` by brute force: many small midpoint steps (slow; for the tests)."""
    h = dt / substeps
    for _ in range(substeps):
        mid = phi + 0.5 * w * h
        x += v * h * math.cos(mid)
        y += v * h * math.sin(mid)
        phi += w * h
    return x, y, wrap(phi)
