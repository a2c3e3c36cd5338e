"""The viewing channels (recorder.view.foxglove): read back with the mcap reader, each channel
decoded with its own schema (protobuf through mcap-protobuf-support, JSON by its schema)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus import keys
from bus.messages import Event, Telemetry, WorldState, pack
from deploy.inproc import run_inproc
from recorder.evaluate.similarity import umeyama
from recorder.logfile.log import LogWriter, read_log
from recorder.record.resume import open_log
from recorder.view.foxglove import (
    EVENTS_TOPIC,
    METRICS_SCHEMA,
    METRICS_TOPIC,
    SCENE_TOPIC,
    SHAPE_FITTED,
    SHAPE_INITIAL,
    SHAPE_POINTS,
    TRAIL_POINTS,
    ReferenceViewBuilder,
    ViewBuilder,
)

N, STEPS = 5, 230
JSON_TYPES = {"integer": int, "number": float}


@pytest.fixture(scope="module")
def method2_log(tmp_path_factory):
    config = RunConfig(run_id="fx", n_agents=N, steps=STEPS, method=2, beta="constant", seed=3)
    path = tmp_path_factory.mktemp("fx") / "run.mcap"
    run_inproc(config, path)
    return config, path


def decoded(path):
    """{topic: [(schema name, encoding, log time, decoded message)]} for the viewing topics."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, proto in reader.iter_decoded_messages(
            topics=[SCENE_TOPIC, EVENTS_TOPIC]
        ):
            out.setdefault(channel.topic, []).append(
                (schema.name, channel.message_encoding, message.log_time, proto)
            )
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=[METRICS_TOPIC]):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert json.loads(schema.data) == METRICS_SCHEMA
            out.setdefault(channel.topic, []).append(
                (schema.name, channel.message_encoding, message.log_time, json.loads(message.data))
            )
    return out


def yaw(q) -> float:
    return 2 * math.atan2(q.z, q.w)


def test_every_viewing_channel_decodes_with_its_schema(method2_log):
    config, path = method2_log
    log = read_log(path)
    views = decoded(path)
    ks, pos = log.positions()
    states = log.states()
    assert [k for k in ks] == list(range(STEPS + 1))

    scenes = views[SCENE_TOPIC]
    assert {(s, e) for s, e, _, _ in scenes} == {("foxglove.SceneUpdate", "protobuf")}
    assert [t for _, _, t, _ in scenes] == [round(k * config.dt * 1e9) for k in ks]
    for k, (_, _, t, scene) in enumerate(scenes):
        ids = [e.id for e in scene.entities]
        assert ids == [f"rover/{i}" for i in range(N)] + ["shape"]
        for i, entity in enumerate(scene.entities[:N]):
            assert entity.frame_id == "world"
            assert entity.timestamp.ToNanoseconds() == t
            (arrow,) = entity.arrows
            trail, tail, link = entity.lines
            # the arrow is centred on the rover, along its last displacement
            heading = yaw(arrow.pose.orientation)
            length = arrow.shaft_length + arrow.head_length
            centre = (
                arrow.pose.position.x + length / 2 * math.cos(heading),
                arrow.pose.position.y + length / 2 * math.sin(heading),
            )
            assert centre == pytest.approx(tuple(pos[k, i]), abs=1e-9)
            if k > 0:
                d = pos[k, i] - pos[k - 1, i]
                assert math.cos(heading - math.atan2(d[1], d[0])) == pytest.approx(1.0)
            # the trail: samples of the last lap, then its last stretch to the rover
            lap = set(map(tuple, pos[max(0, k - 100) : k + 1, i].tolist()))
            samples = [(p.x, p.y) for p in trail.points]
            assert 1 <= len(samples) <= TRAIL_POINTS + 1
            assert all(p in lap for p in samples)
            assert [(p.x, p.y) for p in tail.points] == [samples[-1], tuple(pos[k, i])]
            # the link runs to the predecessor i + 1
            j = (i + 1) % N
            assert [(p.x, p.y) for p in link.points] == [tuple(pos[k, i]), tuple(pos[k, j])]
            assert arrow.color.a == 1.0 and states[k].alive[i]

    # the shape: faint at the initial frame before period 1 is over, then the fit of the
    # latest complete period (closed-form Umeyama of positions to the desired points)
    shape = shape_from_spec(config.shape)
    taus = np.array([[t.tau for t in log.telemetry(i)] for i in range(N)]).T  # (K, N)
    for k in (0, 99, 100, 199, 200, STEPS):
        line = scenes[k][3].entities[N].lines[0]
        got = np.array([(p.x, p.y) for p in line.points])
        if k < 100:
            assert line.color.a == pytest.approx(SHAPE_INITIAL[3])
            scale = got.std(axis=0) / shape.points(np.arange(SHAPE_POINTS) / SHAPE_POINTS).std(0)
            assert scale == pytest.approx([1 / config.eta] * 2)
            continue
        assert line.color.a == pytest.approx(SHAPE_FITTED[3])
        s = k // 100
        steps = range((s - 1) * 100, s * 100, ViewBuilder(config).fit_stride)  # sampled
        fit = umeyama(pos[list(steps)], shape.points(taus[list(steps)]))
        want = fit.apply(shape.points(np.arange(SHAPE_POINTS) / SHAPE_POINTS))
        assert got == pytest.approx(want, abs=1e-6 * np.abs(want).max())

    # the metrics: one per step, typed by their schema, equal to what the log holds
    metrics = views[METRICS_TOPIC]
    assert [m["k"] for *_, m in metrics] == list(range(STEPS + 1))
    for (_, _, t, m), k in zip(metrics, ks, strict=True):
        assert t == round(k * config.dt * 1e9)
        for name, value in m.items():
            assert type(value) is JSON_TYPES[METRICS_SCHEMA["properties"][name]["type"]], name
        gaps = np.hypot(*(np.roll(pos[k], -1, axis=0) - pos[k]).T)
        assert m["alive"] == N
        assert m["pred_mean"] == pytest.approx(gaps.mean())
        assert m["pred_max"] == pytest.approx(gaps.max())
        if k < STEPS:  # the final state has no telemetry after it
            tele = [log.telemetry(i)[k] for i in range(N)]
            achievements = [x.get("achievement") for x in tele if x.get("achievement") is not None]
            assert m.get("achievement") == (
                pytest.approx(np.mean(achievements)) if achievements else None
            )
            assert m["beta"] == pytest.approx(np.mean([x.get("beta") for x in tele]))

    # the events: one foxglove.Log per event, in order
    events = [Event.decode(m.data) for m in log.on(keys.event("fx"))]
    logs = views[EVENTS_TOPIC]
    assert {(s, e) for s, e, _, _ in logs} == {("foxglove.Log", "protobuf")}
    assert len(logs) == len(events) >= 3
    for (_, _, _, entry), event in zip(logs, events, strict=True):
        assert entry.message.startswith(f"{event.kind} at step {event.k}")


def test_method_1_metrics_have_no_achievement_and_the_record_is_unchanged(tmp_path):
    config = RunConfig(run_id="m1", n_agents=3, steps=40, method=1)
    run_inproc(config, tmp_path / "with.mcap")
    run_inproc(config, tmp_path / "without.mcap", viewing=False)
    metrics = decoded(tmp_path / "with.mcap")[METRICS_TOPIC]
    assert metrics and all("achievement" not in m and "beta" not in m for *_, m in metrics)
    record = [read_log(tmp_path / name) for name in ("with.mcap", "without.mcap")]
    viewing = {SCENE_TOPIC, EVENTS_TOPIC, METRICS_TOPIC}
    kept = [[(m.topic, m.log_time, m.data) for m in r.messages if m.topic not in viewing]
            for r in record]  # fmt: skip
    assert kept[0] == kept[1]  # the viewing channels are extra: the record is the same


@pytest.mark.parametrize("builder_class", [ViewBuilder, ReferenceViewBuilder])
def test_malformed_messages_are_dropped_and_counted_never_raised(builder_class):
    """What a log replayed from anywhere may hold, on each channel a builder reads: each
    makes nothing and is counted under its key kind, and the run's next state still
    makes its scene."""
    config = RunConfig(run_id="bad", n_agents=2, steps=10)
    builder = builder_class(config)
    good = WorldState(0, 0.0, ((0.0, 0.0), (1.0, 0.0)), (0.0,) * 2, (True,) * 2, (-1,) * 2)
    wire = good.to_wire()
    nested = b"\x91" * 100_000 + b"\x00"  # an array in an array ..., 100,000 deep
    junk = [b"", b"\xc1", b"\x93\x01\x02", b"\x92\x01\x02", nested, pack({"k": "1"}), pack({1: 2}),
            b"\x00" * (2 << 20)]  # fmt: skip
    states = junk + [pack(wire | change) for change in (
        {"k": 1.0}, {"k": None}, {"pos": "xy"}, {"pos": [[0.0, 0.0]]}, {"pos": [[0.0], [1.0]]},
        {"pos": [["0", 0.0], [1.0, 0.0]]}, {"pos": [[None, 0.0], [1.0, 0.0]]},
        {"pos": [{}, [1.0, 0.0]]}, {"pos": [[math.inf, 0.0], [1.0, 0.0]]},
        {"alive": [1, 1]}, {"alive": True}, {"alive": [True]},
    )] + [pack({k: v for k, v in wire.items() if k != "pos"})]  # fmt: skip
    telemetry = junk + [pack({"tau": 0.5}), pack({"k": [1], "tau": 0.5})]
    events = junk + [pack({"kind": 3, "k": 0}), pack({"k": 0}), pack({"kind": "x", "k": -5})]
    run = config.run_id
    for topic, payloads in ((keys.world_state(run), states), (keys.telemetry(run, 1), telemetry),
                            (keys.event(run), events)):  # fmt: skip
        for payload in payloads:
            assert builder.take(topic, 0, payload) == []
    counts = {kind: sum(c.values()) for kind, c in builder.rejected.items()}
    assert counts == {"state": len(states), "telemetry": len(telemetry), "event": len(events)}
    assert set(builder.rejected["state"]) == {
        "decode", "not-a-map", "too-large", "wrong-type", "out-of-range", "non-finite"
    }  # fmt: skip
    assert [m.topic for m in builder.take(keys.world_state(run), 0, good.encode())] == [SCENE_TOPIC]
    assert builder.take(keys.cmd(run, 0), 0, b"\xc1") == [] and "cmd" not in builder.rejected


def test_lost_and_real_rovers_are_coloured_and_bad_messages_make_nothing(tmp_path):
    config = RunConfig(run_id="lost", n_agents=3, steps=10)
    builder = ViewBuilder(config)
    state_key = keys.world_state("lost")
    assert builder.take(state_key, 0, b"\xc1 not msgpack") == []
    one_rover = WorldState(0, 0.0, ((0.0, 0.0),), (0.0,), (True,), (-1,))
    assert builder.take(state_key, 0, one_rover.encode()) == []  # not this run's N
    assert builder.take(keys.telemetry("lost", 0), 0, b"\x93\x01\x02\x03") == []
    assert builder.take(keys.event("lost"), 0, b"{}") == []
    state = WorldState(0, 0.0, ((0.0, 0.0), (1.0, 0.0), (nan := math.nan, 0.0)), (0.0,) * 3,
                       (True, True, True), (-1,) * 3)  # fmt: skip
    assert nan != nan and builder.take(state_key, 0, state.encode()) == []  # NaN: nothing
    assert builder.rejected == {
        "event": {"decode": 1},
        "state": {"decode": 1, "non-finite": 1, "out-of-range": 1},
        "telemetry": {"not-a-map": 1},
    }
    state = WorldState(1, 0.1, ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0)), (0.0,) * 3,
                       (True, False, True), (-1,) * 3)  # fmt: skip
    wire = state.to_wire() | {"real": [False, False, True], "heading": [0.0, 1.0, 2.0]}
    out = builder.take(state_key, 100, pack(wire))
    assert [m.topic for m in out] == [SCENE_TOPIC]
    # decoded as a log's: written and read back
    with LogWriter(tmp_path / "l.mcap", config, views=ViewBuilder(config)) as writer:
        writer.write(state_key, 100, pack(wire))
        writer.write(keys.telemetry("lost", 0), 100,
                     Telemetry(1, 0.5, {"achievement": 0.5, "beta": 0.2}).encode())  # fmt: skip
    views = decoded(tmp_path / "l.mcap")
    scene = views[SCENE_TOPIC][0][3]
    colours = [tuple(round(c, 2) for c in (e.arrows[0].color.r, e.arrows[0].color.a))
               for e in scene.entities[:3]]  # fmt: skip
    assert colours[0] != colours[1] != colours[2] != colours[0]  # alive, lost, real
    assert [round(yaw(e.arrows[0].pose.orientation), 9) for e in scene.entities[:3]] == [0, 1, 2]
    (metrics,) = views[METRICS_TOPIC]
    want = {"k": 1, "alive": 2, "pred_mean": 1.0, "pred_max": 1.0, "achievement": 0.5, "beta": 0.2}
    assert metrics[3] == pytest.approx(want)


def test_a_resumed_log_makes_its_viewing_channels_anew(tmp_path):
    config = RunConfig(run_id="res", n_agents=3, steps=100)
    out, key = tmp_path / "r.mcap", keys.world_state("res")

    def state(k):
        pos = tuple((math.cos(k / 10 + i), math.sin(k / 10 + i)) for i in range(3))
        return WorldState(k, k * config.dt, pos, (0.0,) * 3, (True,) * 3, (-1,) * 3).encode()

    writer = LogWriter(out, config, views=ViewBuilder(config))  # killed after step 29's flush
    for k in range(30):
        writer.write(key, round(k * config.dt * 1e9), state(k))
    writer.flush()
    writer.write(key, round(30 * config.dt * 1e9), state(30))
    writer._file.close()
    writer, last_k = open_log(out, config, resume=True, views=ViewBuilder(config))
    with writer:
        writer.write(key, round(31 * config.dt * 1e9), state(31))
    assert last_k == 29
    log = read_log(out)
    times = [m.log_time for m in log.on(key)]
    assert [m.log_time for m in log.on(SCENE_TOPIC)] == times  # one scene a state, no copies
    assert [json.loads(m.data)["k"] for m in log.on(METRICS_TOPIC)] == [*range(30), 31]
