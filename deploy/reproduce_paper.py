"""Rerun the paper's experiments and write the report: `python deploy/reproduce_paper.py`.

    python deploy/reproduce_paper.py --out report/ [--quick] [--bus [KEYS]] [--workers N]

Every experiment of docs/methods.md#the-start (and the report's sweeps beyond it) runs on the
in-process runner with 5 seeds per setting, spread over the machine's cores; the runs
are scored with the project's evaluator and ``<out>/README.md`` is written with its
figures (PNG) and ``results.json`` beside it. ``--quick``: a small subset (CI).
``--bus``: a few settings rerun as a multi-process swarm over Zenoh, shown beside the
in-process runs (KEYS: comma-separated setting keys, as results.json names them).
The estimator study (``deploy/estimator_study.py --out <out>/estimators``, run apart: it
is 1000 runs) is quoted in section 7 when ``<out>/estimators/results.json`` exists.
Exit status: 0 written; 1 a run failed; 2 bad options; 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

from bus.stopflag import interrupt_on
from deploy.paper import PaperError
from deploy.paper.experiments import SHAPES, Plan, Setting, build_plan
from deploy.paper.figures import (
    bus_figure,
    ds_figure,
    ds_panels,
    shapes_figure,
    sweep_figure,
    until,
)
from deploy.paper.report import Context, compose
from deploy.paper.runner import RunResult, Timing, run_all, score_log
from recorder.evaluate.plots import plot_trajectories

ROOT = Path(__file__).resolve().parents[1]
NOISE_STUDY = ROOT / "benchmarks" / "noise_study.py"
STUDY = Path("estimators") / "results.json"  # deploy/estimator_study.py's, quoted if there
BUS_DEFAULT = (Setting(method=1), Setting(method=2))  # fourier1, N = 3, achievement-decrease


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="reproduce_paper.py",
        description="Rerun the paper's experiments and write <out>/README.md.",
    )
    parser.add_argument("--out", default="report", help="report folder (default: report)")
    parser.add_argument("--quick", action="store_true", help="a small subset, 2 seeds (CI)")
    parser.add_argument(
        "--bus",
        nargs="?",
        const="default",
        default=None,
        metavar="KEYS",
        help="also run settings over the Zenoh bus (default: Method 1 and Method 2 on "
        "fourier1, N = 3, seed 0); KEYS: comma-separated keys of results.json",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: one per CPU)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--noise",
        type=Path,
        default=None,
        metavar="FILE",
        help="the saved output of `python benchmarks/noise_study.py` to show, instead of "
        "running the study",
    )
    parser.add_argument(
        "--from-results",
        action="store_true",
        help="redraw the report from <out>/results.json (reruns only the snapshot runs)",
    )
    return parser


def machine() -> str:
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{model}, {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}; load average {load:.1f} at the start "
        "(the machine is shared: wall time varies)"
    )


def commit(output: Path | None = None) -> str:
    """The commit of the checkout this code lives in (wherever ``output`` is),
    ``-dirty`` when a tracked file differs from it; changes under ``output`` (what the
    command writes over) do not count."""
    git = ["git", "-C", str(ROOT)]
    inside = output is not None and Path(output).resolve().is_relative_to(ROOT)
    # git refuses a pathspec outside the repository: an output elsewhere needs no exclusion
    pathspec = ["--", "."] + ([f":(exclude){Path(output).resolve()}"] if inside else [])
    try:
        head = subprocess.run(
            [*git, "rev-parse", "--short=12", "HEAD"],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
        changed = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no", *pathspec],
            capture_output=True, text=True, timeout=10, check=True,
        ).stdout.strip()  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return f"{head}-dirty" if changed else head


def noise_study(quick: bool) -> tuple[str | None, str]:
    """The sensor-noise study's output, if benchmarks/noise_study.py exists."""
    if not NOISE_STUDY.exists():
        return None, ""
    args = [sys.executable, str(NOISE_STUDY)]
    if quick and "--quick" in NOISE_STUDY.read_text(encoding="utf-8"):
        args.append("--quick")
    shown = "python benchmarks/noise_study.py" + (" --quick" if "--quick" in args else "")
    try:
        done = subprocess.run(args, capture_output=True, text=True, timeout=900, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return "(did not finish in 900 s)", shown
    if done.returncode != 0:
        return f"(exit status {done.returncode})\n{done.stdout}\n{done.stderr[-2000:]}", shown
    return done.stdout, shown


def bus_runs(
    settings: list[Setting], results: dict[str, dict[int, RunResult]], steps: int
) -> list[tuple[str, list, list]]:
    """Each setting with seed 0 as a swarm over Zenoh, scored beside its in-process run."""
    from deploy.swarm import SwarmOptions, run_swarm  # only --bus starts processes

    rows = []
    with tempfile.TemporaryDirectory(prefix="paper-bus-") as tmp:
        for setting in settings:
            config = setting.config(0, steps)
            out = Path(tmp) / f"{setting.key}.mcap"
            result = run_swarm(config, out, SwarmOptions(progress=False))
            if result.world_status != 0 or not result.log_complete:
                raise PaperError(
                    f"--bus: {setting.key} failed over the bus "
                    f"({result.failure or result.world_status}); see {result.logs}"
                )
            evaluation, _, _ = score_log(out, config)
            bus_d = [s.d for s in evaluation.scores]
            inproc = list(results[setting.key][0].d)
            label = (
                f"Method {setting.method}"
                + (f", {setting.beta}" if setting.method == 2 else "")
                + f", {setting.shape}, N = {setting.n}"
            )
            rows.append((label, inproc, bus_d))
    return rows


def _bus_settings(text: str, plan: Plan) -> list[Setting]:
    if text == "default":
        return list(BUS_DEFAULT)
    known = {s.key: s for s in plan.settings()}
    chosen = []
    for key in filter(None, (k.strip() for k in text.split(","))):
        if key not in known:
            raise PaperError(f"--bus: no setting {key!r}; keys are those of results.json")
        chosen.append(known[key])
    return chosen


def load_results(path: Path, plan: Plan) -> tuple:
    """The results, timing, date, commit and machine of an earlier run of ``plan``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise PaperError(f"--from-results: {path} cannot be read: {exc}") from exc
    if data.get("quick") != plan.quick or data.get("seeds") != list(plan.seeds):
        raise PaperError(f"--from-results: {path} is not a run of this plan (--quick?)")
    results: dict[str, dict[int, RunResult]] = {}
    for run in data["runs"]:
        result = RunResult.from_dict(run)
        results.setdefault(result.key, {})[result.seed] = result
    missing = [s.key for s in plan.settings() if s.key not in results]
    if missing:
        raise PaperError(f"--from-results: {path} lacks {', '.join(missing[:3])}")
    t = data["timing"]
    timing = Timing(t["wall"], t["cpu"], t["warm"], t["workers"], t["runs"])
    return (
        results,
        timing,
        data["date"],
        data["commit"],
        data["machine"],
        (data.get("command") or "python deploy/reproduce_paper.py (an earlier run)"),
    )


def load_study(out: Path) -> dict | None:
    """``<out>/estimators/results.json`` (deploy/estimator_study.py), None if absent."""
    path = out / STUDY
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict) or not {"outcomes", "finding", "seeds"} <= set(data):
            raise ValueError("not an estimator study's results")
    except (OSError, ValueError) as exc:
        raise PaperError(f"{path} cannot be read: {exc}") from exc
    return data


def figures(plan: Plan, results, kept, out: Path, bus) -> None:
    seeds = len(plan.seeds)
    groups = plan.groups
    shapes_figure(SHAPES, out / "shapes.png")
    first = plan.seeds[0]
    plot_trajectories(
        [until(kept[(e.setting.key, first)], plan.steps - 1) for e in plan.trajectories],
        out / "trajectories.png",
    )
    ds_figure(groups["method1"], results, "Method 1, N = 3", out / "ds_method1.png", seeds)
    panels = [
        (k.removeprefix("method2-"), v) for k, v in groups.items() if k.startswith("method2-")
    ]
    ds_panels(panels, results, "Method 2, N = 3, each beta strategy", out / "ds_method2.png", seeds)
    ds_figure(groups["agents"], results, "fourier1, more agents", out / "ds_agents.png", seeds)
    ds_figure(groups["polygons"], results, "N = 3, polygons", out / "ds_polygons.png", seeds)
    ds_figure(
        groups["estimator"], results, "Method 2, fourier1, N = 3: the estimator",
        out / "ds_estimator.png", seeds,
    )  # fmt: skip
    sweeps = [
        ("against the number of agents N", "N", True, groups["sweep-n"]),
        ("against the gain alpha (N = 3)", "alpha", True, groups["sweep-alpha"]),
        ("against the links' dropout (N = 3)", "dropout probability", False,
         groups["sweep-dropout"]),
        ("against the links' latency (N = 3)", "latency (s; one step is 0.05 s)", False,
         groups["sweep-latency"]),
    ]  # fmt: skip
    sweep_figure(sweeps, results, out / "sweeps.png", seeds)
    if bus:
        bus_figure(bus, out / "bus.png")


def main(argv: list[str] | None = None) -> int:
    interrupt_on(signal.SIGINT)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.workers is not None and args.workers < 1:
        parser.error("--workers must be at least 1")
    out = Path(args.out)
    if args.noise is not None and not args.noise.is_file():
        parser.error(f"--noise {args.noise}: no such file")
    if out.exists() and not out.is_dir():
        parser.error(f"--out {out}: exists and is not a folder")
    plan = build_plan(quick=args.quick)
    try:
        bus_settings = _bus_settings(args.bus, plan) if args.bus else []
    except PaperError as exc:
        parser.error(str(exc))
    command = "python deploy/reproduce_paper.py " + shlex.join(
        sys.argv[1:] if argv is None else argv
    )
    date = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    host, revision = machine(), commit(out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = plan.tasks()
    keep_keys = {e.setting.key for e in plan.trajectories}
    first = plan.seeds[0]
    print(f"{len(tasks)} runs of {plan.steps} steps ({len(plan.settings())} settings x "
          f"{len(plan.seeds)} seeds)", flush=True)  # fmt: skip
    keep = lambda s, seed: seed == first and s.key in keep_keys  # noqa: E731
    try:
        if args.from_results:
            redraw = command.strip()
            results, timing, date, revision, host, command = load_results(
                out / "results.json", plan
            )
            command = f"{command}` (figures redrawn by `{redraw}"
            snapshots = [(e.setting, first) for e in plan.trajectories]
            _, kept, _ = run_all(snapshots, plan.steps, keep, args.workers, progress=False)
        else:
            results, kept, timing = run_all(
                tasks, plan.steps, keep, workers=args.workers, progress=not args.no_progress
            )
        runs = [r.to_dict() for per in results.values() for r in per.values()]
        data = {
            "command": command.split("`")[0].strip(),
            "date": date, "commit": revision, "machine": host, "quick": plan.quick,
            "seeds": list(plan.seeds), "steps": plan.steps,
            "timing": {"wall": timing.wall, "cpu": timing.cpu, "warm": timing.warm,
                       "workers": timing.workers, "runs": timing.runs},
            "runs": sorted(runs, key=lambda r: (r["key"], r["seed"])),
        }  # fmt: skip
        (out / "results.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
        print(f"runs: {timing.wall:.0f} s wall, {timing.cpu:.0f} s CPU", flush=True)
        bus, bus_seconds = None, 0.0
        if bus_settings:
            start = time.perf_counter()
            missing = [s for s in bus_settings if s.key not in results]
            if missing:
                more, _, _ = run_all([(s, 0) for s in missing], plan.steps, lambda s, k: False,
                                     workers=1, progress=False)  # fmt: skip
                results.update(more)
            bus = bus_runs(bus_settings, results, plan.steps)
            bus_seconds = time.perf_counter() - start
        if args.noise is not None:
            noise = args.noise.read_text(encoding="utf-8")
            noise_command = "python benchmarks/noise_study.py"
        else:
            noise, noise_command = noise_study(plan.quick)
        figures(plan, results, kept, out, bus)
    except (PaperError, OSError) as exc:
        print(f"reproduce_paper: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("reproduce_paper: interrupted; the report was not written", file=sys.stderr)
        return 130
    try:
        study = load_study(out)
    except PaperError as exc:
        print(f"reproduce_paper: {exc}", file=sys.stderr)
        return 1
    ctx = Context(
        command=command.strip(), date=date, commit=revision, machine=host,
        wall=timing.wall, cpu=timing.cpu, warm=timing.warm, workers=timing.workers,
        runs=timing.runs, noise=noise, noise_command=noise_command, bus=bus,
        bus_seconds=bus_seconds, study=study,
    )  # fmt: skip
    (out / "README.md").write_text(compose(plan, results, ctx), encoding="utf-8")
    print(f"wrote {out / 'README.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
