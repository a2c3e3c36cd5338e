"""The real-rover messages (docs/protocol.md): ``pose`` and ``cmd_vel`` records and keys."""

from __future__ import annotations

import math

import msgpack
import pytest
from fuzzing import FAST
from hypothesis import given
from hypothesis import strategies as st
from wire_fuzz import check_accepted, mutate, one_defect, outcome, pack_tree, reference, values

from bus import keys
from bus.errors import MessageError
from bus.messages import MAX_DISPLACEMENT, CmdVel, Pose

bounded = st.floats(-MAX_DISPLACEMENT, MAX_DISPLACEMENT)
times = st.floats(0.0, 1e12)
valid = {
    Pose: st.builds(Pose, times, bounded, bounded, bounded),
    CmdVel: st.builds(CmdVel, st.integers(0, 2**64 - 1), times, bounded, bounded),
}


def test_keys_build_and_parse():
    assert keys.pose("r", 3) == "swarm/r/agent/3/pose"
    assert keys.cmd_vel("r", 3) == "swarm/r/agent/3/cmd_vel"
    for kind in ("pose", "cmd_vel"):
        info = keys.parse(f"swarm/r/agent/7/{kind}")
        assert (info.run, info.kind, info.agent) == ("r", kind, 7)
        assert info.key() == f"swarm/r/agent/7/{kind}"
    with pytest.raises(keys.KeyExprError):
        keys.parse("swarm/r/agent/x/pose")


def test_wire_names_follow_the_spec():
    assert Pose(1.5, 0.1, -0.2, 3.0).to_wire() == {"t": 1.5, "x": 0.1, "y": -0.2, "phi": 3.0}
    assert CmdVel(4, 0.2, 0.1, -1.0).to_wire() == {"k": 4, "t": 0.2, "v": 0.1, "omega": -1.0}


@pytest.mark.parametrize(
    ("cls", "wire", "reason"),
    [
        (Pose, {"t": 0.0, "x": 1.0, "y": 2.0}, "missing-field"),
        (Pose, {"t": 0.0, "x": math.nan, "y": 2.0, "phi": 0.0}, "non-finite"),
        (Pose, {"t": -1.0, "x": 1.0, "y": 2.0, "phi": 0.0}, "out-of-range"),
        (Pose, {"t": 0.0, "x": 2e6, "y": 2.0, "phi": 0.0}, "out-of-range"),
        (Pose, {"t": 0.0, "x": "1", "y": 2.0, "phi": 0.0}, "wrong-type"),
        (CmdVel, {"k": -1, "t": 0.0, "v": 0.0, "omega": 0.0}, "out-of-range"),
        (CmdVel, {"k": 1, "t": 0.0, "v": math.inf, "omega": 0.0}, "non-finite"),
        (CmdVel, {"k": True, "t": 0.0, "v": 0.0, "omega": 0.0}, "wrong-type"),
    ],
)
def test_malformed_messages_are_rejected_with_a_reason(cls, wire, reason):
    with pytest.raises(MessageError) as caught:
        cls.decode(msgpack.packb(wire))
    assert caught.value.reason == reason


@FAST
@given(st.sampled_from(list(valid)).flatmap(lambda cls: valid[cls]))
def test_every_valid_record_round_trips(record):
    assert type(record).decode(record.encode()) == record


@st.composite
def mutated(draw: st.DrawFn, cls: type) -> bytes:
    """A valid record's map, mutated."""
    return mutate(draw, draw(valid[cls]).to_wire())


def payloads(cls: type) -> st.SearchStrategy[bytes]:
    return st.one_of(
        mutated(cls),
        values.map(pack_tree),
        st.binary(max_size=64),
        st.binary(max_size=40).map(lambda b: b"\x84" + b),  # four pairs of whatever
    )


@pytest.mark.parametrize("cls", [Pose, CmdVel])
def test_decoders_accept_or_count(cls):
    @FAST
    @given(payloads(cls))
    def check(payload: bytes) -> None:
        result = outcome(cls.decode, payload)
        assert result == reference(cls, payload), "the fast path and the reference disagree"
        if not isinstance(result, str):
            assert type(result) is cls
            check_accepted(result)

    check()


@pytest.mark.parametrize("cls", [Pose, CmdVel])
def test_a_record_with_one_defect_is_refused_for_that_defect(cls):
    @FAST
    @given(valid[cls].flatmap(lambda record: one_defect(record, frozenset(record.to_wire()))))
    def check(case: tuple[bytes, str]) -> None:
        payload, reason = case
        assert outcome(cls.decode, payload) == reason

    check()
