import json
import math

import pytest

from bus.runconfig import RunConfig, RunConfigError


def test_defaults_are_the_papers():
    cfg = RunConfig()
    assert (cfg.n_agents, cfg.eta, cfg.alpha, cfg.steps, cfg.method) == (3, 0.01, 0.01, 1000, 1)
    assert cfg.frame_spread == math.pi and cfg.radius == 15.0 and cfg.period == 100


def test_wire_round_trip_through_json():
    cfg = RunConfig(
        run_id="r-1",
        n_agents=7,
        method=2,
        beta="time-increase",
        beta_params={"slope": 0.02},
        shape={"kind": "polyline", "points": [[0, 0]]},
        links={"down": [], "up": []},
    )
    assert RunConfig.from_wire(json.loads(json.dumps(cfg.to_wire()))) == cfg


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("run_id", "a/b"),
        ("run_id", ""),
        ("n_agents", 1),
        ("n_agents", 2.5),
        ("steps", 0),
        ("seed", -1),
        ("method", 0),
        ("beta", "x"),
        ("estimator", "x"),
        ("clock", "x"),
        ("eta", 0.0),
        ("eta", 1.0),
        ("alpha", -0.1),
        ("alpha", math.nan),
        ("dt", 0.0),
        ("rate", math.inf),
        ("frame_spread", 3.5),
        ("cmd_timeout", 0),
        ("shape", "fourier1"),
        ("beta_params", {"gain": math.nan}),
        ("links", [1]),
    ],
)
def test_bad_values_are_named(field, value):
    with pytest.raises(RunConfigError, match=field):
        RunConfig(**{field: value})


def test_unknown_fields_are_rejected():
    with pytest.raises(RunConfigError, match="unknown fields colour"):
        RunConfig.from_wire({**RunConfig().to_wire(), "colour": "red"})
