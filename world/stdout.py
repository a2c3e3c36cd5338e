"""The world's lines to its launcher, on its standard output
(docs/architecture.md#the-worlds-lines-to-the-launcher).

The world node formats them, the launchers (``deploy/swarm.py``, the multi-host
runner) parse them; nothing else the world prints goes to stdout.

    ready                    every node is there; step 0 is next
    step k/K                 progress: k of K steps done (at most four a second)
    paused: recorder lost    the recorder's token went; the run waits for a recorder
    resumed                  a recorder is back; the run goes on
    summary {json}           the run summary (docs/protocol.md#the-run-summary), last
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

READY = "ready"
PAUSED = "paused: recorder lost"
RESUMED = "resumed"
_STEP = "step "
_SUMMARY = "summary "


class LineKind(Enum):
    """What a line of the world's stdout says."""

    READY = "ready"
    STEP = "step"
    PAUSED = "paused"
    RESUMED = "resumed"
    SUMMARY = "summary"
    OTHER = "other"  # anything else: for the world's log file


@dataclass(frozen=True)
class Line:
    """One line of the world's stdout, parsed: ``k`` and ``steps`` of a step line, the
    ``summary`` of a summary line; ``text`` is the line without its surrounding blanks."""

    kind: LineKind
    text: str
    k: int | None = None
    steps: int | None = None
    summary: dict[str, Any] | None = None


def step_line(k: int, steps: int) -> str:
    """``step k/K``."""
    return f"{_STEP}{k}/{steps}"


def summary_line(summary: Mapping[str, Any]) -> str:
    """``summary {json}``, its keys sorted."""
    return _SUMMARY + json.dumps(summary, sort_keys=True)


def parse_line(line: str) -> Line:
    """The line's kind and fields; a line that does not parse as its kind (``step x``, a
    summary that is not a JSON object) is OTHER."""
    text = line.strip()
    if text == READY:
        return Line(LineKind.READY, text)
    if text == RESUMED:
        return Line(LineKind.RESUMED, text)
    if text.startswith("paused"):  # "paused: <why>"
        return Line(LineKind.PAUSED, text)
    if text.startswith(_STEP):
        done, _, planned = text[len(_STEP) :].partition("/")
        if done.isdecimal() and planned.isdecimal():
            return Line(LineKind.STEP, text, k=int(done), steps=int(planned))
    elif text.startswith(_SUMMARY):
        try:
            summary = json.loads(text[len(_SUMMARY) :])
        except (ValueError, RecursionError):
            summary = None
        if isinstance(summary, dict):
            return Line(LineKind.SUMMARY, text, summary=summary)
    return Line(LineKind.OTHER, text)
