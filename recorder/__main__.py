"""python -m recorder --config FILE --connect ENDPOINT --out FILE.mcap: the recorder node."""

import argparse
import sys
from pathlib import Path

from bus.shell import add_bus_options, bus_config, config_option, run_node
from recorder.node import RecorderNodeConfig, main


def parse(argv: list[str] | None = None) -> RecorderNodeConfig:
    parser = argparse.ArgumentParser(prog="python -m recorder", description=__doc__)
    parser.add_argument("--config", required=True, metavar="FILE", help="the run configuration")
    parser.add_argument("--out", required=True, type=Path, help="the MCAP log to write")
    parser.add_argument(
        "--flush-interval", type=float, default=1.0, help="seconds between flushes (at most 1)"
    )
    add_bus_options(parser, mode="client")
    args = parser.parse_args(argv)
    if not 0 < args.flush_interval <= 1.0:
        parser.error(f"--flush-interval must lie in (0, 1], got {args.flush_interval}")
    run_config = config_option(parser, args.config)
    return RecorderNodeConfig(
        run_config=run_config,
        bus=bus_config(parser, args),
        out=args.out,
        flush_interval=args.flush_interval,
    )


if __name__ == "__main__":
    sys.exit(run_node("recorder", main, parse()))
