"""Command-line options shared by the launchers: parsed and validated before anything starts."""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from agents.errors import AgentsError
from agents.shapes import load_shape
from bus.errors import BusError
from bus.runconfig import BETA_STRATEGIES, ESTIMATORS, RunConfig

RUNS_DIR = Path("runs")


def add_run_options(parser: argparse.ArgumentParser) -> None:
    """The options that define a run (SPEC sections 2-6)."""
    defaults = RunConfig()
    run = parser.add_argument_group("run")
    run.add_argument("--agents", type=int, default=defaults.n_agents, help="N (default 3)")
    run.add_argument(
        "--shape",
        default="fourier1",
        help="a built-in shape name or a .csv/.json file (default fourier1)",
    )
    run.add_argument("--method", type=int, choices=(1, 2), default=defaults.method)
    run.add_argument(
        "--beta",
        choices=BETA_STRATEGIES,
        default=defaults.beta,
        help="Method 2's rotation probability strategy",
    )
    run.add_argument("--estimator", choices=ESTIMATORS, default=defaults.estimator)
    run.add_argument("--steps", type=int, default=defaults.steps, help="K (default 1000)")
    run.add_argument("--eta", type=float, default=defaults.eta)
    run.add_argument("--alpha", type=float, default=defaults.alpha)
    run.add_argument("--seed", type=int, default=defaults.seed)
    run.add_argument(
        "--frame-spread",
        type=float,
        default=defaults.frame_spread,
        help="body frames psi_i are drawn in [-spread, spread) (default pi)",
    )
    run.add_argument(
        "--dt", type=float, default=defaults.dt, help="emulated seconds per step (default 0.05)"
    )
    run.add_argument(
        "--cmd-timeout",
        type=float,
        default=defaults.cmd_timeout,
        help="a rover stops after this many seconds without a command",
    )
    run.add_argument("--run-id", default=None, help="the run's id in every key (default: time)")
    run.add_argument(
        "--out", type=Path, default=None, help="the log file (default runs/<run-id>.mcap)"
    )
    run.add_argument("--no-progress", action="store_true", help="no progress bar")


def default_run_id(args: argparse.Namespace) -> str:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return f"{stamp}-m{args.method}-n{args.agents}-{Path(args.shape).stem}"


def run_config(parser: argparse.ArgumentParser, args: argparse.Namespace, **extra) -> RunConfig:
    """The validated RunConfig, or exit 2 with the problem named (parser.error).

    ``extra`` sets further fields, or overrides those of the common options.
    """
    for name in ("eta", "alpha", "frame_spread", "dt", "cmd_timeout"):
        if not math.isfinite(getattr(args, name)):
            parser.error(f"--{name.replace('_', '-')} must be finite")
    try:
        shape = load_shape(args.shape)
        fields = {
            "run_id": args.run_id or default_run_id(args),
            "n_agents": args.agents,
            "shape": shape.spec(),
            "method": args.method,
            "beta": args.beta,
            "estimator": args.estimator,
            "eta": args.eta,
            "alpha": args.alpha,
            "steps": args.steps,
            "seed": args.seed,
            "frame_spread": args.frame_spread,
            "dt": args.dt,
            "cmd_timeout": args.cmd_timeout,
        }
        return RunConfig(**{**fields, **extra})
    except (AgentsError, BusError) as exc:
        parser.error(str(exc))


def log_path(args: argparse.Namespace, config: RunConfig) -> Path:
    return args.out if args.out is not None else RUNS_DIR / f"{config.run_id}.mcap"
