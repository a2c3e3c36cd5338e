"""The settings of the paper's experiments (docs/methods.md#the-start) and of the report's sweeps.

A ``Setting`` is one run configuration without its seed; a ``Plan`` groups the settings
the way the report shows them (a figure or a table each). A setting that appears in
several groups (fourier1 at N = 3 is in most of them) is run once per seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from agents.beta import STRATEGIES
from agents.runconfig import RunConfig
from bus.links import LinkParams, LinkTable

FOURIER = ("fourier1", "fourier2", "fourier3", "fourier4", "fourier5")
POLYGONS = ("square", "heart", "star")
SHAPES = (*FOURIER, *POLYGONS)
BETAS = tuple(STRATEGIES)  # constant, time-decrease, time-increase, achievement-*
METHOD2_BETA = "achievement-decrease"  # Method 2's beta beyond N = 3 (docs/methods.md)
SEEDS = (0, 1, 2, 3, 4)
STEPS = 1000  # the paper's K: ten periods at eta = 0.01
SWEEP_N = (3, 5, 10, 20, 30, 50, 100)
SWEEP_ALPHA = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1)
SWEEP_DROPOUT = (0.0, 0.05, 0.1, 0.2, 0.4)
SWEEP_LATENCY = (0.0, 0.05, 0.1, 0.2, 0.4)  # seconds; a lockstep step is dt = 0.05 s


@dataclass(frozen=True)
class Setting:
    """One run configuration of the report, its seed left open."""

    method: int
    shape: str = "fourier1"
    n: int = 3
    beta: str = METHOD2_BETA
    alpha: float = 0.01
    estimator: str = "matched"
    dropout: float = 0.0  # both directions of every agent's link
    latency: float = 0.0  # seconds, both directions
    frame_spread: float = math.pi  # 0: the agents' frames aligned at k = 0 (the study)

    def __post_init__(self) -> None:
        if self.method == 1:  # Method 1 has no beta and no estimator: one key per run
            object.__setattr__(self, "beta", "-")
            object.__setattr__(self, "estimator", "-")

    @property
    def key(self) -> str:
        """A short unique name, e.g. ``m2-fourier1-N3-achievement-decrease-a0.01``."""
        parts = [f"m{self.method}", self.shape, f"N{self.n}"]
        if self.method == 2:
            parts.append(self.beta)
            if self.estimator != "matched":
                parts.append(f"est-{self.estimator}")
        parts.append(f"a{self.alpha:g}")
        if self.dropout:
            parts.append(f"drop{self.dropout:g}")
        if self.latency:
            parts.append(f"lat{self.latency:g}s")
        if self.frame_spread != math.pi:
            parts.append(f"spread{self.frame_spread:g}")
        return "-".join(parts)

    @property
    def cost(self) -> float:
        """Rough relative CPU cost (scoring grows with N), to start the longest runs first."""
        return 1.0 + self.n

    def config(self, seed: int, steps: int = STEPS) -> RunConfig:
        """The run configuration of this setting with ``seed``."""
        links = None
        if self.dropout or self.latency:
            params = LinkParams(latency=self.latency, dropout=self.dropout)
            links = LinkTable.uniform(self.n, params).to_wire()
        return RunConfig(
            run_id="paper",
            n_agents=self.n,
            shape={"kind": "builtin", "name": self.shape},
            method=self.method,
            beta="constant" if self.method == 1 else self.beta,
            estimator="matched" if self.method == 1 else self.estimator,
            alpha=self.alpha,
            steps=steps,
            seed=seed,
            links=links,
            frame_spread=self.frame_spread,
        )


@dataclass(frozen=True)
class Entry:
    """A line of a figure or a row of a table: its label, its setting, and its x value
    in a sweep (None elsewhere)."""

    label: str
    setting: Setting
    x: float | None = None


@dataclass(frozen=True)
class Plan:
    """What the report runs: groups of entries, the seeds, the steps of every run."""

    groups: dict[str, tuple[Entry, ...]]
    seeds: tuple[int, ...]
    steps: int = STEPS
    quick: bool = False
    trajectories: tuple[Entry, ...] = field(default=())  # snapshot rows (first seed)

    def settings(self) -> list[Setting]:
        """Every distinct setting, in the order of first appearance."""
        seen: dict[str, Setting] = {}
        for entries in (*self.groups.values(), self.trajectories):
            for entry in entries:
                seen.setdefault(entry.setting.key, entry.setting)
        return list(seen.values())

    def tasks(self) -> list[tuple[Setting, int]]:
        """(setting, seed) of every run, the most expensive first."""
        tasks = [(s, seed) for s in self.settings() for seed in self.seeds]
        return sorted(tasks, key=lambda t: -t[0].cost)


def _methods(x: float, **changes: object) -> tuple[Entry, ...]:
    """The same point of a sweep for Method 1 and Method 2 (with achievement-decrease)."""
    return tuple(Entry(f"Method {m}", Setting(method=m, **changes), x) for m in (1, 2))


def build_plan(quick: bool = False) -> Plan:
    """The paper's experiments and the report's sweeps; ``quick``: a small subset (CI)."""
    fourier = FOURIER[:1] if quick else FOURIER
    betas = ("constant", METHOD2_BETA) if quick else BETAS
    agents = (5,) if quick else (5, 10, 30)
    polygons = POLYGONS[:1] if quick else POLYGONS
    sweep_n = SWEEP_N[:2] if quick else SWEEP_N
    sweep_alpha = (0.01, 0.05) if quick else SWEEP_ALPHA
    sweep_dropout = SWEEP_DROPOUT[:3:2] if quick else SWEEP_DROPOUT
    sweep_latency = SWEEP_LATENCY[:3:2] if quick else SWEEP_LATENCY
    m1, m2 = Setting(method=1), Setting(method=2)
    groups: dict[str, tuple[Entry, ...]] = {
        "method1": tuple(Entry(s, replace(m1, shape=s)) for s in fourier),
    }
    for shape in fourier:
        groups[f"method2-{shape}"] = tuple(
            Entry(b, replace(m2, shape=shape, beta=b)) for b in betas
        )
    agent_entries = [
        Entry(f"Method {m}, N = {n}, alpha = 0.01", replace(m1 if m == 1 else m2, n=n))
        for n in agents
        for m in (1, 2)
    ]
    big = agents[-1]
    agent_entries += [
        Entry(
            f"Method {m}, N = {big}, alpha = 0.1", replace(m1 if m == 1 else m2, n=big, alpha=0.1)
        )
        for m in (1, 2)
    ]
    groups["agents"] = tuple(agent_entries)
    groups["polygons"] = tuple(
        Entry(f"Method {m}, {shape}", replace(m1 if m == 1 else m2, shape=shape))
        for shape in polygons
        for m in (1, 2)
    )
    groups["estimator"] = tuple(
        Entry(f"{b}, estimator {e}", replace(m2, beta=b, estimator=e))
        for b in ("constant", METHOD2_BETA)
        for e in ("matched", "paper")
    )
    groups["sweep-n"] = tuple(e for n in sweep_n for e in _methods(n, n=n))
    groups["sweep-alpha"] = tuple(e for a in sweep_alpha for e in _methods(a, alpha=a))
    groups["sweep-dropout"] = tuple(e for p in sweep_dropout for e in _methods(p, dropout=p))
    groups["sweep-latency"] = tuple(e for t in sweep_latency for e in _methods(t, latency=t))
    trajectories = (Entry("Method 1", m1),) + tuple(
        Entry(f"Method 2, {b}", replace(m2, beta=b)) for b in betas
    )
    return Plan(
        groups=groups,
        seeds=SEEDS[:2] if quick else SEEDS,
        quick=quick,
        trajectories=trajectories,
    )
