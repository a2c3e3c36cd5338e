"""The rotation probabilities beta_i(k) of Method 2 (docs/methods.md#method-2-no-shared-frame)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields

from agents.errors import ConfigError


def _clip(beta: float) -> float:
    return min(1.0, max(0.0, beta))


@dataclass(frozen=True)
class ConstantBeta:
    value: float = 0.1

    def __call__(self, k: int, achievement: float | None) -> float:
        return _clip(self.value)


@dataclass(frozen=True)
class TimeDecreaseBeta:
    """start - slope * floor(k / every), not below 0."""

    start: float = 0.1
    slope: float = 0.01
    every: float = 100

    def __call__(self, k: int, achievement: float | None) -> float:
        return _clip(self.start - self.slope * math.floor(k / self.every))


@dataclass(frozen=True)
class TimeIncreaseBeta:
    """start + slope * floor(k / every), not above 1."""

    start: float = 0.1
    slope: float = 0.01
    every: float = 100

    def __call__(self, k: int, achievement: float | None) -> float:
        return _clip(self.start + self.slope * math.floor(k / self.every))


@dataclass(frozen=True)
class AchievementDecreaseBeta:
    """gain * A; ``initial`` before the first estimate."""

    gain: float = 1.0 / (10.0 * math.pi)
    initial: float = 0.01

    def __call__(self, k: int, achievement: float | None) -> float:
        if achievement is None:
            return _clip(self.initial)
        return _clip(self.gain * achievement)


@dataclass(frozen=True)
class AchievementIncreaseBeta:
    """gain / A (1 at A = 0); ``initial`` before the first estimate."""

    gain: float = 0.01 * math.pi
    initial: float = 0.1

    def __call__(self, k: int, achievement: float | None) -> float:
        if achievement is None:
            return _clip(self.initial)
        if achievement == 0.0:
            return 1.0
        return _clip(self.gain / achievement)


BetaStrategy = Callable[[int, "float | None"], float]

# The strategies by name: the one list (agents.runconfig.BETA_STRATEGIES is derived from it).
STRATEGIES: dict[str, type] = {
    "constant": ConstantBeta,
    "time-decrease": TimeDecreaseBeta,
    "time-increase": TimeIncreaseBeta,
    "achievement-decrease": AchievementDecreaseBeta,
    "achievement-increase": AchievementIncreaseBeta,
}


def _finite(value: object) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(value)
    except OverflowError:  # an int beyond the float range
        return False


def create_beta(name: str, params: dict[str, float] | None = None) -> BetaStrategy:
    """The strategy ``name`` with its constants, the documented defaults unless ``params`` says."""
    if not isinstance(name, str) or name not in STRATEGIES:
        raise ConfigError(f"unknown beta strategy {name!r}; choose one of {', '.join(STRATEGIES)}")
    cls = STRATEGIES[name]
    allowed = {f.name for f in fields(cls)}
    params = params or {}
    if not isinstance(params, dict) or not all(isinstance(key, str) for key in params):
        raise ConfigError(f"beta strategy {name!r}: parameters must map names to numbers")
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ConfigError(
            f"beta strategy {name!r} has no parameter {', '.join(unknown)}; "
            f"its parameters are {', '.join(sorted(allowed))}"
        )
    for key, value in params.items():
        if not _finite(value) or (key in ("every", "gain") and value <= 0):
            raise ConfigError(f"beta strategy {name!r}: {key} = {value!r} is out of range")
    return cls(**params)
