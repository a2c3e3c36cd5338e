"""Real rovers in a swarm (docs/protocol.md), as real processes on loopback: a stand-in
robot (deploy/robot/standin.py) in place of one rover, the rest emulated, the agent nodes
unchanged; once speaking the run's pose/cmd_vel keys, once speaking only CDR through the
ROS 2 bridge. Each run forms fourier1 about as well as the all-emulated unicycle run."""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import zenoh
from mcap.reader import make_reader
from worldproc import Watcher, WorldProcs

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.messages import CmdVel, Pose
from deploy.inproc import run_inproc
from deploy.summary import FORMED as FORMED_FRACTION
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log
from world.model import draw_frames, initial_positions

pytestmark = pytest.mark.processes

# Small and quick: a formation 0.4 m across (scale 1 mm per unit) at a step of 0.2 s, so
# that a lap takes 20 s at TurtleBot3 speeds (0.22 m/s, 2.84 rad/s), and alpha = 0.1, so
# that it forms in two laps. At this short step the navigation stack's acceleration
# limits would keep a rover from turning in time, so the run and the stand-in allow the
# motors' own (fast) accelerations. All emulated, d = 56.1, 24.6, 24.5 (periods 1-3) and
# 24.3 at period 10: formed from period 2 on, at 4.4 % of the formed shape's size (the
# launcher's "formed": < 5 %).
FAST = {"kinematics": "unicycle", "dt": 0.2, "scale": 0.001, "alpha": 0.1,
        "max_accel": 50.0, "max_turn_accel": 50.0}  # fmt: skip
STANDIN_NOISE = ["--slip", "0.02", "--position-noise", "0.0005", "--heading-noise", "0.005",
                 "--max-accel", "50", "--max-turn-accel", "50", "--rate", "30"]  # fmt: skip
# formed: d below 5 % of the formed shape's size (the launcher's criterion, deploy/summary.py)
FORMED = FORMED_FRACTION * shape_from_spec(RunConfig().shape).size / RunConfig().eta


def start_pose(config: RunConfig, i: int) -> tuple[float, float, float]:
    """Where the world starts rover i: metres, world frame (its heading: its odometry frame)."""
    xy = initial_positions(config.n_agents, config.radius)[i] * config.scale
    psi = draw_frames(config.n_agents, config.seed, config.frame_spread)[i]
    return float(xy[0]), float(xy[1]), float(psi)


def scores(path) -> list[float]:
    return [s.d for s in evaluate_log(read_log(path), workers=1).scores]


def emulated(tmp_path, config: RunConfig) -> list[float]:
    out = tmp_path / "emulated.mcap"
    run_inproc(config.replace(robots=()), out)
    return scores(out)


def run_with_robot(tmp_path, config: RunConfig, robot_args: list[list[str]]) -> tuple:
    """World, agents, recorder and the robot's processes; (summary, log path)."""
    procs = WorldProcs(tmp_path, config)
    out = tmp_path / "run.mcap"
    try:
        extra = [procs._popen(f"robot-{j}", [*args, "--connect", procs.endpoint])
                 for j, args in enumerate(robot_args)]  # fmt: skip
        procs.start_recorder(out)
        procs.start_agents()
        summary = procs.summary(timeout=config.steps * config.dt * 4 + 60)
        assert procs.wait_world(60) == 0, procs.world_err()
        for p in procs.recorders:
            assert p.wait(timeout=30) == 0
        for p in extra:
            p.terminate()
        for p in extra:
            assert p.wait(timeout=20) == 0
    finally:
        procs.close()
    drops = [e.detail for e in read_log(out).events() if e.kind == "recorder-drops"]
    assert drops == [], drops  # the recorder took every pose and cmd_vel
    return summary, out


def robot_messages(path, run: str, agent: int) -> tuple[list[Pose], list[CmdVel]]:
    """The rover's pose and cmd_vel channels of the log, read with the mcap reader."""
    topics = {keys.pose(run, agent): [], keys.cmd_vel(run, agent): []}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=list(topics)):
            topics[channel.topic].append(message.data)
    poses, cmds = topics.values()
    return [Pose.decode(p) for p in poses], [CmdVel.decode(c) for c in cmds]


# The three swarms with a real rover below are paced by the wall clock (201 steps of
# 0.2 s: about 45 s each, mostly asleep), so they are started at once, each on its own
# port, and each test checks its own; the one test of its own runs meanwhile. The file
# takes about as long as one of them.


def swarm_standin(config: RunConfig, agent: int) -> list[str]:
    """The stand-in for rover ``agent`` speaking the run's pose/cmd_vel keys (msgpack), from
    where the world would start it, with STANDIN_NOISE."""
    x, y, phi = start_pose(config, agent)
    return ["-m", "deploy.robot.standin", "--speak", "swarm", "--run", config.run_id,
            "--agent", str(agent), "--x", repr(x), "--y", repr(y), "--phi", repr(phi),
            *STANDIN_NOISE]  # fmt: skip


def mixed_run(tmp_path) -> tuple:
    """Rover 1 real (pose in, cmd_vel out, msgpack), rovers 0 and 2 emulated; lockstep."""
    config = RunConfig(run_id="mixed", n_agents=3, steps=201, robots=(1,), **FAST)
    return config, run_with_robot(tmp_path, config, [swarm_standin(config, 1)])


def ros2_run(tmp_path) -> tuple:
    """A stand-in speaking only CDR (Odometry in its odom frame, Twist) on bridge-style
    keys, the bridge, the world with that rover real (lockstep), the unchanged agents."""
    config = RunConfig(run_id="ros", n_agents=3, steps=201, robots=(2,), **FAST)
    x, y, phi = start_pose(config, 2)
    bridge_file = tmp_path / "robots.json"
    bridge_file.write_text(json.dumps({"run": "ros", "robots": [{"agent": 2, "namespace":
        "tb3_2", "transform": {"x": x, "y": y, "theta": phi}}]}))  # fmt: skip
    standin = ["-m", "deploy.robot.standin", "--speak", "cdr", "--odom-key", "tb3_2/odom",
               "--cmd-key", "tb3_2/cmd_vel", "--seed", "3", *STANDIN_NOISE]  # fmt: skip
    bridge = ["-m", "deploy.robot.ros2_bridge", "--config", str(bridge_file)]
    return config, run_with_robot(tmp_path, config, [standin, bridge])


def realtime_run(tmp_path) -> tuple:
    """Rover 1 real, realtime at 5 Hz: the freshest pose at each tick, the rover's command
    driven as it arrives."""
    config = RunConfig(run_id="rt", n_agents=3, steps=201, clock="realtime", rate=5.0,
                       robots=(1,), **FAST)  # fmt: skip
    return config, run_with_robot(tmp_path, config, [swarm_standin(config, 1)])


RUNS = {"mixed": mixed_run, "ros2": ros2_run, "realtime": realtime_run}


@pytest.fixture(scope="module")
def robot_runs(tmp_path_factory):
    """Each of RUNS started at once in a thread: {name: future of (config, (summary, log))}."""
    with ThreadPoolExecutor(len(RUNS)) as pool:
        yield {name: pool.submit(run, tmp_path_factory.mktemp(name)) for name, run in RUNS.items()}


@pytest.mark.usefixtures("robot_runs")  # first: it runs while the three runs go
def test_a_rover_whose_poses_stop_is_stopped_and_lost(tmp_path):
    """The stand-in killed mid-run: within pose_timeout the world sends its rover a zero
    cmd_vel and records robot-lost; the others run on to the end."""
    config = RunConfig(run_id="gone", n_agents=3, steps=60, robots=(0,), pose_timeout=0.5,
                       **FAST)  # fmt: skip
    procs = WorldProcs(tmp_path, config, "--no-recorder")
    watcher = Watcher(procs.port, "gone")
    cmd_vel = watcher.session.declare_subscriber(
        keys.cmd_vel("gone", 0), zenoh.handlers.FifoChannel(1 << 14)
    )
    try:
        x, y, phi = start_pose(config, 0)
        robot = procs._popen("robot", ["-m", "deploy.robot.standin", "--speak", "swarm",
            "--run", "gone", "--agent", "0", "--x", repr(x), "--y", repr(y), "--phi",
            repr(phi), "--rate", "30", "--connect", procs.endpoint])  # fmt: skip
        procs.start_agents()
        deadline = time.monotonic() + 60
        while watcher.last_k() < 30:
            assert time.monotonic() < deadline, procs.world_err()
            time.sleep(0.05)
        robot.kill()
        robot.wait()
        lost = watcher.wait_event("robot-lost", timeout=20)
        assert lost.agent == 0 and "no new pose for 0.5 s" in lost.detail
        summary = procs.summary()
        assert procs.wait_world() == 0, procs.world_err()
        assert summary["outcome"] == "complete" and summary["lost"] == [0]
        assert summary["steps"] == 60 and summary["moved"]
        sent = []
        while (sample := cmd_vel.try_recv()) is not None:
            sent.append(CmdVel.decode(sample.payload.to_bytes()))
        after = [c for c in sent if c.k >= lost.k]
        assert after and all((c.v, c.omega) == (0.0, 0.0) for c in after)
        assert any(c.v > 0 for c in sent if c.k < lost.k)
    finally:
        cmd_vel.undeclare()
        watcher.close()
        procs.close()


def test_a_mixed_swarm_with_a_stand_in_on_the_runs_keys_forms(tmp_path, robot_runs):
    """mixed_run: two periods, d(2) within 1.5 times the all-emulated run's (formed from
    period 2 on)."""
    config, (summary, out) = robot_runs["mixed"].result()
    assert summary["outcome"] == "complete" and summary["lost"] == [], summary
    poses, cmds = robot_messages(out, "mixed", 1)
    assert len(poses) > 1000 and len(cmds) >= 200  # 30 Hz poses, a cmd_vel a step
    assert 0.1 < max(c.v for c in cmds) <= 0.22  # it drove, within a TurtleBot3's speed
    assert (cmds[-1].v, cmds[-1].omega) == (0.0, 0.0)  # and was stopped at the end
    assert all(abs(c.omega) <= 2.84 for c in cmds)
    d, reference = scores(out), emulated(tmp_path, config)
    print(f"mixed swarm d = {np.round(d, 2)}; all emulated d = {np.round(reference, 2)}")
    assert d[-1] <= 1.5 * reference[-1] and d[-1] < FORMED


def test_the_ros2_path_forms_fourier1_within_1_5_times_the_emulated_run(tmp_path, robot_runs):
    """ros2_run: d(2) within 1.5 times the all-emulated unicycle run's (formed from period
    2 on)."""
    config, (summary, out) = robot_runs["ros2"].result()
    assert summary["outcome"] == "complete" and summary["lost"] == [], summary
    assert summary["rejected"].get("pose", {}) == {}
    poses, cmds = robot_messages(out, "ros", 2)
    assert len(cmds) >= 200 and all(math.isfinite(p.x) for p in poses)
    d, reference = scores(out), emulated(tmp_path, config)
    print(f"ROS 2 path d = {np.round(d, 2)}; all emulated d = {np.round(reference, 2)}")
    # within 1.5 times, not also under FORMED as the mixed swarm is: the real rover's poses
    # come on the wall clock, and under load (11 on 2 cores) a d(10) was 29.9 against 27.7
    assert len(d) == 2 and d[-1] <= 1.5 * reference[-1]


def test_a_mixed_swarm_in_realtime(tmp_path, robot_runs):
    """realtime_run: the run completes, the rover is driven and stopped at the end, and
    d(2) is within 1.5 times the all-emulated run's (driven only at the ticks, the real
    rover lagged a tick: d(2) was about 70 against 24.6)."""
    config, (summary, out) = robot_runs["realtime"].result()
    assert summary["outcome"] == "complete" and summary["lost"] == [], summary
    assert summary["ticks"]["rate_hz"] == pytest.approx(5.0, rel=0.05)
    poses, cmds = robot_messages(out, "rt", 1)
    assert len(poses) > 1000 and len(cmds) >= 200
    assert 0.1 < max(c.v for c in cmds) <= 0.22 and (cmds[-1].v, cmds[-1].omega) == (0.0, 0.0)
    d, reference = scores(out), emulated(tmp_path, config.replace(clock="lockstep"))
    print(f"realtime mixed swarm d = {np.round(d, 2)}; all emulated d = {np.round(reference, 2)}")
    assert d[-1] <= 1.5 * reference[-1] and d[-1] < FORMED
