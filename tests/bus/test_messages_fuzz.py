"""Property-based fuzzing of every message decoder.

Every payload, whatever msgpack value it holds in whatever position (maps keyed by
lists or maps, ext types, timestamps, deep nesting, huge strings) or whatever bytes
it is, either decodes to a record whose every number is finite and that survives an
encode and decode unchanged, or raises MessageError with one of the known reasons.
Anything else (TypeError, RecursionError, ...) would reach a node's callback uncounted.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import astuple, dataclass

import msgpack
import pytest
from fuzzing import FAST
from hypothesis import given
from hypothesis import strategies as st

from agents.runconfig import BETA_STRATEGIES, RunConfig, RunConfigError
from bus.errors import MessageError
from bus.messages import (
    MAX_DISPLACEMENT,
    MAX_MESSAGE_BYTES,
    Command,
    Event,
    Sensor,
    Telemetry,
    WorldState,
    unpack,
)

pytestmark = pytest.mark.filterwarnings("ignore::hypothesis.errors.HypothesisWarning")
REASONS = {
    "decode",
    "too-large",
    "not-a-map",
    "missing-field",
    "wrong-type",
    "non-finite",
    "out-of-range",
}
RECORDS = (Sensor, Command, Telemetry, WorldState, Event)


@dataclass(frozen=True)
class Map:
    """A msgpack map as its (key, value) pairs: keys may be lists or maps, as on the wire."""

    pairs: tuple


@dataclass(frozen=True)
class Raw:
    """Bytes spliced into the payload as they are (a float32, a deep nest, junk)."""

    data: bytes


def pack_tree(value: object) -> bytes:
    """msgpack bytes of a tree of Python values, ``Map`` and ``Raw``."""
    packer = msgpack.Packer(use_bin_type=True)
    if isinstance(value, dict):
        value = Map(tuple(value.items()))
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, Map):
        return packer.pack_map_header(len(value.pairs)) + b"".join(
            pack_tree(k) + pack_tree(v) for k, v in value.pairs
        )
    if isinstance(value, list):
        return packer.pack_array_header(len(value)) + b"".join(pack_tree(v) for v in value)
    if isinstance(value, Raw):
        return value.data
    return packer.pack(value)


def _deep(depth: int, leaf: bytes = b"\x01") -> Raw:
    """A list nested ``depth`` deep (msgpack's C unpacker refuses beyond 1024)."""
    return Raw(b"\x91" * depth + leaf)


scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(width=32).map(lambda x: Raw(b"\xca" + struct.pack(">f", x))),
    st.text(max_size=20),
    st.binary(max_size=20),
    st.builds(msgpack.ExtType, st.integers(0, 127), st.binary(max_size=12)),
    st.binary(max_size=13).map(lambda b: Raw(b"\xc7" + bytes([len(b)]) + b"\xff" + b)),  # timestamp
    st.integers(1000, 1100).map(_deep),
    st.sampled_from([Raw(b"\xc1"), Raw(b"\xdd\xff\xff\xff\xff"), Raw(b"\xa2\xff\xfe")]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.lists(st.tuples(inner, inner), max_size=4).map(lambda p: Map(tuple(p))),
    ),
    max_leaves=12,
)
finite = st.floats(allow_nan=False, allow_infinity=False)
pair = st.tuples(finite, finite)
step = st.integers(min_value=0, max_value=2**64 - 1)

valid_records = {
    Sensor: st.builds(Sensor, step, finite, pair, st.none() | pair, st.none() | finite, finite),
    Command: st.builds(
        Command,
        step,
        st.tuples(*[st.floats(-MAX_DISPLACEMENT, MAX_DISPLACEMENT)] * 2),
    ),
    Telemetry: st.builds(
        Telemetry,
        step,
        finite,
        st.dictionaries(
            st.text(min_size=1, max_size=64).filter(lambda name: name not in ("k", "tau")),
            st.none() | st.booleans() | finite | st.integers(-(2**63), 2**63) | st.text(max_size=9),
            max_size=8,
        ),
    ),
    WorldState: st.integers(0, 6).flatmap(
        lambda n: st.builds(
            WorldState,
            step,
            finite,
            st.lists(pair, min_size=n, max_size=n).map(tuple),
            st.lists(finite, min_size=n, max_size=n).map(tuple),
            st.lists(st.booleans(), min_size=n, max_size=n).map(tuple),
            st.lists(st.integers(-1, 2**63), min_size=n, max_size=n).map(tuple),
        )
    ),
    Event: st.builds(
        Event, st.text(max_size=20), st.integers(-1, 2**63), st.none() | step, st.text()
    ),
}


def mutate(draw: st.DrawFn, wire: dict, replacements=lambda name: values) -> bytes:
    """``wire`` with fields replaced (by ``replacements(name)``), removed, or with list
    items replaced, and odd keys added, in any order: a msgpack map."""
    pairs = []
    for name, value in wire.items():
        choice = draw(st.sampled_from(("keep", "keep", "replace", "drop", "nest")))
        if choice == "keep":
            pairs.append((name, value))
        elif choice == "replace":
            pairs.append((name, draw(replacements(name))))
        elif choice == "nest" and isinstance(value, list):
            pairs.append((name, [draw(values) if draw(st.booleans()) else v for v in value]))
    pairs += draw(st.lists(st.tuples(values, values), max_size=3))
    return pack_tree(Map(tuple(draw(st.permutations(pairs)))))


@st.composite
def mutated(draw: st.DrawFn, cls: type) -> bytes:
    """A valid record's map, mutated."""
    return mutate(draw, draw(valid_records[cls]).to_wire())


def payloads(cls: type) -> st.SearchStrategy[bytes]:
    return st.one_of(
        mutated(cls),
        values.map(pack_tree),
        st.binary(max_size=64),
        st.binary(max_size=40).map(lambda b: b"\x81" + b),  # a map of whatever follows
        st.binary(max_size=40).map(lambda b: b"\x86" + b),  # six pairs of whatever
    )


def outcome(decode, payload: bytes) -> object:
    """The record, or the MessageError's reason; any other exception propagates."""
    try:
        return decode(payload)
    except MessageError as exc:
        assert exc.reason in REASONS, exc.reason
        assert len(str(exc)) < 400, "an error message holds the whole payload"
        return exc.reason


def reference(cls: type, payload: bytes) -> object:
    return outcome(lambda p: cls.from_wire(unpack(p)), payload)


def check_accepted(record: object) -> None:
    """What a decoder lets through is a record of finite numbers that round-trips."""
    for value in astuple(record):
        for item in value if isinstance(value, tuple) else (value,):
            for number in item if isinstance(item, tuple) else (item,):
                if isinstance(number, float):
                    assert math.isfinite(number), record
    assert type(record).decode(record.encode()) == record


def _fuzz(cls: type):
    @FAST
    @given(payloads(cls))
    def test(payload: bytes) -> None:
        result = outcome(cls.decode, payload)
        assert result == reference(cls, payload), "the fast path and the reference disagree"
        if not isinstance(result, str):
            assert type(result) is cls
            check_accepted(result)

    test.__name__ = f"test_{cls.__name__.lower()}_decoder_accepts_or_counts"
    return test


test_sensor_decoder_accepts_or_counts = _fuzz(Sensor)
test_command_decoder_accepts_or_counts = _fuzz(Command)
test_telemetry_decoder_accepts_or_counts = _fuzz(Telemetry)
test_worldstate_decoder_accepts_or_counts = _fuzz(WorldState)
test_event_decoder_accepts_or_counts = _fuzz(Event)


@FAST
@given(st.sampled_from(RECORDS).flatmap(lambda cls: valid_records[cls]))
def test_every_valid_record_round_trips(record):
    assert type(record).decode(record.encode()) == record


def test_the_cases_that_got_through_before_are_counted():
    """A map keyed by a list or a map (TypeError in msgpack), and a value nested 1000 deep
    (RecursionError in the error message's repr)."""
    for payload in (
        b"\x81\x91\x01\x01",
        b"\x81\x80\x01",
        pack_tree(Map((("k", 1), ("v", _deep(1000))))),
        pack_tree(Map((("kind", "run-end"), ("k", 1), ("agent", _deep(1020))))),
    ):
        for cls in RECORDS:
            assert isinstance(outcome(cls.decode, payload), str), (cls, payload)


def test_huge_payloads_are_too_large():
    big = pack_tree(Map((("k", 1), ("v", [0.0, 0.0]), ("pad", "x" * MAX_MESSAGE_BYTES))))
    for cls in RECORDS:
        assert outcome(cls.decode, big) == "too-large"


# The run configuration (world/run, and the --config file of every node).

config_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**63), 2**64 - 1),
    st.sampled_from([1e308, 1e-308, 1e-300, 1e-6, 0.5, 2, 3, 10_000, 10_001, 100_000]),
)
config_values = st.one_of(values, config_numbers)
shape_specs = st.one_of(
    st.fixed_dictionaries(
        {"kind": st.just("builtin"), "name": st.sampled_from(["heart", "star", "x"]) | values}
    ),
    st.fixed_dictionaries(
        {
            "kind": st.just("fourier"),
            "cx": st.lists(config_numbers, max_size=7) | values,
            "cy": st.lists(config_numbers, max_size=7) | values,
        }
    ),
    st.fixed_dictionaries(
        {
            "kind": st.just("polyline"),
            "points": st.lists(st.lists(config_numbers, max_size=3), max_size=6) | values,
        }
    ),
)
link_entries = st.fixed_dictionaries(
    {}, optional={"latency": config_values, "jitter": config_values, "dropout": config_values}
)
link_tables = st.fixed_dictionaries(
    {"down": st.lists(link_entries, max_size=4), "up": st.lists(link_entries, max_size=4)}
)
field_values = {
    "shape": shape_specs | values,
    "links": link_tables | values,
    "beta_params": st.dictionaries(
        st.sampled_from(["value", "start", "slope", "every", "gain", "initial", "x"]),
        config_values,
        max_size=3,
    )
    | values,
    "beta": st.sampled_from(BETA_STRATEGIES) | values,
}


@st.composite
def run_config_payloads(draw: st.DrawFn) -> bytes:
    wire = RunConfig(n_agents=draw(st.integers(2, 4))).to_wire()
    return mutate(draw, wire, lambda name: field_values.get(name, config_values))


@FAST
@given(st.one_of(run_config_payloads(), values.map(pack_tree), st.binary(max_size=64)))
def test_run_config_decoder_accepts_or_refuses(payload):
    try:
        config = RunConfig.decode(payload)
    except MessageError as exc:
        assert exc.reason in REASONS
        return
    except RunConfigError as exc:
        assert len(str(exc)) < 600
        return
    assert RunConfig.decode(config.encode()) == config
    assert RunConfig.from_wire(json.loads(json.dumps(config.to_wire()))) == config
