"""The launcher's end-of-run summary: what the world, the log and the evaluator say.

Pure functions of the world's ``summary`` JSON (docs/protocol.md: outcome, steps, planned, lost,
rejected, links, run_seconds, moved, clock, step_ms or ticks), the log's drop events and
the d(s) scores; the shell prints their lines and exits with ``exit_status``.
"""

from __future__ import annotations

import json
import signal
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from agents.runconfig import RunConfig
from bus.links import LinkTable
from bus.stopflag import signal_status

FORMED = 0.05  # d below 5 % of the formed shape's size: the rovers trace the shape
STILL_FALLING = 0.10  # d fell by more than 10 % in the last period: more steps would help
PAPER_FAST_ALPHA = 0.1  # the paper's faster gain (docs/methods.md#the-start, case 4)
#: the launcher's exit status for a complete run in which the world lost an agent (for a
#: while or for good): the log is whole, but the run is not the configuration's run
EXIT_LOST_AGENTS = 3


@dataclass(frozen=True)
class Outcome:
    """What the run came to, as the launcher reports it."""

    status: int  # the launcher's exit status
    headline: str  # "done", "interrupted (SIGINT)", "failed: ..."


@dataclass
class RunReport:
    """Everything the summary is made of, gathered by the shell."""

    n_agents: int
    planned: int
    log: str
    world: dict[str, Any] | None = None  # the world's summary JSON
    world_status: int | None = None  # None: in-process
    signal: int | None = None  # SIGINT/SIGTERM that stopped the launcher
    failure: str | None = None  # why the launcher stopped the run itself
    ready_seconds: float | None = None
    log_complete: bool = True
    died: dict[str, int] = field(default_factory=dict)  # processes that died mid-run
    restarts: dict[str, int] = field(default_factory=dict)
    drops: dict[str, dict[str, int]] = field(default_factory=dict)  # "agents"/"recorder" counts


def describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit {code}"


def outcome(report: RunReport) -> Outcome:
    """The exit status and headline (the README's exit statuses): 0 only for a complete run with
    a complete log whose rovers moved; 130/143 after a signal; 1 for any failure."""
    world = report.world or {}
    if report.signal is not None:
        name = signal.Signals(report.signal).name
        return Outcome(signal_status(report.signal), f"interrupted ({name})")
    if report.failure:
        return Outcome(1, f"failed: {report.failure}")
    kind = world.get("outcome")
    if report.world_status not in (None, 0) and kind is None:
        return Outcome(1, f"failed: the world died ({describe_exit(report.world_status)})")
    reasons = {
        "recorder-lost": "the recorder was lost for longer than the world's recorder timeout",
        "all-agents-lost": "every agent was lost",
        "not-ready": "not every process was ready in time (see the processes' logs)",
        "stopped": "the world was stopped",
    }
    if kind in reasons:
        return Outcome(1, f"failed: {reasons[kind]}")
    lost = world.get("lost")
    if isinstance(lost, list) and report.n_agents and len(lost) >= report.n_agents:
        return Outcome(1, "failed: every agent was lost")
    if world.get("moved") is False:
        return Outcome(
            1,
            "failed: the rovers never moved (no command reached them: a dropout of 1, "
            "or a latency longer than the run?)",
        )
    failed = controller_errors(world)
    if failed:
        who = f"agent {', '.join(failed)}" if len(failed) == 1 else f"agents {', '.join(failed)}"
        stopped = "its rover" if len(failed) == 1 else "their rovers"
        return Outcome(1, f"failed: the controller of {who} failed ({stopped} stopped)")
    if not report.log_complete:
        return Outcome(1, "failed: the log is incomplete (its writer did not finish it)")
    if report.world_status not in (None, 0):
        return Outcome(1, f"failed: the world ended with {describe_exit(report.world_status)}")
    if losses(world):
        return Outcome(EXIT_LOST_AGENTS, "done, with lost agents")
    return Outcome(0, "done")


def losses(world: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The world's ``losses`` (every agent it lost, with the step), well-formed ones only;
    an agent lost at the end that the list lacks (an older world) is added, at no step."""
    out = [
        loss
        for loss in world.get("losses") or ()
        if isinstance(loss, Mapping) and isinstance(loss.get("agent"), int)
    ]
    named = {loss["agent"] for loss in out}
    lost = world.get("lost")
    for agent in lost if isinstance(lost, list) else ():
        if isinstance(agent, int) and agent not in named:
            out.append({"agent": agent, "k": None, "kind": None, "rejoined": None})
    return out


def refused_line(world: Mapping[str, Any]) -> str | None:
    """``refused: a second agent 2 (1x)``: processes refused an agent index another held."""
    refused = world.get("refused")
    if not isinstance(refused, Mapping):
        return None
    parts = [f"a second agent {a} ({n}x)" for a, n in sorted(refused.items()) if isinstance(n, int)]
    return "refused: " + ", ".join(parts) if parts else None


def losses_line(world: Mapping[str, Any]) -> str | None:
    """``lost agents: 2 at step 1800 (agent-lost), back at step 1830; ...``; None if none."""
    parts = []
    for loss in losses(world):
        k, kind, back = loss.get("k"), loss.get("kind"), loss.get("rejoined")
        text = f"{loss['agent']}" + (f" at step {k}" if isinstance(k, int) else "")
        text += f" ({kind})" if isinstance(kind, str) else ""
        text += f", back at step {back}" if isinstance(back, int) else ", not back"
        parts.append(text)
    return "lost agents: " + "; ".join(parts) if parts else None


def controller_errors(world: Mapping[str, Any]) -> dict[str, str]:
    """The summary's controller_errors: agent -> the fault's line (empty: none)."""
    errors = world.get("controller_errors")
    if not isinstance(errors, Mapping):
        return {}
    return {str(agent): str(detail) for agent, detail in errors.items()}


def rate_line(report: RunReport) -> str:
    """``N agents, S steps in T s (R steps/s), ready in X s``: steps/s over the world's
    running time (step 0 to the last step), start-up not counted; none if the world gave
    no summary."""
    world = report.world or {}
    parts = [f"{report.n_agents} agents"]
    steps, seconds = world.get("steps"), world.get("run_seconds")
    if isinstance(steps, int):
        parts.append(f"{steps}/{report.planned} steps")
        if isinstance(seconds, (int, float)) and seconds > 0:
            parts[-1] += f" in {seconds:.2f} s ({steps / seconds:,.0f} steps/s)"
    elif report.world is None and report.world_status is not None:
        parts.append("world gave no summary")
    if report.ready_seconds is not None:
        parts.append(f"ready in {report.ready_seconds:.2f} s")
    return ", ".join(parts)


def tick_line(world: Mapping[str, Any]) -> str | None:
    """Realtime: the achieved rate, the tick interval p50/p99/max and the overruns;
    lockstep: the step time p50/p99/max."""
    ticks = world.get("ticks")
    if isinstance(ticks, Mapping):
        return (
            f"ticks: {_num(ticks.get('rate_hz'))} Hz achieved, interval p50 "
            f"{_num(ticks.get('p50_ms'))} ms, p99 {_num(ticks.get('p99_ms'))} ms, max "
            f"{_num(ticks.get('max_ms'))} ms, {ticks.get('overruns', '?')} overruns "
            "(ticks started over a period late)"
        )
    steps = world.get("step_ms")
    if isinstance(steps, Mapping):
        return (
            f"step time: p50 {_num(steps.get('p50'))} ms, p99 {_num(steps.get('p99'))} ms, "
            f"max {_num(steps.get('max'))} ms"
        )
    return None


def _num(value: Any) -> str:
    return f"{value:.2f}" if isinstance(value, (int, float)) else "?"


def links_line(world: Mapping[str, Any]) -> str | None:
    """What the link emulation did, downlink (readings) and uplink (commands)."""
    links = world.get("links")
    if not isinstance(links, Mapping):
        return None
    parts = []
    counts = [links.get(d) for d in ("down", "up")]
    if all(isinstance(c, Mapping) for c in counts) and not any(
        c.get(what) for c in counts for what in ("dropped", "delayed", "merged")
    ):
        return (
            f"links: ideal ({counts[0].get('sent', 0)} readings and "
            f"{counts[1].get('sent', 0)} commands sent, none dropped, delayed or merged)"
        )
    for direction, what in (("down", "readings"), ("up", "commands")):
        c = links.get(direction)
        if not isinstance(c, Mapping):
            continue
        parts.append(
            f"{what} {c.get('sent', 0)} sent, {c.get('dropped', 0)} dropped, "
            f"{c.get('delayed', 0)} delayed, {c.get('merged', 0)} merged"
        )
    if not parts:
        return None
    lossy = _lossy_agents(links.get("per_agent"))
    return (
        "links: " + "; ".join(parts) + (f"; dropped by agent (down/up): {lossy}" if lossy else "")
    )


PER_AGENT_SHOWN = 10  # agents named in the links line, the lossiest first


def _lossy_agents(per_agent: Any) -> str:
    """``2: 151/149, 0: 3/0``: the agents whose links dropped messages, most first."""
    if not isinstance(per_agent, Mapping):
        return ""
    rows = []
    for agent, links in per_agent.items():
        if not isinstance(links, Mapping):
            continue
        down, up = (
            (links.get(d) or {}).get("dropped", 0) if isinstance(links.get(d), Mapping) else 0
            for d in ("down", "up")
        )
        if isinstance(down, int) and isinstance(up, int) and down + up:
            rows.append((down + up, str(agent), down, up))
    rows.sort(key=lambda r: (-r[0], r[1]))
    shown = ", ".join(f"{a}: {d}/{u}" for _, a, d, u in rows[:PER_AGENT_SHOWN])
    return shown + (
        f" and {len(rows) - PER_AGENT_SHOWN} more" if len(rows) > PER_AGENT_SHOWN else ""
    )


def rejected_line(world: Mapping[str, Any], drops: Mapping[str, Mapping[str, int]]) -> str:
    """Rejected messages: the world's by key kind and reason, the agents' and the
    recorder's by reason."""
    parts = []
    rejected = world.get("rejected")
    if isinstance(rejected, Mapping):
        flat = _flatten(rejected)
        if flat:
            parts.append(f"world {_counts(flat)}")
    for who in ("agents", "recorder"):
        if drops.get(who):
            parts.append(f"{who} {_counts(drops[who])}")
    return "rejected messages: " + ("; ".join(parts) if parts else "none")


def _flatten(counts: Mapping[str, Any]) -> dict[str, int]:
    """{kind: {reason: n}} or {reason: n} as {"kind/reason": n}."""
    out: dict[str, int] = {}
    for key, value in counts.items():
        if isinstance(value, Mapping):
            for reason, n in value.items():
                if isinstance(n, int) and n:
                    out[f"{key}/{reason}"] = out.get(f"{key}/{reason}", 0) + n
        elif isinstance(value, int) and value:
            out[str(key)] = out.get(str(key), 0) + value
    return out


def _counts(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))


def parse_drop_detail(detail: str) -> dict[str, int]:
    """An ``*-drops`` event's detail: JSON ({kind: {reason: n}} or {reason: n}) or the
    ``reason: n, reason: n`` text of ``DropCounts``; unreadable parts are left out."""
    try:
        data = json.loads(detail)
    except ValueError:
        data = None
    if isinstance(data, Mapping):
        return _flatten(data)
    out: dict[str, int] = {}
    for item in detail.split(","):
        reason, sep, n = item.rpartition(":")
        if sep and n.strip().isdigit():
            out[reason.strip()] = out.get(reason.strip(), 0) + int(n)
    return out


def add_counts(total: dict[str, int], counts: Mapping[str, int]) -> None:
    for k, v in counts.items():
        total[k] = total.get(k, 0) + v


@dataclass(frozen=True)
class Scores:
    """d(s) of the periods that the summary needs: (period, d) in period order."""

    periods: tuple[tuple[int, float], ...]
    extent: float  # the formed shape's size: the shape's size (bounding-box diagonal) / eta
    alpha: float
    steps: int
    period_steps: int


def d_line(scores: Scores) -> str:
    first, last = scores.periods[0], scores.periods[-1]
    if first == last:
        return f"d(s): period {first[0]}: {first[1]:.2f} (one complete period)"
    change = (last[1] - first[1]) / first[1] if first[1] > 0 else 0.0
    return (
        f"d(s): period {first[0]}: {first[1]:.2f}, period {last[0]}: {last[1]:.2f} "
        f"({change:+.0%}); {last[1] / scores.extent:.1%} of the formed shape's size"
    )


def hindrances(config: RunConfig) -> tuple[str, ...]:
    """What in ``config`` can keep a formation from forming whatever the gain and the
    number of steps: dropped or delayed messages, a limited sensing range."""
    found = []
    if config.links is not None:
        links = LinkTable.from_wire(config.links)
        if any(p.dropout > 0 for p in (*links.down, *links.up)):
            found.append("dropout")
        if any(p.latency > 0 or p.jitter > 0 for p in (*links.down, *links.up)):
            found.append("latency")
    if config.max_range is not None:
        found.append(f"--max-range {config.max_range:g}")
    return tuple(found)


def convergence_note(scores: Scores, hindered_by: tuple[str, ...] = ()) -> str | None:
    """One line where the formation has not formed, or is still forming, with the setting
    that would help; None where it has formed.

    Formed means d under FORMED (5 %) of the formed shape's size (the shape's bounding-box
    diagonal enlarged 1/eta times, which the fitted scale e matches within 5 % in formed
    runs): the formed runs of docs/methods.md#the-start end at 1-4 %, the paper's N = 30,
    alpha = 0.01 case at 18 % after 1000 steps. Where ``hindered_by`` (``hindrances``)
    names what may be the cause, no faster gain or longer run is suggested.
    """
    last = scores.periods[-1][1]
    share = last / scores.extent if scores.extent > 0 else float("inf")
    more = f"--steps {max(scores.steps * 5, 5 * scores.period_steps)}"
    if share > FORMED:
        if hindered_by:  # a faster gain or more steps would not undo these
            hint = f"the run's {' and '.join(hindered_by)} may keep it from forming"
        elif scores.alpha < PAPER_FAST_ALPHA:
            hint = f"try --alpha {PAPER_FAST_ALPHA:g} or {more}"
        else:
            hint = f"try {more}"
        return (
            f"not formed: d = {last:.2f} is {share:.0%} of the formed shape's size "
            f"(formed: under {FORMED:.0%}); {hint}"
        )
    if len(scores.periods) >= 3:
        prev = scores.periods[-2][1]
        if prev > 0 and (prev - last) / prev > STILL_FALLING:
            return (
                f"still forming: d fell {(prev - last) / prev:.0%} in the last period; "
                f"{more} would lower it"
            )
    return None
