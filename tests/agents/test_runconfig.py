import json
import math

import pytest

from agents.beta import STRATEGIES
from agents.runconfig import BETA_STRATEGIES, MAX_RUN_ID, MIN_ETA, RunConfig, RunConfigError
from bus.errors import MessageError
from bus.links import LinkTable
from bus.messages import MAX_AGENTS, pack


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
        shape={"kind": "polyline", "points": [[0, 0], [1, 0], [0, 1]]},
        links=LinkTable.from_options(7, latency=0.1).to_wire(),
    )
    assert RunConfig.from_wire(json.loads(json.dumps(cfg.to_wire()))) == cfg
    assert RunConfig.decode(cfg.encode()) == cfg


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("run_id", "a/b"),
        ("run_id", ""),
        ("run_id", "run\n"),
        ("run_id", "-x"),
        ("run_id", ".."),
        ("run_id", "r" * (MAX_RUN_ID + 1)),
        ("n_agents", MAX_AGENTS + 1),
        ("n_agents", 100_000),
        ("method", 1.0),
        ("method", True),
        ("eta", 1e-300),
        ("eta", 10**400),
        ("steps", 10**12),
        ("seed", 2**64),
        ("radius", 1e308),
        ("rate", 1e9),
        ("step_timeout", 1e308),
        ("shape", {"kind": "polyline", "points": [[0, 0], [1e308, 0], [0, 1e308]]}),
        ("shape", {"kind": "fourier", "cx": [0, 1e300, 0], "cy": [0, 0, 1e300]}),
        ("shape", {"kind": "fourier", "cx": 5, "cy": [0, 0, 1]}),
        ("shape", {"kind": "spline"}),
        ("beta_params", {"slop": 0.1}),
        ("beta_params", {"value": True}),
        ("beta_params", {"value": "0.1"}),
        ("links", {"down": [], "up": []}),
        ("links", {"down": [{"latency": 1e308}] * 3, "up": [{}] * 3}),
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


def test_an_eta_so_small_that_commands_overflow_is_refused():
    """alpha names the bound: with eta = 1e-5 and N = 2 the pursuit sum has 50,000 terms."""
    with pytest.raises(RunConfigError, match="alpha.*commands may reach"):
        RunConfig(n_agents=2, eta=1e-5, alpha=1.0)
    RunConfig(n_agents=2, eta=1e-5, alpha=0.01)  # the same eta with the paper's gain runs
    with pytest.raises(RunConfigError, match="eta"):
        RunConfig(eta=MIN_ETA / 2)


def test_links_must_have_one_entry_per_agent():
    with pytest.raises(RunConfigError, match="2 links for 3 agents"):
        RunConfig(n_agents=3, links=LinkTable.from_options(2).to_wire())


def test_the_beta_strategies_are_named_once():
    assert BETA_STRATEGIES == tuple(STRATEGIES)


def test_files_and_payloads_that_are_no_configuration_are_named(tmp_path):
    cfg = RunConfig(run_id="f", n_agents=4)
    cfg.to_file(tmp_path / "run.json")
    assert RunConfig.from_file(tmp_path / "run.json") == cfg
    for name, content in (
        ("deep.json", "[" * 100_000),
        ("digits.json", '{"eta": ' + "1" * 5000 + "}"),
        ("binary.json", b"\xff\xfe"),
        ("list.json", "[1, 2]"),
        ("keys.json", '{"n_agents": 2, "1": 3}'),
        ("huge.json", '{"eta": 1' + "0" * 400 + "}"),
    ):
        path = tmp_path / name
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
        with pytest.raises(RunConfigError, match=name):
            RunConfig.from_file(path)
    with pytest.raises(RunConfigError, match="cannot read"):
        RunConfig.from_file(tmp_path / "missing.json")
    for payload in (b"\xc1", b"\x81\x91\x01\x01", pack([1])):
        with pytest.raises(MessageError):
            RunConfig.decode(payload)
    for payload in (pack({"n_agents": [1]}), pack({1: 2}), pack({"shape": {"kind": 1}})):
        with pytest.raises(RunConfigError):
            RunConfig.decode(payload)
