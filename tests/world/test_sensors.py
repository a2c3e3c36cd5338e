"""Sensor noise and range: seeded and deterministic, the right statistics, lost readings."""

import hashlib
import json
import math
import statistics

import numpy as np
import pytest

from agents.runconfig import RunConfig
from bus.messages import Command
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log
from world.engine import StepEngine
from world.errors import WorldError
from world.model import WorldModel
from world.sensors import SensorModel, normals


def test_draws_are_a_pure_function_of_seed_agent_and_step():
    assert normals(5, 2, 100) == normals(5, 2, 100)
    others = {
        normals(5, 2, 101),
        normals(5, 3, 100),
        normals(6, 2, 100),
        normals(2**64 - 1, 2, 100),
    }
    assert len(others) == 4 and normals(5, 2, 100) not in others
    z = np.array([normals(1, a, k) for a in range(4) for k in range(5000)]).ravel()
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1.0) < 0.02
    assert abs(np.mean(np.abs(z) < 1.0) - 0.6827) < 0.01  # Gaussian, not merely unit variance


def test_noise_has_the_configured_spread_on_range_bearing_and_heading():
    sensors = SensorModel(seed=3, range_noise=2.0, bearing_noise=0.05, heading_noise=0.1)
    ranges, bearings, headings = [], [], []
    for k in range(4000):
        rel, prev, heading, lost = sensors.read(0, k, (30.0, 40.0), (0.0, 50.0), 1.0)
        assert not lost and prev is not None
        ranges.append(math.hypot(*rel) - 50.0)
        bearings.append(math.atan2(rel[1], rel[0]) - math.atan2(40.0, 30.0))
        headings.append(heading - 1.0)
    assert statistics.pstdev(ranges) == pytest.approx(2.0, rel=0.05)
    assert statistics.pstdev(bearings) == pytest.approx(0.05, rel=0.05)
    assert statistics.pstdev(headings) == pytest.approx(0.1, rel=0.05)
    assert abs(statistics.fmean(ranges)) < 0.1
    # range noise alone leaves the bearing as it was
    only_range = SensorModel(seed=3, range_noise=2.0)
    rel, *_ = only_range.read(0, 7, (30.0, 40.0), None, None)
    assert math.atan2(rel[1], rel[0]) == pytest.approx(math.atan2(40.0, 30.0), abs=1e-15)
    with pytest.raises(WorldError, match="range_noise"):
        SensorModel(range_noise=-1.0)


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_noisy_run_is_deterministic_and_differs_from_the_perfect_one(tmp_path):
    noisy = RunConfig(
        run_id="noisy", method=2, beta="achievement-decrease", steps=150, range_noise=1.0,
        bearing_noise=0.01, heading_noise=0.02,
    )  # fmt: skip
    run_inproc(noisy, tmp_path / "a.mcap")
    run_inproc(noisy, tmp_path / "b.mcap")
    run_inproc(
        noisy.replace(range_noise=0.0, bearing_noise=0.0, heading_noise=0.0), tmp_path / "c.mcap"
    )
    assert _digest(tmp_path / "a.mcap") == _digest(tmp_path / "b.mcap")
    assert _digest(tmp_path / "a.mcap") != _digest(tmp_path / "c.mcap")
    # the engine, stepped in another order of agents, gives the same readings
    one, two = StepEngine(noisy), StepEngine(noisy)
    assert [r for _, r in one.readings(0)] == [r for _, r in reversed(two.readings(0))][::-1]


def test_readings_beyond_max_range_are_lost_and_counted(tmp_path):
    # three rovers on a line: 0 sees 1 (10 u), 1 sees 2 (10 u), 2 sees 0 (20 u: too far)
    positions = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    limited = SensorModel(max_range=15.0)
    model = WorldModel(positions, np.zeros(3), with_heading=True, sensors=limited)
    readings = model.observe(0)
    assert readings[2] is None and readings[0].rel == (10.0, 0.0)
    assert model.lost_readings == [0, 0, 1]
    model.apply([(0.0, 0.0), (0.0, 0.0), (-8.0, 0.0)])  # rover 2 comes within 15 u of 0
    readings = model.observe(1)
    # rover 1: its predecessor is 2 u away now, but was 10 u away: rel_prev is kept
    assert readings[1].rel == (2.0, 0.0) and readings[1].rel_prev == (10.0, 0.0)
    # rover 2 sees 0 (12 u), whose previous position is 12 u away too
    assert readings[2].rel == (-12.0, 0.0) and readings[2].rel_prev == (-12.0, 0.0)
    # a previous position out of range is sent as nil, and counted
    assert limited.read(0, 1, (10.0, 0.0), (0.0, 16.0), None) == ((10.0, 0.0), None, None, True)
    model.apply([(-4.0, 0.0), (0.0, 0.0), (0.0, 0.0)])  # rover 0 leaves: 16 u from rover 2
    readings = model.observe(2)
    assert readings[2] is None and readings[0].rel == (14.0, 0.0)
    assert model.lost_readings == [0, 0, 2] and model.lost_prev == [0, 0, 0]
    # two rovers: 0 backs off while 1 follows, so 1's previous position is 16 u from 0
    model = WorldModel([[0.0, 0.0], [14.0, 0.0]], np.zeros(2), with_heading=False, sensors=limited)
    model.observe(0)
    model.apply([(-2.0, 0.0), (-4.0, 0.0)])
    readings = model.observe(1)
    assert readings[0].rel == (12.0, 0.0) and readings[0].rel_prev is None
    assert readings[1].rel_prev == (-10.0, 0.0) and model.lost_prev == [1, 0]
    # in the engine: a lost reading is neither delivered nor sent; the summary counts it
    config = RunConfig(run_id="range", n_agents=3, steps=400, max_range=30.0)
    engine = StepEngine(config)  # the rovers start 26 u apart
    delivered = 0

    def drift(state, readings):  # rover 0 drifts away
        nonlocal delivered
        delivered += len(readings)
        return {i: Command(state.k, (0.1 * (i == 0), 0.0)) for i, _ in readings}

    for k in range(400):
        engine.step(k, drift)
    sensors = engine.summary("complete", 400, None)["sensors"]
    assert sensors["lost"] > 0 and delivered + sensors["lost"] == 3 * 400
    assert engine.link_stats.as_dict()["down"]["sent"] == delivered
    # and the in-process log records the same counts in its run summary
    config = RunConfig(run_id="range", n_agents=3, steps=300, max_range=150.0)
    run_inproc(config, tmp_path / "r.mcap")
    log = read_log(tmp_path / "r.mcap")
    summary = next(json.loads(e.detail) for e in log.events() if e.kind == "run-summary")
    sent = len([m for m in log.messages if m.topic.endswith("/sensor")])
    assert summary["sensors"]["lost"] > 0
    assert sent + summary["sensors"]["lost"] == 3 * 300
    assert "sensors" not in json.dumps(RunConfig().to_wire())
