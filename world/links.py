"""Link emulation: the fate of each message on each link (docs/configuration.md#link-files).

Pure code, no Zenoh. The fate of a message is a pure function of
(seed, agent, direction, k), so every process and every run agrees on it. The links'
parameters are the run configuration's (``bus.links.LinkTable``); the step engine
(``world.engine``) and the realtime clock (``world.realtime``) apply them.
"""

from __future__ import annotations

import hashlib
import math
import operator
import struct

from bus.links import LinkTable
from world.errors import WorldError

_DIRECTION_INDEX = {"down": 0, "up": 1}  # part of the hashed bytes: never to change
_MASK53 = (1 << 53) - 1
_TWO_POW_M53 = 2.0**-53  # 53 random bits * 2**-53 is uniform on [0, 1), never 1.0
_PACK = struct.Struct("<QBQ").pack


def _seed_bytes(seed: int) -> bytes:
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise WorldError(f"seed must be an int, got {seed!r}")
    length = seed.bit_length() // 8 + 1
    return b"cp-link/v1/" + seed.to_bytes(length, "little", signed=True)


class LinkEmulator:
    """The fate of each message on each link: stateless, seeded, order-independent.

    bits = blake2b-128(b"cp-link/v1/" + seed as little-endian signed bytes
    + struct "<QBQ" (agent, 0 down | 1 up, k)) read little-endian; dropped when
    (bits & (2**53 - 1)) * 2**-53 < dropout; u = 2 * ((bits >> 64) & (2**53 - 1)) * 2**-53 - 1.
    Links with no jitter and no dropout return their latency without hashing.
    """

    def __init__(self, table: LinkTable, seed: int) -> None:
        if not isinstance(table, LinkTable):
            raise WorldError(f"table must be a LinkTable, got {table!r}")
        self._table = table
        self._seed = seed
        self._base = hashlib.blake2b(_seed_bytes(seed), digest_size=16)
        # per direction: per agent (latency, jitter, dropout, needs_hash)
        self._links = tuple(
            tuple(
                (p.latency, p.jitter, p.dropout, p.jitter > 0.0 or p.dropout > 0.0)
                for p in getattr(table, d)
            )
            for d in _DIRECTION_INDEX
        )

    @property
    def table(self) -> LinkTable:
        """The link table."""
        return self._table

    @property
    def seed(self) -> int:
        """The seed."""
        return self._seed

    def fate(self, agent: int, direction: str, k: int) -> float | None:
        """Delay in seconds of the step-``k`` message on the link, or None if dropped."""
        if type(agent) is not int or type(k) is not int:
            agent, k = self._ints(agent, direction, k)
        try:
            d = _DIRECTION_INDEX[direction]
            latency, jitter, dropout, needs_hash = self._links[d][agent]
        except (KeyError, IndexError, TypeError):
            raise self._bad_query(agent, direction, k) from None
        if agent < 0 or k < 0:
            raise self._bad_query(agent, direction, k)
        if not needs_hash:
            return latency
        h = self._base.copy()
        try:
            h.update(_PACK(agent, d, k))
        except struct.error:
            raise self._bad_query(agent, direction, k) from None
        bits = int.from_bytes(h.digest(), "little")
        if dropout > 0.0 and (bits & _MASK53) * _TWO_POW_M53 < dropout:
            return None
        if jitter == 0.0:
            return latency
        u = 2.0 * ((bits >> 64) & _MASK53) * _TWO_POW_M53 - 1.0
        delay = latency + jitter * u
        return delay if delay > 0.0 else 0.0

    def arrival_step(self, agent: int, direction: str, k: int, dt: float) -> int | None:
        """Lockstep arrival: k + floor(delay / dt), or None if dropped."""
        if (
            isinstance(dt, bool)
            or not isinstance(dt, int | float)
            or not (math.isfinite(dt) and dt > 0.0)
        ):
            raise WorldError(f"dt must be a finite number > 0, got {dt!r}")
        delay = self.fate(agent, direction, k)
        if delay is None:
            return None
        return k + steps_of(delay, dt)

    def _ints(self, agent: object, direction: object, k: object) -> tuple[int, int]:
        """Accept integer-like agent and k (numpy ints); reject bools, floats and the rest."""
        try:
            if isinstance(agent, bool) or isinstance(k, bool):
                raise TypeError
            return operator.index(agent), operator.index(k)
        except TypeError:
            raise self._bad_query(agent, direction, k) from None

    def _bad_query(self, agent: object, direction: object, k: object) -> WorldError:
        if direction not in _DIRECTION_INDEX:
            return WorldError(f"direction must be 'down' or 'up', got {direction!r}")
        n = self._table.n_agents
        if isinstance(agent, bool) or not isinstance(agent, int) or not 0 <= agent < n:
            return WorldError(f"agent must be an int in [0, {n}), got {agent!r}")
        return WorldError(f"k must be an int in [0, 2**64), got {k!r}")


def steps_of(delay: float, dt: float) -> int:
    """floor(delay / dt), robust to floating error at exact multiples (0.1 / 0.05 -> 2)."""
    q = delay / dt
    n = round(q)
    if abs(q - n) <= 1e-9 * max(1.0, abs(q)):
        return int(n)
    return math.floor(q)
