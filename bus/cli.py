"""Command-line helpers shared by every node and tool: bus options, a parser whose errors
are one line, and printing that survives a closed pipe (agents.cli has the --config FILE
option; bus.jsonfile reads the JSON files that options name)."""

from __future__ import annotations

import argparse
import os
import re
import sys
from typing import NoReturn, TextIO

from bus.errors import BusError
from bus.session import BusConfig


def plain_doc(doc: str) -> str:
    """A module docstring as ``--help`` text: its reStructuredText markup taken out
    (````code```` as code, ``::`` before an example as ``:``); for a parser built with
    ``formatter_class=argparse.RawDescriptionHelpFormatter``, which keeps its lines."""
    text = re.sub(r"``([^`]+)``", r"\1", doc.strip())
    return re.sub(r"::$", ":", text, flags=re.M)


class OneLineErrors(argparse.ArgumentParser):
    """A bad option is one line on stderr, exit 2 (not a usage text of many options);
    ``name`` (default: ``prog``) begins the line, as in ``evaluate: error: ...``."""

    def __init__(self, *args: object, name: str | None = None, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.name = name or self.prog

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.name}: error: {message} (see --help)\n")


def print_quietly(text: str = "", file: TextIO | None = None) -> bool:
    """``print(text, flush=True)``; False, and quietly, where the reader has gone
    (``... | head -1``): the stream is then pointed at /dev/null, so that later writes
    and the interpreter's final flush go nowhere rather than raise again."""
    stream = sys.stdout if file is None else file
    try:
        print(text, file=stream, flush=True)
    except (BrokenPipeError, ValueError, OSError):  # ValueError: the stream is closed
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, stream.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass
        return False
    return True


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
