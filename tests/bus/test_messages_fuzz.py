"""Property-based fuzzing of every message decoder.

Every payload, whatever msgpack value it holds in whatever position (maps keyed by
lists or maps, ext types, timestamps, deep nesting, huge strings) or whatever bytes
it is, either decodes to a record whose every number is finite and that survives an
encode and decode unchanged, or raises MessageError with one of the known reasons.
Anything else (TypeError, RecursionError, ...) would reach a node's callback uncounted.
"""

from __future__ import annotations

import json

import pytest
from fuzzing import FAST
from hypothesis import given
from hypothesis import strategies as st
from wire_fuzz import (
    REASONS,
    Map,
    check_accepted,
    deep,
    mutate,
    one_defect,
    outcome,
    pack_tree,
    reference,
    values,
)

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
)

pytestmark = pytest.mark.filterwarnings("ignore::hypothesis.errors.HypothesisWarning")
RECORDS = (Sensor, Command, Telemetry, WorldState, Event)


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


# the fields a record must have (docs/protocol.md): dropping any other one is allowed
REQUIRED = {
    Sensor: frozenset({"k", "t", "rel", "phase0"}),
    Command: frozenset({"k", "v"}),
    Telemetry: frozenset({"k", "tau"}),
    WorldState: frozenset({"k", "t", "pos", "psi", "alive"}),
    Event: frozenset({"kind", "k"}),
}


@FAST
@given(
    st.sampled_from(RECORDS).flatmap(
        lambda cls: st.tuples(
            st.just(cls), valid_records[cls].flatmap(lambda r: one_defect(r, REQUIRED[cls]))
        )
    )
)
def test_a_record_with_one_defect_is_refused_for_that_defect(case):
    cls, (payload, reason) = case
    assert outcome(cls.decode, payload) == reason
    assert reference(cls, payload) == reason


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
        pack_tree(Map((("k", 1), ("v", deep(1000))))),
        pack_tree(Map((("kind", "run-end"), ("k", 1), ("agent", deep(1020))))),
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
