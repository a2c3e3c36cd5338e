"""The launcher's end-of-run report, printed: what the world, the log and d(s) say.

The lines themselves are made in ``deploy.summary`` (pure); here they are gathered from
the run's results and the log, printed, and turned into the exit status.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from agents.runconfig import RunConfig
from bus.cli import print_quietly as say
from bus.stopflag import signal_status
from deploy import summary as report_lines
from deploy.logevents import log_events
from deploy.signals import SignalFlag, interrupting
from deploy.summary import RunReport, outcome
from deploy.swarm import SwarmResult, log_is_complete, log_written


def report_swarm(
    args, config: RunConfig, result: SwarmResult, stop: SignalFlag, scoring=None
) -> int:
    """The summary of a swarm run, its exit status (``scoring``: what scores d(s), a
    ``deploy.scorer.ScorerProcess`` started with the run; default: this process)."""
    written = log_written(result.path)
    events = log_events(result.path, config.run_id) if written else []
    report = RunReport(
        n_agents=config.n_agents,
        planned=config.steps,
        log=str(result.path) if written else "",
        world=result.summary or world_summary(events),
        world_status=result.world_status,
        signal=result.signal,
        failure=result.failure,
        ready_seconds=result.ready_seconds,
        log_complete=result.log_complete,
        died=result.died,
        restarts=result.restarts,
        drops=drops(events),
    )
    code = print_report(args, report, "", stop, config, scoring=scoring)
    if result.died and report.signal is None:
        died = {n: report_lines.describe_exit(c) for n, c in result.died.items()}
        say(f"processes that died: {died}; their output is in {result.logs}", file=sys.stderr)
    elif code == 1:
        say(f"the processes' output is in {result.logs}", file=sys.stderr)
    return code


def print_report(
    args, report: RunReport, extra: str, stop: SignalFlag, config: RunConfig, tap=None, scoring=None
) -> int:
    result = outcome(report)
    world = report.world or {}
    if report.signal is not None:
        steps = world.get("steps")
        at = f" at step {steps}/{report.planned}" if isinstance(steps, int) else ""
        state = "complete" if report.log_complete else "incomplete"
        log = f"log ({state}): {report.log}" if report.log else "no log written"
        say(f"{result.headline}{at}: {report.n_agents} agents; {log}")
        return result.status
    log = f"log: {report.log}" if report.log else "no log written"
    say(f"{result.headline}: {report_lines.rate_line(report)}{extra}; {log}")
    lines = (
        report_lines.losses_line(world),
        report_lines.refused_line(world),
        report_lines.tick_line(world),
        report_lines.links_line(world),
    )
    for line in lines:
        if line:
            say(line)
    say(report_lines.rejected_line(world, report.drops))
    for agent, detail in report_lines.controller_errors(world).items():
        say(f"controller of agent {agent}: {detail}")
    if report.restarts:
        say(f"restarted: {', '.join(f'{n} {c}x' for n, c in sorted(report.restarts.items()))}")
    if result.status in (0, report_lines.EXIT_LOST_AGENTS) and not args.no_eval:
        hindered_by = report_lines.hindrances(config)
        written = evaluate(args, Path(report.log), stop, hindered_by, tap, scoring)
        if stop.signal is not None:
            return signal_status(stop.signal)
        if not written:
            return 1
    return result.status


def evaluate(
    args, path: Path, stop: SignalFlag, hindered_by: tuple[str, ...] = (), tap=None, scoring=None
) -> bool:
    """Print d(s) and its note; False where the --plot figure could not be written.
    ``tap``: a ``deploy.evaluation.SummaryTap`` that watched the run; ``scoring``: what
    scores d(s) (``deploy.evaluation.quick_scores``)."""
    from deploy.evaluation import EvaluationSkipped, quick_scores  # numba: only when asked

    try:
        with interrupting(stop):  # a signal ends the scoring at once, even in numba's compile
            scores = quick_scores(
                path,
                plot=args.plot,
                note=lambda text: say(text, file=sys.stderr),
                stopped=lambda: stop.signal is not None,
                tap=tap,
                scoring=scoring,
                progress=not args.no_progress,
            )
    except KeyboardInterrupt:
        say("d(s): not computed (stopped)")
        return True
    except EvaluationSkipped as exc:
        say(str(exc))
        return True
    except OSError as exc:  # the figure: a full disk, a folder removed meanwhile
        say(f"failed: --plot {args.plot}: not written ({exc.strerror}); the log is complete")
        return False
    say(report_lines.d_line(scores))
    if args.plot is not None:
        say(f"d(s) figure: {args.plot}")
    note = report_lines.convergence_note(scores, hindered_by)
    if note:
        say(note)
    return True


def world_summary(events) -> dict | None:
    """The ``run-summary`` event's JSON (the in-process runner's, or the world's)."""
    for event in reversed(events):
        if event.kind == "run-summary":
            try:
                data = json.loads(event.detail)
            except ValueError:
                return None
            return data if isinstance(data, dict) else None
    return None


def drops(events) -> dict[str, dict[str, int]]:
    drops: dict[str, dict[str, int]] = {"agents": {}, "recorder": {}}
    for event in events:
        who = {"agent-drops": "agents", "recorder-drops": "recorder"}.get(event.kind)
        if who:
            report_lines.add_counts(drops[who], report_lines.parse_drop_detail(event.detail))
    return drops


def report_inproc(args, config: RunConfig, out: Path, summary, stop: SignalFlag, tap=None) -> int:
    """The summary of an in-process run (``summary``: run_inproc's, None if it raised;
    ``tap``: the ``deploy.evaluation.SummaryTap`` that watched it)."""
    events = log_events(out, config.run_id)
    world = getattr(summary, "summary", None) or world_summary(events)
    if summary is not None:  # the log holds no wall times (it is deterministic): add ours
        ours = {"steps": summary.steps, "run_seconds": summary.times.total}
        world = {**ours, **{k: v for k, v in (world or {}).items() if v is not None}}
    report = RunReport(
        n_agents=config.n_agents,
        planned=config.steps,
        log=str(out),
        world=world,
        signal=stop.signal,
        log_complete=log_is_complete(out),
        drops=drops(events),
    )
    extra = ""
    seconds = world.get("run_seconds") if world else None
    if summary is not None and isinstance(seconds, (int, float)) and seconds > 0:
        extra = f", {summary.agent_steps / seconds:,.0f} agent-steps/s"
    return print_report(args, report, extra, stop, config, tap)
