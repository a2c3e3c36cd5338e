import math

import msgpack
import pytest

from bus.errors import MessageError
from bus.messages import Command, Event, Sensor, Telemetry, WorldState, pack

RECORDS = [
    Sensor(k=3, t=0.15, rel=(1.5, -2.0), rel_prev=(1.0, -2.5), heading=0.25, phase0=0.75),
    Sensor(k=0, t=0.0, rel=(1.5, -2.0), rel_prev=None, heading=None, phase0=0.0),
    Command(k=3, v=(0.1, -1e-300)),
    Telemetry(3, 0.5, {"c": 0.1, "c_est": -0.2, "achievement": 0.3, "beta": 0.01, "rotated": True}),
    Telemetry(k=0, tau=0.25),
    WorldState(
        k=2,
        t=0.1,
        pos=((1.0, 2.0), (3.0, 4.0)),
        psi=(0.5, -0.5),
        alive=(True, False),
        last_cmd=(1, -1),
    ),
    Event(kind="agent-lost", k=40, agent=2, detail="liveliness token gone"),
    Event(kind="run-end", k=1000),
]


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: type(r).__name__)
def test_round_trip_is_exact(record):
    assert type(record).decode(record.encode()) == record


def test_wire_names_follow_the_spec():
    assert set(RECORDS[0].to_wire()) == {"k", "t", "rel", "rel_prev", "heading", "phase0"}
    assert set(RECORDS[2].to_wire()) == {"k", "v"}
    assert {"k", "tau", "c", "c_est", "achievement", "beta", "rotated"} == set(RECORDS[3].to_wire())
    assert {"k", "t", "pos", "psi", "alive"} <= set(RECORDS[5].to_wire())
    assert set(RECORDS[6].to_wire()) == {"kind", "k", "agent", "detail"}


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"\xc1", "decode"),
        (pack({"k": 1}) + b"x", "decode"),
        (msgpack.packb([1, 2]), "not-a-map"),
        (pack({"v": [0.0, 0.0]}), "missing-field"),
        (pack({"k": "3", "v": [0.0, 0.0]}), "wrong-type"),
        (pack({"k": True, "v": [0.0, 0.0]}), "wrong-type"),
        (pack({"k": -1, "v": [0.0, 0.0]}), "out-of-range"),
        (pack({"k": 1, "v": [0.0]}), "wrong-type"),
        (pack({"k": 1, "v": [math.nan, 0.0]}), "non-finite"),
        (pack({"k": 1, "v": [math.inf, 0.0]}), "non-finite"),
        (pack({"k": 1, "v": ["a", 0.0]}), "wrong-type"),
        (pack({"k": 1, "v": [0.0, -1e300]}), "out-of-range"),
        (pack({"k": 1, "v": [0.0, 0.0], "pad": b"x" * (1 << 20)}), "too-large"),
    ],
)
def test_malformed_commands_are_rejected_with_a_reason(payload, reason):
    with pytest.raises(MessageError) as err:
        Command.decode(payload)
    assert err.value.reason == reason


def test_malformed_sensor_and_state():
    good = RECORDS[0].to_wire()
    with pytest.raises(MessageError, match="non-finite"):
        Sensor.from_wire({**good, "heading": math.nan})
    with pytest.raises(MessageError, match="rel_prev"):
        Sensor.from_wire({**good, "rel_prev": [1.0, 2.0, 3.0]})
    state = RECORDS[5].to_wire()
    with pytest.raises(MessageError, match="psi"):
        WorldState.from_wire({**state, "psi": [0.0]})
    with pytest.raises(MessageError, match="alive"):
        WorldState.from_wire({**state, "alive": [1, 0]})
    with pytest.raises(MessageError, match="rotated"):
        Telemetry.from_wire({**RECORDS[3].to_wire(), "rotated": [1]})
    with pytest.raises(MessageError, match="non-finite"):
        Telemetry.from_wire({**RECORDS[3].to_wire(), "beta": math.nan})
    with pytest.raises(MessageError, match="1 to 64"):
        Telemetry.from_wire({**RECORDS[3].to_wire(), 7: 1.0})


def _reference(cls, payload):
    """What the validating reference path (``from_wire(unpack(...))``) makes of a payload."""
    from bus.messages import unpack

    try:
        return cls.from_wire(unpack(payload))
    except MessageError as exc:
        return exc.reason


def _fast(cls, payload):
    try:
        return cls.decode(payload)
    except MessageError as exc:
        return exc.reason


VALUES = [
    0, 1, -1, 2.5, -0.0, 1e308, math.inf, -math.inf, math.nan, True, None, "x",
    [1.0, 2.0], [1.0], [1, 2.0], [1.0, math.nan], [math.inf, 1.0], (1.0, 2.0), {"a": 1},
]  # fmt: skip


def _variants(good: dict, values=VALUES):
    """``good``, each of its fields replaced by each of ``values`` or left out, and an
    extra field."""
    yield good
    for name in good:
        for value in values:
            yield {**good, name: value}
        yield {key: val for key, val in good.items() if key != name}
    yield {**good, "extra": 1}


def _sensor_variants():
    return _variants(RECORDS[0].to_wire())


@pytest.mark.parametrize("cls", [Sensor, Command])
def test_fast_decode_agrees_with_the_reference(cls):
    """The fast path returns what the reference returns, or falls back to it."""
    payloads = [msgpack.packb(v) for v in _sensor_variants()]
    payloads += [
        msgpack.packb({"k": k, "v": v})
        for k in (0, 3, -1, 1.0, True, None)
        for v in ([0.1, -0.2], [1e7, 0.0], [0.0, -1e6], [1, 2], [math.nan, 0.0], [0.1], None)
    ]
    payloads += [b"", b"\xc1", msgpack.packb([1, 2]), msgpack.packb(3.0), b"\x81" * 10]
    rng = __import__("random").Random(7)
    for _ in range(300):
        payloads.append(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))
    for payload in payloads:
        assert _fast(cls, payload) == _reference(cls, payload), payload


def test_fast_state_decode_agrees_with_the_reference():
    """Each field of a state, and each entry of its lists, replaced by what the world never
    sends: the fast path returns what the reference returns, or falls back to it."""
    good = RECORDS[5].to_wire()
    entries = [0, 1, -1, 2.5, 1e308, math.nan, math.inf, True, False, None, "x", [1.0, 2.0]]
    lists = [[], [0.5], [0.5, -0.5, 1.0], [1, 2], [True, False], [[1.0, 2.0], [3, 4.0]]]
    wires = list(_variants(good, VALUES + lists))
    for name in ("pos", "psi", "alive", "last_cmd"):
        for j in range(2):
            for value in entries:
                changed = list(good[name])
                changed[j] = value
                wires.append({**good, name: changed})
    wires.append({**good, "pos": [[1.0, 2.0]] * 10_001, "psi": [0.0] * 10_001})
    for wire in wires:
        payload = msgpack.packb(wire)
        assert _fast(WorldState, payload) == _reference(WorldState, payload), wire
    assert _fast(WorldState, msgpack.packb(good)) == RECORDS[5]
