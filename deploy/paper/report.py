"""``report/README.md``: the paper's figures and tables, the claims and what held.

Pure text from the results (``results.json``) and the figure names; nothing here runs.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

from agents.beta import create_beta
from agents.runconfig import RunConfig
from agents.shapes import FOURIER_COEFFICIENTS, shape_from_spec
from deploy.paper import PaperError
from deploy.paper.experiments import (
    BETAS,
    FOURIER,
    METHOD2_BETA,
    POLYGONS,
    Entry,
    Plan,
    build_plan,
)
from deploy.paper.published import (
    ARXIV,
    COEFFICIENTS,
    COEFFICIENTS_SOURCE,
    PUBLISHED,
    URL,
    Number,
    Published,
    given,
)
from deploy.paper.runner import RunResult, band
from world.model import initial_positions

FORMED = 0.05  # d(10) at most 5 % of the formation's diameter: the shape is formed
BROKEN = 0.10  # once formed, a later d(s) above 10 % of the diameter: it broke up
ETA = 0.01

Results = dict[str, dict[int, RunResult]]


@cache  # a pure function of the name, asked once per run and claim
def diameter(shape: str) -> float:
    """The largest distance between two points of ``shape`` enlarged 1/eta times (u)."""
    p = shape_from_spec({"kind": "builtin", "name": shape}).points(np.linspace(0, 1, 400))
    return float(np.max(np.linalg.norm(p[:, None, :] - p[None, :, :], axis=-1))) / ETA


def formed(result: RunResult, shape: str) -> bool:
    d = result.d[-1] if result.d else None
    return d is not None and math.isfinite(d) and d <= FORMED * diameter(shape)


def broke_up(result: RunResult, shape: str) -> bool:
    """Whether the run formed at some period and a later d(s) rose above ``BROKEN``."""
    limit, high = FORMED * diameter(shape), BROKEN * diameter(shape)
    ds = [d if d is not None and math.isfinite(d) else math.inf for d in result.d]
    first = next((s for s, d in enumerate(ds) if d <= limit), None)
    return first is not None and any(d > high for d in ds[first + 1 :])


def num(value: float | None, digits: int = 3) -> str:
    if value is None or not math.isfinite(value):
        return "-"
    if abs(value) >= 10**digits:
        return f"{value:.0f}"
    return f"{value:.{digits}g}"


def spread(values: Sequence[float | None]) -> str:
    """``median [min, max]`` of the finite values."""
    b = band(values)
    if b is None:
        return "-"
    return f"{num(b[0])} [{num(b[1])}, {num(b[2])}]"


def paper_cell(entry: Number | None) -> str:
    """The paper's d(10) for a table cell: its value, ``~value`` off a figure, else why not."""
    if entry is None or entry.status == "not reached":
        return "n/a"
    if entry.status == "absent":
        return "none given"
    return ("~" if entry.status == "figure" else "") + num(entry.value)


def d_table(
    entries: Sequence[Entry], results: Results, label: str = "setting",
    paper: Published = PUBLISHED,
) -> list[str]:  # fmt: skip
    """Per entry: d(1) and d(10) (median [min, max] over seeds), e(10), seeds formed; the
    paper's d(10) beside them when it gives one for any entry of the table."""
    numbers = [paper.number(e.setting.key) for e in entries]
    show = any(given(n) for n in numbers)
    extra = " paper's d(10) |" if show else ""
    lines = [
        f"| {label} | d(1) | d(10) |{extra} e(10) | formed (d(10) <= {FORMED:.0%} of the "
        "diameter) |",
        "|---|---|---|" + ("---|" if show else "") + "---|---|",
    ]
    for entry, number in zip(entries, numbers):
        runs = list(results[entry.setting.key].values())
        ok = sum(formed(r, entry.setting.shape) for r in runs)
        cell = f" {paper_cell(number)} |" if show else ""
        lines.append(
            f"| {entry.label} | {spread([r.d[0] for r in runs])} | "
            f"{spread([r.d[-1] for r in runs])} |{cell} {num(band(r.e[-1] for r in runs)[0])} | "
            f"{ok} of {len(runs)} |"
        )
    if show:
        sources = sorted({n.source.cite() for n in numbers if given(n)})
        lines.append("")
        lines.append(
            f"The paper's d(10): {'; '.join(sources)}; ~ read off a figure; n/a: not read "
            "(see the summary); none given: the paper gives no number for that setting."
        )
    return lines


def beta_table(plan: Plan, results: Results, paper: Published = PUBLISHED) -> list[str]:
    """Per strategy, periods 1..10: the median over seeds of the mean beta of the period,
    and the paper's row beneath it where the paper's values are known."""
    entries = plan.groups["method2-fourier1"]
    periods = len(next(iter(results[entries[0].setting.key].values())).d)
    head = "| strategy | " + " | ".join(str(s) for s in range(1, periods + 1)) + " |"
    lines = [head, "|---|" + "---|" * periods]
    for entry in entries:
        runs = list(results[entry.setting.key].values())
        cells = [num(band(r.beta[s] for r in runs)[0] if band(r.beta[s] for r in runs) else None)
                 for s in range(periods)]  # fmt: skip
        lines.append(f"| {entry.label} | " + " | ".join(cells) + " |")
        row = paper.beta_row(entry.label)
        if given(row):
            mark = "~" if row.status == "figure" else ""
            theirs = [
                mark + num(row.values[s]) if s < len(row.values) and row.values[s] is not None
                else "n/a" for s in range(periods)
            ]  # fmt: skip
            lines.append(f"| paper, {entry.label} | " + " | ".join(theirs) + " |")
    return lines


def beta_note(plan: Plan, paper: Published = PUBLISHED) -> str:
    """Where the paper's rows of the beta table come from, and which strategies lack one."""
    labels = [e.label for e in plan.groups["method2-fourier1"]]
    rows = {b: paper.beta_row(b) for b in labels}
    shown = [b for b in labels if given(rows[b])]
    missing = [b for b in labels if not given(rows[b])]
    parts = []
    if shown:
        sources = sorted({rows[b].source.cite() for b in shown})
        parts.append(f"The rows *paper, ...* are the paper's ({'; '.join(sources)}; "
                     "~ read off a figure).")  # fmt: skip
    if missing:
        unread = [b for b in missing if rows[b] is None or rows[b].status == "not reached"]
        absent = [b for b in missing if b not in unread]
        if unread:
            parts.append(
                f"The paper's per-period averages of beta ({', '.join(unread)}) are not "
                f"beside ours: the part of {ARXIV} that gives them was not read "
                "(see the summary)."
            )
        if absent:
            parts.append(f"The paper gives no per-period beta for {', '.join(absent)}.")
    return " ".join(parts)


def rotation_table(plan: Plan, results: Results) -> list[str]:
    entries = plan.groups["method2-fourier1"]
    periods = len(next(iter(results[entries[0].setting.key].values())).d)
    lines = [
        "| strategy | " + " | ".join(str(s) for s in range(1, periods + 1)) + " | total |",
        "|---|" + "---|" * (periods + 1),
    ]
    for entry in entries:
        runs = list(results[entry.setting.key].values())
        cells = [num(statistics.median(r.rotations[s] for r in runs)) for s in range(periods)]
        total = statistics.median(sum(r.rotations) for r in runs)
        lines.append(f"| {entry.label} | " + " | ".join(cells) + f" | {num(total)} |")
    return lines


@dataclass(frozen=True)
class Claim:
    """A claim of the paper, how the plan tests it, what it measured and the verdict."""

    claim: str  # what is tested here
    measured: str
    verdict: str  # "held" | "partly" | "not held"
    said: str = ""  # the paper's words (or its summary's) with where they stand


def _verdict(ok: int, total: int) -> str:
    return "held" if ok == total else ("not held" if ok == 0 else "partly")


def _formed_count(entries: Sequence[Entry], results: Results) -> tuple[int, int]:
    runs = [(e, r) for e in entries for r in results[e.setting.key].values()]
    return sum(formed(r, e.setting.shape) for e, r in runs), len(runs)


def _kept_count(entries: Sequence[Entry], results: Results) -> tuple[int, int, int]:
    """(runs formed at s = 10 that never broke up, runs that broke up once formed, runs)."""
    runs = [(e, r) for e in entries for r in results[e.setting.key].values()]
    kept = sum(formed(r, e.setting.shape) and not broke_up(r, e.setting.shape) for e, r in runs)
    broke = sum(broke_up(r, e.setting.shape) for e, r in runs)
    return kept, broke, len(runs)


def _said(paper: Published, *keys: str) -> str:
    """The paper's claims ``keys`` by name, as the summary lists them (checked to exist)."""
    return ", ".join(f"*{paper.claim(k).key}*" for k in keys)


def _formation_claim(
    claim: str, entries: Sequence[Entry], results: Results, said: str, label=None
) -> Claim:
    """Formed at s = 10 and never broke up once formed, counted over ``entries``' runs;
    ``label(entry)`` names an entry in the per-setting detail (None: no detail)."""
    ok, total = _formed_count(entries, results)
    kept, broke, _ = _kept_count(entries, results)
    parts = [f"{ok} of {total} runs formed"]
    if label is not None:
        detail = []
        for name in dict.fromkeys(label(e) for e in entries):
            mine = [e for e in entries if label(e) == name]
            f, n = _formed_count(mine, results)
            b = _kept_count(mine, results)[1]
            detail.append(f"{name} {f}/{n}" + (f", {b} broke up" if b else ""))
        parts[0] += f" ({'; '.join(detail)})"
    parts.append(f"{broke} broke up once formed" if broke else "none broke up once formed")
    if label is None:
        worst = max(max(r.d[-1] for r in results[e.setting.key].values()) for e in entries)
        parts.append(f"worst d(10) {num(worst)} u")
    return Claim(claim, ", ".join(parts), _verdict(kept, total), said)


def first_formed(result: RunResult, shape: str) -> int | None:
    """The first period s (1-based) with d(s) <= ``FORMED`` of the diameter, or None."""
    limit = FORMED * diameter(shape)
    return next((s + 1 for s, d in enumerate(result.d)
                 if d is not None and math.isfinite(d) and d <= limit), None)  # fmt: skip


def holds_and_breaks(entries: Sequence[Entry], results: Results) -> dict[str, tuple[int, int, int]]:
    """Per beta strategy: (runs formed by s = 3, i.e. k = 250 rounded up to a period,
    and never broken up; runs that broke up once formed; runs)."""
    out = {}
    for e in entries:
        runs = list(results[e.setting.key].values())
        early = sum((first_formed(r, e.setting.shape) or 99) <= 3
                    and not broke_up(r, e.setting.shape) for r in runs)  # fmt: skip
        broke = sum(broke_up(r, e.setting.shape) for r in runs)
        out[e.label] = (early, broke, len(runs))
    return out


def paper_picture(counts: dict[str, tuple[int, int, int]]) -> str:
    """The verdict on "achievement-decrease holds, the other four form, then break up"."""
    ad = counts.get(METHOD2_BETA)
    others = [v for b, v in counts.items() if b != METHOD2_BETA]
    if ad is None or not others:
        return "not held"
    ad_holds = ad[0] == ad[2]
    others_break = sum(v[1] for v in others)
    total = sum(v[2] for v in others)
    if ad_holds and others_break == total:
        return "held"
    if ad[0] == 0 or others_break == 0:
        return "not held"
    return "partly"


def picture_text(counts: dict[str, tuple[int, int, int]]) -> str:
    return "; ".join(f"{b} formed by s = 3 and kept {v[0]}/{v[2]}, broke up {v[1]}/{v[2]}"
                     for b, v in counts.items())  # fmt: skip


def claims(plan: Plan, results: Results, paper: Published = PUBLISHED) -> list[Claim]:
    """One line per claim of the paper that the plan tests, with the paper's words."""
    out = []
    out.append(_formation_claim(
        "Method 1 (shared heading) forms every Fourier shape with N = 3, and none breaks up "
        "once formed", plan.groups["method1"], results,
        _said(paper, "scenarios", "shapes", "method1"),
    ))  # fmt: skip
    fourier = [s for s in FOURIER if f"method2-{s}" in plan.groups]
    m2 = [e for s in fourier for e in plan.groups[f"method2-{s}"]]
    runs = [(e, r) for e in m2 for r in results[e.setting.key].values()]
    lower = sum(r.d[-1] is not None and r.d[0] is not None and r.d[-1] < r.d[0] for _, r in runs)
    ok, total = _formed_count(m2, results)
    out.append(Claim(
        "Method 2 (no shared frame): d(10) is below d(1) under every beta strategy on every "
        "Fourier shape (N = 3)",
        f"{lower} of {len(runs)} runs with d(10) < d(1); {ok} of {total} formed",
        _verdict(lower, len(runs)), _said(paper, "method2"),
    ))  # fmt: skip
    f1 = plan.groups["method2-fourier1"]
    counts = holds_and_breaks(f1, results)
    out.append(Claim(
        "on fourier1 (Shape 1), achievement-decrease forms by k = 250 and keeps the formation, "
        "while the other strategies form it and then break up (the `matched` estimator)",
        picture_text(counts), paper_picture(counts), _said(paper, "holds", "breakdown", "shape1"),
    ))  # fmt: skip
    per_beta = {}
    for beta in dict.fromkeys(e.label for e in m2):
        per_beta[beta] = _formed_count([e for e in m2 if e.label == beta], results)
    medians = {
        b: statistics.median(
            r.d[-1] for e in m2 if e.label == b for r in results[e.setting.key].values()
        )
        for b in per_beta
    }
    best_count = max(v[0] for v in per_beta.values())
    best = [b for b, v in per_beta.items() if v[0] == best_count]
    ad = METHOD2_BETA
    ranked = sorted(per_beta, key=lambda b: (-per_beta[b][0], medians[b]))
    verdict = "held" if ranked[0] == ad else ("partly" if ad in best else "not held")
    out.append(Claim(
        "achievement-decrease is the best strategy of Method 2 (the most runs formed, "
        "then the lowest median d(10))",
        "runs formed, then median d(10) over shapes and seeds: "
        + ", ".join(f"{b} {per_beta[b][0]}/{per_beta[b][1]}, {num(medians[b])} u" for b in ranked),
        verdict, _said(paper, "robust"),
    ))  # fmt: skip
    late = {
        e.label: statistics.median(
            sum(r.rotations[len(r.rotations) // 2 :]) for r in results[e.setting.key].values()
        )
        for e in f1
    }
    order = sorted(late, key=late.get)
    verdict = (
        "held" if order[0] == ad and late[ad] < late[order[1]]
        else "partly" if late[ad] == late[order[0]] else "not held"
    )  # fmt: skip
    out.append(Claim(
        "achievement-decrease rotates the least once the formation stands",
        "median rotations of all agents in periods 6-10 on fourier1: "
        + ", ".join(f"{b} {num(late[b])}" for b in order),
        verdict, _said(paper, "rotation"),
    ))  # fmt: skip
    rows = {e.label: median_beta(results, e) for e in f1}
    if ad in rows:
        b = rows[ad]
        falls = b[0] is not None and b[-1] is not None and b[-1] < b[0]
        out.append(Claim(
            "achievement-decrease's per-period beta falls as the periods go on (fourier1)",
            f"median beta, period 1 -> 10: {num(b[0])} -> {num(b[-1])} (Table 3: 0.02 -> 0.001)",
            "held" if falls else "not held", _said(paper, "beta-decrease"),
        ))  # fmt: skip
    if "achievement-increase" in rows:
        b = rows["achievement-increase"]
        near = sum(v is not None and v >= 0.95 for v in b)
        out.append(Claim(
            "achievement-increase's per-period beta is 1 (0.95 or more) in every period "
            "(fourier1)",
            f"{near} of {len(b)} periods at 0.95 or more; median beta per period "
            + ", ".join(num(v) for v in b),
            _verdict(near, len(b)), _said(paper, "beta-one"),
        ))  # fmt: skip
    out.append(_formation_claim(
        "both methods form the square, the heart and the star, and none breaks up once "
        "formed", plan.groups["polygons"], results, _said(paper, "shapes", "polygons"),
        lambda e: e.label,
    ))  # fmt: skip
    agents = [e for e in plan.groups["agents"] if e.setting.alpha == 0.01]
    ns = sorted({e.setting.n for e in agents})
    harder, pairs = 0, []
    for m in (1, 2):
        mine = [e for n in ns for e in agents if e.setting.n == n and e.setting.method == m]
        ds = [statistics.median(final(results, e)) / diameter(e.setting.shape) for e in mine]
        harder += all(b >= a for a, b in zip(ds, ds[1:]))
        pairs.append(f"Method {m}: " + " -> ".join(f"{100 * d:.2g} %" for d in ds))
    ok, total = _formed_count(agents, results)
    out.append(Claim(
        f"forming gets harder with more agents (N = {', '.join(map(str, ns))}, alpha = 0.01): "
        "median d(10) as a share of the diameter grows with N, in both methods",
        "; ".join(pairs) + f"; {ok} of {total} runs formed",
        _verdict(harder, 2), _said(paper, "agents"),
    ))  # fmt: skip
    big = [e for e in plan.groups["agents"] if e.setting.alpha != 0.01]
    if big:
        n = big[0].setting.n
        pairs = []
        better = 0
        for e in big:
            low = next(
                x for x in agents if x.setting.n == n and x.setting.method == e.setting.method
            )
            d_low = statistics.median(final(results, low))
            d_high = statistics.median(final(results, e))
            better += d_high < d_low
            pairs.append(f"Method {e.setting.method}: {num(d_low)} u -> {num(d_high)} u")
        out.append(Claim(
            f"at N = {n} a larger gain alpha = 0.1 forms better than alpha = 0.01",
            "median d(10), alpha 0.01 -> 0.1: " + "; ".join(pairs),
            _verdict(better, len(big)), _said(paper, "alpha"),
        ))  # fmt: skip
        m2big = [e for e in big if e.setting.method == 2]
        if m2big:
            f, t = _formed_count(m2big, results)
            out.append(Claim(
                f"yet Method 2 at N = {n}, alpha = 0.1 does not form (d(10) above 5 % of the "
                "diameter)",
                f"{t - f} of {t} runs not formed; median d(10) "
                f"{num(statistics.median(final(results, m2big[0])))} u",
                _verdict(t - f, t), _said(paper, "alpha-m2"),
            ))  # fmt: skip
    return out


def median_beta(results: Results, entry: Entry) -> list[float | None]:
    """Per period, the median over seeds of the period's mean beta."""
    runs = list(results[entry.setting.key].values())
    periods = len(runs[0].beta or ())
    return [(band(r.beta[s] for r in runs) or (None,))[0] for s in range(periods)]


def sources_note(paper: Published = PUBLISHED) -> str:
    """Where the paper's words and numbers come from, and what of them stands here."""
    numbers = paper.given_numbers()
    beta = [r for r in paper.beta if given(r)]
    figures = sorted({n.source.where for n in paper.numbers if n.status == "absent"})
    text = [
        f"The paper is {ARXIV} ({URL}), read in full from its LaTeX source. Every claim "
        "below is quoted from it, with the section or table it stands in (sections as its "
        "LaTeX numbers them, its own label beside; LaTeX markup written as plain text).",
        f"{len(numbers)} of the paper's d(10) values and {len(beta)} of its per-period "
        "beta rows stand beside ours in the tables below.",
    ]
    if figures:
        text.append(
            "The paper gives its d(s) only as curves in its figures ("
            + ", ".join(figures)
            + "), whose images are not in its source: what those curves show is quoted from "
            "its text, and no d(10) of the paper is a number here."
        )
    return " ".join(text)


def project_default(key: str):
    """This project's default for a ``PaperSetting.project`` key."""
    kind, _, name = key.partition(":")
    if kind == "run":
        value = getattr(RunConfig(), name)
        return value if isinstance(value, str) else float(value)
    if kind == "beta":
        strategy, _, constant = name.partition(":")
        return float(getattr(create_beta(strategy), constant))
    if kind == "world":
        return tuple(float(v) + 0.0 for v in np.round(initial_positions(3, 15.0).mean(0), 12))
    if kind == "plan":
        agents = build_plan().groups["agents"]
        if name == "agents":
            return tuple(sorted({float(e.setting.n) for e in agents}))
        return max(e.setting.alpha for e in agents)
    if kind == "shapes":
        return "Table 2" if coefficients_match() else "differ from Table 2"
    if kind == "metric":
        return "least squares, then Nelder-Mead"
    raise PaperError(f"no project default {key!r}")


def coefficients_match(paper: dict = COEFFICIENTS) -> bool:
    """Whether the built-in fourier1..5 have Table 2's coefficients, to the table's digits."""
    return set(paper) <= set(FOURIER_COEFFICIENTS) and all(
        len(mine) == len(theirs) and all(abs(a - b) < 5e-3 for a, b in zip(mine, theirs))
        for name in paper
        for mine, theirs in zip(FOURIER_COEFFICIENTS[name], paper[name])
    )


def _setting_value(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, tuple):
        return "(" + ", ".join(num(v, 4) for v in value) + ")"
    return value if isinstance(value, str) else num(value, 4)


def settings_table(paper: Published = PUBLISHED) -> list[str]:
    """The paper's settings beside this project's defaults: equal or not, and why."""
    lines = [
        "| setting | the paper | its value | this project's default | equal | why / note |",
        "|---|---|---|---|---|---|",
    ]
    for s in paper.settings:
        mine = project_default(s.project)
        if s.value is None:
            equal = "not stated"
        elif isinstance(s.value, str) or isinstance(mine, str):
            equal = "yes" if s.value == mine else "no"
        else:
            a, b = np.atleast_1d(s.value), np.atleast_1d(mine)
            equal = "yes" if a.shape == b.shape and np.allclose(a, b, rtol=1e-9) else "no"
        pi = s.project == "run:frame_spread" and mine == math.pi
        shown = "pi" if pi else _setting_value(mine)
        lines.append(f"| {s.name} | {s.paper} ({s.source.where}) | {_setting_value(s.value)} | "
                     f"{shown} | {equal} | {s.why} |")  # fmt: skip
    return lines


def final(results: Results, entry: Entry) -> list[float]:
    return [r.d[-1] for r in results[entry.setting.key].values()]


def why_estimators() -> str:
    return (
        "The paper writes the estimate with the predecessor's current phase tau_{n(i)}(k); "
        "but the displacement d(k) = x_{n(i)}(k) - x_{n(i)}(k-1) that the agent sees was "
        "driven by the predecessor's command of step k-1, at phase tau_{n(i)}(k) - eta, so "
        "`paper` compares the motion with a tangent one step too far along the curve and "
        "mis-reads the predecessor's frame by that tangent's turn (large where the "
        "Fourier shapes bend sharply), while `matched` compares it with the tangent that "
        "produced it (docs/methods.md)."
    )


def study_claim(study: dict, paper: Published = PUBLISHED) -> Claim:
    """The verdict on the paper's cause of the breakups, from the estimator study."""
    outcomes = study["outcomes"]
    shown = [o for o in outcomes if o["picture"]]
    seeds = len(study["seeds"])
    names = ", ".join(f"`{o['estimator']}` (frames {o['frames']})" for o in shown)
    measured = (
        f"{len(shown)} of {len(outcomes)} readings, {seeds} seeds each, show it"
        + (f": {names}" if shown else "")
        + "; the breakups per strategy are in section 7"
    )
    return Claim(
        "some reading of Section 3.2 gives the picture of Section 4.2 on fourier1 "
        "(achievement-decrease holds, the others form, then break up) from the errors of "
        "the predecessor's estimated vector (the estimator study)",
        measured, "held" if shown else "not held", _said(paper, "cause"),
    )  # fmt: skip


def study_section(study: dict) -> list[str]:
    """Section 7's account of the estimator study (estimators/README.md has all of it)."""
    lines = [study["finding"], ""]
    head = "| reading | " + " | ".join(f"{b}: broke up" for b in BETAS)
    lines += [head + " | the paper's picture |", "|---|" + "---|" * (len(BETAS) + 1)]
    for o in study["outcomes"]:
        cells = [f"{o['per_beta'][b]['broke_up']}/{o['per_beta'][b]['runs']}" for b in BETAS]
        lines.append(f"| `{o['estimator']}`, frames {o['frames']} | " + " | ".join(cells)
                     + f" | {'**yes**' if o['picture'] else 'no'} |")  # fmt: skip
    lines += [
        "",
        f"From `{study['command']}` ({study['date']}, commit `{study['commit']}`); its "
        "d(s) curves, and its beta rows beside Table 3, are in "
        "[estimators/README.md](estimators/README.md)."
        + (f" ({study['note']}.)" if study.get("note") else ""),
    ]
    return lines


@dataclass(frozen=True)
class Context:
    """What the report says of how it was made."""

    command: str
    date: str
    commit: str
    machine: str
    wall: float
    cpu: float
    warm: float
    workers: int
    runs: int
    noise: str | None  # the sensor-noise study's output, None if it does not exist
    noise_command: str
    bus: list[tuple[str, list, list]] | None  # (label, in-process d, bus d)
    bus_seconds: float = 0.0
    study: dict | None = None  # the estimator study's results.json, None if not run


def _figure(name: str, alt: str) -> str:
    return f"![{alt}]({name})"


def compose(plan: Plan, results: Results, ctx: Context, paper: Published = PUBLISHED) -> str:
    """The text of report/README.md; ``paper``: the paper's claims and numbers beside ours."""
    seeds = len(plan.seeds)
    out: list[str] = []
    add = out.append
    add("# Reproducing the paper")
    add("")
    add(
        'Fujioka, Ogura and Wakamiya, "Cyclic Pursuit Formation Control for Arbitrary '
        f'Desired Shapes" ({ARXIV}, {URL}): each of its experiments (Method 1, and Method 2 '
        "with each beta strategy, on fourier1 to fourier5; N = 5, 10 and 30; alpha 0.01 "
        "and 0.1 at N = 30; the square, heart and star; the per-period average of beta), "
        f"rerun on the in-process runner (deterministic, lockstep) with {seeds} seeds per setting "
        f"({', '.join(map(str, plan.seeds))}), scored by the project's evaluator "
        "(`recorder.evaluate.metric.evaluate_log`, resample 1, effort 1). Every curve is the "
        "median over the seeds with a band from the smallest to the largest, so that a trend can "
        "be told from luck."
    )
    add("")
    if plan.quick:
        add("**This is a `--quick` report: a small subset of the settings, for CI.**")
        add("")
    add(f"- generated by `{ctx.command}` on {ctx.date}, commit `{ctx.commit}`")
    add(f"- machine: {ctx.machine}")
    add(
        f"- {ctx.runs} runs of {plan.steps} steps over {ctx.workers} worker processes: "
        f"{ctx.wall:.0f} s wall, {ctx.cpu:.0f} s CPU (numba warm-up {ctx.warm:.1f} s)"
        + (f"; the bus runs {ctx.bus_seconds:.0f} s more" if ctx.bus else "")
    )
    add(
        f"- d(s) is in u, the unit of the positions; a formed shape is the desired one "
        f"enlarged about 1/eta = 100 times (e ~ 100). A run counts as *formed* when "
        f"d(10) <= {FORMED:.0%} of the diameter of the enlarged shape "
        f"({', '.join(f'{s} {diameter(s):.0f} u' for s in ('fourier1', 'square'))}, ...). "
        "At resample 1 the metric has a floor of about half a step (docs/methods.md), "
        "10 u on fourier1."
    )
    add(
        "- Method 1 draws nothing at random: its seed sets only the body frames psi_i, "
        "which it knows and undoes, so its seeds agree to rounding and its band is a line."
    )
    add("- `results.json` beside this page holds every number of every run.")
    add("")
    add("## Summary: the paper's claims")
    add("")
    add(sources_note(paper))
    add("")
    add("The paper's claims that this report tests, each in the paper's words:")
    add("")
    for c in paper.claims:
        add(f"- *{c.key}*: {c.text()}")
    add("")
    add("| the paper's claim | tested here as | measured | verdict |")
    add("|---|---|---|---|")
    found = claims(plan, results, paper)
    if ctx.study is not None:
        found.append(study_claim(ctx.study, paper))
    for c in found:
        add(f"| {c.said} | {c.claim} | {c.measured} | **{c.verdict}** |")
    add("")
    add(
        "*Broke up*: after the first period with d(s) <= "
        f"{FORMED:.0%} of the diameter, a later d(s) above {BROKEN:.0%} of it."
    )
    add("")
    missed = [c for c in found if c.verdict != "held"]
    if missed:
        add(
            "Where a claim is *partly* or *not held*, its measured column names the settings "
            "that missed, and the sections below show their curves over all seeds. "
            "The verdicts rest on a threshold (d(10) at most 5 % of the formation's "
            "diameter) and on 10 periods: a run still converging at s = 10 counts as not "
            "formed."
        )
        add("")
        near = []
        for entries in plan.groups.values():
            for e in entries:
                limit = FORMED * diameter(e.setting.shape)
                d10 = statistics.median(final(results, e))
                if limit < d10 <= 1.25 * limit and e.setting.key not in {k for k, *_ in near}:
                    near.append((e.setting.key, e.label, d10, limit))
        if near:
            add(
                "Close to the threshold (median d(10) within 25 % above it, so the verdict "
                "is the threshold's as much as the run's): "
                + "; ".join(f"{key} {num(d)} u against {num(lim)} u" for key, _, d, lim in near)
                + "."
            )
            add("")
    add("What the paper says that this report does not test:")
    add("")
    for u in paper.untested:
        add(f"- *{u.claim.key}*: {u.claim.text()}; untested: {u.why}")
    add("")
    add("### The paper's settings beside this project's defaults")
    add("")
    out.extend(settings_table(paper))
    add("")
    add(
        f"The Fourier coefficients of {COEFFICIENTS_SOURCE.cite()} "
        + ("are those of the built-in shapes fourier1 to fourier5 (agents/shapes.py), "
           "digit for digit." if coefficients_match() else
           "DIFFER from the built-in shapes of agents/shapes.py.")
    )  # fmt: skip
    add("")
    add("## 1. The desired shapes")
    add("")
    add(_figure("shapes.png", "desired shapes"))
    add("")
    add("## 2. Trajectory snapshots on fourier1 (seed 0)")
    add("")
    add(
        "Each rover's last 30 positions at k = 0, 100, 250, 500, 750 and 999, with the "
        "desired shape under the similarity the evaluator fitted for that period (dashed)."
    )
    add("")
    add(_figure("trajectories.png", "trajectory snapshots"))
    add("")
    add("## 3. d(s) against the period, N = 3")
    add("")
    add("### Method 1")
    add("")
    add(_figure("ds_method1.png", "d(s), Method 1"))
    add("")
    out.extend(d_table(plan.groups["method1"], results, "shape", paper))
    add("")
    add("### Method 2, each beta strategy")
    add("")
    add(_figure("ds_method2.png", "d(s), Method 2"))
    add("")
    for shape in FOURIER:
        group = plan.groups.get(f"method2-{shape}")
        if group:
            add(f"**{shape}**")
            add("")
            out.extend(d_table(group, results, "beta", paper))
            add("")
    add("## 4. Per-period average of beta, Method 2 on fourier1")
    add("")
    add(
        f"The mean of beta_i(k) over the agents and the steps of each period (steps with an "
        f"estimate), median over {seeds} seeds. " + beta_note(plan, paper)
    )
    add("")
    out.extend(beta_table(plan, results, paper))
    add("")
    add("Rotations (all agents, median over seeds) per period:")
    add("")
    out.extend(rotation_table(plan, results))
    add("")
    add("## 5. More agents, and alpha at the largest N")
    add("")
    add(f"Method 2 with {METHOD2_BETA}, fourier1.")
    add("")
    add(_figure("ds_agents.png", "d(s) against N"))
    add("")
    out.extend(d_table(plan.groups["agents"], results, paper=paper))
    add("")
    add("## 6. Square, heart, star")
    add("")
    add(f"N = 3, Method 2 with {METHOD2_BETA}.")
    add("")
    add(_figure("ds_polygons.png", "d(s), polygons"))
    add("")
    out.extend(d_table(plan.groups["polygons"], results, paper=paper))
    add("")
    add("## 7. Method 2: the paper's estimator beside the matched one, and the study")
    add("")
    add(_figure("ds_estimator.png", "d(s), estimators"))
    add("")
    out.extend(d_table(plan.groups["estimator"], results))
    add("")
    add(why_estimators())
    add("")
    add("### The estimator study")
    add("")
    if ctx.study is None:
        add("Not run for this report: `python deploy/estimator_study.py --out "
            "<report>/estimators` writes it, and this page quotes it.")  # fmt: skip
    else:
        out.extend(study_section(ctx.study))
    add("")
    add("## 8. Beyond the paper")
    add("")
    add(
        "d(10) against the number of agents, the gain alpha (N = 3), and the links' "
        "dropout and latency (N = 3, both directions of every agent's link, lockstep: a "
        "step is dt = 0.05 s, so 0.1 s of latency is 2 steps). fourier1; Method 2 with "
        f"{METHOD2_BETA}."
    )
    add("")
    add(_figure("sweeps.png", "sweeps"))
    add("")
    for name, title in (
        ("sweep-n", "N"), ("sweep-alpha", "alpha"), ("sweep-dropout", "dropout"),
        ("sweep-latency", "latency (s)"),
    ):  # fmt: skip
        add(f"**d(10) against {title}** (median [min, max])")
        add("")
        entries = plan.groups[name]
        xs = list(dict.fromkeys(e.x for e in entries))
        labels = list(dict.fromkeys(e.label for e in entries))
        add(f"| {title} | " + " | ".join(labels) + " |")
        add("|---|" + "---|" * len(labels))
        for x in xs:
            cells = [
                spread(final(results, e)) for lab in labels for e in entries
                if e.x == x and e.label == lab
            ]  # fmt: skip
            add(f"| {x:g} | " + " | ".join(cells) + " |")
        add("")
    add("### Sensor noise")
    add("")
    for c in paper.future:
        if c.key == "noise":
            add(f"Beyond the paper, which leaves noise to later work: {c.text()}.")
            add("")
    if ctx.noise is None:
        add(
            "Missing: `benchmarks/noise_study.py` (rovers with noisy sensors) does not "
            "exist on this checkout yet; rerun the report once it does."
        )
    else:
        add(f"The output of `{ctx.noise_command}` (Markdown, as it prints it):")
        add("")
        add(ctx.noise.rstrip())
    add("")
    if ctx.bus:
        add("## Over the bus")
        add("")
        add(
            "The same configurations (seed 0) run as a multi-process swarm over Zenoh "
            "(`deploy.swarm.run_swarm`, lockstep), scored the same way. In lockstep the two "
            "runners give the same trajectories, bit for bit."
        )
        add("")
        add(_figure("bus.png", "bus vs in-process"))
        add("")
        add("| setting | d(10) in process | d(10) over the bus | largest difference of d(s) |")
        add("|---|---|---|---|")
        for label, inproc, bus in ctx.bus:
            diff = max(
                (abs(a - b) for a, b in zip(inproc, bus) if a is not None and b is not None),
                default=math.nan,
            )
            add(f"| {label} | {num(inproc[-1], 6)} | {num(bus[-1], 6)} | {diff:.3g} |")
        add("")
    add("## Reproduce")
    add("")
    add("```")
    add("python deploy/estimator_study.py --out report/estimators  # section 7's study, first")
    add("python deploy/reproduce_paper.py --out report --bus       # this page (quotes the study)")
    add("python deploy/reproduce_paper.py --out /tmp/r --quick     # a small subset (CI)")
    add("```")
    add("")
    return "\n".join(out)


__all__ = [
    "BETAS", "POLYGONS", "Claim", "beta_note", "beta_table", "broke_up", "claims", "compose",
    "d_table", "first_formed", "median_beta", "paper_cell", "settings_table", "sources_note",
    "study_claim", "study_section",
]  # fmt: skip
