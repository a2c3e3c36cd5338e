"""The run configuration: what `swarm/<run>/world/run` carries and the log stores as `run`."""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any

from bus.errors import BusError

METHODS = (1, 2)
BETA_STRATEGIES = (
    "constant",
    "time-decrease",
    "time-increase",
    "achievement-decrease",
    "achievement-increase",
)
ESTIMATORS = ("matched", "paper")
CLOCKS = ("lockstep", "realtime")
RUN_ID_PATTERN = re.compile(r"^[A-Za-z0-9_.-]+$")


class RunConfigError(BusError, ValueError):
    """A run configuration value out of its range."""


def _default_shape() -> dict[str, Any]:
    return {"kind": "builtin", "name": "fourier1"}


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run. Defaults are the paper's settings (SPEC section 6)."""

    run_id: str = "run"
    n_agents: int = 3
    shape: dict[str, Any] = field(default_factory=_default_shape)
    method: int = 1
    beta: str = "constant"
    beta_params: dict[str, float] = field(default_factory=dict)
    estimator: str = "matched"
    eta: float = 0.01
    alpha: float = 0.01
    steps: int = 1000
    seed: int = 0
    frame_spread: float = math.pi
    radius: float = 15.0
    clock: str = "lockstep"
    dt: float = 0.05
    rate: float = 20.0
    cmd_timeout: float = 0.5
    step_timeout: float = 1.0
    links: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> RunConfigError:
            return RunConfigError(f"run configuration: {name} = {getattr(self, name)!r}: {why}")

        if not isinstance(self.run_id, str) or not RUN_ID_PATTERN.match(self.run_id):
            raise bad("run_id", "use letters, digits, '_', '.' and '-' only")
        for name, low in (("n_agents", 2), ("steps", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise bad(name, f"must be an integer >= {low}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad("seed", "must be a non-negative integer")
        if self.method not in METHODS:
            raise bad("method", "must be 1 or 2")
        if self.beta not in BETA_STRATEGIES:
            raise bad("beta", f"must be one of {', '.join(BETA_STRATEGIES)}")
        if self.estimator not in ESTIMATORS:
            raise bad("estimator", f"must be one of {', '.join(ESTIMATORS)}")
        if self.clock not in CLOCKS:
            raise bad("clock", f"must be one of {', '.join(CLOCKS)}")
        for name in (
            "eta",
            "alpha",
            "frame_spread",
            "radius",
            "dt",
            "rate",
            "cmd_timeout",
            "step_timeout",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad(name, "must be a number")
            if not math.isfinite(value):
                raise bad(name, "must be finite")
        if not 0.0 < self.eta < 1.0:
            raise bad("eta", "must lie in (0, 1)")
        for name in ("alpha", "radius", "dt", "rate", "cmd_timeout", "step_timeout"):
            if getattr(self, name) <= 0.0:
                raise bad(name, "must be > 0")
        if not 0.0 <= self.frame_spread <= math.pi:
            raise bad("frame_spread", "must lie in [0, pi]")
        if not isinstance(self.shape, dict) or "kind" not in self.shape:
            raise bad("shape", "must be a shape spec dict with a 'kind'")
        if not isinstance(self.beta_params, dict) or not all(
            isinstance(k, str) and isinstance(v, (int, float)) and math.isfinite(v)
            for k, v in self.beta_params.items()
        ):
            raise bad("beta_params", "must map parameter names to finite numbers")
        if self.links is not None and not isinstance(self.links, dict):
            raise bad("links", "must be a link table (dict) or None")

    @property
    def period(self) -> int:
        """P = round(1 / eta) steps make one lap of the shape (SPEC section 7)."""
        return round(1.0 / self.eta)

    def replace(self, **changes: Any) -> RunConfig:
        return dataclasses.replace(self, **changes)

    def to_wire(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_wire(cls, data: dict[str, Any]) -> RunConfig:
        if not isinstance(data, dict):
            raise RunConfigError(f"run configuration must be a map, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise RunConfigError(f"run configuration: unknown fields {', '.join(unknown)}")
        return cls(**data)
