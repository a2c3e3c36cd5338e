"""The realtime clock: wall-clock arrivals become the first tick at or after them."""

import math
import random

import pytest

from agents.runconfig import RunConfig
from bus.links import LinkTable
from bus.messages import Command
from world.engine import StepEngine
from world.errors import WorldError
from world.realtime import DelayQueue, RealtimeClock, tick_at_or_after


def test_tick_at_or_after_is_robust_at_exact_multiples():
    assert tick_at_or_after(0.0, 0.05) == 0
    assert tick_at_or_after(-1.0, 0.05) == 0
    assert tick_at_or_after(0.15, 0.05) == 3  # 0.15 / 0.05 = 2.9999999999999996
    assert tick_at_or_after(0.1500001, 0.05) == 4
    assert tick_at_or_after(0.1499, 0.05) == 3
    for n in range(2000):
        assert tick_at_or_after(n * 0.05, 0.05) == n
        assert tick_at_or_after(n / 30, 1 / 30) == n


def realtime_engine(**kwargs):
    cfg = RunConfig(n_agents=3, frame_spread=0.0, clock="realtime", rate=20.0, **kwargs)
    return StepEngine(cfg)


def test_a_command_applies_at_the_first_tick_at_or_after_its_arrival():
    links = LinkTable.from_options(3, latency=0.1).to_wire()
    engine = realtime_engine(links=links, steps=40)
    clock = RealtimeClock(engine)
    for k in range(11):
        clock.readings(k, k * 0.05)
    for _ in clock.due_readings(10.0):
        pass
    assert engine.delivered(0) == 10
    # received at 0.51 s, 0.1 s on the uplink: arrives at 0.61 s, first tick 13 (0.65 s)
    clock.command(0, Command(k=10, v=(1.0, 0.0)), 0.51)
    x0 = engine.model.positions[0, 0]
    for k in range(10, 12):
        clock.advance(k)  # ticks 11 and 12
        assert engine.model.positions[0, 0] == x0
    clock.advance(12)  # tick 13: x(12) -> x(13)
    assert engine.model.positions[0, 0] == x0 + 1.0
    up = engine.link_stats[0]["up"]
    assert (up.sent, up.delayed, up.delivered) == (1, 1, 1)


def test_watchdog_counts_ticks():
    engine = realtime_engine(cmd_timeout=0.2)  # 4 ticks at 20 Hz
    clock = RealtimeClock(engine)
    clock.readings(0, 0.0)
    clock.command(1, Command(k=0, v=(1.0, 0.0)), 0.01)  # tick 1
    moved = []
    for k in range(0, 8):
        before = engine.model.positions[1, 0]
        clock.advance(k)
        moved.append(engine.model.positions[1, 0] > before)
    assert moved == [True] * 5 + [False] * 3  # ticks 1..5: within 0.2 s of tick 1


def test_future_stale_and_lost_commands_are_rejected_and_counted():
    engine = realtime_engine()
    clock = RealtimeClock(engine)
    clock.readings(0, 0.0)
    clock.readings(1, 0.05)
    clock.command(0, Command(k=2**40, v=(9.0, 9.0)), 0.06)  # a reading never sent
    clock.command(0, Command(k=1, v=(1.0, 0.0)), 0.07)
    clock.command(0, Command(k=0, v=(1.0, 0.0)), 0.08)
    clock.command(0, Command(k=1, v=(1.0, 0.0)), 0.08)
    clock.command(1, Command(k=1, v=(math.nan, 0.0)), 0.08)
    engine.lose(2)
    clock.command(2, Command(k=1, v=(1.0, 0.0)), 0.08)
    assert engine.rejected.as_dict() == {
        "cmd": {"duplicate": 1, "future-step": 1, "lost-agent": 1, "non-finite": 1, "stale": 1}
    }
    clock.advance(1)
    assert engine.state(2).last_cmd == (1, -1, -1)


def test_huge_latency_neither_crashes_nor_queues_forever():
    links = LinkTable.from_options(3, latency=1e6).to_wire()
    engine = realtime_engine(links=links, steps=10)
    clock = RealtimeClock(engine)
    for k in range(10):
        assert clock.readings(k, k * 0.05) == []
    assert clock.next_reading_due() is None
    assert engine.link_stats.totals()["down"]["delayed"] == 30


def test_delayed_readings_leave_in_order_and_older_ones_are_merged():
    links = LinkTable.from_options(3, latency=0.08, jitter=0.06).to_wire()
    engine = realtime_engine(links=links, seed=5, steps=400)
    clock = RealtimeClock(engine)
    got = {a: [] for a in range(3)}
    for k in range(390):  # none due after the run's last tick (400)
        for a, r in clock.due_readings(k * 0.05):
            got[a].append(r.k)
        assert clock.readings(k, k * 0.05) == []
    for a, r in clock.due_readings(1e9):
        got[a].append(r.k)
    for a in range(3):
        assert got[a] == sorted(set(got[a]))
        down = engine.link_stats[a]["down"]
        assert down.sent == 390 and down.delivered == len(got[a])
        assert down.merged > 0 and down.delivered + down.merged == down.sent


# --- DelayQueue ----------------------------------------------------------------------------


def test_delay_queue_orders_by_due_then_push_order():
    q = DelayQueue()
    assert len(q) == 0 and q.next_due() is None and q.pop_due(1e9) == []
    q.push(2.0, "c")
    q.push(1.0, "a")
    q.push(2.0, "d")
    q.push(1.0, "b")
    q.push(3.0, "e")
    assert len(q) == 5 and q.next_due() == 1.0
    assert q.pop_due(0.5) == []
    assert q.pop_due(1.0) == ["a", "b"]
    assert q.next_due() == 2.0
    assert q.pop_due(2.5) == ["c", "d"]
    assert len(q) == 1
    assert q.pop_due(10.0) == ["e"]
    assert len(q) == 0 and q.next_due() is None


def test_delay_queue_holds_unorderable_items_and_rejects_bad_due():
    q = DelayQueue()
    q.push(1.0, {"k": 1})
    q.push(1.0, {"k": 2})
    assert q.pop_due(1.0) == [{"k": 1}, {"k": 2}]
    for due in (math.nan, math.inf, None, "1"):
        with pytest.raises(WorldError, match="due must be"):
            q.push(due, 1)


def test_delay_queue_random_against_sorted():
    rng = random.Random(4)
    q = DelayQueue()
    items = [(round(rng.uniform(0, 10), 1), i) for i in range(500)]
    for due, i in items:
        q.push(due, i)
    got = []
    for now in range(11):
        got.extend(q.pop_due(float(now)))
    assert got == [i for _, i in sorted(items)]
