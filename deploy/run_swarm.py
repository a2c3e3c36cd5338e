"""Start a swarm run: `python deploy/run_swarm.py --agents 30` (see --help)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bus.errors import BusError
from bus.links import LinkTable, parse_per_agent
from bus.runconfig import CLOCKS
from bus.session import check_endpoint
from deploy.inproc import run_inproc
from deploy.options import add_run_options, log_path, run_config
from deploy.swarm import SwarmOptions, run_swarm


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="run_swarm.py",
        description="Cyclic-pursuit swarm: N agent processes, the world and the recorder on "
        "Zenoh (or, with --inproc, everything in this process).",
    )
    parser.add_argument(
        "--inproc",
        action="store_true",
        help="run every controller and the world in this process, no bus",
    )
    add_run_options(parser)
    swarm = parser.add_argument_group("swarm")
    swarm.add_argument("--clock", choices=CLOCKS, default="lockstep")
    swarm.add_argument("--rate", type=float, default=20.0, help="realtime ticks per second")
    for name, unit in (("latency", "seconds"), ("jitter", "seconds"), ("dropout", "probability")):
        swarm.add_argument(
            f"--{name}",
            default="0",
            metavar="X|X0,X1,...",
            help=f"{unit}, for every agent link or one per agent (default 0)",
        )
    swarm.add_argument(
        "--link-config",
        type=Path,
        default=None,
        metavar="FILE",
        help="per-link latency/jitter/dropout (JSON); overrides the three above",
    )
    swarm.add_argument(
        "--step-timeout",
        type=float,
        default=1.0,
        help="lockstep: seconds to wait for an agent's command (default 1)",
    )
    swarm.add_argument(
        "--endpoint",
        default=None,
        help="where the world listens (default tcp/127.0.0.1:<free port>)",
    )
    swarm.add_argument(
        "--ready-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for every process before step 0",
    )
    return parser


def link_table(parser: argparse.ArgumentParser, args: argparse.Namespace) -> LinkTable:
    try:
        if args.link_config is not None:
            return LinkTable.from_file(args.link_config, args.agents)
        return LinkTable.from_options(
            args.agents,
            latency=parse_per_agent(args.latency),
            jitter=parse_per_agent(args.jitter),
            dropout=parse_per_agent(args.dropout),
        )
    except BusError as exc:
        parser.error(str(exc))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not (args.rate > 0 and args.rate < 1e4):
        parser.error(f"--rate must lie in (0, 10000) Hz, got {args.rate}")
    if args.inproc and args.clock == "realtime":
        parser.error("--inproc runs lockstep only; drop --clock realtime")
    if args.endpoint is not None:
        try:
            check_endpoint(args.endpoint, listening=True)
        except BusError as exc:
            parser.error(f"--endpoint: {exc}")
    extra = {"clock": args.clock, "rate": args.rate, "step_timeout": args.step_timeout}
    if args.clock == "realtime":
        extra["dt"] = 1.0 / args.rate
    config = run_config(parser, args, **extra)
    links = link_table(parser, args)
    if not links.is_ideal:
        config = config.replace(links=links.to_wire())
    out = log_path(args, config)
    if args.inproc:
        summary = run_inproc(config, out, progress=not args.no_progress)
        rate = summary.agent_steps / summary.times.total
        print(
            f"{summary.steps} steps, {config.n_agents} agents, "
            f"{rate:,.0f} agent-steps/s; log: {summary.path}"
        )
        return 0
    result = run_swarm(
        config,
        out,
        SwarmOptions(
            endpoint=args.endpoint, ready_timeout=args.ready_timeout, progress=not args.no_progress
        ),
    )
    failed = {n: c for n, c in result.statuses.items() if c not in (0, None)}
    state = "interrupted" if result.interrupted else "done"
    ready = f"ready in {result.ready_seconds:.2f} s" if result.ready_seconds else "never ready"
    rate = (
        f", {config.steps / result.run_seconds:,.0f} steps/s"
        if result.run_seconds and not result.interrupted
        else ""
    )
    print(f"{state}: {config.n_agents} agents, {ready}{rate}; log: {result.path}")
    if failed:
        print(f"processes that failed: {failed}; their output is in {result.logs}", file=sys.stderr)
    return 0 if result.world_status == 0 and not result.interrupted else 1


if __name__ == "__main__":
    sys.exit(main())
