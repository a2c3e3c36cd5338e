import math

import numpy as np
import pytest

from agents.angles import wrap
from agents.beta import create_beta
from agents.controllers import (
    ControllerConfig,
    Method1Controller,
    Method2Controller,
    agent_rng,
)
from agents.errors import ConfigError, ObservationError
from agents.phase import initial_phase, phase
from agents.shapes import builtin_shape
from bus.messages import Sensor

SHAPE = builtin_shape("fourier1")


def reading(k=0, rel=(1.0, 2.0), rel_prev=None, heading=0.3, phase0=0.25):
    return Sensor(k=k, t=k * 0.05, rel=rel, rel_prev=rel_prev, heading=heading, phase0=phase0)


def test_method1_command_is_the_spec_formula():
    cfg = ControllerConfig(method=1, n_agents=3)
    ctrl = Method1Controller(cfg, SHAPE)
    obs = reading(k=7, rel=(3.0, -4.0), heading=1.1, phase0=initial_phase(2, 3))
    v_body, telemetry = ctrl(obs)
    tau = (initial_phase(2, 3) + 7 * 0.01) % 1.0
    L = 33
    offsets = tau + 1 / 3 - 0.01 * np.arange(1, L + 1)
    psi = 1.1
    R = np.array([[math.cos(psi), -math.sin(psi)], [math.sin(psi), math.cos(psi)]])
    r_world = R @ np.array([3.0, -4.0])
    v = SHAPE.tangents(np.array([tau]))[0] + 0.01 * (r_world - SHAPE.tangents(offsets).sum(axis=0))
    assert np.allclose(R @ np.array(v_body), v, rtol=1e-12, atol=1e-12)
    assert telemetry["c"] is None and not telemetry["rotated"]


def test_method1_needs_the_heading():
    ctrl = Method1Controller(ControllerConfig(method=1, n_agents=3), SHAPE)
    with pytest.raises(ObservationError, match="heading"):
        ctrl(reading(heading=None))


def test_method2_first_step_makes_no_estimate():
    ctrl = Method2Controller(ControllerConfig(method=2, n_agents=3), SHAPE, agent_rng(0, 0))
    v, telemetry = ctrl(reading(heading=None))
    assert telemetry["c_est"] is None and telemetry["achievement"] is None
    assert not telemetry["rotated"]
    assert telemetry["beta"] == 0.1  # constant
    # with c = 0 the command is Method 1's in the body frame with psi = 0
    m1, _ = Method1Controller(ControllerConfig(method=1, n_agents=3), SHAPE)(reading(heading=0.0))
    assert v == pytest.approx(m1, abs=1e-12)


@pytest.mark.parametrize("estimator", ["matched", "paper"])
def test_method2_estimate_recovers_the_predecessor_rotation(estimator):
    """A predecessor that moved by R(a) gamma'(tau*) is estimated at correction a."""
    cfg = ControllerConfig(
        method=2, n_agents=3, beta="constant", beta_params={"value": 1.0}, estimator=estimator
    )
    ctrl = Method2Controller(cfg, SHAPE, agent_rng(0, 1))
    a, k, phase0 = 0.7, 40, 0.1
    tau = phase(phase0, k, 0.01)
    tau_star = tau + 1 / 3 - (0.01 if estimator == "matched" else 0.0)
    gx, gy = SHAPE.tangent(tau_star)
    d = (math.cos(a) * gx - math.sin(a) * gy, math.sin(a) * gx + math.cos(a) * gy)
    rel = (5.0, 6.0)
    obs = reading(
        k=k, rel=rel, rel_prev=(rel[0] - d[0], rel[1] - d[1]), heading=None, phase0=phase0
    )
    _, telemetry = ctrl(obs)
    assert telemetry["c_est"] == pytest.approx(a, abs=1e-12)
    assert telemetry["achievement"] == pytest.approx(a, abs=1e-12)
    assert telemetry["rotated"] and telemetry["c"] == 0.0  # the command used c(k) = 0
    _, after = ctrl(reading(k=k + 1, heading=None, phase0=phase0))
    assert after["c"] == pytest.approx(a)


def test_method2_rotations_follow_beta_and_the_seeded_generator():
    cfg = ControllerConfig(method=2, n_agents=3, beta="constant")
    obs = [
        reading(k=k, rel=(1.0 + k, 2.0), rel_prev=(0.5 + k, 2.2), heading=None) for k in range(2000)
    ]
    runs = []
    for _ in range(2):
        ctrl = Method2Controller(cfg, SHAPE, agent_rng(5, 2))
        runs.append([ctrl(o)[1]["rotated"] for o in obs])
    assert runs[0] == runs[1]
    other = Method2Controller(cfg, SHAPE, agent_rng(5, 3))
    assert [other(o)[1]["rotated"] for o in obs] != runs[0]
    assert 0.08 < sum(runs[0]) / len(obs) < 0.12


def test_beta_strategies_follow_the_table():
    assert create_beta("constant")(0, None) == 0.1
    dec = create_beta("time-decrease")
    assert [dec(k, None) for k in (0, 99, 100, 550, 5000)] == pytest.approx(
        [0.1, 0.1, 0.09, 0.05, 0.0]
    )
    inc = create_beta("time-increase")
    assert [inc(k, None) for k in (0, 100, 950, 20000)] == pytest.approx([0.1, 0.11, 0.19, 1.0])
    ad = create_beta("achievement-decrease")
    assert ad(5, None) == 0.01
    assert ad(5, math.pi) == pytest.approx(0.1)
    ai = create_beta("achievement-increase")
    assert ai(5, None) == 0.1
    assert ai(5, 0.0) == 1.0
    assert ai(5, math.pi) == pytest.approx(0.01)
    assert ai(5, 0.001) == 1.0  # clipped
    assert create_beta("achievement-decrease", {"gain": 1.0})(0, 3.0) == 1.0


def test_wrap_maps_into_half_open_interval():
    assert wrap(math.pi) == -math.pi
    below = math.nextafter(-math.pi, -4.0)  # (below + pi) % 2 pi - pi rounds to +pi
    assert (below + math.pi) % (2.0 * math.pi) - math.pi == math.pi
    assert wrap(below) == -math.pi
    assert wrap(-math.pi) == -math.pi
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap(0.25) == 0.25


def test_pursuit_terms():
    assert ControllerConfig(method=1, n_agents=3).pursuit_terms == 33
    assert ControllerConfig(method=1, n_agents=10).pursuit_terms == 10
    assert ControllerConfig(method=1, n_agents=30).pursuit_terms == 3


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"method": 3, "n_agents": 3}, "method"),
        ({"method": 1, "n_agents": 1}, "n_agents"),
        ({"method": 1, "n_agents": 3, "eta": 1.0}, "eta"),
        ({"method": 1, "n_agents": 3, "alpha": 0.0}, "alpha"),
        ({"method": 1, "n_agents": 3, "alpha": math.nan}, "alpha"),
        ({"method": 2, "n_agents": 3, "beta": "sometimes"}, "beta"),
        ({"method": 2, "n_agents": 3, "estimator": "guess"}, "estimator"),
        ({"method": 2, "n_agents": 3, "beta_params": {"gain": 1.0}}, "no parameter gain"),
        (
            {"method": 2, "n_agents": 3, "beta": "time-decrease", "beta_params": {"every": 0}},
            "every",
        ),
    ],
)
def test_bad_controller_configuration_is_named(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        ControllerConfig(**kwargs)


def test_the_controller_configuration_is_the_run_configurations_controller_fields():
    from dataclasses import fields

    from agents.runconfig import CONTROLLER_FIELDS, RunConfig

    assert tuple(f.name for f in fields(ControllerConfig)) == CONTROLLER_FIELDS
    run = RunConfig(method=2, n_agents=5, beta="time-increase", beta_params={"slope": 0.2})
    assert ControllerConfig.from_run(run) == ControllerConfig(
        method=2, n_agents=5, beta="time-increase", beta_params={"slope": 0.2}
    )
