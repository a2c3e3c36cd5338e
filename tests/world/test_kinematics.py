"""Unicycle kinematics: the tracker's limits and law, the exact step, unicycle runs,
real rovers' interface, and the default (single-integrator) logs unchanged."""

import hashlib
import math
import re

import pytest
from fuzzing import FUZZ_EXAMPLES
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from agents.angles import wrap
from agents.runconfig import WIRE_OPTIONAL, RunConfig, RunConfigError
from bus.links import LinkTable
from bus.messages import Command
from deploy.inproc import run_inproc
from recorder.evaluate.metric import evaluate_log
from recorder.logfile.log import read_log
from world.engine import StepEngine
from world.errors import WorldError
from world.kinematics import Limits, step, step_reference, track

FUZZ = settings(max_examples=FUZZ_EXAMPLES, deadline=None)
EPS = 1e-12

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-3, 1e2, allow_nan=False, allow_infinity=False)


@FUZZ
@given(
    dx=finite,
    dy=finite,
    v0=st.floats(0.0, 1.0),
    w0=st.floats(-1.0, 1.0),
    dt=st.floats(1e-3, 10.0),
    limits=st.builds(Limits, positive, positive, positive, positive),
)
def test_tracker_keeps_every_limit(dx, dy, v0, w0, dt, limits):
    v0, w0 = min(v0, limits.max_speed), max(-limits.max_turn_rate, min(w0, limits.max_turn_rate))
    v, w = track(dx, dy, v0, w0, dt, limits)
    assert 0.0 <= v <= limits.max_speed  # never backwards
    assert abs(w) <= limits.max_turn_rate
    assert abs(v - v0) <= limits.max_accel * dt * (1 + EPS) + EPS
    assert abs(w - w0) <= limits.max_turn_accel * dt * (1 + EPS) + EPS


@FUZZ
@given(rho=st.floats(1e-6, 1.0), a=st.floats(-math.pi / 2, math.pi / 2), phi=st.floats(-3, 3))
def test_unlimited_tracker_reaches_the_target_in_one_step(rho, a, phi):
    """The arc law: without binding limits, one step lands on the commanded point."""
    big = Limits(1e6, 1e6, 1e9, 1e9)
    dx, dy = rho * math.cos(a), rho * math.sin(a)
    v, w = track(dx, dy, 0.0, 0.0, 0.5, big)
    x, y, _ = step(0.0, 0.0, 0.0, v, w, 0.5)
    assert math.hypot(x - dx, y - dy) <= 1e-9 * max(1.0, rho)
    # in a rotated body frame the same holds in the world
    x, y, _ = step(0.0, 0.0, phi, v, w, 0.5)
    c, s = math.cos(phi), math.sin(phi)
    assert math.hypot(x - (c * dx - s * dy), y - (s * dx + c * dy)) <= 1e-9 * max(1.0, rho)


def test_speed_limit_keeps_the_curvature_and_behind_turns_in_place():
    limits = Limits(0.22, 2.84, 1e9, 1e9)
    free = track(1.0, 0.6, 0.0, 0.0, 1.0, Limits(1e6, 1e6, 1e9, 1e9))
    v, w = track(1.0, 0.6, 0.0, 0.0, 1.0, limits)
    assert v == pytest.approx(0.22) and w / v == pytest.approx(free[1] / free[0])
    v, w = track(-1.0, 0.1, 0.0, 0.0, 1.0, limits)  # behind, to the left
    assert v == 0.0 and w == pytest.approx(limits.max_turn_rate)
    assert track(0.0, 0.0, 0.2, 1.0, 0.05, Limits()) == pytest.approx((0.2 - 0.125, 1.0 - 0.16))
    with pytest.raises(WorldError, match="max_speed"):
        Limits(max_speed=0.0)


@pytest.mark.parametrize("v, w", [(0.2, 0.0), (0.2, 1.3), (0.0, -2.0), (0.1, 1e-9)])
def test_exact_step_matches_the_brute_force_reference(v, w):
    got = step(0.3, -0.2, 2.9, v, w, 1.0)
    ref = step_reference(0.3, -0.2, 2.9, v, w, 1.0)
    assert got[:2] == pytest.approx(ref[:2], abs=1e-9)
    assert abs(wrap(got[2] - ref[2])) < 1e-9


def test_unicycle_rovers_move_within_their_limits():
    config = RunConfig(kinematics="unicycle", steps=200)
    assert config.dt == 1.0 and RunConfig().dt == 0.05
    engine = StepEngine(config)
    unit_step = config.max_speed * config.dt / config.scale  # units a step, at most
    previous = engine.model.positions
    headings = engine.model.headings
    assert headings == tuple(engine.model.psi.tolist())  # odometry frame = start body frame

    def far(state, readings):  # a command far beyond one step's reach
        return {i: Command(state.k, (40.0, -25.0)) for i, _ in readings}

    for k in range(60):
        engine.step(k, far)
        moved = engine.model.positions
        for i in range(3):
            assert math.dist(moved[i], previous[i]) <= unit_step * (1 + 1e-12)
            v, w = engine.velocity_command(i)
            assert 0.0 <= v <= config.max_speed and abs(w) <= config.max_turn_rate
        previous = moved
    assert engine.moved


def _d10(config, path):
    run_inproc(config, path, viewing=False)  # d(s) is of the states
    return [s.d for s in evaluate_log(read_log(path), workers=1).scores]


def test_a_unicycle_run_forms_fourier1(tmp_path):
    """The unicycle defaults (scale, dt, TurtleBot3 limits): Method 1, N = 3 forms."""
    d = _d10(RunConfig(run_id="uni", kinematics="unicycle"), tmp_path / "u.mcap")
    assert len(d) == 10 and d[9] < 15.0 and d[9] < d[0] / 4  # measured: 12.38 from 60.2
    assert abs(d[9] - d[8]) < 0.01 * d[9]  # settled


def test_real_rovers_are_not_integrated_and_get_tracked_velocities():
    config = RunConfig(n_agents=3, robots=[2, 0], kinematics="single-integrator")
    assert config.robots == (0, 2)
    engine = StepEngine(config)
    assert engine.robots == frozenset({0, 2})
    start = engine.model.positions
    with pytest.raises(WorldError, match="not real"):
        engine.set_pose(1, 0.0, 0.0, 0.0)
    with pytest.raises(WorldError, match="not finite"):
        engine.set_pose(0, math.nan, 0.0, 0.0)
    with pytest.raises(WorldError, match="no \\(v, omega\\)"):
        engine.velocity_command(1)
    assert engine.velocity_command(0) == (0.0, 0.0)
    engine.set_pose(0, 1.0, 2.0, 0.0)  # facing the world's +x
    psi0 = float(engine.model.psi[0])
    u = (10.0, 0.0)  # odometry-frame displacement: world direction psi_0
    for i, _ in engine.readings(0):
        if i != 2:
            engine.command(i, Command(0, u), 0)
    engine.advance(0)
    after = engine.model.positions
    assert tuple(after[0]) == (1.0, 2.0)  # where its localisation put it
    assert tuple(after[2]) == tuple(start[2])
    assert tuple(after[1]) != tuple(start[1])  # the emulated one moved
    body = (10.0 * math.cos(psi0) * config.scale, 10.0 * math.sin(psi0) * config.scale)
    expected = track(*body, 0.0, 0.0, config.dt, Limits())
    assert engine.velocity_command(0) == expected
    assert engine.velocity_command(2) == (0.0, 0.0)  # no command: stopped
    for bad in ([3], [0, 0], ["1"], [True]):
        with pytest.raises(RunConfigError, match="robots"):
            RunConfig(robots=bad)


def test_new_fields_are_left_out_of_the_wire_at_their_defaults():
    paper = {
        "run_id", "n_agents", "shape", "method", "beta", "beta_params", "estimator", "eta",
        "alpha", "steps", "seed", "frame_spread", "radius", "clock", "dt", "rate",
        "cmd_timeout", "step_timeout", "links",
    }  # fmt: skip
    assert set(RunConfig().to_wire()) == paper
    assert set(WIRE_OPTIONAL) >= {"kinematics", "scale", "range_noise", "max_range", "robots"}
    full = RunConfig(
        kinematics="unicycle", scale=0.01, max_speed=0.5, range_noise=1.0, max_range=300.0,
        robots=(1,), heading_noise=0.1,
    )  # fmt: skip
    wire = full.to_wire()
    assert wire["robots"] == [1] and wire["dt"] == 1.0 and wire["kinematics"] == "unicycle"
    assert RunConfig.from_wire(wire) == full
    assert RunConfig.decode(full.encode()) == full
    for name, value in (
        ("kinematics", "bicycle"),
        ("scale", 0.0),
        ("max_speed", -1.0),
        ("max_turn_accel", math.inf),
        ("bearing_noise", -0.1),
        ("heading_noise", 11.0),
        ("range_noise", math.nan),
        ("max_range", 0.0),
        ("max_range", True),
    ):
        with pytest.raises(RunConfigError, match=name):
            RunConfig(**{name: value})


RECORD = re.compile(r"swarm/[^/]+/(agent/\d+/(sensor|cmd|telemetry)|world/(state|run)|event)")


def record_digest(path):
    """sha256 over the record channels' messages (topic, log time, bytes), in file order:
    viewing channels that other parts may add are left out."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if RECORD.fullmatch(channel.topic):
                h.update(channel.topic.encode())
                h.update(message.log_time.to_bytes(8, "little"))
                h.update(message.data)
    return h.hexdigest()


# Digests of these runs' logs made by the code before unicycles and sensor noise existed
# (commit 553e4ec): the default kinematics must keep them bit for bit.
GOLDEN = [
    (
        RunConfig(run_id="g1", steps=200),
        "a3a54b04957307e6b4dc7b166626cd5f248f8ce7ff0689ac2dec9e64ffad4195",
    ),
    (
        RunConfig(
            run_id="g2", method=2, beta="achievement-decrease", n_agents=10, steps=200, seed=7
        ),
        "0b24c28ef090639c15a33fa29ee02a9aef3e3c7f889544760ca92be4d91ce44b",
    ),
    (
        RunConfig(
            run_id="g3",
            n_agents=4,
            steps=150,
            seed=3,
            links=LinkTable.from_options(4, latency=0.06, jitter=0.05, dropout=0.1).to_wire(),
        ),
        "24f634c2d0707aeb31f6283b6e0e79b8e2265b60434440e92d9f1e26f0c9b61c",
    ),
]


@pytest.mark.parametrize("config, digest", GOLDEN, ids=[c.run_id for c, _ in GOLDEN])
def test_default_kinematics_logs_are_byte_identical_to_before(tmp_path, config, digest):
    path = tmp_path / "g.mcap"
    run_inproc(config, path, viewing=False)  # the digest leaves them out (test_foxglove.py:
    assert record_digest(path) == digest  # the record is the same with them)
