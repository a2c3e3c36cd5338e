"""Link configuration: latency, jitter and dropout per agent and direction
(docs/configuration.md#link-files).

The link table is part of the run configuration (``agents.runconfig.RunConfig.links``,
on the wire as ``to_wire``), so every layer reads it; the emulation that applies it,
the fate of each message, is the world's (``world.links``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.errors import BusError
from bus.jsonfile import JsonFileError, read_json

DIRECTIONS = ("down", "up")
PARAM_FIELDS = ("latency", "jitter", "dropout")

MAX_DELAY = 1e6  # seconds of latency or jitter: beyond any run, and far from overflow


class LinkError(BusError, ValueError):
    """A bad link parameter, table or file."""


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise LinkError(f"{name} must be a number, got {value!r}")
    try:
        out = float(value)
    except OverflowError:  # an int beyond the float range
        out = math.inf
    if not math.isfinite(out):
        raise LinkError(f"{name} must be finite, got {value!r}")
    return out


@dataclass(frozen=True)
class LinkParams:
    """One link: delay = max(0, latency + jitter * u), u ~ U[-1, 1); dropped w.p. dropout."""

    latency: float = 0.0
    jitter: float = 0.0
    dropout: float = 0.0

    def __post_init__(self) -> None:
        for name in ("latency", "jitter"):
            value = _finite(name, getattr(self, name))
            if value < 0.0:
                raise LinkError(f"{name} must be >= 0 seconds, got {value!r}")
            if value > MAX_DELAY:
                raise LinkError(f"{name} must be <= {MAX_DELAY:g} seconds, got {value!r}")
            object.__setattr__(self, name, value)
        dropout = _finite("dropout", self.dropout)
        if not 0.0 <= dropout <= 1.0:
            raise LinkError(f"dropout must be a probability in [0, 1], got {dropout!r}")
        object.__setattr__(self, "dropout", dropout)

    @property
    def is_ideal(self) -> bool:
        """True when the link neither delays nor drops."""
        return self.latency == 0.0 and self.jitter == 0.0 and self.dropout == 0.0

    def to_wire(self) -> dict[str, float]:
        """A plain dict {"latency", "jitter", "dropout"}."""
        return {"latency": self.latency, "jitter": self.jitter, "dropout": self.dropout}


def _params(where: str, values: Mapping[str, Any]) -> LinkParams:
    """LinkParams from ``values``, with ``where`` (agent, direction) in any error."""
    try:
        return LinkParams(**values)
    except LinkError as exc:
        raise LinkError(f"{where}: {exc}") from None


def _check_fields(where: str, spec: object, allowed: Sequence[str]) -> Mapping[str, Any]:
    if not isinstance(spec, Mapping):
        raise LinkError(f"{where} must be an object, got {spec!r}")
    unknown = sorted(str(key) for key in spec if key not in allowed)
    if unknown:
        raise LinkError(f"{where}: unknown keys {unknown}; allowed: {list(allowed)}")
    return spec


def _check_n_agents(n_agents: int) -> int:
    if isinstance(n_agents, bool) or not isinstance(n_agents, int) or n_agents < 1:
        raise LinkError(f"n_agents must be an int >= 1, got {n_agents!r}")
    return n_agents


def _per_agent(name: str, value: object, n_agents: int) -> tuple[object, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        return (value,) * n_agents
    if len(value) != n_agents:
        raise LinkError(
            f"{name}: per-agent list has {len(value)} values, expected n_agents = {n_agents}"
        )
    return tuple(value)


@dataclass(frozen=True)
class LinkTable:
    """Per-agent links: ``down`` (sensor, world -> agent) and ``up`` (cmd, agent -> world)."""

    down: tuple[LinkParams, ...]
    up: tuple[LinkParams, ...]

    def __post_init__(self) -> None:
        for direction in DIRECTIONS:
            links = getattr(self, direction)
            if isinstance(links, str) or not isinstance(links, Sequence):
                raise LinkError(f"{direction} must be a sequence of LinkParams, got {links!r}")
            links = tuple(links)
            for agent, params in enumerate(links):
                if not isinstance(params, LinkParams):
                    raise LinkError(f"{direction}[{agent}] must be a LinkParams, got {params!r}")
            object.__setattr__(self, direction, links)
        if not self.down:
            raise LinkError("down must hold one LinkParams per agent, got none")
        if len(self.down) != len(self.up):
            raise LinkError(
                f"down and up must have one entry per agent, got {len(self.down)} and "
                f"{len(self.up)}"
            )

    @property
    def n_agents(self) -> int:
        """Number of agents."""
        return len(self.down)

    @property
    def is_ideal(self) -> bool:
        """True when no link delays or drops anything."""
        return all(p.is_ideal for p in self.down) and all(p.is_ideal for p in self.up)

    def link(self, agent: int, direction: str) -> LinkParams:
        """The parameters of one link."""
        if direction not in DIRECTIONS:
            raise LinkError(f"direction must be 'down' or 'up', got {direction!r}")
        links = getattr(self, direction)
        if isinstance(agent, bool) or not isinstance(agent, int) or not 0 <= agent < len(links):
            raise LinkError(f"agent must be an int in [0, {len(links)}), got {agent!r}")
        return links[agent]

    @classmethod
    def uniform(cls, n_agents: int, params: LinkParams | None = None) -> LinkTable:
        """Every link of every agent with the same ``params`` (ideal by default)."""
        n = _check_n_agents(n_agents)
        p = LinkParams() if params is None else params
        return cls(down=(p,) * n, up=(p,) * n)

    @classmethod
    def from_options(
        cls,
        n_agents: int,
        latency: float | Sequence[float] = 0.0,
        jitter: float | Sequence[float] = 0.0,
        dropout: float | Sequence[float] = 0.0,
    ) -> LinkTable:
        """From command-line style options, each a number or one number per agent.

        The same parameters apply to both directions.
        """
        n = _check_n_agents(n_agents)
        columns = {
            "latency": _per_agent("latency", latency, n),
            "jitter": _per_agent("jitter", jitter, n),
            "dropout": _per_agent("dropout", dropout, n),
        }
        links = tuple(
            _params(f"agent {i}", {name: col[i] for name, col in columns.items()}) for i in range(n)
        )
        return cls(down=links, up=links)

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any], n_agents: int) -> LinkTable:
        """From the parsed link file (see ``from_file``)."""
        n = _check_n_agents(n_agents)
        spec = _check_fields("link spec", spec, ("default", "down", "up", "agents"))
        default = dict(_check_fields("default", spec.get("default", {}), PARAM_FIELDS))
        per_dir = {
            d: {**default, **_check_fields(d, spec.get(d, {}), PARAM_FIELDS)} for d in DIRECTIONS
        }
        agents = spec.get("agents", {})
        if not isinstance(agents, Mapping):
            raise LinkError(f"agents must be an object keyed by agent index, got {agents!r}")
        overrides: dict[int, Mapping[str, Any]] = {}
        for key, entry in agents.items():
            index = _agent_index(key, n)
            overrides[index] = _check_fields(f"agents.{key}", entry, (*PARAM_FIELDS, *DIRECTIONS))
        tables: dict[str, list[LinkParams]] = {d: [] for d in DIRECTIONS}
        for i in range(n):
            entry = overrides.get(i, {})
            general = {f: entry[f] for f in PARAM_FIELDS if f in entry}
            for d in DIRECTIONS:
                specific = _check_fields(f"agents.{i}.{d}", entry.get(d, {}), PARAM_FIELDS)
                merged = {**per_dir[d], **general, **specific}
                tables[d].append(_params(f"agent {i} {d}", merged))
        return cls(down=tuple(tables["down"]), up=tuple(tables["up"]))

    @classmethod
    def from_file(cls, path: str | Path, n_agents: int) -> LinkTable:
        """From a JSON file; every key optional, the more specific wins.

        ``{"default": P, "down": P, "up": P, "agents": {"3": {"latency": ..,
        "down": P, "up": P}}}`` where P holds any of latency, jitter, dropout.
        Precedence, least to most specific: default, down/up, agents.i, agents.i.down/up.
        """
        try:
            spec = read_json(path, "link file")
        except JsonFileError as exc:
            raise LinkError(str(exc)) from None
        try:
            return cls.from_spec(spec, n_agents)
        except LinkError as exc:
            raise LinkError(f"link file {str(path)!r}: {exc}") from None

    def to_wire(self) -> dict[str, list[dict[str, float]]]:
        """A JSON/msgpack-serialisable dict {"down": [P, ...], "up": [P, ...]}."""
        return {d: [p.to_wire() for p in getattr(self, d)] for d in DIRECTIONS}

    @classmethod
    def from_wire(cls, wire: Mapping[str, Any]) -> LinkTable:
        """Inverse of ``to_wire``."""
        wire = _check_fields("link table", wire, DIRECTIONS)
        tables = {}
        for d in DIRECTIONS:
            entries = wire.get(d)
            if isinstance(entries, str | bytes) or not isinstance(entries, Sequence):
                raise LinkError(f"link table {d} must be a list, got {entries!r}")
            tables[d] = tuple(
                _params(f"agent {i} {d}", _check_fields(f"{d}[{i}]", e, PARAM_FIELDS))
                for i, e in enumerate(entries)
            )
        return cls(down=tables["down"], up=tables["up"])


def _agent_index(key: object, n_agents: int) -> int:
    text = str(key)
    if not text.isdecimal() or str(int(text)) != text:
        raise LinkError(f"agents: key must be an agent index such as '3', got {key!r}")
    index = int(text)
    if index >= n_agents:
        raise LinkError(f"agents: index {index} out of range for n_agents = {n_agents}")
    return index


def parse_per_agent(text: str) -> float | tuple[float, ...]:
    """Parse a command-line value: "0.1" -> 0.1, "0.1,0.2,0.0" -> (0.1, 0.2, 0.0)."""
    if not isinstance(text, str):
        raise LinkError(f"expected a number or comma-separated numbers, got {text!r}")
    items = text.split(",")
    values = []
    for position, item in enumerate(items):
        try:
            value = float(item)
        except ValueError:
            raise LinkError(
                f"expected a number or comma-separated numbers, got {text!r} "
                f"(item {position}: {item.strip()!r})"
            ) from None
        if not math.isfinite(value):
            raise LinkError(f"values must be finite, got {item.strip()!r} in {text!r}")
        values.append(value)
    return values[0] if len(values) == 1 else tuple(values)
