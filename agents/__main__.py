"""python -m agents --id I --run RUN --connect ENDPOINT [--config FILE]: one agent node."""

from bus.stopflag import StopFlag

if __name__ == "__main__":
    StopFlag.install()  # first: a Ctrl-C during the imports below is a clean stop

import argparse  # noqa: E402
import sys  # noqa: E402

from agents.cli import config_option  # noqa: E402
from agents.errors import AgentsError  # noqa: E402
from agents.node import AgentNodeConfig, main  # noqa: E402
from agents.plugin import plugin_of  # noqa: E402
from bus.cli import add_bus_options, bus_config  # noqa: E402
from bus.shell import run_node  # noqa: E402


def parse(argv: list[str] | None = None) -> AgentNodeConfig:
    parser = argparse.ArgumentParser(prog="python -m agents", description=__doc__)
    parser.add_argument("--id", type=int, required=True, help="this agent's index i")
    parser.add_argument("--run", required=True, help="the run id of the key expressions")
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="the run configuration (JSON); default: ask the world",
    )
    parser.add_argument(
        "--controller",
        default=None,
        metavar="PATH.py|module[:NAME]",
        help="where this host has the run's plug-in controller (default: where the run's "
        "configuration names it); its source must be the configured one (its sha256)",
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=30.0,
        help="seconds to wait for the bus and the world (default 30)",
    )
    add_bus_options(parser, mode="client")
    args = parser.parse_args(argv)
    if args.id < 0:
        parser.error(f"--id must be >= 0, got {args.id}")
    if not args.wait > 0:
        parser.error(f"--wait must be > 0, got {args.wait}")
    run_config = config_option(parser, args.config) if args.config else None
    if run_config is not None and run_config.run_id != args.run:
        parser.error(f"--run {args.run!r} but the configuration is of run {run_config.run_id!r}")
    if run_config is not None:
        try:  # a missing or changed plug-in stops the agent before it joins the bus
            plugin_of(run_config, args.controller)
        except AgentsError as exc:
            parser.error(str(exc))
    return AgentNodeConfig(
        agent=args.id,
        run=args.run,
        bus=bus_config(parser, args),
        run_config=run_config,
        wait=args.wait,
        controller=args.controller,
    )


if __name__ == "__main__":
    sys.exit(run_node("agent", main, parse()))
