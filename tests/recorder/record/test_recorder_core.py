"""The recorder's core (recorder.record.core.Recorder) on a real LogWriter, without a bus.

Messages from different publishers reach the recorder in an order that varies from
run to run; these tests feed one run's messages in different orders and check that
the file comes out the same, byte for byte.
"""

import hashlib
import json
import random

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from agents.runconfig import RunConfig
from bus import keys
from bus.errors import MessageError
from bus.messages import Command, Event, Sensor, Telemetry, WorldState, pack, unpack
from bus.signing import Signer, new_secret
from recorder.__main__ import parse, record_option
from recorder.logfile.log import LogWriter, quarantine_topic, read_log
from recorder.record.checks import QUARANTINE_BURST, QUARANTINE_RATE, VIEWING
from recorder.record.core import Recorder
from recorder.record.resume import ResumeError, open_log, previous_path
from recorder.record.steps import step_ns

RUN = "core"
N = 3


def config(**kw):
    return RunConfig(run_id=RUN, n_agents=N, steps=kw.pop("steps", 40), **kw)


def state(k):
    return WorldState(
        k=k,
        t=k * 0.05,
        pos=tuple((float(i), float(k)) for i in range(N)),
        psi=(0.0,) * N,
        alive=(True,) * N,
        last_cmd=(k - 1,) * N,
    ).encode()


def sensor(k):
    return Sensor(k=k, t=k * 0.05, rel=(1.0, 0.5), rel_prev=None, heading=None, phase0=0.1).encode()


def streams(steps, latency=0):
    """The run as its publishers send it: the world's stream (in order), and each
    agent's (in order, each message with the index of its reading in the world's).
    With ``latency`` a reading k goes out in step k + latency."""
    world = [(keys.world_run(RUN), config(steps=steps).encode())]
    world.append((keys.event(RUN), Event("run-start", 0).encode()))
    agents = {i: [] for i in range(N)}
    for p in range(steps + 1):
        world.append((keys.world_state(RUN), state(p)))
        k = p - latency
        if 0 <= k and p < steps:
            for i in range(N):
                world.append((keys.sensor(RUN, i), sensor(k)))
                at = len(world) - 1
                telemetry = Telemetry(k=k, tau=0.5, fields={"rotated": False}).encode()
                agents[i].append((at, keys.telemetry(RUN, i), telemetry))
                agents[i].append((at, keys.cmd(RUN, i), Command(k=k, v=(0.1, 0.2)).encode()))
    world.append((keys.event(RUN), Event("run-end", steps).encode()))
    return world, agents


MAX_LAG = 12  # world messages an agent's message may come after its reading


def interleave(world, agents, rng):
    """One arrival order: each stream stays in order; an agent's message may overtake the
    world message just before the reading it answers, and come up to MAX_LAG world
    messages after that reading."""
    out = []
    pending = {i: list(msgs) for i, msgs in agents.items()}
    for n, message in enumerate(world):
        for i in range(N):
            queue = pending[i]
            while queue and queue[0][0] == n + 1 and rng.random() < 0.3:
                out.append(queue.pop(0)[1:])  # ahead of the world's state before its reading
        out.append(message)
        for i in range(N):
            queue = pending[i]
            while queue and queue[0][0] <= n and (queue[0][0] + MAX_LAG <= n or rng.random() < 0.5):
                out.append(queue.pop(0)[1:])
    for i in range(N):
        out.extend(m[1:] for m in pending[i])
    return out


def in_order(world, agents):
    return list(world) + [m[1:] for i in range(N) for m in agents[i]]


def record(path, arrivals, cfg, signer=None, tags=None, tick=1.0, **kw):
    """Record ``arrivals``, one every ``tick`` seconds; a step is held for 2 MAX_LAG ticks."""
    with LogWriter(path, cfg) as writer:
        hold = 2.0 * MAX_LAG * tick
        recorder = Recorder(
            writer, cfg, signer=signer, hold=hold, max_hold=10 * hold, flush_steps=8, **kw
        )
        recorder.world_present = True
        for n, (topic, payload) in enumerate(arrivals):
            tag = tags(topic, payload) if tags else None
            recorder.receive(topic, payload, tag, now=n * tick)
            if n % 7 == 0:
                recorder.poll(n * tick)
        recorder.finish()
    return recorder


@pytest.mark.parametrize("latency", [0, 3])
def test_arrival_order_does_not_change_the_file(tmp_path, latency):
    cfg = config()
    world, agents = streams(40, latency)
    digests = set()
    for seed in range(4):
        path = tmp_path / f"{seed}.mcap"
        recorder = record(path, interleave(world, agents, random.Random(seed)), cfg)
        assert recorder.late == 0 and recorder.drops.total == 0
        digests.add(hashlib.sha256(path.read_bytes()).hexdigest())
    assert len(digests) == 1


def test_log_times_are_the_steps_of_publication(tmp_path):
    cfg = config()
    world, agents = streams(40, latency=3)
    path = tmp_path / "a.mcap"
    record(path, interleave(world, agents, random.Random(1)), cfg)
    log = read_log(path)
    for m in log.on(keys.world_state(RUN)):
        assert m.log_time == step_ns(WorldState.decode(m.data).k, cfg.dt)
    for i in range(N):
        # reading k goes out in step k + 3; its command and telemetry belong to that step
        for topic, record_type in ((keys.sensor(RUN, i), Sensor), (keys.cmd(RUN, i), Command)):
            for m in log.on(topic):
                assert m.log_time == step_ns(record_type.decode(m.data).k + 3, cfg.dt)
    # canonical order within a step: the state, then per agent reading, command, telemetry
    step5 = [m.topic for m in log.messages if m.log_time == step_ns(5, cfg.dt)]
    assert step5 == [
        keys.world_state(RUN),
        *(
            key
            for i in range(N)
            for key in (keys.sensor(RUN, i), keys.cmd(RUN, i), keys.telemetry(RUN, i))
        ),
    ]


def test_malformed_messages_are_counted_and_quarantined(tmp_path):
    cfg = config()
    world, agents = streams(20)
    bad = [
        (keys.cmd(RUN, 0), b"\xc1"),  # not msgpack
        (keys.cmd(RUN, 1), pack({"k": 1, "v": [float("nan"), 0.0]})),
        (keys.telemetry(RUN, 2), pack({"k": "x"})),
        (keys.world_state(RUN), pack({"k": 3})),
        (keys.event(RUN), pack({"kind": 7})),
        (keys.event(RUN), Event("no-such-kind", 0).encode()),
        (keys.event(RUN), Event("recorder-drops", 0).encode()),
        (keys.cmd(RUN, 99), Command(k=1, v=(0.0, 0.0)).encode()),
        (f"swarm/{RUN}/agent/0/sensor/extra", b"x"),
        (f"swarm/{RUN}/alive/world", b""),
        (keys.world_state(RUN), WorldState(1, 0.0, ((0.0, 0.0),), (0.0,), (True,), (0,)).encode()),
        (keys.world_state(RUN), state(10_000)),
    ] + [(f"swarm/{RUN}/junk/{n}", b"\x00" * 100) for n in range(2000)]
    arrivals = world[:30] + bad + in_order(world[30:], agents)
    path = tmp_path / "q.mcap"
    recorder = record(path, arrivals, cfg, tick=1e-5)  # a flood: 2000 messages in 20 ms
    counts = recorder.drops.as_dict()
    assert counts == {
        "cmd": {"decode": 1, "non-finite": 1, "unknown-agent": 1},
        "telemetry": {"wrong-type": 1},
        "state": {"missing-field": 1, "wrong-agents": 1, "beyond-run": 1},
        "event": {"wrong-type": 1, "unknown-kind": 1, "not-on-bus": 1},
        "unknown": {"unknown-key": 2001},
        "world_token": {"token-key": 1},
        "quarantine": {"over-rate": counts["quarantine"]["over-rate"]},
    }
    log = read_log(path)
    topics = {m.topic for m in log.messages}
    assert len(topics) == 3 * N + 4  # agents' channels, state, run, event, quarantine
    assert [s.k for s in log.states()] == list(range(21))
    kept = [msgpack.unpackb(m.data) for m in log.on(quarantine_topic(RUN))]
    kept_bytes = sum(len(m.data) for m in log.on(quarantine_topic(RUN)))
    assert 0 < kept_bytes <= QUARANTINE_BURST + QUARANTINE_RATE * len(arrivals) * 1e-5
    assert counts["quarantine"]["over-rate"] > 1000  # counted, not kept
    assert kept[0]["key"] == keys.cmd(RUN, 0) and kept[0]["payload"] == b"\xc1"
    events = [Event.decode(m.data) for m in log.on(keys.event(RUN))]
    assert events[-1].kind == "recorder-drops"
    assert json.loads(events[-1].detail) == counts


def test_with_a_secret_only_the_worlds_tagged_messages_count(tmp_path):
    cfg = config(steps=10)
    signer = Signer(bytes.fromhex(new_secret()))
    world, agents = streams(10)
    forged = [
        (keys.world_state(RUN), state(4)),  # no tag
        (keys.event(RUN), Event("run-end", 5).encode()),  # no tag
        (keys.world_state(RUN), state(5) + b""),  # tagged with another secret below
    ]
    arrivals = world[:20] + forged + in_order(world[20:], agents)
    stranger = Signer(bytes.fromhex(new_secret()))
    ids = {id(p) for _, p in world}

    def tags(topic, payload):
        if id(payload) in ids:
            return signer.sign(topic, payload)
        return stranger.sign(topic, payload) if payload == forged[2][1] else None

    path = tmp_path / "s.mcap"
    recorder = record(path, arrivals, cfg, signer=signer, tags=tags)
    # a message the world itself sent, and one equal to it but forged, are told apart by the tag
    assert recorder.drops.as_dict()["state"] == {"bad-signature": 1, "unsigned": 1}
    assert recorder.drops.as_dict()["event"] == {"unsigned": 1}
    assert recorder.ended_at is not None  # the world's own run-end
    log = read_log(path)
    assert [s.k for s in log.states()] == list(range(11))
    assert len(list(log.on(keys.world_state(RUN)))) == 11


def test_without_a_secret_run_end_needs_the_worlds_token(tmp_path):
    cfg = config(steps=5)
    with LogWriter(tmp_path / "t.mcap", cfg) as writer:
        recorder = Recorder(writer, cfg)
        recorder.receive(keys.event(RUN), Event("run-end", 5).encode(), None, 0.0)
        assert recorder.ended_at is None and recorder.drops.as_dict() == {"event": {"untrusted": 1}}
        recorder.world_present = True
        recorder.receive(keys.event(RUN), Event("run-end", 5).encode(), None, 1.0)
        assert recorder.ended_at == 1.0


def test_record_leaves_out_the_other_channels(tmp_path):
    cfg = config(steps=10)
    world, agents = streams(10)
    arrivals = in_order(world, agents)
    path = tmp_path / "r.mcap"
    recorder = record(path, arrivals, cfg, record=record_option(None, "cmd"))
    topics = {m.topic for m in read_log(path).messages}
    assert topics == {
        keys.world_state(RUN),
        keys.world_run(RUN),
        keys.event(RUN),
        *(keys.cmd(RUN, i) for i in range(N)),
    }
    assert recorder.left_out == {"sensor": 10 * N, "telemetry": 10 * N}


def test_record_option_names_a_bad_kind():
    with pytest.raises(SystemExit):
        parse(["--config", "x.json", "--out", "x.mcap", "--record", "cmd,agent_token"])
    assert record_option(None, "cmd, viewing") == {"cmd", VIEWING}
    assert VIEWING in record_option(None, None)  # by default: everything


def test_an_existing_out_is_refused(tmp_path, capsys):
    cfg_file = tmp_path / "run.json"
    cfg_file.write_text(json.dumps(config().to_wire()))
    out = tmp_path / "old.mcap"
    out.write_bytes(b"a log")
    args = ["--config", str(cfg_file), "--out", str(out), "--connect", "tcp/127.0.0.1:7447"]
    with pytest.raises(SystemExit) as exc:
        parse(args)
    assert exc.value.code == 2
    assert "exists" in capsys.readouterr().err
    assert parse([*args, "--resume"]).resume
    assert out.read_bytes() == b"a log"
    with pytest.raises(SystemExit):
        parse([*args[:3], str(tmp_path), *args[4:]])  # a directory


def test_a_writer_whose_start_fails_closes_its_file(tmp_path, monkeypatch):
    import recorder.logfile.log as log_module

    opened = []
    real_open = open

    def tracking_open(*args, **kw):
        f = real_open(*args, **kw)
        opened.append(f)
        return f

    def failing_start(self, profile="", library=""):
        raise OSError("disk full")

    monkeypatch.setattr(log_module, "open", tracking_open, raising=False)
    monkeypatch.setattr(log_module.FastWriter, "start", failing_start)
    with pytest.raises(OSError, match="disk full"):
        LogWriter(tmp_path / "f.mcap", config())
    assert opened and all(f.closed for f in opened)


def test_a_finished_log_is_indexed(tmp_path):
    cfg = config(steps=12)
    world, agents = streams(12)
    path = tmp_path / "i.mcap"
    record(path, in_order(world, agents), cfg)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == len(read_log(path).messages)
    # step 0 at once, then whole blocks of 8: steps 0, 1-7, 8-12
    assert summary.statistics.chunk_count == 3
    ends = sorted(c.message_end_time for c in summary.chunk_indexes)
    assert ends == [step_ns(0, cfg.dt), step_ns(7, cfg.dt), step_ns(12, cfg.dt)]


_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5)
    | st.binary(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
    ),
    max_leaves=8,
)
_telemetry_maps = st.fixed_dictionaries(
    {},
    optional={
        name: _values | st.floats(-10, 10) | st.integers(0, 10**6)
        for name in ("k", "tau", "c", "c_est", "achievement", "beta", "rotated")
    },
)


@settings(max_examples=150, deadline=None)
@given(st.one_of(_telemetry_maps.map(pack), _values.map(lambda v: msgpack.packb(v)), st.binary()))
def test_the_telemetry_fast_path_agrees_with_the_reference_decoder(payload):
    try:
        expected = Telemetry.from_wire(unpack(payload))
    except MessageError as exc:
        with pytest.raises(MessageError) as raised:
            Telemetry.decode(payload)
        assert raised.value.reason == exc.reason
    else:
        assert Telemetry.decode(payload) == expected


def cut_log(path, cfg, steps):
    """A log whose writer was killed after flushing ``steps`` states (no finish)."""
    writer = LogWriter(path, cfg)
    for k in range(steps):
        writer.write(keys.world_state(cfg.run_id), step_ns(k, cfg.dt), state(k))
    writer.flush()
    writer.write(keys.world_state(cfg.run_id), step_ns(steps, cfg.dt), state(steps))
    writer._file.flush()  # the unflushed chunk never reaches the file: as after SIGKILL
    writer._file.close()


def test_resume_copies_a_cut_log_and_marks_the_segment(tmp_path):
    cfg = config(steps=100)
    out = tmp_path / "r.mcap"
    cut_log(out, cfg, 30)
    writer, last_k = open_log(out, cfg, resume=True)
    with writer:
        writer.write(keys.world_state(RUN), step_ns(31, cfg.dt), state(31))
    assert last_k == 29 and not previous_path(out).exists()
    log = read_log(out)
    assert not log.truncated and [s.k for s in log.states()] == [*range(30), 31]
    segment = [Event.decode(m.data) for m in log.on(keys.event(RUN))]
    assert [e.kind for e in segment] == ["recorder-segment"]
    assert json.loads(segment[0].detail)["copied"] == 30  # the 30 states


def test_a_resume_cut_short_resumes_from_the_kept_old_log(tmp_path):
    cfg = config(steps=100)
    out = tmp_path / "r.mcap"
    cut_log(previous_path(out), cfg, 20)  # a resume was killed while copying:
    out.write_bytes(b"\x89MCAP0\r\n half a copy")  # the old log still in OUT.prev
    writer, last_k = open_log(out, cfg, resume=True)
    writer.close()
    assert last_k == 19 and not previous_path(out).exists()
    assert [s.k for s in read_log(out).states()] == list(range(20))


def test_resume_refuses_another_runs_log_and_leaves_it(tmp_path):
    out = tmp_path / "r.mcap"
    cut_log(out, RunConfig(run_id="other", n_agents=N), 5)
    before = out.read_bytes()
    with pytest.raises(ResumeError, match="run 'other'"):
        open_log(out, config(), resume=True)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a log at all")
    with pytest.raises(ResumeError, match="not an MCAP file"):
        open_log(junk, config(), resume=True)
    assert out.read_bytes() == before and junk.read_bytes() == b"not a log at all"
    assert not previous_path(out).exists() and not previous_path(junk).exists()


def test_a_step_no_state_closes_is_written_after_the_longest_hold(tmp_path):
    cfg = config(steps=10)
    with LogWriter(tmp_path / "h.mcap", cfg) as writer:
        recorder = Recorder(writer, cfg, hold=0.2, max_hold=1.0)
        recorder.receive(keys.world_state(RUN), state(0), None, 0.0)
        recorder.receive(keys.sensor(RUN, 0), sensor(0), None, 0.1)
        recorder.poll(0.9)
        assert writer.count == 0  # step 0 may still get messages
        recorder.poll(1.1)
        assert writer.count == 2  # the state and the reading
        recorder.receive(keys.cmd(RUN, 0), Command(k=0, v=(0.0, 0.0)).encode(), None, 1.2)
        assert writer.count == 3 and recorder.late == 1  # logged at once, at step 0's time


def test_a_recorder_with_the_wrong_secret_says_so(tmp_path):
    cfg = config(steps=30)
    said = []
    with LogWriter(tmp_path / "w.mcap", cfg) as writer:
        recorder = Recorder(
            writer, cfg, signer=Signer(bytes.fromhex(new_secret())), say=said.append
        )
        for k in range(30):  # the world signs with another secret, or none
            recorder.receive(keys.world_state(RUN), state(k), None, float(k))
    assert len(said) == 1 and "SWARM_WORLD_SECRET" in said[0]
