"""Command-line helpers shared by every node: bus options and a parser whose errors are
one line (agents.cli has the --config FILE option)."""

from __future__ import annotations

import argparse
import re
from typing import NoReturn

from bus.errors import BusError
from bus.session import BusConfig


def plain_doc(doc: str) -> str:
    """A module docstring as ``--help`` text: its reStructuredText markup taken out
    (````code```` as code, ``::`` before an example as ``:``); for a parser built with
    ``formatter_class=argparse.RawDescriptionHelpFormatter``, which keeps its lines."""
    text = re.sub(r"``([^`]+)``", r"\1", doc.strip())
    return re.sub(r"::$", ":", text, flags=re.M)


class OneLineErrors(argparse.ArgumentParser):
    """A bad option is one line on stderr, exit 2 (not a usage text of many options)."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def add_bus_options(parser: argparse.ArgumentParser, *, mode: str) -> None:
    """--connect, --listen, --mode and --zenoh-config, for every node's command line."""
    group = parser.add_argument_group("bus")
    group.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="an endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="an endpoint to listen on (repeatable)",
    )
    group.add_argument(
        "--mode",
        choices=("peer", "client"),
        default=mode,
        help=f"the Zenoh session's mode (default {mode})",
    )
    group.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="a Zenoh JSON5 configuration, applied first",
    )


def bus_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> BusConfig:
    """The BusConfig of the options above, or exit 2 naming the problem."""
    try:
        return BusConfig(
            mode=args.mode,
            listen=tuple(args.listen or ()),
            connect=tuple(args.connect or ()),
            config_file=args.zenoh_config,
        )
    except BusError as exc:
        parser.error(str(exc))
