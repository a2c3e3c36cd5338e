"""Link configuration: parameters, tables, link files, command-line values
(docs/configuration.md#link-files); their emulation is tests/world/test_links.py."""

import json
import math

import pytest

from bus.errors import BusError
from bus.links import LinkParams, LinkTable, parse_per_agent

NOISY = LinkParams(latency=0.1, jitter=0.05, dropout=0.2)


# --- tables --------------------------------------------------------------------------------


def test_uniform_and_is_ideal():
    table = LinkTable.uniform(3)
    assert table.n_agents == 3 and table.is_ideal
    assert not LinkTable.uniform(3, NOISY).is_ideal
    assert LinkParams().is_ideal and not LinkParams(jitter=0.1).is_ideal


def test_from_options_scalars_and_per_agent_lists():
    table = LinkTable.from_options(3, latency=0.1, jitter=[0.0, 0.01, 0.02], dropout=(0, 0, 0.5))
    assert table.down == table.up
    assert table.down[0] == LinkParams(0.1, 0.0, 0.0)
    assert table.down[2] == LinkParams(0.1, 0.02, 0.5)
    assert table.link(1, "up") == LinkParams(0.1, 0.01, 0.0)


def test_from_options_wrong_length_names_option_and_lengths():
    with pytest.raises(BusError, match=r"jitter.*2 values.*n_agents = 3"):
        LinkTable.from_options(3, jitter=[0.1, 0.2])


def test_from_options_bad_value_names_agent_and_field():
    with pytest.raises(BusError, match=r"agent 1: dropout"):
        LinkTable.from_options(2, dropout=[0.1, 1.5])


def write(tmp_path, spec):
    path = tmp_path / "links.json"
    path.write_text(json.dumps(spec))
    return path


def test_from_file_overrides(tmp_path):
    spec = {
        "default": {"latency": 0.1, "jitter": 0.01},
        "down": {"dropout": 0.1},
        "up": {"latency": 0.2},
        "agents": {
            "1": {"latency": 0.5},
            "2": {"down": {"latency": 0.05}, "up": {"dropout": 0.9}, "jitter": 0.0},
        },
    }
    table = LinkTable.from_file(write(tmp_path, spec), 4)
    assert table.down[0] == LinkParams(0.1, 0.01, 0.1)
    assert table.up[0] == LinkParams(0.2, 0.01, 0.0)
    assert table.down[1] == LinkParams(0.5, 0.01, 0.1)  # agent beats direction
    assert table.up[1] == LinkParams(0.5, 0.01, 0.0)
    assert table.down[2] == LinkParams(0.05, 0.0, 0.1)  # agent+direction beats all
    assert table.up[2] == LinkParams(0.2, 0.0, 0.9)
    assert table.down[3] == table.down[0] and table.up[3] == table.up[0]


def test_from_file_empty_is_ideal(tmp_path):
    assert LinkTable.from_file(write(tmp_path, {}), 2).is_ideal


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"defaults": {}}, r"unknown keys \['defaults'\]"),
        ({"default": {"delay": 0.1}}, r"default: unknown keys \['delay'\]"),
        ({"up": {"latency": -0.1}}, r"agent 0 up: latency must be >= 0"),
        ({"agents": {"4": {"latency": 0.1}}}, r"index 4 out of range for n_agents = 4"),
        ({"agents": {"-1": {}}}, r"agent index"),
        ({"agents": {"01": {}}}, r"agent index"),
        ({"agents": {"x": {}}}, r"agent index"),
        ({"agents": {"1": {"sideways": {}}}}, r"agents.1: unknown keys \['sideways'\]"),
        ({"agents": {"1": {"down": {"loss": 0.1}}}}, r"agents.1.down: unknown keys"),
        ({"agents": {"2": {"down": {"dropout": 2}}}}, r"agent 2 down: dropout"),
        ({"agents": [1, 2]}, r"agents must be an object"),
        ({"default": {"jitter": "0.1"}}, r"jitter must be a number"),
        ({"default": {"jitter": True}}, r"jitter must be a number"),
        ([], r"link spec must be an object"),
    ],
)
def test_from_file_errors(tmp_path, spec, match):
    with pytest.raises(BusError, match=match):
        LinkTable.from_file(write(tmp_path, spec), 4)


def test_from_file_unreadable_or_not_json(tmp_path):
    with pytest.raises(BusError, match="cannot read link file"):
        LinkTable.from_file(tmp_path / "missing.json", 2)
    bad = tmp_path / "bad.json"
    bad.write_text("{latency: 1}")
    with pytest.raises(BusError, match="not valid JSON"):
        LinkTable.from_file(bad, 2)


def test_wire_round_trip():
    table = LinkTable(
        down=(LinkParams(0.1, 0.02, 0.3), LinkParams()),
        up=(LinkParams(latency=1), LinkParams(dropout=1)),
    )
    wire = table.to_wire()
    assert json.loads(json.dumps(wire)) == wire
    assert wire["up"][0] == {"latency": 1.0, "jitter": 0.0, "dropout": 0.0}
    assert isinstance(wire["up"][0]["latency"], float)
    assert LinkTable.from_wire(wire) == table
    assert LinkTable.from_wire(json.loads(json.dumps(wire))) == table


@pytest.mark.parametrize(
    ("wire", "match"),
    [
        ({"down": [{}]}, r"up must be a list"),
        ({"down": [], "up": []}, r"one LinkParams per agent"),
        ({"down": [{}], "up": [{}, {}]}, r"1 and 2"),
        ({"down": [{"latency": math.nan}], "up": [{}]}, r"agent 0 down: latency must be finite"),
        ({"down": [{}], "up": [{"x": 1}]}, r"up\[0\]: unknown keys"),
        ({"down": [{}], "up": [{}], "extra": 1}, r"unknown keys \['extra'\]"),
    ],
)
def test_from_wire_errors(wire, match):
    with pytest.raises(BusError, match=match):
        LinkTable.from_wire(wire)


# --- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"latency": -0.001}, "latency must be >= 0"),
        ({"latency": math.inf}, "latency must be finite"),
        ({"jitter": math.nan}, "jitter must be finite"),
        ({"jitter": -1}, "jitter must be >= 0"),
        ({"dropout": 1.01}, r"dropout must be a probability in \[0, 1\]"),
        ({"dropout": -0.1}, "dropout must be a probability"),
        ({"dropout": None}, "dropout must be a number"),
        ({"latency": "0.1"}, "latency must be a number"),
    ],
)
def test_bad_link_params(kwargs, match):
    with pytest.raises(BusError, match=match):
        LinkParams(**kwargs)
    with pytest.raises(ValueError, match=match):
        LinkParams(**kwargs)


def test_bad_tables():
    with pytest.raises(BusError, match="n_agents"):
        LinkTable.uniform(0)
    with pytest.raises(BusError, match="n_agents"):
        LinkTable.from_options(True)
    with pytest.raises(BusError, match=r"down\[1\] must be a LinkParams"):
        LinkTable(down=(LinkParams(), {"latency": 0.1}), up=(LinkParams(), LinkParams()))
    with pytest.raises(BusError, match="up must be a sequence"):
        LinkTable(down=(LinkParams(),), up=None)


# --- command-line values -------------------------------------------------------------------


def test_parse_per_agent():
    assert parse_per_agent("0.1") == 0.1
    assert parse_per_agent(" 0.25 ") == 0.25
    assert parse_per_agent("0.1,0.2,0.0") == (0.1, 0.2, 0.0)
    assert parse_per_agent("1, 2") == (1.0, 2.0)
    table = LinkTable.from_options(3, latency=parse_per_agent("0.1,0.2,0"))
    assert [p.latency for p in table.up] == [0.1, 0.2, 0.0]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", r"item 0: ''"),
        ("abc", r"item 0: 'abc'"),
        ("0.1,,0.2", r"item 1: ''"),
        ("0.1,", r"item 1: ''"),
        ("0.1;0.2", r"item 0: '0.1;0.2'"),
        ("nan", "finite"),
        ("0.1,inf", "finite"),
    ],
)
def test_parse_per_agent_errors(text, match):
    with pytest.raises(BusError, match=match):
        parse_per_agent(text)
