"""python -m world --config FILE --listen ENDPOINT: the world node."""

import argparse
import sys

from bus.shell import add_bus_options, bus_config, config_option, run_node
from world.node import WorldNodeConfig, main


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
        "--no-recorder", action="store_true", help="start without waiting for a recorder"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_bus_options(parser, mode="peer")
    args = parser.parse_args(argv)
    if not args.ready_timeout > 0:
        parser.error(f"--ready-timeout must be > 0, got {args.ready_timeout}")
    run_config = config_option(parser, args.config)
    return WorldNodeConfig(
        run_config=run_config,
        bus=bus_config(parser, args),
        ready_timeout=args.ready_timeout,
        wait_for_recorder=not args.no_recorder,
        progress=not args.quiet,
    )


if __name__ == "__main__":
    sys.exit(run_node("world", main, parse()))
