"""recorder.view.foxglove.ViewBuilder (the scene written from pre-encoded pieces) against
ReferenceViewBuilder (the SDK's objects, encoded by the SDK): byte-identical viewing
messages on real runs (Methods 1 and 2, lost rovers, real rovers, unicycles with their
headings, periods whose fit changes) and on the awkward values (zero coordinates and
headings, -0.0, a first state between trail samples, bad messages)."""

from __future__ import annotations

import json
import math

import pytest
from fuzzing import FAST, json_values
from hypothesis import given
from hypothesis import strategies as st

from agents.plugin import create_controller
from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event, Telemetry, WorldState, pack, unpack
from recorder.view.foxglove import (
    METRICS_TOPIC,
    SCENE_TOPIC,
    ReferenceViewBuilder,
    ViewBuilder,
    _point_field,
    _pose_field,
    _varint,
)
from recorder.view.live import Tap
from world.engine import StepEngine

STEPS = 205  # periods of 100 steps (eta 0.01): two fits after the initial frame


def swarm_messages(config: RunConfig, lose: dict[int, int] | None = None,
                   headings: bool = False) -> list[tuple[str, int, bytes]]:  # fmt: skip
    """The record messages of a lockstep run in deploy.inproc's order (state, then each
    agent's reading, command and telemetry), from the world engine and the controllers.
    ``lose``: agent -> the step from which it is lost (it stops); real rovers
    (``config.robots``) are driven round a circle by hand and flagged ``real`` in the
    states; ``headings``: the states carry the model's headings (a kinematic model's)."""
    controllers = [create_controller(config, i) for i in range(config.n_agents)]
    engine = StepEngine(config)
    run, lose = config.run_id, lose or {}
    real = [i in config.robots for i in range(config.n_agents)]
    out = [(keys.event(run), 0, Event(kind="run-start", k=0, detail="test").encode())]

    def state(k: int) -> bytes:
        wire = engine.state(k).to_wire()
        if config.robots:
            wire["real"] = real
        if headings:
            wire["heading"] = list(engine.model.headings)
        return pack(wire)

    for k in range(config.steps):
        for i, step in lose.items():
            if step == k:
                engine.lose(i)
                out.append((keys.event(run), 0, Event("agent-lost", k, agent=i).encode()))
        for i in config.robots:  # a real rover's pose from its "localisation"
            a = 2 * math.pi * (i / config.n_agents + k / 150)
            engine.set_pose(i, 10 * math.cos(a), 10 * math.sin(a), a + math.pi / 2)
        t = round(k * config.dt * 1e9)
        out.append((keys.world_state(run), t, state(k)))
        readings = engine.readings(k)
        for i, reading in readings:
            cmd, telemetry = controllers[i](reading)
            engine.command(i, cmd, k)
            out.append((keys.sensor(run, i), t, reading.encode()))
            out.append((keys.cmd(run, i), t, cmd.encode()))
            out.append((keys.telemetry(run, i), t, telemetry.encode()))
        engine.advance(k)
    out.append((keys.world_state(run), round(config.steps * config.dt * 1e9), state(config.steps)))
    return out


def views(builder, messages) -> list:
    out = []
    for topic, log_time, payload in messages:
        out += builder.take(topic, log_time, payload)
    return out + builder.finish()


def assert_same(config: RunConfig, messages, **options) -> list:
    """Both builders' messages and rejects, equal; the reference's messages returned."""
    reference, fast = ReferenceViewBuilder(config, **options), ViewBuilder(config, **options)
    want, got = views(reference, messages), views(fast, messages)
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert (g.topic, g.schema, g.log_time) == (w.topic, w.schema, w.log_time)
        assert g.data == w.data, (g.topic, g.log_time)
    assert fast.rejected == reference.rejected
    return want


def scenes(out) -> list:
    return [m for m in out if m.topic == SCENE_TOPIC]


def fits(out) -> set[bytes]:
    """The shape entity's fit texts the scenes show."""
    return {m.data[m.data.rindex(b"\x0a\x03fit") :][:40] for m in scenes(out)}


@pytest.mark.parametrize("method", [1, 2])
def test_methods_1_and_2_across_periods(method):
    config = RunConfig(run_id="fast", n_agents=4, steps=STEPS, method=method,
                       beta="achievement-decrease", seed=2)  # fmt: skip
    out = assert_same(config, swarm_messages(config))
    assert len(scenes(out)) == STEPS + 1
    assert len(fits(out)) == 3  # the initial frame, then periods 1 and 2 fitted


def test_lost_and_real_rovers_and_unicycle_headings():
    config = RunConfig(run_id="mixed", n_agents=4, steps=STEPS, method=2, beta="constant",
                       kinematics="unicycle", robots=(3,), seed=5)  # fmt: skip
    # rover 1 lost at an odd step (between trail samples: its line made anew as lost)
    messages = swarm_messages(config, lose={1: 57}, headings=True)
    out = assert_same(config, messages)
    last = unpack(next(p for t, _, p in reversed(messages) if t == keys.world_state("mixed")))
    assert last["alive"] == [True, False, True, True] and last["real"][3]
    assert len(fits(out)) == 3
    metrics = [json.loads(m.data) for m in out if m.topic == METRICS_TOPIC]
    assert metrics[-1]["alive"] == 3
    # the same run without headings in its states: the arrows follow the displacements
    plain = [(t, lt, pack({k: v for k, v in unpack(p).items() if k != "heading"}))
             if t == keys.world_state("mixed") else (t, lt, p)
             for t, lt, p in messages]  # fmt: skip
    assert scenes(assert_same(config, plain)) != scenes(out)


def test_a_first_state_between_trail_samples_and_few_samples():
    config = RunConfig(run_id="late", n_agents=4, steps=60, method=1, seed=1)
    messages = swarm_messages(config, lose={2: 7})
    state_key = keys.world_state("late")
    late = [m for m in messages if m[0] != state_key or unpack(m[2])["k"] >= 3]  # a resumed log
    assert_same(config, late, trail_points=5)  # a sample every 20 steps: none until step 20
    assert_same(config, messages, trail_points=1)


def test_zero_values_and_bad_messages():
    config = RunConfig(run_id="zero", n_agents=3, steps=10)
    state_key, nan = keys.world_state("zero"), math.nan
    messages = [
        (state_key, 0, b"\xc1 not msgpack"),
        (state_key, 0, WorldState(0, 0.0, ((0.0, 0.0),), (0.0,), (True,), (-1,)).encode()),
        (keys.telemetry("zero", 0), 0, b"\x93\x01\x02\x03"),
        (keys.event("zero"), 0, b"{}"),
        (
            state_key,
            0,
            WorldState(
                0, 0.0, ((0.0, 0.0), (1.0, 0.0), (nan, 0.0)), (0.0,) * 3, (True,) * 3, (-1,) * 3
            ).encode(),
        ),  # fmt: skip
    ]
    for k, pos, heading, real in (
        (0, ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)), None, None),
        (1, ((0.0, 0.0), (1.0, -0.0), (-0.0, 1.0)), [0.0, 1.0, -0.0], [False, False, True]),
        (2, ((0.5, 0.25), (1.0, 2.0), (3.0, 1.0)), [math.pi, 2 * math.pi, 4.0], [True] * 3),
        (3, ((0.5, 0.25), (1.0, 2.0), (3.0, 1.0)), None, [False, 1, True]),  # not all bools
        (3, ((9.0, 9.0),) * 3, None, None),  # a state republished: nothing
        (4, ((0.5, 0.0), (1.0, 2.5), (3.5, 1.0)), [1.0, nan, 2.0], None),  # NaN: not used
    ):
        wire = WorldState(k, k * 0.1, pos, (0.0,) * 3, (True, k != 2, True), (-1,) * 3).to_wire()
        wire |= {"heading": heading} if heading else {}
        wire |= {"real": real} if real else {}
        t = k * 100_000_000
        messages.append((state_key, t, pack(wire)))
        telemetry = Telemetry(k, 0.25, {"achievement": 0.5, "beta": 0.0})
        messages.append((keys.telemetry("zero", 1), t, telemetry.encode()))
    messages.append((keys.event("zero"), 10**9, Event("stall", 4, detail="x").encode()))
    out = assert_same(config, messages)
    assert len(scenes(out)) == 5 and out[-1].topic == METRICS_TOPIC
    builder = ViewBuilder(config)
    views(builder, messages)
    assert builder.rejected == {
        "event": {"decode": 1},
        "state": {"decode": 1, "non-finite": 1, "out-of-range": 1},
        "telemetry": {"not-a-map": 1},
    }  # the republished state (step 3 again) is no reject


NUMBERS = st.floats() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
STATE_FIELDS = st.sampled_from(["k", "pos", "alive", "real", "heading", "t"])


@FAST
@given(
    st.dictionaries(STATE_FIELDS, json_values(NUMBERS, list_size=4), max_size=3),
    json_values(NUMBERS, list_size=4),
)
def test_fuzzed_messages_make_the_same_bytes_or_the_same_reject(changes, value):
    """A state with some fields replaced by anything msgpack holds, and anything as
    telemetry or as an event: neither builder raises, both make the same bytes and count
    the same rejects, and a state makes its scene unless it is counted as refused (or its
    step is before the first, which is no fault)."""
    config = RunConfig(run_id="fuzz", n_agents=3, steps=10)
    wire = WorldState(0, 0.0, ((0.0, 1.0), (1.0, 0.5), (2.0, 1.5)), (0.0,) * 3, (True,) * 3,
                      (-1,) * 3).to_wire() | changes  # fmt: skip
    messages = [(keys.world_state("fuzz"), 0, pack(wire)),
                (keys.telemetry("fuzz", 2), 0, pack(value) if isinstance(value, dict)
                 else pack({"k": 0, "tau": 0.5, "x": value})),
                (keys.event("fuzz"), 0, pack({"kind": "x", "k": 0, "detail": value}))]  # fmt: skip
    reference, fast = ReferenceViewBuilder(config), ViewBuilder(config)
    made = [reference.take(*messages[0]), fast.take(*messages[0])]
    assert [m.data for m in made[0]] == [m.data for m in made[1]]
    for message in messages[1:]:
        assert [m.data for m in reference.take(*message)] == [m.data for m in fast.take(*message)]
    assert fast.rejected == reference.rejected
    refused = sum(reference.rejected.get("state", {}).values())
    early = type(wire["k"]) is int and wire["k"] < 0
    assert refused in (0, 1) and (len(made[0]) == 0) == (refused == 1 or early)
    assert [m.topic for m in made[0]] in ([], [SCENE_TOPIC])


def test_the_wire_pieces_are_the_sdks():
    from foxglove.messages import LinePrimitive, Point3, Pose, Quaternion, Vector3

    for x, y in ((1.5, -2.0), (0.0, 3.0), (-0.0, 0.0), (4.0, 0.0), (1e-300, -1e300)):
        line = LinePrimitive(points=[Point3(x=x, y=y, z=0.0)]).encode()
        assert _point_field(x, y) == line
    for x, y, qz, qw in ((1.0, 2.0, 0.5, 0.75), (0.0, 2.0, 0.0, 1.0), (-0.0, 0.0, -0.0, -1.0)):
        pose = Pose(position=Vector3(x=x, y=y, z=0.0),
                    orientation=Quaternion(x=0.0, y=0.0, z=qz, w=qw))  # fmt: skip
        field = _pose_field(x, y, qz, qw)
        assert field[:1] == b"\x0a" and field[1 + len(_varint(len(field) - 2)) :] == pose.encode()
    assert [_varint(n) for n in (0, 127, 128, 300, 16383, 16384, 2**21)] == [
        b"\x00", b"\x7f", b"\x80\x01", b"\xac\x02", b"\xff\x7f", b"\x80\x80\x01",
        b"\x80\x80\x80\x01",
    ]  # fmt: skip


def test_a_tap_without_a_live_view_hands_on_the_builders_messages():
    config = RunConfig(run_id="tap", n_agents=3, steps=20)
    messages = swarm_messages(config)
    want = views(ReferenceViewBuilder(config), messages)
    assert views(Tap(ViewBuilder(config)), messages) == want
    assert Tap(ViewBuilder(config)).topics == ReferenceViewBuilder(config).topics
