"""The estimator study: which reading of the paper's Method 2 gives the paper's picture.

The paper (Section 4.2, subsc:qualitative) reports for Method 2 on Shape 1 that
achievement-decrease forms by about k = 250 and keeps the formation, while the four other
strategies form it and then break down. Each candidate here is one reading of its
Section 3.2 (an ``agents.estimators_study.Reading``, named as ``--estimator``) with the
agents' frames either drawn at random (``frame_spread`` pi, this project's default) or
aligned at k = 0 (``frame_spread`` 0, one reading of its assumption A5), run on fourier1
with the paper's N = 3, eta, alpha and K, every beta strategy, ``SEEDS`` seeds each, on
the report's in-process runner (``deploy.paper.runner.run_all``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from deploy.paper.experiments import BETAS, METHOD2_BETA, Entry, Setting
from deploy.paper.published import PUBLISHED, Published
from deploy.paper.report import Results, broke_up, first_formed, formed, median_beta, num
from deploy.paper.runner import band

SEEDS = tuple(range(20))
FRAMES = {"random": math.pi, "aligned": 0.0}


@dataclass(frozen=True)
class Candidate:
    """One reading of Method 2 with one start of the agents' frames."""

    estimator: str
    frames: str  # a key of FRAMES

    @property
    def label(self) -> str:
        return f"{self.estimator}, frames {self.frames}"

    def entries(self) -> tuple[Entry, ...]:
        spread = FRAMES[self.frames]
        return tuple(
            Entry(b, Setting(method=2, beta=b, estimator=self.estimator, frame_spread=spread))
            for b in BETAS
        )


# What the study runs: the two readings of agents.controllers with both starts, and the
# study's readings that change one thing at a time against them (docs/methods.md).
CANDIDATES: tuple[Candidate, ...] = (
    Candidate("matched", "random"),
    Candidate("matched", "aligned"),
    Candidate("paper", "random"),
    Candidate("paper", "aligned"),
    Candidate("matched-abs-after", "aligned"),
    Candidate("matched-rel-before", "aligned"),
    Candidate("matched-body", "random"),
    Candidate("matched-body", "aligned"),
    Candidate("matched-abs-after-body", "aligned"),
    Candidate("paper-body", "aligned"),
)


@dataclass(frozen=True)
class Outcome:
    """What one candidate shows, per strategy and as a whole."""

    candidate: Candidate
    per_beta: dict[str, dict[str, Any]]  # strategy -> counts, rates, beta row
    picture: bool  # "achievement-decrease holds, the others form, then break up"

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimator": self.candidate.estimator, "frames": self.candidate.frames,
            "per_beta": self.per_beta, "picture": self.picture,
        }  # fmt: skip


HOLD = 0.8  # achievement-decrease: at least this share formed by s = 3 and never broke up
BREAK = 0.5  # each other strategy: at least this share formed and then broke up


def outcome(candidate: Candidate, results: Results) -> Outcome:
    """The per-strategy counts of ``candidate``, and whether it shows the paper's picture:
    achievement-decrease formed by s = 3 (k = 250 rounded up to a period) and kept in at
    least ``HOLD`` of the runs, each other strategy broken up in at least ``BREAK``."""
    per: dict[str, dict[str, Any]] = {}
    for e in candidate.entries():
        runs = list(results[e.setting.key].values())
        shape = e.setting.shape
        kept = sum((first_formed(r, shape) or 99) <= 3 and not broke_up(r, shape) for r in runs)
        per[e.label] = {
            "runs": len(runs),
            "formed_ever": sum(first_formed(r, shape) is not None for r in runs),
            "formed_by_3_kept": kept,
            "broke_up": sum(broke_up(r, shape) for r in runs),
            "formed_at_10": sum(formed(r, shape) for r in runs),
            "beta": median_beta(results, e),
            "median_d": [(band(r.d[j] for r in runs) or (None,))[0] for j in range(len(runs[0].d))],
            "key": e.setting.key,
        }
    ad = per[METHOD2_BETA]
    picture = ad["formed_by_3_kept"] >= HOLD * ad["runs"] and all(
        v["broke_up"] >= BREAK * v["runs"] for b, v in per.items() if b != METHOD2_BETA
    )
    return Outcome(candidate, per, picture)


def outcome_table(outcomes: list[Outcome]) -> list[str]:
    """Per candidate: each strategy's runs formed then broken up, and the verdict."""
    head = "| reading | " + " | ".join(f"{b}: broke up (kept)" for b in BETAS)
    lines = [head + " | the paper's picture |", "|---|" + "---|" * (len(BETAS) + 1)]
    for o in outcomes:
        cells = [
            f"{o.per_beta[b]['broke_up']}/{o.per_beta[b]['runs']} "
            f"({o.per_beta[b]['formed_by_3_kept']})"
            for b in BETAS
        ]
        lines.append(f"| {o.candidate.label} | " + " | ".join(cells)
                     + f" | {'**yes**' if o.picture else 'no'} |")  # fmt: skip
    return lines


def beta_rows(outcomes: list[Outcome], paper: Published = PUBLISHED) -> list[str]:
    """achievement-decrease's and achievement-increase's median beta per period under each
    candidate, beneath the paper's Table 3 rows."""
    lines = ["| row | " + " | ".join(str(s) for s in range(1, 11)) + " |", "|---|" + "---|" * 10]
    for b in ("achievement-decrease", "achievement-increase"):
        row = paper.beta_row(b)
        lines.append(f"| {row.source.where}, {b} | "
                     + " | ".join(num(v) for v in row.values) + " |")  # fmt: skip
        for o in outcomes:
            lines.append(f"| {o.candidate.label}, {b} | "
                         + " | ".join(num(v) for v in o.per_beta[b]["beta"]) + " |")  # fmt: skip
    return lines


def nearness(o: Outcome) -> float:
    """How near ``o`` comes to the paper's picture: achievement-decrease's share of runs
    formed by s = 3 and kept, less the other strategies' mean share kept, plus their mean
    share broken up."""
    ad = o.per_beta[METHOD2_BETA]
    others = [v for b, v in o.per_beta.items() if b != METHOD2_BETA]
    kept = sum(v["formed_by_3_kept"] / v["runs"] for v in others) / len(others)
    broke = sum(v["broke_up"] / v["runs"] for v in others) / len(others)
    return ad["formed_by_3_kept"] / ad["runs"] - kept + broke


def closest_rows(outcomes: list[Outcome], paper: Published = PUBLISHED) -> str:
    """Which reading's achievement-* beta rows come closest to Table 3's (the largest
    factor between ours and the paper's over the ten periods)."""

    def factor(o: Outcome, b: str) -> float:
        pairs = [(x, y) for x, y in zip(o.per_beta[b]["beta"], paper.beta_row(b).values) if x and y]
        return max((max(x / y, y / x) for x, y in pairs), default=math.inf)

    parts = []
    for b in ("achievement-decrease", "achievement-increase"):
        best = min(outcomes, key=lambda o: factor(o, b))  # noqa: B023 (used at once)
        parts.append(f"to its {b} row, {best.candidate.label} (within a factor "
                     f"{num(factor(best, b))} in every period)")  # fmt: skip
    return "Closest to Table 3: " + "; ".join(parts) + "."


def finding(outcomes: list[Outcome]) -> str:
    """The study's result in two sentences."""
    shown = [o for o in outcomes if o.picture]
    seeds = outcomes[0].per_beta[METHOD2_BETA]["runs"] if outcomes else 0
    if shown:
        names = ", ".join(o.candidate.label for o in shown)
        return (
            f"Of {len(outcomes)} readings of the paper's Method 2 ({seeds} seeds each, "
            f"fourier1, N = 3), {names} show the paper's picture: achievement-decrease forms "
            "and holds while the other strategies form, then break up. The others do not."
        )
    if not outcomes:
        return "No reading was run."
    near = max(outcomes, key=nearness)
    ad = near.per_beta[METHOD2_BETA]
    others = {b: v for b, v in near.per_beta.items() if b != METHOD2_BETA}
    broke = sorted(v["broke_up"] for v in others.values())
    low = [min(d for d in v["median_d"] if d is not None) for v in others.values()]
    last = [v["median_d"][-1] for v in others.values() if v["median_d"][-1] is not None]
    steady = sum(all(v["broke_up"] == 0 for v in o.per_beta.values()) for o in outcomes)
    return (
        f"None of {len(outcomes)} readings of the paper's Method 2 ({seeds} seeds each, "
        "fourier1, N = 3) shows the whole picture of its Section 4.2 (in "
        f"{steady} of them no run of any strategy breaks up). The nearest, "
        f"{near.candidate.label}, keeps achievement-decrease formed from s = 3 in "
        f"{ad['formed_by_3_kept']} of {ad['runs']} runs while the median d(s) of the other "
        f"four falls to {num(min(low))}-{num(max(low))} u and ends at "
        f"{num(min(last))}-{num(max(last))} u at s = 10, but only {broke[0]} to {broke[-1]} of "
        f"their {seeds} runs each form (d(s) <= 5 % of the diameter) and then break up, where "
        "the paper reports each of them breaking down."
    )
