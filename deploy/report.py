"""The launcher's end-of-run report, printed: what the world, the log and d(s) say.

The lines themselves are made in ``deploy.summary`` (pure); here they are gathered from
the run's results and the log, printed, and turned into the exit status.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from bus.runconfig import RunConfig
from deploy import summary as report_lines
from deploy.logevents import log_events
from deploy.signals import SignalFlag
from deploy.summary import RunReport, outcome, signal_status
from deploy.swarm import SwarmResult, log_is_complete


def say(text: str = "", file=None) -> None:
    """print, quietly dropped where the reader has gone (``run_swarm.py | head -1``)."""
    stream = sys.stdout if file is None else file
    try:
        print(text, file=stream, flush=True)
    except BrokenPipeError:
        # later writes (and the interpreter's final flush) go nowhere rather than fail
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)


def report_swarm(args, config: RunConfig, result: SwarmResult, stop: SignalFlag) -> int:
    """The summary of a swarm run, its exit status."""
    events = log_events(result.path, config.run_id) if result.path.exists() else []
    report = RunReport(
        n_agents=config.n_agents,
        planned=config.steps,
        log=str(result.path),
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
    code = print_report(args, report, "", stop)
    if result.died and report.signal is None:
        died = {n: report_lines.describe_exit(c) for n, c in result.died.items()}
        say(f"processes that died: {died}; their output is in {result.logs}", file=sys.stderr)
    elif code == 1:
        say(f"the processes' output is in {result.logs}", file=sys.stderr)
    return code


def print_report(args, report: RunReport, extra: str, stop: SignalFlag, tap=None) -> int:
    result = outcome(report)
    world = report.world or {}
    if report.signal is not None:
        steps = world.get("steps")
        at = f" at step {steps}/{report.planned}" if isinstance(steps, int) else ""
        state = "complete" if report.log_complete else "incomplete"
        say(f"{result.headline}{at}: {report.n_agents} agents; log ({state}): {report.log}")
        return result.status
    say(f"{result.headline}: {report_lines.rate_line(report)}{extra}; log: {report.log}")
    for line in (report_lines.tick_line(world), report_lines.links_line(world)):
        if line:
            say(line)
    say(report_lines.rejected_line(world, report.drops))
    if report.restarts:
        say(f"restarted: {', '.join(f'{n} {c}x' for n, c in sorted(report.restarts.items()))}")
    if result.status == 0 and not args.no_eval:
        evaluate(args, Path(report.log), stop, tap)
        if stop.signal is not None:
            return signal_status(stop.signal)
    return result.status


def evaluate(args, path: Path, stop: SignalFlag, tap=None) -> None:
    """The d(s) lines; ``tap``: a ``deploy.evaluation.SummaryTap`` that watched the run."""
    from deploy.evaluation import EvaluationSkipped, quick_scores  # numba: only when asked

    try:
        scores = quick_scores(
            path,
            plot=args.plot,
            note=lambda text: say(text, file=sys.stderr),
            stopped=lambda: stop.signal is not None,
            tap=tap,
            progress=not args.no_progress,
        )
    except EvaluationSkipped as exc:
        say(str(exc))
        return
    say(report_lines.d_line(scores))
    if args.plot is not None:
        say(f"d(s) figure: {args.plot}")
    note = report_lines.convergence_note(scores)
    if note:
        say(note)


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


def report_inproc(
    args, config: RunConfig, out: Path, summary, stop: SignalFlag, tap=None
) -> int:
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
    return print_report(args, report, extra, stop, tap)
