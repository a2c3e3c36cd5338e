"""python -m deploy.runs list|remove: the runs under runs/, and removing old ones.

    python -m deploy.runs list [--dir runs] [--json]
    python -m deploy.runs remove [--dir runs] (--older-than AGE | --keep N | RUN ...) [--yes]

A run is what one launch leaves beside its log: ``<run>.mcap``, ``<run>.logs/`` (the
processes' output, run.json, pids.json) and ``<run>.recovered.mcap``; any of them makes
the run. ``list`` shows each run's id, date (the log's modification time, else its
folder's), outcome (``recorder.info``: the ``run-summary`` event's outcome; ``truncated``
for a log cut short; ``no log``; ``unreadable``) and size, oldest first.

``remove`` removes the runs named, or those older than AGE (``30m``, ``12h``, ``7d``,
``2w``), all but the newest N (``--keep N``), or both filters at once. A run whose
processes are still running (a pid of its pids.json alive with the run's id on its
command line) is never removed. It lists what it would remove and asks on the terminal;
``--yes`` removes without asking; without a terminal to ask on (stdin a pipe, a file,
/dev/null) and without ``--yes`` it refuses and removes nothing.

Exit status 0; 1 if the answer was not yes; 2 for a bad option, or a refusal.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from bus.cli import OneLineErrors
from recorder.errors import RecorderError

EXIT_ERROR = 2
EXIT_DECLINED = 1
DEFAULT_DIR = Path("runs")
UNITS = {"s": 1, "m": 60, "h": 3600, "d": 86400, "w": 7 * 86400}
_MEMBERS = ((".recovered.mcap", "file"), (".mcap", "file"), (".logs", "dir"))


@dataclass(frozen=True)
class Run:
    """One run under the runs folder."""

    id: str
    date: float  # Unix time
    outcome: str
    size: int  # bytes of every file of the run
    paths: tuple[str, ...]
    running: bool = False

    def to_dict(self) -> dict:
        out = asdict(self)
        out["date"] = time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(self.date))
        return out


def _member(path: Path) -> str | None:
    """The run id a file or folder of the runs folder belongs to, or None."""
    if path.name.startswith("."):  # a temporary (a recorder's, render's, recover's)
        return None
    for suffix, kind in _MEMBERS:
        if path.name.endswith(suffix) and len(path.name) > len(suffix):
            if (kind == "dir") == path.is_dir():
                return path.name[: -len(suffix)]
    return None


def _size(path: Path) -> int:
    if path.is_symlink() or not path.is_dir():
        return path.lstat().st_size
    return sum(p.lstat().st_size for p in path.rglob("*") if not p.is_dir() or p.is_symlink())


def _outcome(log: Path) -> str:
    from recorder.logfile.info import log_info  # (it reads the summary and indexes only)

    try:
        info = log_info(log)
    except RecorderError:
        return "unreadable"
    if not info.complete:
        return "truncated"
    return info.outcome or "unknown"


def _running(run_id: str, logs: Path) -> bool:
    """True if a pid of the run's pids.json is alive with the run's id on its command line."""
    try:
        pids = json.loads((logs / "pids.json").read_text())
    except (OSError, ValueError):
        return False
    values = pids.values() if isinstance(pids, dict) else ()
    for pid in values:
        if type(pid) is not int:
            continue
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if run_id.encode() in command:
            return True
    return False


def find_runs(folder: Path) -> list[Run]:
    """The runs under ``folder``, oldest first; RecorderError if it is not a folder."""
    if not folder.is_dir():
        raise RecorderError(f"{folder}: no such folder")
    members: dict[str, list[Path]] = {}
    for path in sorted(folder.iterdir()):
        run_id = _member(path)
        if run_id is not None:
            members.setdefault(run_id, []).append(path)
    runs = []
    for run_id, paths in members.items():
        log, logs = folder / f"{run_id}.mcap", folder / f"{run_id}.logs"
        dated = log if log.is_file() else paths[0]
        runs.append(
            Run(
                id=run_id,
                date=dated.stat().st_mtime,
                outcome=_outcome(log) if log.is_file() else "no log",
                size=sum(_size(p) for p in paths),
                paths=tuple(str(p) for p in paths),
                running=logs.is_dir() and _running(run_id, logs),
            )
        )
    return sorted(runs, key=lambda r: (r.date, r.id))


def parse_age(text: str) -> float:
    """Seconds of ``30m``, ``12h``, ``7d``, ``2w`` (``s`` too); ValueError otherwise."""
    match = re.fullmatch(r"(\d+(?:\.\d+)?)([smhdw])", text.strip())
    if match is None:
        raise ValueError(f"not an age: {text!r} (a number and s, m, h, d or w: 7d)")
    return float(match.group(1)) * UNITS[match.group(2)]


def chosen(
    runs: Sequence[Run],
    *,
    names: Sequence[str] = (),
    older_than: float | None = None,
    keep: int | None = None,
    now: float | None = None,
) -> list[Run]:
    """The runs to remove: those named, or those passing every filter given (older than
    ``older_than`` seconds; not among the ``keep`` newest). Never a running one.
    RecorderError for a name that is no run."""
    if names:
        by_id = {r.id: r for r in runs}
        missing = [n for n in names if n not in by_id]
        if missing:
            raise RecorderError(f"no such run: {', '.join(missing)}")
        out = [by_id[n] for n in dict.fromkeys(names)]
    else:
        now = time.time() if now is None else now
        out = list(runs)  # oldest first
        if keep is not None:
            out = out[: max(len(out) - keep, 0)]
        if older_than is not None:
            out = [r for r in out if now - r.date > older_than]
    return [r for r in out if not r.running]


def remove_run(run: Run) -> None:
    for name in run.paths:
        path = Path(name)
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB"


def format_runs(runs: Sequence[Run]) -> str:
    width = max((len(r.id) for r in runs), default=2)
    lines = [f"{'id':<{width}}  {'date':<19}  {'outcome':<14}  {'size':>10}"]
    for r in runs:
        date = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(r.date))
        outcome = "running" if r.running else r.outcome
        lines.append(f"{r.id:<{width}}  {date}  {outcome:<14}  {_mb(r.size):>10}")
    lines.append(f"{len(runs)} runs, {_mb(sum(r.size for r in runs))}")
    return "\n".join(lines)


def _age(text: str) -> float:
    try:
        return parse_age(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _count(text: str) -> int:
    if not text.isdigit():
        raise argparse.ArgumentTypeError(f"not an integer >= 0: {text!r}")
    return int(text)


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        name="runs",
        prog="python -m deploy.runs",
        description="List the runs under a runs folder (id, date, outcome, size), or remove "
        "old ones; a log is never removed without a yes on the terminal or --yes.",
        epilog="Exit status: 0; 1 if the answer was not yes; 2 for a bad option or a refusal "
        "(one line on stderr).",
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="list|remove")
    listing = commands.add_parser("list", help="the runs, oldest first")
    remove = commands.add_parser("remove", help="remove runs (asks first)")
    for sub in (listing, remove):
        sub.error = parser.error  # type: ignore[method-assign]
        sub.add_argument(
            "--dir", type=Path, default=DEFAULT_DIR, help="the runs folder (default runs/)"
        )
    listing.add_argument("--json", action="store_true", help="a JSON list (default: a table)")
    remove.add_argument("runs", nargs="*", metavar="RUN", help="run ids to remove")
    remove.add_argument(
        "--older-than",
        type=_age,
        metavar="AGE",
        help="runs older than AGE: a number and s, m, h, d or w (7d, 12h)",
    )
    remove.add_argument("--keep", type=_count, metavar="N", help="all runs but the newest N")
    remove.add_argument(
        "--yes", action="store_true", help="remove without asking (default: ask on the terminal)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "remove":
        filters = args.older_than is not None or args.keep is not None
        if args.runs and filters:
            parser.error("give run ids, or --older-than / --keep, not both")
        if not args.runs and not filters:
            parser.error("remove needs run ids, --older-than AGE or --keep N")
    try:
        runs = find_runs(args.dir)
        if args.command == "list":
            print(
                json.dumps([r.to_dict() for r in runs], indent=1)
                if args.json
                else format_runs(runs)
            )
            return 0
        doomed = chosen(runs, names=args.runs, older_than=args.older_than, keep=args.keep)
    except RecorderError as exc:
        print(f"runs: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    skipped = [r.id for r in runs if r.running and (not args.runs or r.id in args.runs)]
    if skipped:
        print(f"runs: still running, kept: {', '.join(skipped)}", file=sys.stderr)
    if not doomed:
        print("runs: nothing to remove")
        return 0
    print(format_runs(doomed))
    if not args.yes:
        if not sys.stdin.isatty():
            print(
                "runs: error: not removing: no terminal to ask on (stdin is not a tty); "
                "give --yes to remove",
                file=sys.stderr,
            )
            return EXIT_ERROR
        try:
            answer = input(
                f"remove these {len(doomed)} runs ({_mb(sum(r.size for r in doomed))})? [y/N] "
            )
        except EOFError:
            answer = ""
        if answer.strip().lower() not in ("y", "yes"):
            print("runs: nothing removed")
            return EXIT_DECLINED
    for run in doomed:
        remove_run(run)
    print(f"runs: removed {len(doomed)} runs ({_mb(sum(r.size for r in doomed))})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
