"""What the paper itself says: its claims, its tables and its settings, each with a source.

Fujioka, Ogura and Wakamiya, "Cyclic Pursuit Formation Control for Arbitrary Desired
Shapes", arXiv 2403.17417v1 (https://arxiv.org/html/2403.17417v1), read in full from its
LaTeX source: its text, equations, the section "Simulation Settings" and its three
tables. The source has no figure images, so the paper's d(s) curves exist only as its
text describes them: no d(10) of the paper is a number here (``status="absent"``, with
the figure that holds it). Quotations are verbatim but for the LaTeX markup, written as
plain text (``$k=250$`` as ``k=250``, ``Shape~1`` as ``Shape 1``), and ``[...]`` where
words are left out. Sections are numbered as the paper's LaTeX numbers them, with the
paper's own label beside (``Section 4.2 (subsc:qualitative)``); its tables are Table 1
(``tab:beta_method_name``), Table 2 (``tab:coefficient``) and Table 3 (``tab:beta``).
The report (``deploy.paper.report``) puts these beside its own measurements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from deploy.paper import PaperError

ARXIV = "arXiv 2403.17417v1"
URL = "https://arxiv.org/html/2403.17417v1"
PERIODS = 10  # the paper's K = 1000 steps at eta = 0.01

# stated: the paper's text or a table gives the number; figure: read off a plot;
# absent: the paper gives none there; not reached: the paper's body was not read.
Status = Literal["stated", "figure", "absent", "not reached"]
STATUSES: tuple[str, ...] = ("stated", "figure", "absent", "not reached")


@dataclass(frozen=True)
class Source:
    """Where a claim, number or setting comes from."""

    document: str  # "arXiv 2403.17417v1", or a summary of it
    where: str  # "Abstract", "Section 5.2", "Table 3", "Fig. 7"
    url: str
    own_words: bool  # the paper's own text (True) or a third party's account of it

    def cite(self) -> str:
        """``arXiv 2403.17417v1, Abstract``; a summary's ends ``; not the paper's words``."""
        text = f"{self.document}, {self.where}"
        return text if self.own_words else f"{text}; not the paper's words"


def _at(where: str) -> Source:
    return Source(ARXIV, where, URL, own_words=True)


ABSTRACT = _at("Abstract")
METHOD2 = _at("Section 3.2 (subsc:method2)")
SETTINGS_SECTION = _at("Section 4.1 (subsc:sim_settings)")
QUALITATIVE = _at("Section 4.2 (subsc:qualitative)")
METRIC = _at("Section 4.3.1 (subsc:minimize_Frechet)")
RESULTS = _at("Section 4.3.2 (Simulation Results)")
AGENTS = _at("Section 4.4 (subsc:varying_N)")
OTHER_SHAPES = _at("Section 4.5 (subsc:other_shape)")
CONCLUSION = _at("Section 5 (sc:conclusion)")
TABLE_COEFFICIENTS = _at("Table 2 (tab:coefficient)")
TABLE_BETA = _at("Table 3 (tab:beta)")


@dataclass(frozen=True)
class PaperClaim:
    """A claim of the paper, briefly, in the words of its source."""

    key: str
    words: str  # at most a sentence; quoted verbatim when ``quoted``
    quoted: bool
    source: Source

    def text(self) -> str:
        """The claim with its source, e.g. ``"..." (arXiv 2403.17417v1, Abstract)``."""
        words = f'"{self.words}"' if self.quoted else self.words
        return f"{words} ({self.source.cite()})"


def _q(key: str, words: str, source: Source) -> PaperClaim:
    return PaperClaim(key, words, True, source)


CLAIMS: tuple[PaperClaim, ...] = (
    _q("scenarios", "We present two scenarios concerning the information available to agents "
       "and devise formation control methods tailored to each scenario.", ABSTRACT),
    _q("shapes", "we demonstrate the efficacy of our proposed method in forming multiple "
       "shapes, including those represented as Fourier series", ABSTRACT),
    _q("method1", "for all five shapes, the average Fréchet distance of the agents decreases "
       "over time, eventually reaching and maintaining a small value as the period "
       "progresses", RESULTS),
    _q("method2", "Across all methods and shapes, it is evident that the metric consistently "
       "decreases compared to the initial period s=1", RESULTS),
    _q("holds", "in this method, the formation is nearly attained by k=250, and it remains "
       "stable thereafter", QUALITATIVE),
    _q("breakdown", "in the other four methods, although the formation initially seems to be "
       "achieved, significant breakdowns occur afterward", QUALITATIVE),
    _q("shape1", "This phenomenon is most pronounced in Shape 1, where all methods, except "
       "for the Achievement--decrease, experience a notable increase in the metric", RESULTS),
    _q("cause", "The observed phenomenon, peculiar to Method 2, is attributed to the "
       "approximation error of the vector v_{n(i)1}(k)", QUALITATIVE),
    _q("robust", "Method 2, particularly the Achievement-decrease approach, exhibited "
       "superior performance", CONCLUSION),
    _q("rotation", "by reducing the probability of coordinate system rotations once the "
       "formation was achieved", CONCLUSION),
    _q("beta-decrease", "the Achievement--decrease method, exhibiting the smallest metric, "
       "demonstrates a decreasing trend in the magnitude of the probability β as the "
       "cycles progress", RESULTS),
    _q("beta-one", "the Achievement--increase method maintains a constant probability β "
       "value of 1 throughout", RESULTS),
    _q("agents", "as the number of agents increases, achieving the formation becomes more "
       "challenging", AGENTS),
    _q("alpha", "In both methods, it can be observed that the metric is smaller when "
       "α=0.1.", AGENTS),
    _q("alpha-m2", "particularly for Method 2, the metric is not sufficiently small", AGENTS),
    _q("polygons", "it is suggested that in both methods, the formation of three additional "
       "shapes was successfully achieved", OTHER_SHAPES),
)  # fmt: skip


@dataclass(frozen=True)
class Untested:
    """Something the paper says that the report does not test, and why not."""

    claim: PaperClaim
    why: str


UNTESTED: tuple[Untested, ...] = (
    Untested(_q("circle", "This assumption is feasible using conventional cyclic pursuit "
                "methods.", _at("Section 3 (sc:method)")),
             "every run here starts on the circle; none reaches it by pursuit first"),
    Untested(_q("below-0.1", "Additionally, maintaining the probability below 0.1 at all "
                "times is deemed favorable.", RESULTS),
             "no run here holds beta at levels other than the paper's strategies"),
    Untested(_q("ai-like-others", "no significant difference in formation achievement is "
                "observed compared to the other three methods", RESULTS),
             "the estimator study counts achievement-increase's breakups beside the others' "
             "(section 7), but no verdict line compares them"),
    Untested(_q("v2-small", "In scenarios with numerous agents, predecessor positions are "
                "relatively closer, reducing the magnitude of the term v_{i2}.", AGENTS),
             "the runs log no |v_i2|; only alpha's effect at N = 30 is tested"),
    Untested(_q("genetic", "the use of a genetic algorithm enabled us to approximately "
                "compute the metric with a certain level of efficiency", METRIC),
             "d(s) here is minimised by least squares and Nelder-Mead "
             "(benchmarks/bench_evaluator.py compares a genetic algorithm, not this report)"),
    Untested(_q("complex", "formations of more complex shapes, including angles and "
                "intersections, can also be accomplished", OTHER_SHAPES),
             "only the square, the heart and the star are run"),
    Untested(_q("collisions", "the two proposed methods do not take into consideration "
                "collisions between agents", OTHER_SHAPES),
             "no collision is counted here (the rovers are points)"),
)  # fmt: skip


# What the paper leaves open: no verdict, but the report's beyond-the-paper sections say so.
FUTURE: tuple[PaperClaim, ...] = (
    _q("noise", "examining the method's robustness against noise", CONCLUSION),
)


@dataclass(frozen=True)
class Number:
    """A number of the paper for one setting of the report, with where it comes from."""

    setting: str  # the report's ``Setting.key``, e.g. ``m1-fourier1-N3-a0.01``
    quantity: str  # ``d(10)``, or ``beta(s)`` for the per-period average of beta
    value: float | None  # None unless ``status`` is stated or figure
    status: Status
    source: Source
    note: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise PaperError(f"{self.setting}: status {self.status!r} is not one of {STATUSES}")
        if (self.value is not None) != (self.status in ("stated", "figure")):
            raise PaperError(f"{self.setting} {self.quantity}: a value needs status stated or "
                             f"figure, and only those carry one")  # fmt: skip


@dataclass(frozen=True)
class BetaRow:
    """The paper's per-period average of beta for one strategy, Method 2 on fourier1."""

    strategy: str
    values: tuple[float | None, ...]  # periods 1..10; None where not given
    status: Status
    source: Source

    def __post_init__(self) -> None:
        if len(self.values) != PERIODS:
            raise PaperError(f"beta {self.strategy}: {len(self.values)} periods, not {PERIODS}")
        if self.status not in STATUSES:
            raise PaperError(f"beta {self.strategy}: status {self.status!r}")
        has_values = any(v is not None for v in self.values)
        if has_values != (self.status in ("stated", "figure")):
            raise PaperError(f"beta {self.strategy}: values need status stated or figure")


Value = float | tuple[float, ...] | str | None


@dataclass(frozen=True)
class PaperSetting:
    """A setting of the paper's simulations: its words, its value, and which of this
    project's defaults it is compared with (``project``: a name the report resolves,
    ``run:<RunConfig field>``, ``beta:<strategy>:<constant>``, ``plan:<what>``, ...)."""

    name: str
    paper: str  # the paper's words for it, brief
    value: Value  # the paper's value, comparable with the project's; None: none stated
    status: Status
    source: Source
    project: str
    why: str = ""  # where the project differs, or the paper gives no value: why

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise PaperError(f"setting {self.name}: status {self.status!r}")
        if (self.value is not None) != (self.status in ("stated", "figure")):
            raise PaperError(f"setting {self.name}: a value needs status stated, and only "
                             "that carries one")  # fmt: skip


_STRATEGIES = ("constant", "time-decrease", "time-increase", "achievement-decrease",
               "achievement-increase")  # fmt: skip
_FOURIER = ("fourier1", "fourier2", "fourier3", "fourier4", "fourier5")

# Table 2 (tab:coefficient): c_{x0..x6} and c_{y0..y6} of Eq. (fourier) for shapes 1-5,
# gamma(t) = c0 + c1 sin(2 pi t) + c2 cos(2 pi t) + c3 sin(4 pi t) + c4 cos(4 pi t) + ...
COEFFICIENTS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "fourier1": ((0, 1, 0.76, 0.42, 0.26, 0.51, 0.40), (0, 0.30, 1, 0.58, 0.45, 0.50, 0.91)),
    "fourier2": ((0, 1, 0.85, 0.76, 0.26, 0.50, 0.45), (0, 0.79, 1, 0.03, 0.94, 0.43, 0.84)),
    "fourier3": ((0, 1, 0.95, 0.06, 0.08, 0.84, 0.74), (0, 0.31, 1, 0.61, 0.61, 0.16, 0.58)),
    "fourier4": ((0, 1, 0.54, 0.37, 0.60, 0.63, 0.07), (0, 0.84, 1, 0.23, 0.26, 0.47, 0.99)),
    "fourier5": ((0, 1, 0.10, 0.40, 0.15, 0.07, 0.40), (0, 0.80, 1, 0.22, 0.77, 0.28, 0.54)),
}
COEFFICIENTS_SOURCE = TABLE_COEFFICIENTS

# Table 3 (tab:beta): the per-period average of beta, Method 2 on Shape 1 (fourier1).
BETA: tuple[BetaRow, ...] = tuple(
    BetaRow(name, values, "stated", TABLE_BETA)
    for name, values in (
        ("constant", (0.1,) * PERIODS),
        ("time-decrease", (0.1, 0.09, 0.08, 0.07, 0.06, 0.05, 0.04, 0.03, 0.02, 0.01)),
        ("time-increase", (0.1, 0.11, 0.12, 0.13, 0.14, 0.15, 0.16, 0.17, 0.18, 0.19)),
        ("achievement-decrease", (0.02, 0.004, 0.002) + (1e-3,) * 7),
        ("achievement-increase", (1.0,) * PERIODS),
    )
)


def _figure(key: str, label: str) -> Number:
    return Number(
        key,
        "d(10)",
        None,
        "absent",
        _at(label),
        "the paper's d(s) are only in its figures, whose images its source lacks",
    )


NUMBERS: tuple[Number, ...] = (
    *(_figure(f"m1-{s}-N3-a0.01", "Fig. 10 (fig:frechet_method1)") for s in _FOURIER),
    *(_figure(f"m2-{s}-N3-{b}-a0.01", "Fig. 11 (fig:frechet_method2)")
      for s in _FOURIER for b in _STRATEGIES),
    *(_figure(f"m{m}-fourier1-N{n}{'-achievement-decrease' if m == 2 else ''}-a{a:g}",
              "Fig. 12 (fig:frechet_N)" if a == 0.01 else "Fig. 13 (fig:frechet_N-alpha)")
      for n, a in ((5, 0.01), (10, 0.01), (30, 0.01), (30, 0.1)) for m in (1, 2)),
    *(_figure(f"m{m}-{s}-N3{'-achievement-decrease' if m == 2 else ''}-a0.01",
              "Fig. 15 (fig:frechet_hatten)")
      for s in ("square", "heart", "star") for m in (1, 2)),
)  # fmt: skip


def _set(name: str, paper: str, value: Value, project: str, source: Source = SETTINGS_SECTION,
         why: str = "") -> PaperSetting:  # fmt: skip
    status: Status = "absent" if value is None else "stated"
    return PaperSetting(name, paper, value, status, source, project, why)


# Every setting of Section 4.1 (subsc:sim_settings), and the few the paper states elsewhere.
SETTINGS: tuple[PaperSetting, ...] = (
    _set("initial circle: centre", "the origin", (0.0, 0.0), "world:centre"),
    _set("initial circle: radius", "15", 15.0, "run:radius"),
    _set("N (Sections 4.2, 4.3, 4.5)", "3 agents", 3.0, "run:n_agents"),
    _set("N (Section 4.4)", "5 to 30 agents; N = 5, 10 and 30 (Fig. 12)", (5.0, 10.0, 30.0),
         "plan:agents"),
    _set("eta (Eq. tau_update)", "0.01", 0.01, "run:eta"),
    _set("alpha (Eq. v_i2)", "0.01", 0.01, "run:alpha"),
    _set("alpha beside it at N = 30", "alpha = 0.1", 0.1, "plan:alpha", AGENTS),
    _set("steps K", "capped at 1000", 1000.0, "run:steps"),
    _set("Constant: beta", "initialized to 0.1", 0.1, "beta:constant:value"),
    _set("Time-decrease: start", "0.1 at k = 0", 0.1, "beta:time-decrease:start"),
    _set("Time-decrease: step", "decreases by 0.01", 0.01, "beta:time-decrease:slope"),
    _set("Time-decrease: every", "every 100 steps", 100.0, "beta:time-decrease:every"),
    _set("Time-increase: start", "0.1 at k = 0", 0.1, "beta:time-increase:start"),
    _set("Time-increase: step", "increases by 0.01", 0.01, "beta:time-increase:slope"),
    _set("Time-increase: every", "every 100 steps", 100.0, "beta:time-increase:every"),
    _set("Achievement-decrease: c_d (Eq. Ad)", "(10 pi)^-1", 1.0 / (10.0 * math.pi),
         "beta:achievement-decrease:gain"),
    _set("Achievement-decrease: start", "begins at 0.01", 0.01,
         "beta:achievement-decrease:initial",
         why="used until the agent's first estimate (k = 0 only, when every reading has one)"),
    _set("Achievement-increase: c_i (Eq. Ai)", "0.01 pi", 0.01 * math.pi,
         "beta:achievement-increase:gain"),
    _set("Achievement-increase: start", "initialized at 0.1", 0.1,
         "beta:achievement-increase:initial",
         why="used until the agent's first estimate (k = 0 only, when every reading has one)"),
    _set("Fourier coefficients", "Table 2", "Table 2", "shapes:fourier", TABLE_COEFFICIENTS),
    _set("Method 2: the tangent its estimate compares with", "tau_{n(i)}(k) (Eq. theta_ni)",
         "paper", "run:estimator", METHOD2,
         why="the printed phase is one step ahead of the move it is compared with, and no "
         "formation holds with it here; `matched` takes the phase that made the move "
         "(section 7, docs/methods.md)"),
    _set("agents' frames at k = 0", "not stated (A5: each agent knows its orientation "
         "phi_i(0) at k = 0)", None, "run:frame_spread", _at("Section 2 (sc:statement)"),
         why="the project draws each frame psi_i uniformly in [-pi, pi), the hardest case; "
         "the estimator study also runs them aligned (frame_spread 0)"),
    _set("d(s) minimiser", "a genetic algorithm", "genetic algorithm", "metric:minimiser",
         METRIC, why="deterministic and reproducible: a least-squares start, then Nelder-Mead "
         "with restarts (docs/methods.md); benchmarks/bench_evaluator.py compares the two"),
)  # fmt: skip


@dataclass(frozen=True)
class Published:
    """The paper's claims, numbers and settings; the report reads them from here."""

    claims: tuple[PaperClaim, ...] = CLAIMS
    future: tuple[PaperClaim, ...] = FUTURE
    numbers: tuple[Number, ...] = NUMBERS
    beta: tuple[BetaRow, ...] = BETA
    settings: tuple[PaperSetting, ...] = SETTINGS
    untested: tuple[Untested, ...] = UNTESTED

    def claim(self, key: str) -> PaperClaim:
        """The claim named ``key``."""
        for c in self.claims:
            if c.key == key:
                return c
        names = ", ".join(c.key for c in self.claims)
        raise PaperError(f"no claim {key!r} of the paper; its claims are {names}")

    def number(self, setting: str) -> Number | None:
        """The paper's d(10) entry for ``setting`` (a report key); None if it has none."""
        return next(
            (n for n in self.numbers if n.setting == setting and n.quantity == "d(10)"), None
        )

    def beta_row(self, strategy: str) -> BetaRow | None:
        return next((r for r in self.beta if r.strategy == strategy), None)

    def given_numbers(self) -> list[Number]:
        return [n for n in self.numbers if given(n)]


def given(entry: Number | BetaRow | None) -> bool:
    """Whether ``entry`` carries the paper's value (stated, or read off a figure)."""
    return entry is not None and entry.status in ("stated", "figure")


PUBLISHED = Published()


__all__ = [
    "ARXIV", "BETA", "CLAIMS", "COEFFICIENTS", "FUTURE", "NUMBERS", "PUBLISHED", "SETTINGS",
    "UNTESTED", "URL", "BetaRow", "Number", "PaperClaim", "PaperSetting", "Published",
    "Source", "Untested", "given",
]  # fmt: skip
