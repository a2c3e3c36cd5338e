"""Link emulation: the seeded fate of each message (docs/configuration.md#link-files)."""

import math
import random
import statistics

import pytest

from bus.links import LinkParams, LinkTable
from world.errors import WorldError
from world.links import LinkEmulator, steps_of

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
    with pytest.raises(WorldError, match=match):
        noisy_emulator(n=4).fate(*args)
    if args[2] != 2**64:  # an ideal link never packs k, so only the range check is skipped
        with pytest.raises(WorldError, match=match):
            LinkEmulator(LinkTable.uniform(4), 1).fate(*args)


def test_integer_like_indexes_are_accepted():
    class Index:
        def __index__(self):
            return 2

    emu = noisy_emulator()
    assert emu.fate(Index(), "up", Index()) == emu.fate(2, "up", 2)


def test_bad_emulator_arguments():
    with pytest.raises(WorldError, match="seed"):
        LinkEmulator(LinkTable.uniform(1), 1.5)
    with pytest.raises(WorldError, match="table"):
        LinkEmulator({"down": []}, 1)
    for dt in (0, -0.1, math.nan, math.inf, "0.1"):
        with pytest.raises(WorldError, match="dt must be"):
            noisy_emulator().arrival_step(0, "up", 0, dt)
