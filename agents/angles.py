"""Angles: one wrap for the controllers, the world's rovers and the robot bridge."""

from __future__ import annotations

import math


def wrap(angle: float) -> float:
    """The angle mapped into [-pi, pi): never +pi, also where rounding would give it."""
    wrapped = (angle + math.pi) % (2.0 * math.pi) - math.pi
    return -math.pi if wrapped >= math.pi else wrapped
