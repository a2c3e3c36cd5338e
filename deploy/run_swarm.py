"""Start a swarm run: `python deploy/run_swarm.py --agents 30` (see --help)."""

from __future__ import annotations

import argparse
import sys

from deploy.inproc import run_inproc
from deploy.options import add_run_options, log_path, run_config


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="run_swarm.py",
        description="Cyclic-pursuit swarm: N agents, the world and the recorder.",
    )
    parser.add_argument(
        "--inproc",
        action="store_true",
        help="run every controller and the world in this process, no bus",
    )
    add_run_options(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    config = run_config(parser, args)
    out = log_path(args, config)
    if args.inproc:
        summary = run_inproc(config, out, progress=not args.no_progress)
        rate = summary.agent_steps / summary.times.total
        print(
            f"{summary.steps} steps, {config.n_agents} agents, "
            f"{rate:,.0f} agent-steps/s; log: {summary.path}"
        )
        return 0
    parser.error("the multi-process swarm is not built yet; use --inproc")
    return 2


if __name__ == "__main__":
    sys.exit(main())
