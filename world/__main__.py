"""python -m world --config FILE --listen ENDPOINT: the world node."""

import argparse
import sys

from agents.cli import config_option
from bus.cli import add_bus_options, bus_config
from bus.shell import run_node
from world.node import WorldNodeConfig, main, pace_problem


def parse(argv: list[str] | None = None) -> WorldNodeConfig:
    parser = argparse.ArgumentParser(prog="python -m world", description=__doc__)
    parser.add_argument(
        "--config",
        required=True,
        metavar="FILE",
        help="the run configuration (JSON, as the launcher writes it)",
    )
    parser.add_argument(
        "--ready-timeout",
        type=float,
        default=30.0,
        help="seconds to wait for every agent and the recorder (default 30)",
    )
    parser.add_argument(
        "--no-recorder",
        action="store_true",
        help="start without waiting for a recorder, and do not pause when none is there",
    )
    parser.add_argument(
        "--recorder-timeout",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="seconds the run stays paused for a lost recorder before it fails, exit 3 "
        "(default 10)",
    )
    parser.add_argument(
        "--recorder-lead",
        type=int,
        default=500,
        metavar="STEPS",
        help="lockstep: steps the world may run ahead of what the recorder has flushed to "
        "disk, the most a killed recorder loses; above the recorder's --flush-steps + 2 "
        "(default 500)",
    )
    parser.add_argument(
        "--pace",
        type=float,
        default=None,
        metavar="STEPS_PER_S",
        help="lockstep: at most this many steps a second, to watch a run as it goes or to "
        "keep it from taking every core; the states are the same (default: as fast as the "
        "agents answer; a run with real rovers: one step a dt)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_bus_options(parser, mode="peer")
    args = parser.parse_args(argv)
    for name in ("ready_timeout", "recorder_timeout"):
        value = getattr(args, name)
        if not 0 < value < 1e6:  # also nan
            parser.error(f"--{name.replace('_', '-')} must lie in (0, 1e6) seconds, got {value}")
    if not 2 < args.recorder_lead <= 10**9:
        parser.error(f"--recorder-lead must lie in (2, 1e9] steps, got {args.recorder_lead}")
    run_config = config_option(parser, args.config)
    if args.pace is not None and (problem := pace_problem(args.pace, run_config)):
        parser.error(f"--pace: {problem}")
    return WorldNodeConfig(
        run_config=run_config,
        bus=bus_config(parser, args),
        ready_timeout=args.ready_timeout,
        wait_for_recorder=not args.no_recorder,
        progress=not args.quiet,
        recorder_timeout=args.recorder_timeout,
        recorder_lead=args.recorder_lead,
        pace=args.pace,
    )


if __name__ == "__main__":
    sys.exit(run_node("world", main, parse()))
