"""Sensor noise and range (docs/protocol.md's ``sensor``, made imperfect).

A reading's ``rel`` and ``rel_prev`` are body-frame vectors to the predecessor. With
noise, each is turned into range and bearing, each gets its own Gaussian error, and
back: range' = max(0, range + range_noise z1), bearing' = bearing + bearing_noise z2.
``heading`` gets heading_noise z5. Ranges are in world (shape) units, angles in rad.
Beyond ``max_range`` (the true range) a vector is not seen: a reading whose ``rel`` is
out of range is lost (never sent), a ``rel_prev`` out of range is sent as nil.

The draws z1..z5 are standard normals that are a pure function of (seed, agent, k),
as the links' fates are (world.links): every process and every run agrees on them,
whatever the order of the calls.

    bits = blake2b-384(b"cp-sensor/v1/" + seed as little-endian signed bytes
                       + struct "<QQ" (agent, k))
    six 53-bit uniforms u_j = (64-bit word j & (2**53 - 1)) * 2**-53, then Box-Muller
    on the pairs (1 - u_1, u_2), (1 - u_3, u_4), (1 - u_5, u_6):
    z = sqrt(-2 ln(1 - u)) (cos 2 pi u', sin 2 pi u').
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass

from world.errors import WorldError

_MASK53 = (1 << 53) - 1
_TWO_POW_M53 = 2.0**-53
_PACK = struct.Struct("<QQ").pack
_WORDS = struct.Struct("<6Q").unpack
_TAU = 2.0 * math.pi


def _seed_bytes(seed: int) -> bytes:
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise WorldError(f"seed must be an int, got {seed!r}")
    length = seed.bit_length() // 8 + 1
    return b"cp-sensor/v1/" + seed.to_bytes(length, "little", signed=True)


def normals(seed: int, agent: int, k: int) -> tuple[float, float, float, float, float, float]:
    """Six standard normal draws for agent ``agent``'s reading at step k (module docstring)."""
    h = hashlib.blake2b(_seed_bytes(seed), digest_size=48)
    h.update(_PACK(agent, k))
    words = _WORDS(h.digest())
    out = []
    for j in (0, 2, 4):
        u1 = 1.0 - (words[j] & _MASK53) * _TWO_POW_M53  # (0, 1]: log is finite
        u2 = (words[j + 1] & _MASK53) * _TWO_POW_M53
        r = math.sqrt(-2.0 * math.log(u1))
        out += (r * math.cos(_TAU * u2), r * math.sin(_TAU * u2))
    return tuple(out)  # type: ignore[return-value]


@dataclass(frozen=True)
class SensorModel:
    """Noise levels and range of every rover's sensor (all zero / None: perfect)."""

    seed: int = 0
    range_noise: float = 0.0  # world units, standard deviation
    bearing_noise: float = 0.0  # rad
    heading_noise: float = 0.0  # rad
    max_range: float | None = None  # world units; None: unlimited

    def __post_init__(self) -> None:
        for name in ("range_noise", "bearing_noise", "heading_noise"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
                raise WorldError(f"{name} must be finite and >= 0, got {value!r}")
        if self.max_range is not None and not (
            isinstance(self.max_range, int | float)
            and math.isfinite(self.max_range)
            and self.max_range > 0.0
        ):
            raise WorldError(f"max_range must be None or finite and > 0, got {self.max_range!r}")

    @property
    def noisy(self) -> bool:
        return self.range_noise > 0.0 or self.bearing_noise > 0.0 or self.heading_noise > 0.0

    @property
    def perfect(self) -> bool:
        """No noise and no range limit: readings are exact (and cost nothing extra)."""
        return not self.noisy and self.max_range is None

    def in_range(self, dx: float, dy: float) -> bool:
        return self.max_range is None or math.hypot(dx, dy) <= self.max_range

    def perturb(
        self, dx: float, dy: float, z_range: float, z_bearing: float
    ) -> tuple[float, float]:
        """The vector (dx, dy) seen with range and bearing errors z_range, z_bearing (in sigmas)."""
        if not self.noisy:
            return dx, dy
        r = max(0.0, math.hypot(dx, dy) + self.range_noise * z_range)
        b = math.atan2(dy, dx) + self.bearing_noise * z_bearing
        return r * math.cos(b), r * math.sin(b)

    def read(
        self,
        agent: int,
        k: int,
        rel: tuple[float, float],
        rel_prev: tuple[float, float] | None,
        heading: float | None,
    ) -> tuple[tuple[float, float] | None, tuple[float, float] | None, float | None, bool]:
        """(rel, rel_prev, heading, prev_lost) as agent ``agent``'s sensor gives them at k.

        rel is None when the predecessor is out of range (the reading is lost);
        prev_lost is True when a rel_prev there was is out of range (sent as None).
        """
        if not self.in_range(*rel):
            return None, None, None, False
        prev_lost = rel_prev is not None and not self.in_range(*rel_prev)
        if prev_lost:
            rel_prev = None
        if self.noisy:
            z = normals(self.seed, agent, k)
            rel = self.perturb(rel[0], rel[1], z[0], z[1])
            if rel_prev is not None:
                rel_prev = self.perturb(rel_prev[0], rel_prev[1], z[2], z[3])
            if heading is not None:
                heading = heading + self.heading_noise * z[4]
        return rel, rel_prev, heading, prev_lost
