"""Real rovers in the world (docs/protocol.md): their poses in, their velocity commands out.

The world integrates no real rover. A localisation source (motion capture, or odometry
in a shared frame, e.g. through deploy/robot/ros2_bridge.py) publishes each real
rover's ``pose`` (metres, world frame); ``RobotPoses`` keeps the freshest one of each,
in shape units (divided by ``scale``), and when it arrived. The world sets it into its
engine before it computes the readings of a step, and after the step sends the rover the
``cmd_vel`` that the engine's tracker made of the agent's command.

Freshness: a pose must be newer (by its ``t``) than the last one taken from that rover,
or it is dropped (``stale``). Lockstep waits, for at most ``pose_timeout`` seconds, for a
pose that arrived after the rover's last ``cmd_vel`` was sent; realtime takes the
freshest. A rover with no new pose for ``pose_timeout`` seconds is lost (the world stops
it with a zero ``cmd_vel`` and records a ``robot-lost`` event).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from agents.runconfig import RunConfig
from bus.errors import MessageError
from bus.messages import Pose
from world.kinematics import Limits, track
from world.stats import Rejections


@dataclass(frozen=True, slots=True)
class Fix:
    """A real rover's pose in shape units, world frame, and when it arrived (monotonic s)."""

    received: float
    t: float  # the localisation's time stamp (s)
    x: float
    y: float
    phi: float


def to_shape_units(pose: Pose, scale: float) -> tuple[float, float, float] | None:
    """(x, y, phi) of a pose in shape units; None if dividing by ``scale`` overflows."""
    x, y = pose.x / scale, pose.y / scale
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    return x, y, pose.phi


class RobotPoses:
    """The freshest pose of each real rover, filled by Zenoh's threads, read by the step
    loop. ``changed`` is notified on every pose taken."""

    def __init__(self, robots: Iterable[int], scale: float, rejected: Rejections) -> None:
        self.robots = tuple(robots)
        self.scale = scale
        self.rejected = rejected
        self.fixes: dict[int, Fix] = {}
        self.changed = threading.Condition()

    def take(self, agent: int, payload: bytes, received: float | None = None) -> bool:
        """A ``pose`` payload from ``agent``: kept if valid and newer, else counted."""
        received = time.monotonic() if received is None else received
        try:
            pose = Pose.decode(payload)
        except MessageError as exc:
            self.rejected.add("pose", exc.reason)
            return False
        units = to_shape_units(pose, self.scale)
        if units is None:
            self.rejected.add("pose", "out-of-range")
            return False
        with self.changed:
            last = self.fixes.get(agent)
            if last is not None and pose.t <= last.t:
                self.rejected.add("pose", "stale")
                return False
            self.fixes[agent] = Fix(received, pose.t, *units)
            self.changed.notify_all()
        return True

    def callback(self, agent: int) -> Callable:
        """The callback of real rover ``agent``'s ``pose`` subscriber."""

        def on_pose(sample) -> None:
            self.take(agent, sample.payload.to_bytes())

        return on_pose

    def freshest(self, agent: int) -> Fix | None:
        with self.changed:
            return self.fixes.get(agent)

    def missing(self, agents: Iterable[int]) -> list[int]:
        """The rovers of ``agents`` that have sent no pose yet."""
        with self.changed:
            return [a for a in agents if a not in self.fixes]

    def wait_newer(
        self,
        since: dict[int, float],
        timeout: float,
        stop: Callable[[], bool] = lambda: False,
    ) -> list[int]:
        """Wait until each rover of ``since`` has a pose that arrived after
        ``since[agent]`` (monotonic s), for at most ``timeout`` s; the rovers still without one."""
        deadline = time.monotonic() + timeout
        with self.changed:
            while True:
                late = [
                    a
                    for a, t in since.items()
                    if a not in self.fixes or self.fixes[a].received <= t
                ]
                left = deadline - time.monotonic()
                if not late or left <= 0 or stop():
                    return late
                self.changed.wait(min(left, 0.05))

    def stale(self, agents: Iterable[int], timeout: float, now: float | None = None) -> list[int]:
        """The rovers of ``agents`` whose freshest pose arrived more than ``timeout`` s ago."""
        now = time.monotonic() if now is None else now
        with self.changed:
            return [
                a for a in agents if a not in self.fixes or now - self.fixes[a].received > timeout
            ]


def early_velocity(
    config: RunConfig,
    psi: float,
    phi: float,
    vw0: tuple[float, float],
    u: tuple[float, float],
) -> tuple[float, float]:
    """(v, omega) of the tracker for a real rover's command ``u`` (its body frame psi,
    shape units per step) from heading ``phi`` and the previous command ``vw0``: what the
    engine's next step computes from the same pose (world.model, the unicycle branch)."""
    c, s = math.cos(psi), math.sin(psi)
    wx, wy = c * u[0] - s * u[1], s * u[0] + c * u[1]
    cp, sp = math.cos(phi), math.sin(phi)
    bx, by = (cp * wx + sp * wy) * config.scale, (-sp * wx + cp * wy) * config.scale
    if not (math.isfinite(bx) and math.isfinite(by)):
        return 0.0, 0.0
    limits = Limits(config.max_speed, config.max_turn_rate, config.max_accel, config.max_turn_accel)
    return track(bx, by, vw0[0], vw0[1], 1.0 / config.rate, limits)
