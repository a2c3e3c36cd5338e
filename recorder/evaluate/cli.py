"""Score run logs with the metric d(s) of docs/methods.md#the-metric-ds.

    python -m recorder.evaluate LOG.mcap [LOG.mcap ...] [--json F] [--csv F] [--plot F.png]
                                [--trajectories F.png] [--resample M] [--per-agent]

prints per log a table (period, d, e, theta, x_t, y_t), reading nothing but the log.
Several logs are scored one after the other and plotted as one comparison, each curve
labelled by what differs between the runs' configurations.

Exit status 0; 2 with a one-line message for bad options, an output path that cannot be
written (checked before any scoring), a file that is not an MCAP run log, is truncated
(unless --partial), lacks the channels the metric needs or holds less than one period;
130 on Ctrl-C; 141 (128 + SIGPIPE, as a killed ``yes`` gives) when the reader of the
table goes away (``... | head``), after every output file was written. Output files are
written to temporaries and renamed at the end: a failure leaves none of them.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import signal
import sys
import tempfile
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from bus.cli import OneLineErrors, print_quietly
from bus.stopflag import interrupt_on, signal_status
from recorder.errors import LogError, RecorderError
from recorder.evaluate.metric import (
    DEFAULT_EFFORT,
    DEFAULT_SEED,
    MAX_RESAMPLE,
    Evaluation,
    evaluate_log,
    metric_topics,
)
from recorder.evaluate.similarity import BUDGET_CELLS
from recorder.logfile.log import read_log, real_path

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = signal_status(signal.SIGPIPE)
COLUMNS = ("period", "d", "e", "theta", "x_t", "y_t")
FIGURE_FORMATS = ("png", "pdf", "svg")  # what matplotlib's Agg canvas writes by itself


class OutputError(RecorderError):
    """An output path that cannot be written."""


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        prog="python -m recorder.evaluate",
        name="evaluate",
        description="Score run logs with d(s): per period of 1/eta steps, the mean discrete "
        "Fréchet distance between each rover's trajectory and its desired points, minimised "
        "over one similarity transform (e, theta, x_t, y_t). d, x_t and y_t are in the "
        "shape's units (the rovers' positions), theta in radians, e a scale factor.",
        epilog="Exit status: 0; 2 for bad input (one line on stderr, nothing written); "
        "130 on Ctrl-C; 141 when the reader of the table goes away (... | head).",
    )
    parser.add_argument(
        "logs",
        nargs="+",
        type=Path,
        metavar="LOG.mcap",
        help="run logs (MCAP, as the recorder or run_swarm.py writes them)",
    )
    parser.add_argument(
        "--json",
        type=Path,
        metavar="FILE",
        help="also write every period of every log as JSON: a list of records (period, d, "
        "e, theta, x_t, y_t, then k0, k1, agents, per_agent, log, label) (default: none)",
    )
    parser.add_argument(
        "--csv",
        type=Path,
        metavar="FILE",
        help="also write the periods as CSV, one row a period (default: none)",
    )
    figure_kinds = ", ".join(f".{f}" for f in FIGURE_FORMATS)
    parser.add_argument(
        "--plot",
        type=Path,
        metavar="FILE.png",
        help=f"figure of d(s) against the period s, one line per log ({figure_kinds}), "
        "labelled by what differs between the runs (e.g. dropout=0.2), the legend's title "
        "saying what they share (default: none)",
    )
    parser.add_argument(
        "--trajectories",
        type=Path,
        metavar="FILE.png",
        help="figure of the desired shape and each rover's last 30 positions at k = 0, 100, "
        f"250, 500, 750 and the last step, one row per log ({figure_kinds}) (default: none)",
    )
    parser.add_argument(
        "--resample",
        type=_integer(1, MAX_RESAMPLE),
        default=1,
        metavar="M",
        help="sample both curves M times finer between the rovers' samples (the trajectory "
        "along its straight moves, the desired curve on the shape): d then shows the shape "
        "error without the floor of about half a step that two coarse samplings have; "
        f"an integer from 1 to {MAX_RESAMPLE} (the time grows with M to M^2) "
        "(default 1: the paper's metric)",
    )
    parser.add_argument(
        "--per-agent",
        action="store_true",
        help="also show each agent's Fréchet distance at its period's transform "
        "(shape units) (default: off)",
    )
    parser.add_argument(
        "--effort",
        type=_positive_float,
        default=DEFAULT_EFFORT,
        metavar="X",
        help=f"scale the transform search's budget: X times {BUDGET_CELLS:.3g} Fréchet table "
        "cells per period; the time grows about linearly with X (0.1: quick and rough; "
        "more than 1: closer to the best transform) (default %(default)g)",
    )
    parser.add_argument(
        "--seed",
        type=_integer(0),
        default=DEFAULT_SEED,
        metavar="S",
        help="seed of the search's random restarts, an integer >= 0; the same seed gives "
        "the same scores (default %(default)s)",
    )
    parser.add_argument(
        "--workers",
        type=_integer(1),
        default=None,
        metavar="W",
        help="threads scoring periods at once; the scores do not depend on it "
        f"(default: one per CPU, here {os.cpu_count() or 1})",
    )
    parser.add_argument(
        "--partial",
        action="store_true",
        help="score the complete periods of a truncated log (its writer was killed) instead "
        "of refusing it (default: refuse)",
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="no progress bar on stderr (default: shown)"
    )
    return parser


def _integer(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type: an integer from ``minimum`` (to ``maximum``)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"must be at most {maximum}, got {value}")
        return value

    return parse


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def _number(value: float | None, width: int = 11, digits: int = 6) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:>{width}.{digits}f}"


def format_table(evaluation: Evaluation, per_agent: bool = False) -> str:
    """The printed report of one log: a header, one row per period, the notes."""
    run = evaluation.run
    period = run.config.period
    lines = [
        f"log: {run.path}",
        f"run: {run.label}; {period} steps a period (1/eta); "
        f"{len(evaluation.scores)} complete periods"
        + (f"; resample {evaluation.resample}" if evaluation.resample > 1 else ""),
        f"{'period':>6} {'d':>11} {'e':>11} {'theta':>11} {'x_t':>11} {'y_t':>11}",
    ]
    for s in evaluation.scores:
        t = s.transform
        lines.append(
            f"{s.period:>6} {_number(s.d)} "
            + " ".join(_number(None if t is None else v) for v in _transform_values(t))
            + (f"   ({len(s.agents)} of {run.config.n_agents} agents)" if s.excluded else "")
        )
    if per_agent:
        lines.append("per agent (agent: d_F at the period's transform):")
        for s in evaluation.scores:
            body = "  ".join(f"{i}: {v:.4f}" for i, v in s.per_agent.items()) or "-"
            lines.extend(
                textwrap.wrap(
                    body, width=96, initial_indent=f"{s.period:>6}  ", subsequent_indent=" " * 8
                )
            )
    lines.extend(f"note: {n}" for n in evaluation.notes)
    return "\n".join(lines)


def _transform_values(t: object) -> tuple:
    if t is None:
        return (None, None, None, None)
    return (t.e, t.theta, t.x_t, t.y_t)


def period_records(evaluations: Sequence[Evaluation]) -> list[dict]:
    """Every period of every log as a dict: period, d, e, theta, x_t, y_t, then details."""
    out = []
    for evaluation in evaluations:
        for s in evaluation.scores:
            record = s.to_dict()
            record["log"] = evaluation.run.path
            record["label"] = evaluation.run.label
            record["resample"] = evaluation.resample
            out.append(record)
    return out


def write_json(evaluations: Sequence[Evaluation], path: Path) -> None:
    path.write_text(json.dumps(period_records(evaluations), indent=1) + "\n")


def write_csv(evaluations: Sequence[Evaluation], path: Path, per_agent: bool = False) -> None:
    records = period_records(evaluations)
    agents = sorted({int(i) for r in records for i in r["per_agent"]}) if per_agent else []
    fields = [*COLUMNS, "k0", "k1", "n_agents", "excluded", "log", "label", "resample"]
    fields += [f"d_{i}" for i in agents]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in records:
            row = {k: r[k] for k in (*COLUMNS, "k0", "k1", "log", "label", "resample")}
            row["n_agents"] = len(r["agents"])
            row["excluded"] = " ".join(str(i) for i in r["excluded"])
            for i in agents:
                row[f"d_{i}"] = r["per_agent"].get(str(i), "")
            writer.writerow(row)


@dataclass(frozen=True)
class Output:
    """One file to write: the option that asked for it and where it goes."""

    option: str
    path: Path


def outputs(args: argparse.Namespace) -> list[Output]:
    """The output files asked for, checked before any scoring; OutputError if one cannot
    be written: a directory, a missing or read-only directory, an input log, a figure
    format matplotlib does not write, or two options naming one file."""
    asked = [
        Output(f"--{name}", getattr(args, name))
        for name in ("json", "csv", "plot", "trajectories")
        if getattr(args, name) is not None
    ]
    inputs = [real_path(p) for p in args.logs]
    seen: dict[Path, str] = {}
    for out in asked:
        where = f"{out.option} {out.path}"
        if out.option in ("--plot", "--trajectories"):
            suffix = out.path.suffix.lower().lstrip(".")
            if suffix not in FIGURE_FORMATS:
                kinds = ", ".join(f".{f}" for f in FIGURE_FORMATS)
                raise OutputError(f"{where}: a figure file must end in {kinds}")
        if out.path.is_dir():
            raise OutputError(f"{where}: is a directory, not a file")
        resolved = real_path(out.path)
        if resolved in inputs or any(
            out.path.exists() and log.exists() and os.path.samefile(out.path, log)
            for log in args.logs
        ):
            raise OutputError(f"{where}: is an input log; the evaluator never writes over one")
        if resolved in seen:
            raise OutputError(f"{where}: {seen[resolved]} writes the same file")
        seen[resolved] = out.option
        parent = resolved.parent
        if not parent.is_dir():
            raise OutputError(f"{where}: no such directory {parent}")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{where}: directory {parent} is not writable")
    return asked


def write_outputs(
    asked: Sequence[Output], evaluations: Sequence[Evaluation], args: argparse.Namespace
) -> None:
    """Write every output to a temporary beside it, then rename them all; on any failure
    remove the temporaries and raise OutputError (no output is left half done)."""
    temporaries: list[tuple[Path, Path]] = []
    umask = os.umask(0)
    os.umask(umask)
    try:
        for out in asked:
            fd, name = tempfile.mkstemp(
                prefix=f".{out.path.name}.", suffix=out.path.suffix, dir=real_path(out.path).parent
            )
            os.close(fd)
            temp = Path(name)
            temp.chmod(0o666 & ~umask)  # as open() would have made it
            temporaries.append((temp, out.path))
            _write_one(out.option, temp, evaluations, args)
        for temp, path in temporaries:
            os.replace(temp, path)
    except OSError as exc:
        for temp, _path in temporaries:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()
        raise OutputError(f"cannot write {exc.filename or ''}: {exc.strerror or exc}") from exc


def _write_one(
    option: str, path: Path, evaluations: Sequence[Evaluation], args: argparse.Namespace
) -> None:
    if option == "--json":
        write_json(evaluations, path)
    elif option == "--csv":
        write_csv(evaluations, path, args.per_agent)
    else:
        from recorder.evaluate.plots import plot_metric, plot_trajectories

        (plot_metric if option == "--plot" else plot_trajectories)(evaluations, path)


def evaluate_path(path: Path, args: argparse.Namespace) -> Evaluation:
    """Read and score one log; RecorderError for anything that stops it."""
    log = read_log(path, topics=metric_topics)
    if log.truncated and not args.partial:
        raise LogError(
            f"{path}: truncated log (its writer stopped before finishing, or the file is "
            f"damaged there: {log.cut}); "
            "--partial scores the complete periods it holds, "
            f"python -m recorder.recover {path} rewrites it as a complete log"
        )
    bars: list[tqdm] = []

    def start(total: int) -> None:
        bars.append(
            tqdm(
                desc=path.name,
                total=total,
                unit="period",
                disable=args.no_progress,
                leave=False,
                file=sys.stderr,
            )
        )

    try:
        return evaluate_log(
            log,
            resample=args.resample,
            effort=args.effort,
            seed=args.seed,
            workers=args.workers,
            on_periods=start,
            on_score=lambda _score: bars[0].update(),
        )
    finally:
        for bar in bars:
            bar.close()


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns the exit status."""
    interrupt_on(signal.SIGINT)
    args = build_parser().parse_args(argv)
    try:
        asked = outputs(args)
        evaluations = [evaluate_path(path, args) for path in args.logs]
        write_outputs(asked, evaluations, args)
    except RecorderError as exc:
        print(f"evaluate: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("evaluate: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    text = "\n\n".join(format_table(e, args.per_agent) for e in evaluations)
    return 0 if print_quietly(text) else EXIT_BROKEN_PIPE
