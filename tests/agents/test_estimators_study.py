"""The estimator study's readings of Method 2 (agents/estimators_study.py)."""

import math
import random

import pytest

from agents.controllers import ControllerConfig, Method2Controller
from agents.errors import ConfigError
from agents.estimators_study import READINGS, STUDY_ESTIMATORS, Reading, ReadingController
from agents.plugin import context_of, plugin_of
from agents.runconfig import ESTIMATORS, RunConfig
from agents.shapes import shape_from_spec
from bus.messages import Sensor

SHAPE = shape_from_spec({"kind": "builtin", "name": "fourier1"})


def readings(n: int, seed: int = 7) -> list[Sensor]:
    """Readings of a predecessor about 200 u away that moves about 10 u a step."""
    rng = random.Random(seed)
    out, rel = [], (150.0, -120.0)
    for k in range(n):
        prev = None if k == 0 else (rel[0] - rng.uniform(-12, 12), rel[1] - rng.uniform(-12, 12))
        out.append(Sensor(k=k, t=0.05 * k, rel=rel, rel_prev=prev, heading=None, phase0=0.25))
        rel = (rel[0] + rng.uniform(-15, 15), rel[1] + rng.uniform(-15, 15))
    return out


class Always:
    """A generator whose every draw is 0: the agent rotates whenever beta > 0."""

    def random(self) -> float:
        return 0.0


def test_every_reading_is_an_estimator_of_the_run_configuration():
    assert set(READINGS) == set(ESTIMATORS)
    assert READINGS["matched"] == Reading("matched", "abs", "before")
    assert READINGS["paper-rel-after-body"] == Reading("paper", "rel", "after", "body")
    for name in ESTIMATORS:
        assert RunConfig(method=2, estimator=name).estimator == name
    with pytest.raises(ConfigError, match="displacement = 'both'"):
        Reading("matched", "both", "before")


@pytest.mark.parametrize("estimator", ["matched", "paper"])
@pytest.mark.parametrize("beta", ["constant", "achievement-decrease", "achievement-increase"])
def test_the_plain_reference_gives_method2s_commands_bit_for_bit(estimator, beta):
    config = ControllerConfig(method=2, n_agents=3, beta=beta, estimator=estimator)
    fast = Method2Controller(config, SHAPE, random.Random(3))
    slow = ReadingController(config, SHAPE, random.Random(3), READINGS[estimator])
    for obs in readings(300):
        assert fast(obs) == slow(obs)
    assert fast.correction == slow.correction != 0.0


def test_method2_runs_the_study_readings():
    for name in STUDY_ESTIMATORS:
        run = RunConfig(method=2, n_agents=3, estimator=name)
        controller = plugin_of(run).factory(context_of(run, 0, SHAPE))
        assert isinstance(controller, ReadingController) and controller.reading == READINGS[name]
    run = RunConfig(method=2, n_agents=3, estimator="matched")
    assert isinstance(plugin_of(run).factory(context_of(run, 0, SHAPE)), Method2Controller)


def test_after_leaves_no_discrepancy_once_the_agent_rotated():
    config = ControllerConfig(method=2, n_agents=3, beta="achievement-decrease")
    before = ReadingController(config, SHAPE, Always(), READINGS["matched"])
    after = ReadingController(config, SHAPE, Always(), READINGS["matched-abs-after"])
    obs = readings(3)
    for c in (before, after):
        c(obs[0])
        c(obs[1])  # estimates, and rotates (every draw is 0)
    _, t_before = before(obs[2])
    _, t_after = after(obs[2])
    assert t_before["beta"] > 0.0  # A of this step's estimate against c
    assert t_after["beta"] == 0.0 and not t_after["rotated"]  # A after last step's rotation: 0
    assert t_after["achievement"] == t_before["achievement"]  # the telemetry's A is this step's


def test_rel_reads_the_change_of_the_relative_position():
    config = ControllerConfig(method=2, n_agents=3, beta="constant")
    rel = ReadingController(config, SHAPE, Always(), READINGS["matched-rel-before"])
    obs = readings(2)
    _, first = rel(obs[0])
    assert first["c_est"] is None  # no earlier reading yet (rel_prev is not used)
    _, second = rel(obs[1])
    dx, dy = obs[1].rel[0] - obs[0].rel[0], obs[1].rel[1] - obs[0].rel[1]
    tx, ty = SHAPE.tangent(0.25 + 0.01 + 1 / 3 - 0.01)
    expected = math.atan2(dy, dx) - math.atan2(ty, tx)
    assert second["c_est"] == pytest.approx(math.remainder(expected, 2 * math.pi))


def test_body_leaves_the_pursuit_sum_unturned():
    config = ControllerConfig(method=2, n_agents=3, beta="constant")
    body = ReadingController(config, SHAPE, Always(), READINGS["matched-body"])
    obs = readings(3)
    body(obs[0])
    body(obs[1])  # rotates: c != 0 from here
    c = body.correction
    assert c != 0.0
    v, _ = body(obs[2])
    tau = (0.25 + 2 * 0.01) % 1.0
    gx, gy, sx, sy = SHAPE.tangent_and_sum(tau, 1 / 3, 0.01, config.pursuit_terms)
    rx, ry = obs[2].rel
    ux = math.cos(c) * gx - math.sin(c) * gy + 0.01 * (rx - sx)
    uy = math.sin(c) * gx + math.cos(c) * gy + 0.01 * (ry - sy)
    assert v == pytest.approx((ux, uy), rel=1e-12)
