"""The world's lines to its launcher: what the world formats, the launcher parses back."""

import json
from pathlib import Path

import pytest

from world.stdout import (
    PAUSED,
    READY,
    RESUMED,
    Line,
    LineKind,
    parse_line,
    step_line,
    summary_line,
)


def test_every_line_the_world_says_parses_back():
    summary = {"outcome": "complete", "steps": 7, "lost": [], "links": {"down": {"sent": 3}}}
    assert parse_line(READY) == Line(LineKind.READY, "ready")
    assert parse_line(PAUSED) == Line(LineKind.PAUSED, "paused: recorder lost")
    assert parse_line(RESUMED) == Line(LineKind.RESUMED, "resumed")
    assert parse_line(step_line(12, 3000)) == Line(LineKind.STEP, "step 12/3000", 12, 3000)
    said = parse_line(summary_line(summary) + "\n")  # as read from a pipe
    assert said.kind is LineKind.SUMMARY and said.summary == summary
    assert said.text == "summary " + json.dumps(summary, sort_keys=True)


@pytest.mark.parametrize(
    "line",
    [
        "",
        "readyish",
        "step",
        "step 12",
        "step x/10",
        "step 3/",
        "step -1/10",
        "summary",
        "summary {not json",
        "summary [1, 2]",
        "summary " + "[" * 100_000,  # too deep for Python's parser
        "world: step 3: agent-lost agent 1",
    ],
)
def test_a_line_that_does_not_parse_as_its_kind_is_other(line):
    said = parse_line(line)
    assert said == Line(LineKind.OTHER, line.strip())


def test_docs_table_every_line():
    """docs/architecture.md's table of the world's lines is this module's."""
    text = (Path(__file__).resolve().parents[2] / "docs" / "architecture.md").read_text()
    table = text.split("## The world's lines to the launcher", 1)[1].split("\n## ", 1)[0]
    rows = [
        row.split("|")[1].strip().strip("`") for row in table.splitlines()[2:] if row[:3] == "| `"
    ]
    assert rows == [READY, step_line(0, 0).replace("0/0", "k/K"), PAUSED, RESUMED, "summary {json}"]
