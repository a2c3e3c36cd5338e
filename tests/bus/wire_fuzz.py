"""What the message fuzz tests share: payload trees, msgpack values of every kind, the
mutation of a valid record's map, and the checks of what a decoder accepts or refuses."""

from __future__ import annotations

import math
import struct
from dataclasses import astuple, dataclass

import msgpack
from hypothesis import strategies as st

from bus.errors import MessageError
from bus.messages import unpack

REASONS = {
    "decode",
    "too-large",
    "not-a-map",
    "missing-field",
    "wrong-type",
    "non-finite",
    "out-of-range",
}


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


def deep(depth: int, leaf: bytes = b"\x01") -> Raw:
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
    st.integers(1000, 1100).map(deep),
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


@st.composite
def one_defect(draw: st.DrawFn, record: object, required: frozenset[str]) -> tuple[bytes, str]:
    """A valid record's map with exactly one defect, and the reason it must be refused for:
    a required field dropped (missing-field), bytes where no field takes bytes
    (wrong-type), or a NaN in a float field (non-finite)."""
    wire = record.to_wire()
    name = draw(st.sampled_from(sorted(wire)))
    kinds = ["bytes"]
    if name in required:
        kinds.append("drop")
    if isinstance(wire[name], float):
        kinds.append("nan")
    kind = draw(st.sampled_from(kinds))
    if kind == "drop":
        del wire[name]
        return pack_tree(wire), "missing-field"
    wire[name] = math.nan if kind == "nan" else b"\x00"
    return pack_tree(wire), "non-finite" if kind == "nan" else "wrong-type"
