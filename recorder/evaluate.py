"""Score run logs with the metric d(s) of SPEC section 7.

    python -m recorder.evaluate LOG.mcap [LOG.mcap ...] [--json F] [--csv F] [--plot F.png]
                                [--trajectories F.png] [--resample M] [--per-agent]

prints per log a table (period, d, e, theta, x_t, y_t), reading nothing but the log.
Several logs are scored one after the other and plotted as one comparison, each labelled
by its run configuration. Exit status 0, or 2 with a message for a file that is not an
MCAP run log, is truncated (unless --partial), lacks the channels the metric needs or
holds less than one period.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import textwrap
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from recorder.errors import LogError, RecorderError
from recorder.log import read_log
from recorder.metric import DEFAULT_EFFORT, DEFAULT_SEED, Evaluation, evaluate_log

EXIT_ERROR = 2
COLUMNS = ("period", "d", "e", "theta", "x_t", "y_t")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m recorder.evaluate",
        description="Score run logs with d(s): per period, the mean discrete Fréchet "
        "distance between each rover's trajectory and its desired points, minimised over "
        "one similarity transform (e, theta, x_t, y_t).",
    )
    parser.add_argument("logs", nargs="+", type=Path, metavar="LOG.mcap", help="run logs")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the periods as JSON")
    parser.add_argument("--csv", type=Path, metavar="FILE", help="write the periods as CSV")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="plot d(s) against s")
    parser.add_argument(
        "--trajectories",
        type=Path,
        metavar="FILE.png",
        help="the desired shape and each rover's last 30 positions at k = 0, 100, 250, "
        "500, 750 and the last step",
    )
    parser.add_argument(
        "--resample",
        type=_positive_int,
        default=1,
        metavar="M",
        help="sample both curves M times finer between the rovers' samples (the trajectory "
        "along its straight moves, the desired curve on the shape): d then shows the shape "
        "error without the floor of about half a step that two coarse samplings have "
        "(default 1: the paper's metric)",
    )
    parser.add_argument(
        "--per-agent", action="store_true", help="also show each agent's Fréchet distance"
    )
    parser.add_argument(
        "--effort",
        type=_positive_float,
        default=DEFAULT_EFFORT,
        metavar="X",
        help="scale the transform search's budget (default 1)",
    )
    parser.add_argument(
        "--seed", type=int, default=DEFAULT_SEED, help="seed of the search's restarts"
    )
    parser.add_argument(
        "--workers", type=_positive_int, default=None, help="threads (default: one per CPU)"
    )
    parser.add_argument(
        "--partial",
        action="store_true",
        help="score the complete periods of a truncated log instead of refusing it",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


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


def evaluate_path(path: Path, args: argparse.Namespace) -> Evaluation:
    """Read and score one log; RecorderError for anything that stops it."""
    log = read_log(path)
    if log.truncated and not args.partial:
        raise LogError(
            f"{path}: truncated log (its writer stopped before finishing); "
            "--partial scores the complete periods it holds"
        )
    bar = tqdm(
        desc=path.name, unit="period", disable=args.no_progress, leave=False, file=sys.stderr
    )
    try:
        return evaluate_log(
            log,
            resample=args.resample,
            effort=args.effort,
            seed=args.seed,
            workers=args.workers,
            on_score=lambda _score: bar.update(),
        )
    finally:
        bar.close()


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns the exit status."""
    args = build_parser().parse_args(argv)
    evaluations = []
    try:
        for path in args.logs:
            evaluations.append(evaluate_path(path, args))
    except RecorderError as exc:
        print(f"evaluate: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    print("\n\n".join(format_table(e, args.per_agent) for e in evaluations))
    try:
        if args.json:
            write_json(evaluations, args.json)
        if args.csv:
            write_csv(evaluations, args.csv, args.per_agent)
        if args.plot or args.trajectories:
            from recorder.plots import plot_metric, plot_trajectories

            if args.plot:
                plot_metric(evaluations, args.plot)
            if args.trajectories:
                plot_trajectories(evaluations, args.trajectories)
    except OSError as exc:
        print(f"evaluate: error: cannot write {exc.filename}: {exc.strerror}", file=sys.stderr)
        return EXIT_ERROR
    return 0


if __name__ == "__main__":
    sys.exit(main())
