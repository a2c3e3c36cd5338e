import math

import numpy as np
import pytest

from agents.runconfig import RunConfig
from bus.links import LinkTable
from bus.messages import Command
from world.engine import StepEngine
from world.errors import WorldError
from world.model import WorldModel, draw_frames, initial_positions


def test_initial_circle_and_frames():
    pos = initial_positions(4)
    assert np.allclose(pos, [[15, 0], [0, 15], [-15, 0], [0, -15]], atol=1e-12)
    psi = draw_frames(1000, seed=3, frame_spread=0.5)
    assert psi.min() >= -0.5 and psi.max() < 0.5 and psi.std() > 0.25
    assert np.array_equal(psi, draw_frames(1000, seed=3, frame_spread=0.5))
    assert not np.array_equal(psi, draw_frames(1000, seed=4, frame_spread=0.5))
    assert np.array_equal(draw_frames(5, seed=1, frame_spread=0.0), np.zeros(5))


def test_sensor_reports_body_frame_vectors_to_the_predecessor():
    psi = np.array([0.3, -1.2, 2.0])
    pos = np.array([[0.0, 0.0], [2.0, 1.0], [-1.0, 3.0]])
    model = WorldModel(pos, psi, with_heading=True)
    first = model.observe(0)
    assert all(r.rel_prev is None for r in first)
    for i, r in enumerate(first):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        world = pos[(i + 1) % 3] - pos[i]
        assert np.allclose([c * r.rel[0] - s * r.rel[1], s * r.rel[0] + c * r.rel[1]], world)
        assert r.heading == psi[i]
    model.apply(np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    # rover 0 moved by R(psi_0) (1, 0)
    assert np.allclose(model.positions[0], [math.cos(0.3), math.sin(0.3)])
    second = model.observe(1)
    # rel_prev(1) = x_n(0) - x_i(1) in the body frame, for rover 2 whose predecessor moved
    c, s = math.cos(psi[2]), math.sin(psi[2])
    back = pos[0] - model.positions[2]
    assert np.allclose(second[2].rel_prev, [c * back[0] + s * back[1], -s * back[0] + c * back[1]])
    assert WorldModel(pos, psi, with_heading=False).observe(0)[0].heading is None


def test_world_rejects_bad_geometry():
    with pytest.raises(WorldError, match="shape"):
        WorldModel(np.zeros((3, 3)), np.zeros(3), with_heading=True)
    with pytest.raises(WorldError, match="finite"):
        WorldModel(np.full((3, 2), np.nan), np.zeros(3), with_heading=True)


def run_engine(engine, steps, answer=lambda i, r: Command(k=r.k, v=(1.0, 0.0)), start=0):
    """Every agent answers every reading at once; returns (readings per step, positions)."""
    got, positions = [], []

    def answer_all(state, readings):
        got.append(readings)
        return {i: answer(i, r) for i, r in readings}

    for k in range(start, start + steps):
        positions.append(engine.model.positions.copy())
        assert engine.step(k, answer_all)
    return got, np.array(positions)


def test_a_step_shows_the_state_and_readings_then_applies_the_answers():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    before, seen = engine.state(0), []

    def answer(state, readings):
        seen.append((state, [(i, r.k) for i, r in readings]))
        return {2: Command(0, (0.0, 1.0)), 0: Command(0, (1.0, 0.0))}  # agent 1 silent

    start = engine.model.positions.copy()
    assert engine.step(0, answer)
    assert seen == [(before, [(0, 0), (1, 0), (2, 0)])]
    moved = engine.model.positions - start
    assert np.allclose(moved, [[1, 0], [0, 0], [0, 1]])
    assert engine.state(1).last_cmd == (0, -1, 0)


def test_a_step_called_off_applies_nothing_and_does_not_advance():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    run_engine(engine, 2)
    before = engine.state(2)
    assert not engine.step(2, lambda state, readings: None)
    assert engine.state(2) == before
    assert engine.link_stats.as_dict()["up"]["sent"] == 6  # only the two steps' answers


def test_ideal_links_deliver_every_step_and_apply_at_once():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0, steps=5))
    got, pos = run_engine(engine, 5)
    assert [[(i, r.k) for i, r in g] for g in got] == [[(i, k) for i in range(3)] for k in range(5)]
    assert np.allclose(pos[1] - pos[0], [[1, 0]] * 3)
    assert engine.state(5).last_cmd == (4, 4, 4)


def test_latency_delays_readings_and_commands_by_whole_steps():
    links = LinkTable.from_options(3, latency=0.1).to_wire()  # 2 steps of 0.05 s each way
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0, links=links))
    got, pos = run_engine(engine, 8)
    assert [len(g) for g in got] == [0, 0, 3, 3, 3, 3, 3, 3]
    assert all(r.k == k - 2 for k, g in enumerate(got) for _, r in g)
    # reading 0 arrives at step 2, its command at step 4: the rovers first move from 4 to 5
    moved = np.abs(np.diff(pos, axis=0)).sum(axis=(1, 2)) > 0
    assert moved.tolist() == [False, False, False, False, True, True, True]
    assert engine.state(8).last_cmd == (3, 3, 3)


def test_dropout_is_deterministic_and_the_watchdog_stops_rovers():
    cfg = RunConfig(
        n_agents=3, frame_spread=0.0, links=LinkTable.from_options(3, dropout=0.5).to_wire(), seed=9
    )
    a, _ = run_engine(StepEngine(cfg), 200)
    b, _ = run_engine(StepEngine(cfg), 200)
    assert [[(i, r.k) for i, r in g] for g in a] == [[(i, r.k) for i, r in g] for g in b]
    delivered = sum(len(g) for g in a) / 600
    assert 0.4 < delivered < 0.6
    # everything dropped: no rover ever moves
    dead = RunConfig(n_agents=3, links=LinkTable.from_options(3, dropout=1.0).to_wire())
    _, pos = run_engine(StepEngine(dead), 20)
    assert np.array_equal(pos[0], pos[-1])


def test_watchdog_stops_a_rover_after_cmd_timeout():
    cfg = RunConfig(n_agents=3, frame_spread=0.0, cmd_timeout=0.2)  # 4 steps of 0.05 s
    engine = StepEngine(cfg)
    run_engine(engine, 1)  # one command each, then silence
    positions = []
    for k in range(1, 10):
        engine.readings(k)
        engine.advance(k)
        positions.append(engine.model.positions[0, 0])
    steps_moved = int(np.sum(np.diff([15.0 + 1.0] + positions) > 0))
    assert steps_moved == 4  # k = 1..4 still within 0.2 s of the command that arrived at 0


def test_lost_rover_stops_and_gets_no_readings():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    run_engine(engine, 2)
    engine.lose(1)
    got, pos = run_engine(engine, 3)
    assert all(i != 1 for g in got for i, _ in g)
    assert np.array_equal(pos[0][1], pos[-1][1])
    assert engine.state(5).alive == (True, False, True)


def test_commands_from_the_future_and_stale_ones_are_ignored():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    engine.readings(0)
    engine.command(0, Command(k=5, v=(9.0, 9.0)), 0)  # answers a reading not yet sent
    engine.advance(0)
    assert engine.state(1).last_cmd == (-1, -1, -1)


def test_commands_are_checked_against_what_was_published_and_counted():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    engine.readings(0)
    engine.command(1, Command(k=0, v=(math.inf, 0.0)), 0)
    engine.command(2, Command(k=0, v=(2e6, 0.0)), 0)
    engine.command(0, Command(k=0, v=(1.0, 0.0)), 0)
    engine.command(0, Command(k=0, v=(1.0, 0.0)), 0)
    engine.advance(0)
    engine.readings(1)
    engine.command(0, Command(k=2, v=(1.0, 0.0)), 1)  # answers a reading not sent yet
    engine.command(0, Command(k=1, v=(1.0, 0.0)), 1)
    engine.command(0, Command(k=0, v=(1.0, 0.0)), 1)
    assert engine.rejected.as_dict() == {
        "cmd": {"duplicate": 1, "future-step": 1, "non-finite": 1, "out-of-range": 1, "stale": 1}
    }
    engine.advance(1)
    assert np.isfinite(engine.model.positions).all()
    assert engine.state(2).last_cmd == (1, -1, -1)


def test_a_position_that_would_not_be_finite_is_refused():
    model = WorldModel(np.zeros((3, 2)), np.zeros(3), with_heading=True)
    assert model.apply([(math.nan, 0.0), (1.0, 0.0), (math.inf, -math.inf)]) == [0, 2]
    assert model.positions.tolist() == [[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]]


@pytest.mark.parametrize("seed", range(4))
def test_every_message_sent_is_dropped_delivered_merged_or_in_flight(seed):
    links = LinkTable.from_options(4, latency=0.1, jitter=0.12, dropout=0.25).to_wire()
    engine = StepEngine(RunConfig(n_agents=4, frame_spread=0.0, links=links, seed=seed))
    got, _ = run_engine(engine, 300)
    for i in range(4):
        for d, pending in (("down", engine._pending_down[i]), ("up", engine._pending_up[i])):
            c = engine.link_stats[i][d]
            assert c.sent == c.dropped + c.delivered + c.merged + len(pending), (i, d, c)
            assert c.delayed > 0 and c.merged > 0 and c.dropped > 0
        assert engine.link_stats[i]["down"].delivered == sum(1 for g in got for a, _ in g if a == i)
        assert engine.link_stats[i]["down"].sent == 300
    assert engine.summary("complete", 300, None)["links"]["per_agent"]["3"]["up"]["sent"] > 0


def test_a_lost_agent_that_rejoins_gets_readings_and_moves_again():
    engine = StepEngine(RunConfig(n_agents=3, frame_spread=0.0))
    run_engine(engine, 2)
    engine.lose(1)
    got, _ = run_engine(engine, 2, start=2)
    assert all(i != 1 for g in got for i, _ in g)
    engine.command(1, Command(k=3, v=(1.0, 0.0)), 3)
    assert engine.rejected.as_dict() == {"cmd": {"lost-agent": 1}}
    engine.rejoin(1)
    before = engine.model.positions[1].copy()
    got, _ = run_engine(engine, 1, start=4)
    assert [i for i, _ in got[0]] == [0, 1, 2]
    assert not np.array_equal(engine.model.positions[1], before)
    assert engine.state(5).alive == (True, True, True)
    assert engine.summary("complete", 5, None)["lost"] == []
    assert engine.moved


@pytest.mark.parametrize(
    "extreme",
    [
        {"dt": 5e-324},  # delays in steps overflow to inf
        {"dt": 1e6, "cmd_timeout": 1e-300},
        {"radius": 1e9, "alpha": 1e-5},
    ],
)
def test_values_at_the_edges_of_their_ranges_neither_crash_nor_poison(extreme):
    links = LinkTable.from_options(3, latency=0.1, jitter=0.05, dropout=0.1).to_wire()
    cfg = RunConfig(n_agents=3, links=links, steps=50, **extreme)
    engine = StepEngine(cfg)
    run_engine(engine, 50, answer=lambda i, r: Command(k=r.k, v=(1e6, -1e6)))
    state = engine.state(50)
    assert all(math.isfinite(c) for p in state.pos for c in p)
    assert engine.rejected.total == 0


def reference_check(alive, delivered, accepted, cmd):
    """The rules of ``StepEngine.check``, one at a time."""
    if not alive:
        return "lost-agent"
    if cmd.k > delivered:
        return "future-step"
    if cmd.k < accepted:
        return "stale"
    if cmd.k == accepted:
        return "duplicate"
    if not all(math.isfinite(x) for x in cmd.v):
        return "non-finite"
    if any(abs(x) > 1e6 for x in cmd.v):
        return "out-of-range"
    return None


def test_the_fast_command_check_agrees_with_the_rules_one_at_a_time():
    rng = np.random.default_rng(1)
    values = [0.0, -1.0, 1e6, -1e6, 1e6 + 1, math.nan, math.inf, -math.inf, 5e-324]
    engine = StepEngine(RunConfig(n_agents=2))
    for _ in range(3000):
        alive, delivered = bool(rng.integers(2)), int(rng.integers(-1, 4))
        accepted = int(rng.integers(-1, 4))
        cmd = Command(k=int(rng.integers(0, 5)), v=tuple(rng.choice(values, 2).tolist()))
        engine.alive[0], engine._delivered[0], engine._accepted[0] = alive, delivered, accepted
        assert engine.check(0, cmd) == reference_check(alive, delivered, accepted, cmd), cmd
