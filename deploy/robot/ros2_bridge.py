"""A bridge between ROS 2 robots and the swarm's bus (docs/protocol.md#writing-a-rover-driver).

A ROS 2 robot reaches Zenoh through ``zenoh-bridge-ros2dds``: its topic ``/<ns>/odom``
appears as the Zenoh key ``<ns>/odom``, its payload the message's CDR bytes (see
deploy/robot/README.md, also for ``rmw_zenoh``). This bridge, on the same bus:

- decodes each robot's ``nav_msgs/msg/Odometry`` (or a motion-capture
  ``geometry_msgs/msg/PoseStamped``), takes it through the robot's configured 2-D
  transform into the world frame, and publishes it as the run's ``pose`` of that agent;
- turns the world's ``cmd_vel`` for that agent into a ``geometry_msgs/msg/Twist`` on the
  robot's key;
- stops a robot (a zero Twist) whose ``cmd_vel`` stops coming for ``watchdog`` seconds
  (the world gone, the network cut), and every robot when it ends.

CDR is encoded and decoded with rosbags: no ROS install is needed. A malformed message
is dropped and counted, never forwarded. The robots, keys and frames come from one JSON
file (``load_config``)::

    {"run": "lab", "watchdog": 0.5,
     "robots": [{"agent": 0, "namespace": "tb3_0", "source": "odom",
                 "transform": {"x": 0.5, "y": -1.0, "theta": 1.5708}}]}

    python -m deploy.robot.ros2_bridge --config robots.json --connect tcp/WORLD:7447
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

from agents.angles import wrap
from bus import keys
from bus.callbacks import direct
from bus.cli import add_bus_options, bus_config, plain_doc
from bus.errors import BusError, MessageError
from bus.messages import CmdVel, Pose
from bus.shell import log, open_when_ready, reliable_publisher
from bus.stopflag import StopFlag

ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST = "geometry_msgs/msg/Twist"
SOURCES = {"odom": ODOMETRY, "pose": POSE_STAMPED}
DEFAULT_LEAF = {"odom": "odom", "pose": "pose"}  # the ROS topic's last name, by source
WATCHDOG = 0.5  # seconds without cmd_vel after which a robot is stopped
MAX_COORDINATE = 1e6  # metres: beyond this a pose is no lab's (Pose's bound too)


@functools.cache
def typestore() -> Typestore:
    """The ROS 2 message types (these messages are the same in every distro), built on
    first use: about 80 ms that the bridge's ``--help`` and its importers need not pay."""
    return get_typestore(Stores.ROS2_HUMBLE)


class BridgeError(BusError, ValueError):
    """A bridge configuration that cannot be used, or a message that cannot be mapped."""


# --- frames -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Transform:
    """A 2-D rigid transform from a robot's frame (its odom frame, or the motion-capture
    frame) into the world frame: p_world = R(theta) p + (x, y), phi_world = phi + theta."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    def apply(self, x: float, y: float, phi: float) -> tuple[float, float, float]:
        c, s = math.cos(self.theta), math.sin(self.theta)
        return self.x + c * x - s * y, self.y + s * x + c * y, wrap(phi + self.theta)

    def inverse(self, x: float, y: float, phi: float) -> tuple[float, float, float]:
        """The robot-frame pose of a world-frame one (``apply`` undone)."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        dx, dy = x - self.x, y - self.y
        return c * dx + s * dy, -s * dx + c * dy, wrap(phi - self.theta)


def yaw(qx: float, qy: float, qz: float, qw: float) -> float:
    """The rotation about z of a unit quaternion (REP 103: counter-clockwise)."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def quaternion(phi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by ``phi`` about z."""
    return 0.0, 0.0, math.sin(0.5 * phi), math.cos(0.5 * phi)


# --- the configuration ------------------------------------------------------------------


@dataclass(frozen=True)
class Robot:
    """One ROS 2 robot: which agent it is, where its topics are, and its frame."""

    agent: int
    pose_key: str
    cmd_key: str
    source: str = "odom"
    transform: Transform = field(default_factory=Transform)

    @property
    def msgtype(self) -> str:
        return SOURCES[self.source]


@dataclass(frozen=True)
class BridgeConfig:
    run: str
    robots: tuple[Robot, ...]
    watchdog: float = WATCHDOG


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise BridgeError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _key(where: str, value: Any) -> str:
    if not isinstance(value, str) or not value or value.startswith("/") or value.endswith("/"):
        raise BridgeError(f"{where} must be a Zenoh key such as 'tb3_0/odom', got {value!r}")
    if any(c in value for c in "*$?#") or "//" in value:
        raise BridgeError(f"{where} must be a concrete key (no wildcards), got {value!r}")
    return value


def parse_config(data: Any) -> BridgeConfig:
    """The bridge configuration of a decoded JSON document; BridgeError naming the field."""
    if not isinstance(data, dict):
        raise BridgeError("the bridge configuration must be a JSON object")
    unknown = set(data) - {"run", "robots", "watchdog"}
    if unknown:
        raise BridgeError(f"unknown bridge configuration fields: {sorted(unknown)}")
    try:
        run = keys.check_run(data.get("run"))
    except BusError as exc:
        raise BridgeError(f"run: {exc}") from None
    watchdog = _number("watchdog", data.get("watchdog", WATCHDOG))
    if not 0.0 < watchdog <= 60.0:
        raise BridgeError(f"watchdog must lie in (0, 60] seconds, got {watchdog}")
    entries = data.get("robots")
    if not isinstance(entries, list) or not entries:
        raise BridgeError("robots must be a non-empty list")
    robots = []
    for j, entry in enumerate(entries):
        where = f"robots[{j}]"
        if not isinstance(entry, dict):
            raise BridgeError(f"{where} must be an object")
        extra = set(entry) - {"agent", "namespace", "source", "pose_key", "cmd_key", "transform"}
        if extra:
            raise BridgeError(f"{where}: unknown fields {sorted(extra)}")
        agent = entry.get("agent")
        if isinstance(agent, bool) or not isinstance(agent, int) or agent < 0:
            raise BridgeError(f"{where}.agent must be an integer >= 0, got {agent!r}")
        source = entry.get("source", "odom")
        if source not in SOURCES:
            raise BridgeError(f"{where}.source must be one of {sorted(SOURCES)}, got {source!r}")
        namespace = entry.get("namespace")
        if namespace is not None:
            namespace = _key(f"{where}.namespace", namespace)
        defaults = {}
        if namespace is not None:
            defaults = {"pose_key": f"{namespace}/{DEFAULT_LEAF[source]}",
                        "cmd_key": f"{namespace}/cmd_vel"}  # fmt: skip
        topics = {}
        for name in ("pose_key", "cmd_key"):
            value = entry.get(name, defaults.get(name))
            if value is None:
                raise BridgeError(f"{where}: give a namespace, or {name}")
            topics[name] = _key(f"{where}.{name}", value)
        frame = entry.get("transform", {})
        if not isinstance(frame, dict) or set(frame) - {"x", "y", "theta"}:
            raise BridgeError(f"{where}.transform must be an object of x, y (m), theta (rad)")
        transform = Transform(
            *(_number(f"{where}.transform.{n}", frame.get(n, 0.0)) for n in ("x", "y", "theta"))
        )
        robots.append(Robot(agent, topics["pose_key"], topics["cmd_key"], source, transform))
    for name in ("agent", "pose_key", "cmd_key"):
        values = [getattr(r, name) for r in robots]
        if len(set(values)) != len(values):
            raise BridgeError(f"two robots share one {name}: {values}")
    return BridgeConfig(run=run, robots=tuple(robots), watchdog=watchdog)


def load_config(path: str | Path) -> BridgeConfig:
    """The bridge configuration of a JSON file; BridgeError naming the file and the problem."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BridgeError(f"{path}: cannot read a JSON bridge configuration: {exc}") from None
    try:
        return parse_config(data)
    except BridgeError as exc:
        raise BridgeError(f"{path}: {exc}") from None


# --- the mappings (pure) ----------------------------------------------------------------


def _stamp(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def pose_of_cdr(payload: bytes, robot: Robot) -> Pose:
    """The world-frame ``Pose`` of a robot's CDR Odometry or PoseStamped; BridgeError
    (with a short reason) for bytes that are not one, or a pose that is not finite."""
    try:
        msg = typestore().deserialize_cdr(payload, robot.msgtype)
    except Exception as exc:  # noqa: BLE001 - rosbags raises many kinds on bad bytes
        raise BridgeError(f"not a CDR {robot.msgtype}: {type(exc).__name__}") from None
    pose = msg.pose.pose if robot.source == "odom" else msg.pose
    p, q = pose.position, pose.orientation
    values = (p.x, p.y, q.x, q.y, q.z, q.w)
    if not all(math.isfinite(v) for v in values) or (q.x, q.y, q.z, q.w) == (0, 0, 0, 0):
        raise BridgeError("a pose that is not finite, or a zero quaternion")
    x, y, phi = robot.transform.apply(p.x, p.y, yaw(q.x, q.y, q.z, q.w))
    t = _stamp(msg.header)
    if not (abs(x) <= MAX_COORDINATE and abs(y) <= MAX_COORDINATE and t >= 0.0):
        raise BridgeError(f"a pose out of range: ({x}, {y}) m at t = {t}")
    return Pose(t=t, x=x, y=y, phi=phi)


def twist_cdr(v: float, omega: float) -> bytes:
    """A CDR ``geometry_msgs/msg/Twist``: forward ``v`` m/s, turn rate ``omega`` rad/s."""
    store = typestore()
    vector = store.types["geometry_msgs/msg/Vector3"]
    msg = store.types[TWIST](
        linear=vector(x=v, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=omega)
    )
    return bytes(store.serialize_cdr(msg, TWIST))


def twist_of_cdr(payload: bytes) -> tuple[float, float]:
    """(v, omega) of a CDR Twist (what a robot's driver does with it)."""
    msg = typestore().deserialize_cdr(payload, TWIST)
    return msg.linear.x, msg.angular.z


def _header(t: float, frame: str) -> Any:
    sec = math.floor(t)
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](
        sec=sec, nanosec=min(999_999_999, round((t - sec) * 1e9))
    )
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)


def odometry_cdr(t: float, x: float, y: float, phi: float, v: float = 0.0, omega: float = 0.0,
                 frame: str = "odom", child: str = "base_footprint") -> bytes:  # fmt: skip
    """A CDR ``nav_msgs/msg/Odometry`` at time ``t`` (what a robot publishes)."""
    t_ = typestore().types
    point = t_["geometry_msgs/msg/Point"](x=x, y=y, z=0.0)
    qx, qy, qz, qw = quaternion(phi)
    orientation = t_["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
    covariance = np.zeros(36)
    pose = t_["geometry_msgs/msg/PoseWithCovariance"](
        pose=t_["geometry_msgs/msg/Pose"](position=point, orientation=orientation),
        covariance=covariance,
    )
    vector = t_["geometry_msgs/msg/Vector3"]
    twist = t_["geometry_msgs/msg/TwistWithCovariance"](
        twist=t_["geometry_msgs/msg/Twist"](
            linear=vector(x=v, y=0.0, z=0.0), angular=vector(x=0.0, y=0.0, z=omega)
        ),
        covariance=covariance,
    )
    msg = t_[ODOMETRY](header=_header(t, frame), child_frame_id=child, pose=pose, twist=twist)
    return bytes(typestore().serialize_cdr(msg, ODOMETRY))


def pose_stamped_cdr(t: float, x: float, y: float, phi: float, frame: str = "mocap") -> bytes:
    """A CDR ``geometry_msgs/msg/PoseStamped`` (what a motion-capture system publishes)."""
    t_ = typestore().types
    qx, qy, qz, qw = quaternion(phi)
    pose = t_["geometry_msgs/msg/Pose"](
        position=t_["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=t_["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    msg = t_[POSE_STAMPED](header=_header(t, frame), pose=pose)
    return bytes(typestore().serialize_cdr(msg, POSE_STAMPED))


# --- the bridge (thin shell) ------------------------------------------------------------


class Bridge:
    """The mappings of every configured robot, with drop counts and the stop watchdog.

    ``put(key, payload)`` publishes; the callbacks come from Zenoh's threads.
    """

    def __init__(self, config: BridgeConfig, put: Callable[[str, bytes], None]) -> None:
        self.config = config
        self.put = put
        self.dropped: Counter[str] = Counter()
        self.forwarded: Counter[str] = Counter()
        self.lock = threading.Lock()
        self.last_cmd = {r.agent: -math.inf for r in config.robots}  # monotonic time
        self.stopped = {r.agent: True for r in config.robots}

    def on_robot_pose(self, robot: Robot) -> Callable[[bytes], None]:
        key = keys.pose(self.config.run, robot.agent)

        def forward(payload: bytes) -> None:
            try:
                pose = pose_of_cdr(payload, robot)
            except BridgeError:
                with self.lock:
                    self.dropped["pose"] += 1
                return
            self.put(key, pose.encode())
            with self.lock:
                self.forwarded["pose"] += 1

        return forward

    def on_cmd_vel(self, robot: Robot) -> Callable[[bytes], None]:
        def forward(payload: bytes) -> None:
            try:
                cmd = CmdVel.decode(payload)
            except MessageError:
                with self.lock:
                    self.dropped["cmd_vel"] += 1
                return
            with self.lock:
                self.last_cmd[robot.agent] = time.monotonic()
                self.stopped[robot.agent] = cmd.v == 0.0 and cmd.omega == 0.0
                self.forwarded["cmd_vel"] += 1
            self.put(robot.cmd_key, twist_cdr(cmd.v, cmd.omega))

        return forward

    def watch(self, now: float | None = None) -> list[int]:
        """Stop (a zero Twist) every moving robot without a cmd_vel for ``watchdog``
        seconds; the agents stopped."""
        now = time.monotonic() if now is None else now
        due = []
        with self.lock:
            for robot in self.config.robots:
                if not self.stopped[robot.agent] and now - self.last_cmd[robot.agent] > (
                    self.config.watchdog
                ):
                    self.stopped[robot.agent] = True
                    due.append(robot)
        for robot in due:
            self.put(robot.cmd_key, twist_cdr(0.0, 0.0))
        return [r.agent for r in due]

    def stop_all(self) -> None:
        for robot in self.config.robots:
            self.put(robot.cmd_key, twist_cdr(0.0, 0.0))


def build_parser() -> argparse.ArgumentParser:
    """The bridge's options, each with its help."""
    parser = argparse.ArgumentParser(
        prog="python -m deploy.robot.ros2_bridge",
        description=plain_doc(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--config", required=True, metavar="FILE",
        help="the JSON file of the run, the watchdog and the robots (keys, frames)",
    )  # fmt: skip
    parser.add_argument(
        "--wait", type=float, default=30.0, help="seconds to wait for the bus (default 30)"
    )
    add_bus_options(parser, mode="client")
    return parser


def main(argv: list[str] | None = None) -> int:
    stop = StopFlag.install()
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
    except BridgeError as exc:
        parser.error(str(exc))
    bus = bus_config(parser, args)
    with open_when_ready(bus, args.wait, stop) as session:
        publishers: dict[str, Any] = {}
        put_lock = threading.Lock()

        def put(key: str, payload: bytes) -> None:
            with put_lock:
                if key not in publishers:
                    publishers[key] = reliable_publisher(session, key)
                publisher = publishers[key]
            publisher.put(payload)

        bridge = Bridge(config, put)
        subscribers = []
        for robot in config.robots:
            on_pose, on_cmd = bridge.on_robot_pose(robot), bridge.on_cmd_vel(robot)
            subscribers.append(session.declare_subscriber(
                robot.pose_key, direct(lambda s, f=on_pose: f(s.payload.to_bytes()))
            ))  # fmt: skip
            subscribers.append(session.declare_subscriber(
                keys.cmd_vel(config.run, robot.agent),
                direct(lambda s, f=on_cmd: f(s.payload.to_bytes())),
            ))  # fmt: skip
        log("bridge", f"run {config.run}: {len(config.robots)} robots bridged")
        try:
            while not stop.wait(0.05):
                for agent in bridge.watch():
                    log("bridge", f"agent {agent}: no cmd_vel for {config.watchdog:g} s: stopped")
        finally:
            bridge.stop_all()
            for sub in subscribers:
                sub.undeclare()
        log("bridge", f"forwarded {dict(bridge.forwarded)}; dropped {dict(bridge.dropped)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
