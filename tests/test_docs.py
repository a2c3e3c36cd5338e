"""The documentation in docs/ names what the code defines, and its examples and links work.

Each check is a function that returns the problems it finds; the tests assert that
there are none, and that each check catches a name taken out of the page.
"""

from __future__ import annotations

import dataclasses
import inspect
import io
import json
import math
import re
import textwrap
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from agents.beta import STRATEGIES
from agents.errors import ShapeError
from agents.runconfig import ESTIMATORS, RunConfig, RunConfigError
from agents.shapes import load_shape
from bus import keys, messages
from bus.links import LinkTable

DOCS = Path(__file__).resolve().parent.parent / "docs"
RUN_MARK, AGENT_MARK = "RUNMARK", 987654
# what the world node adds to its engine's summary (world/node/shell.py, WorldNode.summary)
NODE_SUMMARY_FIELDS = ("paused_seconds", "step_ms", "ticks", "losses", "refused")


def page(name: str) -> str:
    return (DOCS / name).read_text(encoding="utf-8")


def code_spans(text: str) -> set[str]:
    """Every inline `code` span of a Markdown text."""
    return set(re.findall(r"`([^`\n]+)`", text))


def section(text: str, heading: str, nested: bool = True) -> str:
    """The text under the first heading that is exactly ``heading``, up to the next
    heading of the same level or higher (any heading, if not ``nested``); empty if there
    is none."""
    match = re.search(rf"^(#+) {re.escape(heading)}\s*$", text, re.M)
    if match is None:
        return ""
    level = len(match.group(1))
    rest = text[match.end() :]
    end = re.search(rf"^#{{1,{level if nested else 6}}} ", rest, re.M)
    return rest if end is None else rest[: end.start()]


def table_rows(text: str) -> dict[str, str]:
    """Table body rows whose first cell starts with a code span: {that span: the row}.

    A header row (the one above the ``|---|`` line) is not a body row."""
    lines = text.splitlines()
    rows = {}
    for j, line in enumerate(lines):
        match = re.match(r"\| `([^`]+)`[^|]*\|", line)
        header = j + 1 < len(lines) and re.match(r"\|\s*:?-{3,}", lines[j + 1])
        if match and not header:
            rows[match.group(1)] = line
    return rows


def key_builders() -> dict[str, str]:
    """{builder name: its key expression with <run> and <i>} for every public function of
    bus.keys that takes (run) or (run, agent) and returns a key of the scheme."""
    out = {}
    for name, function in inspect.getmembers(keys, inspect.isfunction):
        if name.startswith("_") or function.__module__ != keys.__name__:
            continue
        params = list(inspect.signature(function).parameters)
        if "run" not in params or not set(params) <= {"run", "agent"}:
            continue
        key = function(**{p: RUN_MARK if p == "run" else AGENT_MARK for p in params})
        if isinstance(key, str) and key.startswith(keys.PREFIX + "/"):
            out[name] = key.replace(RUN_MARK, "<run>").replace(str(AGENT_MARK), "<i>")
    return out


def records() -> list[type]:
    """The message records of bus.messages."""
    return [
        cls
        for _, cls in inspect.getmembers(messages, inspect.isclass)
        if issubclass(cls, messages.Record)
        and cls is not messages.Record
        and dataclasses.is_dataclass(cls)
    ]


# --- the checks -------------------------------------------------------------------


def missing_keys(text: str) -> list[str]:
    spans = code_spans(text)
    problems = [f"key kind {kind!r}" for kind in sorted(keys.KINDS) if kind not in spans]
    for name, key in key_builders().items():
        if key not in spans:
            problems.append(f"key expression {key!r} (keys.{name})")
        if not any(re.search(rf"\bkeys\.{name}\b", span) for span in spans):
            problems.append(f"builder keys.{name}")
    return problems


def missing_fields(text: str) -> list[str]:
    """Every field of every record has a row in the record's section, and no row names a
    field the record does not have."""
    problems = []
    for cls in records():
        rows = table_rows(section(text, cls.__name__))
        names = [f.name for f in dataclasses.fields(cls)]
        problems += [f"{cls.__name__}.{n}" for n in names if n not in rows]
        problems += [f"{cls.__name__}.{n} (no such field)" for n in rows if n not in names]
    return problems


def default_texts(value: object) -> set[str]:
    texts = {json.dumps(value)}
    if isinstance(value, float):
        texts |= {f"{value:g}", repr(value)}
    return texts


def missing_config_fields(text: str) -> list[str]:
    """Every RunConfig field has a row with its default; no row names another field."""
    rows = table_rows(section(text, "The run configuration on `world/run`"))
    problems = []
    defaults = RunConfig()
    names = [f.name for f in dataclasses.fields(RunConfig)]
    for name in names:
        row = rows.get(name)
        if row is None:
            problems.append(f"RunConfig.{name}")
        elif not default_texts(getattr(defaults, name)) & code_spans(row):
            problems.append(f"RunConfig.{name}: default {getattr(defaults, name)!r} not in its row")
    problems += [f"RunConfig.{n} (no such field)" for n in rows if n not in names]
    return problems


def missing_events(text: str) -> list[str]:
    rows = table_rows(section(text, "Event kinds", nested=False))
    problems = [f"event {kind!r}" for kind in messages.EVENT_KINDS if kind not in rows]
    problems += [
        f"event {kind!r} (not in EVENT_KINDS)" for kind in rows if kind not in messages.EVENT_KINDS
    ]
    return problems


def missing_strategies(text: str) -> list[str]:
    """Every beta strategy has a row naming each of its constants; every estimator a row."""
    rows = table_rows(section(text, "The beta strategies"))
    problems = []
    for name, cls in STRATEGIES.items():
        row = rows.get(name)
        if row is None:
            problems.append(f"beta strategy {name!r}")
            continue
        spans = code_spans(row)
        problems += [f"{name}.{f.name}" for f in dataclasses.fields(cls) if f.name not in spans]
    problems += [f"beta strategy {n!r} (no such strategy)" for n in rows if n not in STRATEGIES]
    estimators = table_rows(section(text, "Method 2: no shared frame"))
    problems += [f"estimator {e!r}" for e in ESTIMATORS if e not in estimators]
    return problems


def missing_summary_fields(text: str) -> list[str]:
    """The run summary's fields (the engine's, and the world node's step and tick times)
    each have a row; the nested counters and statistics are named in the section."""
    from world.engine import StepEngine
    from world.stats import LinkCounts, step_ms, tick_stats

    part = section(text, "The run summary")
    rows, spans = table_rows(part), code_spans(part)
    limited = RunConfig(max_range=1.0)  # the engine adds `sensors` when readings can be lost
    engine = StepEngine(limited)
    engine.controller_error(0, "step 0: ValueError")  # and `controller_errors` after one
    names = [*engine.summary("complete", 0, None), *NODE_SUMMARY_FIELDS]
    problems = [f"summary.{n}" for n in names if n not in rows]
    problems += [f"summary.{n} (not in the summary)" for n in rows if n not in names]
    nested = [
        *LinkCounts().as_dict(),
        "per_agent",
        *step_ms([0.1]),
        *tick_stats([0.0, 0.05, 0.1], 0.05, 0.0),
    ]
    problems += [f"summary: {n}" for n in nested if n not in spans]
    return problems


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = heading.strip().lower().replace("`", "")
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(text: str) -> set[str]:
    return {anchor(h) for h in re.findall(r"^#+ (.+)$", text, re.M)}


def broken_links(path: Path) -> list[str]:
    """Relative links of a page that point at no file, or at no heading of the page."""
    problems = []
    text = path.read_text(encoding="utf-8")
    prose = re.sub(r"```.*?```", "", text, flags=re.S)  # links are not looked for in code
    for target in re.findall(r"\]\(([^)\s]+)\)", prose):
        if re.match(r"[a-z]+:", target):
            continue  # http:, https:, mailto:
        file_part, _, fragment = target.partition("#")
        linked = path if not file_part else (path.parent / file_part)
        if not linked.exists():
            problems.append(f"{path.name}: {target} (no such file)")
        elif (
            fragment
            and linked.suffix == ".md"
            and fragment not in anchors(linked.read_text(encoding="utf-8"))
        ):
            problems.append(f"{path.name}: {target} (no such heading)")
    return problems


def examples(text: str, marker: str) -> list[tuple[str, str]]:
    """(name, content) of each fenced block right after ``<!-- marker: name ... -->``."""
    pattern = rf"<!-- {marker}: (\S+)[^>]*-->\n([ \t]*)```[^\n]*\n(.*?)\n[ \t]*```"
    return [
        (name, textwrap.dedent(indent + body.replace("\n" + indent, "\n")))
        for name, indent, body in re.findall(pattern, text, re.S)
    ]


# --- the tests ----------------------------------------------------------------------


def test_protocol_names_every_key_kind_and_builder():
    assert key_builders(), "no key builders found in bus.keys"
    assert missing_keys(page("protocol.md")) == []


def test_protocol_names_every_message_field():
    assert {cls.__name__ for cls in records()} >= {
        "Sensor", "Command", "Telemetry", "WorldState", "Event",
    }  # fmt: skip
    assert missing_fields(page("protocol.md")) == []


def test_protocol_names_every_run_config_field_with_its_default():
    assert missing_config_fields(page("protocol.md")) == []


def test_protocol_names_every_event_kind():
    assert missing_events(page("protocol.md")) == []


def test_protocol_names_every_run_summary_field():
    assert missing_summary_fields(page("protocol.md")) == []


def test_methods_name_every_beta_strategy_and_estimator():
    assert missing_strategies(page("methods.md")) == []


def test_the_checks_catch_a_name_taken_out():
    """Each check fails when one name is removed from the page (so that it can fail)."""
    protocol = page("protocol.md")
    assert missing_fields(protocol.replace("| `rel_prev` |", "| rel_prev |")) == ["Sensor.rel_prev"]
    assert missing_fields(protocol.replace("| `last_cmd` |", "| `last_cmds` |")) == [
        "WorldState.last_cmd",
        "WorldState.last_cmds (no such field)",
    ]
    assert missing_config_fields(protocol.replace("| `cmd_timeout` |", "| cmd_timeout |")) == [
        "RunConfig.cmd_timeout"
    ]
    wrong_default = protocol.replace("| `15.0` |", "| `20.0` |")
    assert missing_config_fields(wrong_default) == ["RunConfig.radius: default 15.0 not in its row"]
    assert missing_events(protocol.replace("| `stall` |", "| stall |")) == ["event 'stall'"]
    assert "key kind 'telemetry'" in missing_keys(protocol.replace("`telemetry`", "telemetry"))
    assert missing_keys(protocol.replace("`keys.world_token`", "keys.world_token")) == [
        "builder keys.world_token"
    ]
    no_merged = protocol.replace("`merged` (fell", "merged (fell")
    assert missing_summary_fields(no_merged) == ["summary: merged"]
    methods = page("methods.md")
    assert missing_strategies(methods.replace("`every` $m", "every $m", 1)) == [
        "time-decrease.every"
    ]


ROOT = DOCS.parent
PAGES = sorted(
    str(p.relative_to(ROOT))
    for p in [
        ROOT / "README.md",
        *DOCS.glob("*.md"),
        *ROOT.glob("*/README.md"),
        *ROOT.glob("deploy/*/README.md"),
    ]
)


@pytest.mark.parametrize("name", PAGES)
def test_relative_links_point_at_existing_files(name):
    assert broken_links(ROOT / name) == []


def test_the_readme_is_a_short_front_door():
    lines = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines: move reference text to docs/"


def test_the_link_check_catches_a_broken_link(tmp_path):
    bad = tmp_path / "bad.md"
    bad.write_text("# Title\n[a](missing.md) [b](#title) [c](#nowhere) [d](https://x.org)\n")
    assert broken_links(bad) == [
        "bad.md: missing.md (no such file)",
        "bad.md: #nowhere (no such heading)",
    ]


def test_shape_examples_load_and_invalid_ones_are_refused(tmp_path):
    text = page("shapes.md")
    good, bad = examples(text, "shape"), examples(text, "invalid shape")
    assert len(good) >= 5 and len(bad) >= 3
    for name, content in good:
        (tmp_path / name).write_text(content, encoding="utf-8")
        shape = load_shape(str(tmp_path / name))
        assert math.isfinite(shape.size) and shape.size > 0, name
    for name, content in bad:
        (tmp_path / name).write_text(content, encoding="utf-8")
        with pytest.raises(ShapeError):
            load_shape(str(tmp_path / name))


def test_configuration_examples_load(tmp_path):
    text = page("configuration.md")
    configs = examples(text, "config")
    assert len(configs) >= 2
    for name, content in configs:
        (tmp_path / name).write_text(content, encoding="utf-8")
        config = RunConfig.from_wire(json.loads(content))  # what the nodes' --config reads
        assert config.run_id == "demo" and config.n_agents == 5 and config.method == 2
    ((name, content),) = examples(text, "links")
    (tmp_path / name).write_text(content, encoding="utf-8")
    table = LinkTable.from_file(tmp_path / name, 3)
    # what the page says of this example
    assert table.link(0, "down").latency == 0.05 and table.link(0, "up").dropout == 0.1
    assert table.link(2, "down").latency == 0.2 and table.link(2, "up").jitter == 0.02
    assert table.link(2, "up").latency == 0.05 and table.link(1, "down").dropout == 0.0


def test_a_config_field_unknown_or_out_of_range_is_refused():
    with pytest.raises(RunConfigError, match="eta"):
        RunConfig.from_wire({"eta": 1.5})
    with pytest.raises(RunConfigError, match="speed"):
        RunConfig.from_wire({"speed": 1.0})


def test_log_reading_examples_run(tmp_path):
    from deploy.inproc import run_inproc

    log = tmp_path / "run.mcap"
    run_inproc(RunConfig(run_id="docs", steps=20), log)
    blocks = examples(page("log.md"), "run")
    assert len(blocks) >= 2
    for name, code in blocks:
        out = io.StringIO()
        with redirect_stdout(out):
            exec(compile(code.replace('"run.mcap"', repr(str(log))), name, "exec"), {})
        assert out.getvalue(), name


def test_the_recovery_command_makes_a_cut_log_readable(tmp_path):
    """log.md's recover command, on a log cut short, gives a file its mcap example reads."""
    from deploy.inproc import run_inproc
    from recorder.record import recover

    text = page("log.md")
    command = re.search(r"python -m recorder\.recover (runs/RUN\.mcap) --out (\S+)", text)
    assert command is not None
    log = tmp_path / "RUN.mcap"
    run_inproc(RunConfig(run_id="docs", n_agents=10, steps=400), log)
    data = log.read_bytes()
    log.write_bytes(data[: len(data) * 2 // 3])  # a recorder killed mid-run
    fixed = tmp_path / Path(command.group(2)).name
    assert recover.main([str(log), "--out", str(fixed)]) == 0
    ((name, code),) = [b for b in examples(text, "run") if b[0] == "read-log"]
    out = io.StringIO()
    with redirect_stdout(out):
        exec(compile(code.replace('"run.mcap"', repr(str(fixed))), name, "exec"), {})
    assert len(out.getvalue().splitlines()) > 100
