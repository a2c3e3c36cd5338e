"""Run every benchmark script of benchmarks/ and write benchmarks/RESULTS.md.

    python benchmarks/run_all.py            # every script, full size
    python benchmarks/run_all.py --quick    # a smoke run: --quick where a script has it,
                                            # else --steps 200 where it has that
    python benchmarks/run_all.py --only bench_swarm,zenoh_floor --out /tmp/RESULTS.md

A benchmark script is any ``benchmarks/*.py`` with a ``__main__`` block (this one and
helpers without one excluded): a new script is picked up without being listed here.
Each runs as a subprocess from the repository root; its output is quoted in RESULTS.md
with its exit status, wall and CPU seconds. A script that hands figures over with
``results.record`` (see benchmarks/results.py) gets them tabled with their baselines and
ratios; for the others the lines of their output that state a ratio are quoted. The
machine, the date and the commit head the page. Exit status: 0 if every script exited
0, 1 otherwise, 2 for bad options.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from results import children_cpu

from deploy.reproduce_paper import commit, machine

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MAIN_GUARD = re.compile(r"^if __name__ == ['\"]__main__['\"]:", re.MULTILINE)
# Sizes beyond a script's defaults: the project's benchmark sizes (N up to 100).
FULL_ARGS = {
    "bench_swarm.py": (
        "--agents",
        "3,10,30,60,100",
        "--cases",
        "lockstep,realtime,ctrl-c,callbacks",
    ),  # fmt: skip
    "intruder_run.py": ("stuck",),
}
QUICK_ARGS = {
    "bench_swarm.py": ("--agents", "3,10"),
    "intruder_run.py": ("stuck", "--seconds", "5"),  # its MODE: a listener stuck in its callback
}
RATIO_LINE = re.compile(r"(\d[\d,.]*\s?x\b|\bratio\b|\bshare\b|\bvs\b|\d+%)", re.IGNORECASE)
TIMEOUT = {"full": 1800.0, "quick": 600.0}


@dataclass
class ScriptRun:
    name: str
    summary: str
    args: list[str]
    status: int | None = None  # None: timed out
    wall: float = 0.0
    cpu: float = 0.0
    output: str = ""
    errors: str = ""
    load: float = 0.0  # the 1-minute load average when it started
    figures: list[dict] = field(default_factory=list)


def discover(folder: Path = HERE) -> list[Path]:
    """Every runnable benchmark script of ``folder``, by name."""
    me = Path(__file__).resolve()
    return sorted(
        p
        for p in folder.glob("*.py")
        if p.resolve() != me and MAIN_GUARD.search(p.read_text(encoding="utf-8"))
    )


def summary_line(source: str) -> str:
    """The first line of the module docstring."""
    match = re.match(r'\s*(?:#[^\n]*\n\s*)*[rRuU]?("""|\'\'\')\s*(.*?)\s*$', source, re.MULTILINE)
    return match.group(2).rstrip(". ") if match else ""


def arguments(path: Path, quick: bool) -> list[str]:
    source = path.read_text(encoding="utf-8")
    if quick:
        if '"--quick"' in source:
            return ["--quick", *QUICK_ARGS.get(path.name, ())]
        extra = ["--steps", "200"] if '"--steps"' in source else []
        return [*extra, *QUICK_ARGS.get(path.name, ())]
    return list(FULL_ARGS.get(path.name, ()))


def run_script(path: Path, quick: bool) -> ScriptRun:
    source = path.read_text(encoding="utf-8")
    run = ScriptRun(path.name, summary_line(source), arguments(path, quick))
    with tempfile.TemporaryDirectory(prefix="bench-") as tmp:
        figures = Path(tmp) / "figures.jsonl"
        env = {**os.environ, "BENCH_FIGURES": str(figures)}
        run.load = os.getloadavg()[0]
        cpu0, wall0 = children_cpu(), time.perf_counter()
        try:
            done = subprocess.run(
                [sys.executable, str(path), *run.args],
                cwd=ROOT, env=env, capture_output=True, text=True,
                timeout=TIMEOUT["quick" if quick else "full"],
            )  # fmt: skip
            run.status, run.output, run.errors = done.returncode, done.stdout, done.stderr
        except subprocess.TimeoutExpired as exc:
            run.output = _text(exc.stdout)
            run.errors = _text(exc.stderr) + f"\n(timed out after {exc.timeout:.0f} s)"
        run.wall = time.perf_counter() - wall0
        run.cpu = children_cpu() - cpu0
        if figures.exists():
            for line in figures.read_text(encoding="utf-8").splitlines():
                try:
                    run.figures.append(json.loads(line))
                except ValueError:
                    run.errors += f"\n(an unreadable figure line: {line[:80]!r})"
    return run


def _text(data: bytes | str | None) -> str:
    if data is None:
        return ""
    return data if isinstance(data, str) else data.decode("utf-8", "replace")


def _number(value: object) -> str:
    if not isinstance(value, int | float):
        return "-"
    return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.4g}"


def figure_rows(runs: list[ScriptRun]) -> list[str]:
    rows = [
        "| script | figure | value | baseline (same run) | baseline value | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for run in runs:
        for f in run.figures:
            ratio = f.get("ratio")
            rows.append(
                f"| {run.name} | {f.get('name', '?')} | {_number(f.get('value'))} "
                f"{f.get('unit', '')} | {f.get('baseline') or '-'} | "
                f"{_number(f.get('baseline_value'))} | "
                f"{'-' if ratio is None else f'{ratio:.3g}x'} |"
            )
    return rows


def compose(runs: list[ScriptRun], quick: bool, host: str, revision: str, date: str) -> str:
    out = ["# Benchmark results", ""]
    out.append(
        f"Written by `python benchmarks/run_all.py{' --quick' if quick else ''}` on {date}, "
        f"commit `{revision}`."
    )
    out.append("")
    out.append(f"- machine: {host}")
    total_wall = sum(r.wall for r in runs)
    total_cpu = sum(r.cpu for r in runs)
    out.append(
        f"- {len(runs)} scripts, {total_wall:.0f} s wall, {total_cpu:.0f} s CPU; this machine "
        "is shared and its speed drifts by up to a factor of two within minutes: read the "
        "ratios (figure and baseline measured in the same run) rather than the absolute "
        "figures."
    )
    if runs:
        loads = [r.load for r in runs]
        out.append(
            f"- load average (1 min) when each script started: {min(loads):.1f} to "
            f"{max(loads):.1f} on {os.cpu_count()} cores (the table below gives each)"
        )
    if quick:
        out.append("- **a `--quick` smoke run: reduced sizes, not the project's figures.**")
    failed = [r.name for r in runs if r.status != 0]
    out.append(f"- failed: {', '.join(failed)}" if failed else "- every script exited 0")
    out.append("")
    if any(r.figures for r in runs):
        out.append("## Figures against their baselines")
        out.append("")
        out.extend(figure_rows(runs))
        out.append("")
    out.append("| script | what it measures | arguments | exit | wall s | CPU s | load at start |")
    out.append("|---|---|---|---|---|---|---|")
    for r in runs:
        status = "timed out" if r.status is None else str(r.status)
        out.append(
            f"| [{r.name}](#{_anchor(r.name)}) | {r.summary} | `{' '.join(r.args) or '-'}` | "
            f"{status} | {r.wall:.0f} | {r.cpu:.0f} | {r.load:.1f} |"
        )
    out.append("")
    for r in runs:
        out.append(f"## {r.name}")
        out.append("")
        out.append(f"`python benchmarks/{r.name} {' '.join(r.args)}`".replace(" `", "`"))
        out.append("")
        if not r.figures:
            lines = [line.rstrip() for line in r.output.splitlines() if RATIO_LINE.search(line)]
            if lines:
                out.append("Its lines that state a ratio or a share:")
                out.append("")
                out.append("```")
                out.extend(lines)
                out.append("```")
                out.append("")
        out.append("<details><summary>the whole output</summary>")
        out.append("")
        out.append("```")
        out.append(r.output.rstrip() or "(no output)")
        if r.status != 0 and r.errors.strip():
            out.append("--- stderr (last 40 lines) ---")
            out.extend(r.errors.rstrip().splitlines()[-40:])
        out.append("```")
        out.append("")
        out.append("</details>")
        out.append("")
    return "\n".join(out)


def _anchor(name: str) -> str:
    return re.sub(r"[^a-z0-9_-]", "", name.lower().replace(" ", "-"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="run_all.py", description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a smoke run at reduced sizes")
    parser.add_argument("--only", default="", help="comma-separated script names to run")
    parser.add_argument(
        "--out", default=str(HERE / "RESULTS.md"), help="where to write (default: RESULTS.md)"
    )
    args = parser.parse_args(argv)
    scripts = discover()
    if args.only:
        wanted = {n.strip().removesuffix(".py") for n in args.only.split(",") if n.strip()}
        unknown = wanted - {p.stem for p in scripts}
        if unknown:
            parser.error(
                f"--only: no benchmark script {', '.join(sorted(unknown))}; there are "
                f"{', '.join(p.stem for p in scripts)}"
            )
        scripts = [p for p in scripts if p.stem in wanted]
    host, revision = machine(), commit(Path(args.out))
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    runs = []
    for path in scripts:
        print(f"{path.name} {' '.join(arguments(path, args.quick))} ...", end=" ", flush=True)
        run = run_script(path, args.quick)
        status = "timed out" if run.status is None else f"exit {run.status}"
        print(f"{status}, {run.wall:.0f} s", flush=True)
        runs.append(run)
    Path(args.out).write_text(compose(runs, args.quick, host, revision, date), encoding="utf-8")
    print(f"wrote {args.out}")
    return 0 if all(r.status == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
