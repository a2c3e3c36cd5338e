"""The paper's own claims and numbers (deploy/paper/published.py) beside the report's."""

from dataclasses import replace

import pytest

from agents.shapes import FOURIER_COEFFICIENTS
from deploy.paper import PaperError
from deploy.paper.experiments import BETAS, build_plan
from deploy.paper.published import (
    ABSTRACT,
    ARXIV,
    COEFFICIENTS,
    PERIODS,
    PUBLISHED,
    URL,
    BetaRow,
    Number,
    PaperClaim,
    PaperSetting,
    Source,
)
from deploy.paper.report import (
    Context,
    beta_note,
    beta_table,
    broke_up,
    claims,
    coefficients_match,
    compose,
    d_table,
    diameter,
    settings_table,
    study_claim,
)
from deploy.paper.runner import RunResult

TABLE2 = Source(ARXIV, "Table 2", URL, own_words=True)
FORMING = (0.2, 0.1, 0.04, 0.03, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02)  # of the diameter


# The paper's Table 3 (tab:beta) and Table 2 (tab:coefficient), as printed in its LaTeX.
TAB_BETA = {
    "constant": "0.1 0.1 0.1 0.1 0.1 0.1 0.1 0.1 0.1 0.1",
    "time-decrease": "0.1 0.09 0.08 0.07 0.06 0.05 0.04 0.03 0.02 0.01",
    "time-increase": "0.1 0.11 0.12 0.13 0.14 0.15 0.16 0.17 0.18 0.19",
    "achievement-decrease": "0.02 0.004 0.002 1e-3 1e-3 1e-3 1e-3 1e-3 1e-3 1e-3",
    "achievement-increase": "1 1 1 1 1 1 1 1 1 1",
}
TAB_COEFFICIENT_X = """
c_x0 0 0 0 0 0
c_x1 1 1 1 1 1
c_x2 0.76 0.85 0.95 0.54 0.10
c_x3 0.42 0.76 0.06 0.37 0.40
c_x4 0.26 0.26 0.08 0.60 0.15
c_x5 0.51 0.50 0.84 0.63 0.07
c_x6 0.40 0.45 0.74 0.07 0.40
"""
TAB_COEFFICIENT_Y = """
c_y0 0 0 0 0 0
c_y1 0.30 0.79 0.31 0.84 0.80
c_y2 1 1 1 1 1
c_y3 0.58 0.03 0.61 0.23 0.22
c_y4 0.45 0.94 0.61 0.26 0.77
c_y5 0.50 0.43 0.16 0.47 0.28
c_y6 0.91 0.84 0.58 0.99 0.54
"""
# Section 4.1 (subsc:sim_settings), and alpha = 0.1 of Section 4.4 (subsc:varying_N).
SIM_SETTINGS = {
    "world:centre": (0.0, 0.0), "run:radius": 15.0, "run:n_agents": 3.0,
    "plan:agents": (5.0, 10.0, 30.0), "run:eta": 0.01, "run:alpha": 0.01,
    "plan:alpha": 0.1, "run:steps": 1000.0, "beta:constant:value": 0.1,
    "beta:time-decrease:start": 0.1, "beta:time-decrease:slope": 0.01,
    "beta:time-decrease:every": 100.0, "beta:time-increase:start": 0.1,
    "beta:time-increase:slope": 0.01, "beta:time-increase:every": 100.0,
    "beta:achievement-decrease:gain": 1 / (10 * 3.141592653589793),
    "beta:achievement-decrease:initial": 0.01,
    "beta:achievement-increase:gain": 0.01 * 3.141592653589793,
    "beta:achievement-increase:initial": 0.1,
}  # fmt: skip


def _columns(table: str) -> list[tuple[float, ...]]:
    rows = [[float(v) for v in line.split()[1:]] for line in table.strip().splitlines()]
    return [tuple(row[j] for row in rows) for j in range(5)]


def test_published_holds_the_papers_beta_table():
    assert [r.strategy for r in PUBLISHED.beta] == list(TAB_BETA)
    for row in PUBLISHED.beta:
        assert row.status == "stated" and row.source.where == "Table 3 (tab:beta)"
        assert row.values == tuple(float(v) for v in TAB_BETA[row.strategy].split())


def test_published_holds_table_2_and_it_is_the_builtin_shapes():
    xs, ys = _columns(TAB_COEFFICIENT_X), _columns(TAB_COEFFICIENT_Y)
    assert list(COEFFICIENTS) == [f"fourier{j}" for j in range(1, 6)]
    for j, name in enumerate(COEFFICIENTS):
        assert COEFFICIENTS[name] == (xs[j], ys[j])
        assert FOURIER_COEFFICIENTS[name] == (xs[j], ys[j])  # agents/shapes.py's, exactly
    assert coefficients_match()
    changed = {**COEFFICIENTS, "fourier3": (xs[2], ys[2][:-1] + (0.6,))}
    assert not coefficients_match(changed)


def test_published_holds_every_simulation_setting_and_the_table_compares_them():
    by_key = {s.project: s for s in PUBLISHED.settings}
    for key, value in SIM_SETTINGS.items():
        assert by_key[key].status == "stated"
        assert by_key[key].value == pytest.approx(value), key
        assert by_key[key].source.document == ARXIV
    lines = settings_table()
    assert len(lines) == 2 + len(PUBLISHED.settings)
    equal = {line.split(" | ")[0].lstrip("| "): line.split(" | ")[4] for line in lines[2:]}
    assert all(equal[s.name] == "yes" for s in PUBLISHED.settings if s.project in SIM_SETTINGS)
    assert equal["Fourier coefficients"] == "yes"
    assert equal["agents' frames at k = 0"] == "not stated"
    assert equal["d(s) minimiser"] == "no"
    assert equal["Method 2: the tangent its estimate compares with"] == "no"
    other = replace(PUBLISHED, settings=(replace(by_key["run:radius"], value=20.0),))
    assert settings_table(other)[2].split(" | ")[4] == "no"
    with pytest.raises(PaperError, match="a value needs status stated"):
        PaperSetting("x", "x", None, "stated", ABSTRACT, "run:eta")


def run(key, shape, seed=0, fractions=FORMING, method2=True):
    size = diameter(shape)
    return RunResult(
        key=key, seed=seed, d=tuple(f * size for f in fractions), e=(100.0,) * len(fractions),
        beta=(0.1,) * len(fractions) if method2 else None,
        rotations=(1,) * len(fractions) if method2 else None,
        outcome="complete", dropped=0, run_cpu=0.0, eval_cpu=0.0,
    )  # fmt: skip


def results_for(plan, changes=None):
    """Every setting of ``plan`` formed by s = 3 and steady, but ``changes``: key -> fractions."""
    changes = changes or {}
    return {
        s.key: {
            seed: run(s.key, s.shape, seed, changes.get(s.key, FORMING), s.method == 2)
            for seed in plan.seeds
        }
        for s in plan.settings()
    }


def context():
    return Context(
        command="python deploy/reproduce_paper.py --quick", date="2026-12-16 08:00 UTC",
        commit="abc", machine="test", wall=1.0, cpu=1.0, warm=0.1, workers=1, runs=1,
        noise=None, noise_command="", bus=None,
    )  # fmt: skip


def test_the_table_has_an_entry_for_every_setting_of_the_papers_experiments():
    plan = build_plan()
    paper_groups = [g for g in plan.groups if g in ("method1", "agents", "polygons")
                    or g.startswith("method2-")]  # fmt: skip
    keys = {e.setting.key for g in paper_groups for e in plan.groups[g]}
    assert {n.setting for n in PUBLISHED.numbers} == keys
    assert len(PUBLISHED.numbers) == len(keys)  # one each
    assert [r.strategy for r in PUBLISHED.beta] == list(BETAS)
    for entry in (*PUBLISHED.numbers, *PUBLISHED.beta, *PUBLISHED.settings):
        assert entry.source.document.startswith(ARXIV) and entry.source.url == URL
        assert entry.source.where
    # the paper's d(s) are only in its figures, whose images its source lacks
    assert {n.status for n in PUBLISHED.numbers} == {"absent"}
    assert all(n.source.where.startswith("Fig. ") for n in PUBLISHED.numbers)


def test_the_claims_are_short_and_sourced():
    keys = [c.key for c in PUBLISHED.claims]
    assert len(keys) == len(set(keys))
    for c in (*PUBLISHED.claims, *PUBLISHED.future):
        assert len(c.words) <= 160 and ". " not in c.words.rstrip("."), c.key  # one sentence
        assert c.source.where and c.source.document
        assert (c.source.cite().endswith("not the paper's words")) == (not c.source.own_words)
    assert all(c.quoted and c.source.own_words for c in (*PUBLISHED.claims, *PUBLISHED.future))
    assert all(c.source.where.startswith(("Abstract", "Section")) for c in PUBLISHED.claims)
    assert PUBLISHED.claim("robust").text().startswith('"Method 2, particularly the Achievement')
    assert all(u.why and u.claim.quoted for u in PUBLISHED.untested)
    with pytest.raises(PaperError, match="no claim 'nothing'"):
        PUBLISHED.claim("nothing")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: Number("m1-fourier1-N3-a0.01", "d(10)", 10.0, "not reached", TABLE2),
         "needs status stated"),
        (lambda: Number("m1-fourier1-N3-a0.01", "d(10)", None, "stated", TABLE2),
         "needs status stated"),
        (lambda: Number("m1-fourier1-N3-a0.01", "d(10)", None, "guessed", TABLE2), "status"),
        (lambda: BetaRow("constant", (0.1,) * (PERIODS - 1), "stated", TABLE2), "periods"),
        (lambda: BetaRow("constant", (None,) * PERIODS, "stated", TABLE2), "values need"),
    ],
)  # fmt: skip
def test_an_entry_that_contradicts_itself_is_refused(make, message):
    with pytest.raises(PaperError, match=message):
        make()


def test_d_tables_show_the_papers_number_only_where_it_gives_one():
    plan = build_plan(quick=True)
    results = results_for(plan)
    entries = plan.groups["method2-fourier1"]  # constant, achievement-decrease
    plain = d_table(entries, results, "beta")
    assert "paper" not in plain[0] and plain[0].count("|") == 6
    constant, decrease = (e.setting.key for e in entries)
    numbers = tuple(
        Number(constant, "d(10)", 12.3, "stated", TABLE2) if n.setting == constant
        else Number(decrease, "d(10)", 15.0, "figure", replace(TABLE2, where="Fig. 6"))
        if n.setting == decrease else n
        for n in PUBLISHED.numbers
    )  # fmt: skip
    paper = replace(PUBLISHED, numbers=numbers)
    lines = d_table(entries, results, "beta", paper)
    assert lines[0].startswith("| beta | d(1) | d(10) | paper's d(10) | e(10) |")
    assert lines[2].split(" | ")[3] == "12.3" and lines[3].split(" | ")[3] == "~15"
    assert "arXiv 2403.17417v1, Fig. 6; arXiv 2403.17417v1, Table 2" in lines[-1]
    # a table none of whose settings has a number keeps its five columns
    other = d_table(plan.groups["method1"], results, "shape", paper)
    assert "paper" not in other[0]
    absent = replace(PUBLISHED, numbers=tuple(
        replace(n, value=None, status="absent") if n.setting == decrease else n
        for n in numbers
    ))  # fmt: skip
    assert d_table(entries, results, "beta", absent)[3].split(" | ")[3] == "none given"


def test_the_beta_table_puts_the_papers_row_under_ours():
    plan = build_plan(quick=True)
    results = results_for(plan)
    lines = beta_table(plan, results)
    ours = lines.index(next(line for line in lines if line.startswith("| constant |")))
    assert lines[ours + 1] == "| paper, constant | " + " | ".join(["0.1"] * 10) + " |"
    decrease = next(line for line in lines if line.startswith("| paper, achievement-decrease"))
    assert decrease.split(" | ")[1:4] == ["0.02", "0.004", "0.002"]
    assert "arXiv 2403.17417v1, Table 3 (tab:beta)" in beta_note(plan)
    theirs = (0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, None)
    rows = tuple(
        BetaRow("constant", theirs, "stated", TABLE2) if r.strategy == "constant"
        else replace(r, values=(None,) * PERIODS, status="absent")
        for r in PUBLISHED.beta
    )  # fmt: skip
    paper = replace(PUBLISHED, beta=rows)
    lines = beta_table(plan, results, paper)
    ours = lines.index(next(line for line in lines if line.startswith("| constant |")))
    assert lines[ours + 1] == "| paper, constant | " + " | ".join(["0.1"] * 9 + ["n/a"]) + " |"
    assert not any(line.startswith("| paper, achievement-decrease") for line in lines)
    assert "no per-period beta for achievement-decrease" in beta_note(plan, paper)


def test_a_run_breaks_up_when_it_formed_and_then_rose_past_twice_the_threshold():
    assert not broke_up(run("k", "square"), "square")
    wobble = (0.2, 0.04, 0.06, 0.09, 0.04) + (0.04,) * 5  # above 5 %, never above 10 %
    assert not broke_up(run("k", "square", fractions=wobble), "square")
    lost = (0.2, 0.04, 0.02, 0.3, 0.2) + (0.04,) * 5
    assert broke_up(run("k", "square", fractions=lost), "square")
    never = (0.3,) * 10
    assert not broke_up(run("k", "square", fractions=never), "square")


STUDY = {
    "seeds": list(range(20)), "command": "python deploy/estimator_study.py", "date": "d",
    "commit": "abc", "finding": "One sentence. Two sentences.",
    "outcomes": [
        {"estimator": e, "frames": "aligned", "picture": e == "matched-body",
         "per_beta": {b: {"broke_up": 1, "runs": 20} for b in BETAS}}
        for e in ("matched", "matched-body")
    ],
}  # fmt: skip


def test_claims_carry_the_papers_claims_and_count_runs_that_broke_up():
    plan = build_plan(quick=True)
    found = claims(plan, results_for(plan))
    # every run alike and steady: none breaks up (the paper's picture not held), the
    # strategies tie (partly), beta does not fall, alpha = 0.1 is no better (not held)
    assert [c.verdict for c in found] == [
        "held", "held", "not held", "partly", "partly", "not held", "held", "held",
        "not held", "not held",
    ]  # fmt: skip
    assert found[0].said == "*scenarios*, *shapes*, *method1*"
    assert found[2].said == "*holds*, *breakdown*, *shape1*"
    assert "achievement-decrease formed by s = 3 and kept 2/2, broke up 0/2" in found[2].measured
    assert found[3].said == "*robust*" and found[4].said == "*rotation*"
    assert found[6].verdict == "held" and "none broke up" in found[6].measured
    square = next(e for e in plan.groups["polygons"] if e.setting.method == 2).setting.key
    lost = (0.2, 0.04, 0.02, 0.3, 0.2) + (0.04,) * 5  # formed, broke up, formed again
    found = claims(plan, results_for(plan, {square: lost}))
    assert found[6].verdict == "partly"
    assert "Method 2, square 2/2, 2 broke up" in found[6].measured
    assert "2 broke up once formed" in found[6].measured
    constant = plan.groups["method2-fourier1"][0].setting.key
    found = claims(plan, results_for(plan, {constant: lost}))
    assert found[2].verdict == "held"  # the paper's picture: the others form, then break up
    full = build_plan()
    every = [*claims(full, results_for(full)), study_claim(STUDY)]
    assert {k.strip("*") for c in every for k in c.said.split(", ")} == {
        c.key for c in PUBLISHED.claims
    }  # every claim of the paper is tested by some line
    assert every[-1].verdict == "held" and "`matched-body` (frames aligned)" in every[-1].measured


def test_claims_refuse_a_table_without_a_claim_they_test():
    plan = build_plan(quick=True)
    paper = replace(PUBLISHED, claims=tuple(c for c in PUBLISHED.claims if c.key != "robust"))
    with pytest.raises(PaperError, match="no claim 'robust'"):
        claims(plan, results_for(plan), paper)


def test_the_report_cites_the_paper_and_lists_its_claims():
    plan = build_plan(quick=True)
    results = results_for(plan)
    text = compose(plan, results, context())
    assert f"{ARXIV}, {URL}" in text and "is not in this repository" not in text
    summary = text.split("## Summary: the paper's claims", 1)[1].split("## 1.", 1)[0]
    for c in PUBLISHED.claims:
        assert f"- *{c.key}*: {c.text()}" in summary
    for u in PUBLISHED.untested:
        assert f"- *{u.claim.key}*: {u.claim.text()}; untested: {u.why}" in summary
    assert "sciencestack" not in text and "not the paper's words" not in text
    noise = text.split("### Sensor noise", 1)[1]
    assert noise.lstrip().startswith("Beyond the paper, which leaves noise to later work: "
                                     '"examining the method')  # fmt: skip
    verdicts = [line for line in summary.splitlines() if line.endswith("** |")]
    assert len(verdicts) == len(claims(plan, results))
    assert "0 of the paper's d(10) values and 5 of its per-period beta rows stand" in summary
    assert "Fig. 10 (fig:frechet_method1)" in summary
    assert (
        "| initial circle: radius | 15 (Section 4.1 (subsc:sim_settings)) | 15 | 15 | yes |"
        in summary
    )
    assert "Not run for this report" in text
    with_study = compose(plan, results, replace(context(), study=STUDY))
    assert "One sentence. Two sentences." in with_study and "Not run" not in with_study
    verdicts = [line for line in with_study.splitlines()
                if line.endswith(("**held** |", "**partly** |", "**not held** |"))]  # fmt: skip
    assert len(verdicts) == len(claims(plan, results)) + 1
    key = plan.groups["method1"][0].setting.key
    numbers = tuple(
        Number(key, "d(10)", 9.9, "stated", TABLE2) if n.setting == key else n
        for n in PUBLISHED.numbers
    )
    text = compose(plan, results, context(), replace(PUBLISHED, numbers=numbers))
    assert "1 of the paper's d(10) values and 5 of its per-period beta rows stand" in text
    method1 = text.split("### Method 1", 1)[1].split("### Method 2", 1)[0]
    assert "| shape | d(1) | d(10) | paper's d(10) |" in method1 and "| 9.9 |" in method1


def test_a_claim_of_the_paper_is_quoted_with_its_source():
    c = PaperClaim("x", "it works", True, ABSTRACT)
    assert c.text() == '"it works" (arXiv 2403.17417v1, Abstract)'
    assert replace(c, quoted=False).text() == "it works (arXiv 2403.17417v1, Abstract)"
