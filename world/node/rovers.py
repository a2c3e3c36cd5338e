"""The world node's real rovers (docs/protocol.md#writing-a-rover-driver): their poses
into the engine before a step, their ``cmd_vel`` out after it."""

from __future__ import annotations

import math
import time
from collections.abc import Collection

import zenoh

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import CmdVel
from bus.shell import reliable_publisher
from bus.stopflag import StopFlag
from world.engine import StepEngine
from world.node.config import RunStatus
from world.node.inbox import Inbox
from world.robots import RobotPoses, early_velocity


class RealRovers:
    """The run's real rovers (``config.robots``); every method skips the ``lost`` ones it
    is given. None of them when the run has no real rover."""

    def __init__(
        self,
        session: zenoh.Session,
        config: RunConfig,
        engine: StepEngine,
        status: RunStatus,
        stop: StopFlag,
    ) -> None:
        self.config = config
        self.engine = engine
        self.status = status
        self.stop = stop
        self.robots = tuple(config.robots)
        self.poses = RobotPoses(self.robots, config.scale, engine.rejected)
        self.cmd_vel_pubs = {
            i: reliable_publisher(session, keys.cmd_vel(config.run_id, i)) for i in self.robots
        }
        self.cmd_vel_sent = dict.fromkeys(self.robots, -math.inf)  # monotonic time
        self.placed: dict[int, float] = {}  # the heading (rad) last set into the engine
        self.early: dict[int, int] = {}  # realtime: the command k last driven on arrival
        # realtime, ideal uplinks: a real rover drives its command as it arrives (see
        # drive_early), so that it is where the tick puts it one tick later, as an
        # emulated rover is
        self.drive_on_arrival = (
            bool(self.robots) and config.clock == "realtime" and engine.links is None
        )

    def send_cmd_vel(self, agent: int, k: int, v: float, omega: float) -> None:
        """Real rover ``agent``'s velocity command after step k."""
        self.cmd_vel_pubs[agent].put(CmdVel(k, self.status.run_seconds(), v, omega).encode())
        self.cmd_vel_sent[agent] = time.monotonic()

    def stop_rover(self, agent: int, k: int) -> None:
        """A zero ``cmd_vel`` to ``agent`` if it is a real rover (it was lost)."""
        if agent in self.cmd_vel_pubs:
            self.send_cmd_vel(agent, k, 0.0, 0.0)

    def stop_all(self, k: int) -> None:
        """A zero ``cmd_vel`` to every real rover (the run paused or ended)."""
        for i in self.robots:
            self.send_cmd_vel(i, k, 0.0, 0.0)

    def place(self, k: int, lost: Collection[int]) -> list[int]:
        """Each live real rover's freshest pose into the engine, before step k's readings;
        the rovers without one, for the caller to lose.

        Lockstep waits (at most ``pose_timeout``) for a pose that arrived after the
        rover's last ``cmd_vel``; realtime takes the freshest. A rover without one (in
        realtime: with none for ``pose_timeout``) is late. A stop ends the wait: none is."""
        live = [i for i in self.robots if i not in lost]
        if not live:
            return []
        timeout = self.config.pose_timeout
        if self.config.clock == "lockstep":
            since = {i: self.cmd_vel_sent[i] for i in live}
            late = self.poses.wait_newer(since, timeout, self.stop.is_set)
            if self.stop.is_set():
                return []
        else:
            late = self.poses.stale(live, timeout)
        for i in live:
            if i not in late:
                fix = self.poses.freshest(i)
                self.engine.set_pose(i, fix.x, fix.y, fix.phi)
                self.placed[i] = fix.phi
        return [i for i in live if i in late]

    def drive(self, k: int, lost: Collection[int]) -> None:
        """After step k: each live real rover's velocity command, from the engine's tracker."""
        for i in self.robots:
            if i not in lost:
                v, omega = self.engine.velocity_command(i)
                self.send_cmd_vel(i, k, v, omega)

    def drive_early(self, k: int, lost: Collection[int], inbox: Inbox) -> None:
        """Realtime: a real rover's command that answers its latest reading is driven as it
        arrives, with the tracker command the next tick will compute from the same pose
        (world.robots.early_velocity); the tick sends it again. Without this a real rover
        would start each command a tick late, where an emulated one jumps at the tick."""
        with inbox.changed:
            latest = {
                i: inbox.commands[i][-1][1]
                for i in self.robots
                if inbox.commands[i] and i not in lost
            }
        for i, cmd in latest.items():
            if self.early.get(i) == cmd.k or i not in self.placed:
                continue
            if cmd.k != self.engine.delivered(i) or self.engine.check(i, cmd) is not None:
                continue
            self.early[i] = cmd.k
            v0, w0 = self.engine.velocity_command(i)
            psi = float(self.engine.model.psi[i])
            v, omega = early_velocity(self.config, psi, self.placed[i], (v0, w0), cmd.v)
            self.send_cmd_vel(i, k, v, omega)
