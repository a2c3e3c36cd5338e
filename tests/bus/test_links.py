"""Link emulation (docs/configuration.md#link-files)."""

import json
import math
import random
import statistics

import pytest

from bus.errors import BusError
from bus.links import (
    LinkEmulator,
    LinkParams,
    LinkTable,
    parse_per_agent,
    steps_of,
)

NOISY = LinkParams(latency=0.1, jitter=0.05, dropout=0.2)


def noisy_emulator(seed=7, n=4):
    return LinkEmulator(LinkTable.uniform(n, NOISY), seed)


# --- determinism ---------------------------------------------------------------------------


def test_two_instances_agree_and_query_order_does_not_matter():
    queries = [(a, d, k) for a in range(4) for d in ("down", "up") for k in range(300)]
    first = noisy_emulator()
    expected = {q: first.fate(*q) for q in queries}
    shuffled = list(queries)
    random.Random(1).shuffle(shuffled)
    second = noisy_emulator()
    assert {q: second.fate(*q) for q in shuffled} == expected
    assert {q: first.fate(*q) for q in reversed(queries)} == expected  # asking again


def test_fates_are_pinned_across_processes_and_versions():
    """Pure function of (seed, agent, direction, k): these exact values must not change."""
    emu = noisy_emulator(seed=12345)
    got = [emu.fate(1, "up", k) for k in range(6)]
    again = [noisy_emulator(seed=12345).fate(1, "up", k) for k in range(6)]
    assert got == again
    assert got == PINNED


PINNED = [
    0.06283728038640399,
    0.13982831060420414,
    0.07723776774053041,
    None,
    0.13275432228522271,
    0.12223767546357295,
]


def test_seed_agent_direction_and_k_all_matter():
    base = [noisy_emulator(seed=1).fate(0, "down", k) for k in range(200)]
    assert [noisy_emulator(seed=2).fate(0, "down", k) for k in range(200)] != base
    assert [noisy_emulator(seed=1).fate(1, "down", k) for k in range(200)] != base
    assert [noisy_emulator(seed=1).fate(0, "up", k) for k in range(200)] != base
    assert [noisy_emulator(seed=1).fate(0, "down", k + 1) for k in range(200)] != base


def test_large_and_negative_seeds_work():
    fates = {}
    for seed in (0, 1, -1, 2**70, -(2**70)):
        fates[seed] = [noisy_emulator(seed=seed).fate(0, "up", k) for k in range(50)]
        assert fates[seed] == [noisy_emulator(seed=seed).fate(0, "up", k) for k in range(50)]
    assert len({tuple(f) for f in fates.values()}) == len(fates)


# --- statistics ----------------------------------------------------------------------------


@pytest.mark.parametrize("dropout", [0.0, 0.05, 0.3, 0.5, 1.0])
def test_dropout_fraction(dropout):
    emu = LinkEmulator(LinkTable.uniform(2, LinkParams(latency=0.01, dropout=dropout)), 99)
    n = 20_000
    dropped = sum(emu.fate(1, "down", k) is None for k in range(n))
    assert abs(dropped / n - dropout) <= 0.015
    if dropout in (0.0, 1.0):
        assert dropped == n * dropout


def test_delay_bounds_and_mean():
    emu = LinkEmulator(LinkTable.uniform(1, LinkParams(latency=0.2, jitter=0.05)), 3)
    delays = [emu.fate(0, "up", k) for k in range(20_000)]
    assert None not in delays
    assert min(delays) >= 0.15
    assert max(delays) < 0.25
    assert abs(statistics.fmean(delays) - 0.2) < 0.002
    assert min(delays) < 0.151 and max(delays) > 0.249  # the whole range is used
    # uniform: about a quarter in each quarter of the range
    quarter = sum(0.15 <= d < 0.175 for d in delays) / len(delays)
    assert abs(quarter - 0.25) < 0.015


def test_delay_is_clipped_at_zero():
    emu = LinkEmulator(LinkTable.uniform(1, LinkParams(latency=0.01, jitter=0.05)), 3)
    delays = [emu.fate(0, "down", k) for k in range(5_000)]
    assert min(delays) == 0.0
    zeros = sum(d == 0.0 for d in delays) / len(delays)
    assert abs(zeros - 0.4) < 0.03  # P(0.01 + 0.05 u <= 0) = P(u <= -0.2) = 0.4
    assert max(delays) < 0.06


def test_ideal_and_fixed_latency_links():
    ideal = LinkEmulator(LinkTable.uniform(3), 5)
    assert all(ideal.fate(a, d, k) == 0.0 for a in range(3) for d in ("down", "up") for k in (0, 9))
    fixed = LinkEmulator(LinkTable.uniform(1, LinkParams(latency=0.125)), 5)
    assert {fixed.fate(0, "up", k) for k in range(100)} == {0.125}


def test_per_direction_and_per_agent_parameters_are_used():
    table = LinkTable(
        down=(LinkParams(), LinkParams(dropout=1.0)),
        up=(LinkParams(latency=0.3), LinkParams()),
    )
    emu = LinkEmulator(table, 0)
    assert emu.fate(0, "down", 5) == 0.0
    assert emu.fate(1, "down", 5) is None
    assert emu.fate(0, "up", 5) == 0.3
    assert emu.fate(1, "up", 5) == 0.0


# --- lockstep arrival ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("latency", "dt", "steps"),
    [
        (0.0, 0.05, 0),
        (0.1, 0.05, 2),
        (0.3, 0.1, 3),
        (0.15, 0.05, 3),
        (0.7, 0.1, 7),
        (0.049, 0.05, 0),
        (0.051, 0.05, 1),
        (0.099, 0.05, 1),
        (1.0, 0.1, 10),
        (0.6, 0.2, 3),
    ],
)
def test_arrival_step_exact_multiples(latency, dt, steps):
    emu = LinkEmulator(LinkTable.uniform(1, LinkParams(latency=latency)), 1)
    assert emu.arrival_step(0, "down", 40, dt) == 40 + steps
    assert steps_of(latency, dt) == steps


def test_arrival_step_matches_fate_and_drops():
    emu = noisy_emulator()
    for k in range(500):
        delay = emu.fate(2, "up", k)
        arrival = emu.arrival_step(2, "up", k, 0.05)
        if delay is None:
            assert arrival is None
        else:
            assert arrival == k + math.floor(delay / 0.05 + 1e-9)


def test_steps_of_many_exact_multiples():
    for dt in (0.01, 0.02, 0.05, 0.1, 0.2, 1 / 3):
        for n in range(0, 200):
            assert steps_of(n * dt, dt) == n, (n, dt)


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
    with pytest.raises(BusError, match="cannot be read"):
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


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((4, "up", 0), r"agent must be an int in \[0, 4\)"),
        ((-1, "up", 0), "agent must be"),
        ((1.0, "up", 0), "agent must be"),
        ((True, "up", 0), "agent must be"),
        ((0, "sideways", 0), "direction must be 'down' or 'up'"),
        ((0, "up", -1), "k must be"),
        ((0, "up", 2.0), "k must be"),
        ((0, "up", 2**64), "k must be"),
    ],
)
def test_bad_fate_queries(args, match):
    with pytest.raises(BusError, match=match):
        noisy_emulator(n=4).fate(*args)
    if args[2] != 2**64:  # an ideal link never packs k, so only the range check is skipped
        with pytest.raises(BusError, match=match):
            LinkEmulator(LinkTable.uniform(4), 1).fate(*args)


def test_integer_like_indexes_are_accepted():
    class Index:
        def __index__(self):
            return 2

    emu = noisy_emulator()
    assert emu.fate(Index(), "up", Index()) == emu.fate(2, "up", 2)


def test_bad_emulator_arguments():
    with pytest.raises(BusError, match="seed"):
        LinkEmulator(LinkTable.uniform(1), 1.5)
    with pytest.raises(BusError, match="table"):
        LinkEmulator({"down": []}, 1)
    for dt in (0, -0.1, math.nan, math.inf, "0.1"):
        with pytest.raises(BusError, match="dt must be"):
            noisy_emulator().arrival_step(0, "up", 0, dt)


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
