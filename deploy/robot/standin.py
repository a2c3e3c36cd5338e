"""A stand-in robot: a differential-drive rover as a process, for tests and dry runs.

It answers as a real robot would, without the world's code: it integrates unicycle
kinematics by the wall clock (``PHYSICS_HZ``) under a TurtleBot3 Burger's limits
(0.22 m/s, 2.84 rad/s, and the accelerations its navigation stack is tuned with), drives
the freshest velocity command it has, stops on its own when commands stop for
``--watchdog`` seconds, and reports its pose at ``--rate`` Hz from odometry that drifts
(seeded Gaussian slip on each wheel-distance and turn increment) plus measurement noise.

Two ways to talk, as the two kinds of robot do:

- ``--speak cdr``: a ROS 2 robot behind zenoh-bridge-ros2dds: CDR ``nav_msgs/Odometry``
  on ``--odom-key`` (in its odom frame, from ``--x --y --phi``, default the origin) and
  CDR ``geometry_msgs/Twist`` read from ``--cmd-key``; deploy/robot/ros2_bridge.py maps
  them to the run's keys.
- ``--speak swarm``: the run's own ``pose`` (world frame) and ``cmd_vel`` keys of
  ``--run`` and ``--agent``, msgpack, as a driver written for this project would.

    python -m deploy.robot.standin --speak cdr --odom-key tb3_0/odom \\
        --cmd-key tb3_0/cmd_vel --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import threading
import time
from dataclasses import dataclass

from agents.angles import wrap
from bus import keys
from bus.callbacks import direct
from bus.cli import add_bus_options, bus_config, plain_doc
from bus.messages import CmdVel, Pose
from bus.session import BusConfig
from bus.shell import log, open_when_ready, reliable_publisher
from bus.stopflag import StopFlag
from deploy.robot.ros2_bridge import odometry_cdr, twist_of_cdr

PHYSICS_HZ = 200.0
MAX_SPEED, MAX_TURN_RATE = 0.22, 2.84  # TurtleBot3 Burger
MAX_ACCEL, MAX_TURN_ACCEL = 2.5, 3.2  # m/s^2, rad/s^2


@dataclass(frozen=True)
class Noise:
    slip: float = 0.02  # relative standard deviation of each odometry increment
    position: float = 0.002  # m, standard deviation of a reported position
    heading: float = 0.005  # rad, standard deviation of a reported heading


def _clamp(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


class Rover:
    """The robot's true pose, its odometry and its motors (pure: time is given)."""

    def __init__(
        self,
        x: float,
        y: float,
        phi: float,
        noise: Noise,
        seed: int,
        accel: tuple[float, float] = (MAX_ACCEL, MAX_TURN_ACCEL),
    ) -> None:
        self.max_accel, self.max_turn_accel = accel
        self.true = [x, y, phi]
        self.odom = [x, y, phi]
        self.noise = noise
        self.rng = random.Random(seed)
        self.v = self.w = 0.0  # what the motors do now
        self.target = (0.0, 0.0)  # what was commanded
        self.commanded_at = -math.inf

    def command(self, v: float, w: float, now: float) -> None:
        if math.isfinite(v) and math.isfinite(w):
            self.target = (
                _clamp(v, -MAX_SPEED, MAX_SPEED),
                _clamp(w, -MAX_TURN_RATE, MAX_TURN_RATE),
            )
            self.commanded_at = now

    def step(self, dt: float, now: float, watchdog: float) -> None:
        """``dt`` seconds of driving: the motors approach the target within their
        accelerations; the true pose moves on the arc; the odometry sees it with slip."""
        v_goal, w_goal = self.target if now - self.commanded_at <= watchdog else (0.0, 0.0)
        dv, dw = self.max_accel * dt, self.max_turn_accel * dt
        self.v = _clamp(v_goal, self.v - dv, self.v + dv)
        self.w = _clamp(w_goal, self.w - dw, self.w + dw)
        ds, dphi = self.v * dt, self.w * dt
        for pose, (s, a) in (
            (self.true, (ds, dphi)),
            (self.odom, self._slipped(ds, dphi)),
        ):
            mid = pose[2] + 0.5 * a
            pose[0] += s * math.cos(mid)
            pose[1] += s * math.sin(mid)
            pose[2] = wrap(pose[2] + a)

    def _slipped(self, ds: float, dphi: float) -> tuple[float, float]:
        k = self.noise.slip
        if k == 0.0 or (ds == 0.0 and dphi == 0.0):
            return ds, dphi
        return ds * (1.0 + self.rng.gauss(0.0, k)), dphi * (1.0 + self.rng.gauss(0.0, k))

    def reported(self) -> tuple[float, float, float]:
        """The pose as the robot reports it: odometry plus measurement noise."""
        n = self.noise
        x, y, phi = self.odom
        if n.position:
            x, y = x + self.rng.gauss(0.0, n.position), y + self.rng.gauss(0.0, n.position)
        if n.heading:
            phi = wrap(phi + self.rng.gauss(0.0, n.heading))
        return x, y, phi


def build_parser() -> argparse.ArgumentParser:
    """The stand-in's options, each with its help."""
    parser = argparse.ArgumentParser(
        prog="python -m deploy.robot.standin",
        description=plain_doc(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add = parser.add_argument
    add(
        "--speak",
        choices=("cdr", "swarm"),
        required=True,
        help="cdr: a ROS 2 robot's Odometry and Twist (CDR); swarm: the run's pose and cmd_vel",
    )
    add("--odom-key", help="cdr: the key of its nav_msgs/Odometry")
    add("--cmd-key", help="cdr: the key of its geometry_msgs/Twist")
    add("--run", help="swarm: the run id")
    add("--agent", type=int, help="swarm: the agent index")
    add("--x", type=float, default=0.0, help="start, m (default 0)")
    add("--y", type=float, default=0.0, help="start, m (default 0)")
    add("--phi", type=float, default=0.0, help="start heading, rad (default 0)")
    add("--rate", type=float, default=30.0, help="poses a second, 0.1 to 1000 (default 30)")
    add(
        "--watchdog",
        type=float,
        default=0.5,
        help="seconds without a command before it stops, 0.01 to 60 (default 0.5)",
    )
    add(
        "--slip",
        type=float,
        default=Noise.slip,
        help="odometry drift: the standard deviation of each wheel-distance and turn "
        "increment, a fraction of it (default %(default)g)",
    )
    add(
        "--position-noise",
        type=float,
        default=Noise.position,
        help="measurement noise of a reported position, m (default %(default)g)",
    )
    add(
        "--heading-noise",
        type=float,
        default=Noise.heading,
        help="measurement noise of a reported heading, rad (default %(default)g)",
    )
    add(
        "--max-accel",
        type=float,
        default=MAX_ACCEL,
        help="m/s^2 (default %(default)g, a TurtleBot3's)",
    )
    add(
        "--max-turn-accel",
        type=float,
        default=MAX_TURN_ACCEL,
        help="rad/s^2 (default %(default)g, a TurtleBot3's)",
    )
    add("--seed", type=int, default=0, help="seed of the slip and the noise (default 0)")
    add("--wait", type=float, default=30.0, help="seconds to wait for the bus (default 30)")
    add_bus_options(parser, mode="client")
    return parser  # fmt: skip


def parse(argv: list[str] | None) -> tuple[argparse.Namespace, BusConfig]:
    """The options, and the bus configuration, or exit 2 naming the problem."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.speak == "cdr" and not (args.odom_key and args.cmd_key):
        parser.error("--speak cdr needs --odom-key and --cmd-key")
    if args.speak == "swarm" and (args.run is None or args.agent is None):
        parser.error("--speak swarm needs --run and --agent")
    for name in ("max_accel", "max_turn_accel"):
        if not 0.0 < getattr(args, name) < 1e6:
            parser.error(f"--{name.replace('_', '-')} must lie in (0, 1e6)")
    for name in ("x", "y", "phi", "slip", "position_noise", "heading_noise"):
        if not math.isfinite(getattr(args, name)) or (
            name not in ("x", "y", "phi") and getattr(args, name) < 0
        ):
            parser.error(f"--{name.replace('_', '-')} must be finite (and >= 0 for noise)")
    if not 0.1 <= args.rate <= 1000 or not 0.01 <= args.watchdog <= 60:
        parser.error("--rate must lie in [0.1, 1000] Hz and --watchdog in [0.01, 60] s")
    return args, bus_config(parser, args)


def main(argv: list[str] | None = None) -> int:
    stop = StopFlag.install()
    args, bus = parse(argv)
    name = f"standin {args.odom_key or args.agent}"
    noise = Noise(args.slip, args.position_noise, args.heading_noise)
    rover = Rover(args.x, args.y, args.phi, noise, args.seed, (args.max_accel, args.max_turn_accel))
    lock = threading.Lock()
    counts = {"commands": 0, "dropped": 0, "poses": 0}
    start = time.monotonic()

    def on_command(sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            if args.speak == "cdr":
                v, w = twist_of_cdr(payload)
            else:
                cmd = CmdVel.decode(payload)
                v, w = cmd.v, cmd.omega
        except Exception:  # noqa: BLE001 - MessageError, or any of rosbags' on bad CDR
            with lock:
                counts["dropped"] += 1
            return
        with lock:
            rover.command(v, w, time.monotonic() - start)
            counts["commands"] += 1

    if args.speak == "cdr":
        pose_key, cmd_key = args.odom_key, args.cmd_key
    else:
        pose_key, cmd_key = keys.pose(args.run, args.agent), keys.cmd_vel(args.run, args.agent)
    with open_when_ready(bus, args.wait, stop) as session:
        publisher = reliable_publisher(session, pose_key)
        sub = session.declare_subscriber(cmd_key, direct(on_command))
        physics, report = 1.0 / PHYSICS_HZ, 1.0 / args.rate
        tick, next_report = 0, 0.0
        try:
            while not stop.is_set():
                now = time.monotonic() - start
                with lock:
                    rover.step(physics, now, args.watchdog)
                    pose = rover.reported()
                    v, w = rover.v, rover.w
                if now >= next_report:
                    next_report += report
                    stamp = time.time()
                    if args.speak == "cdr":
                        publisher.put(odometry_cdr(stamp, *pose, v, w))
                    else:
                        publisher.put(Pose(stamp, *pose).encode())
                    counts["poses"] += 1
                tick += 1
                time.sleep(max(0.0, tick * physics - (time.monotonic() - start)))
        finally:
            sub.undeclare()
    true = ", ".join(f"{c:.3f}" for c in rover.true)
    odom = ", ".join(f"{c:.3f}" for c in rover.odom)
    log(name, f"{counts}; true pose ({true}), odometry ({odom})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
