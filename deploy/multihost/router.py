"""python -m deploy.multihost.router --listen tcp/0.0.0.0:7447: a Zenoh router.

The hub that joins hosts when the swarm outgrows one machine: the world and the agent
hosts connect to it (deploy/multihost/README.md). It is a plain Zenoh session in router
mode, multicast scouting off; ``zenohd`` with deploy/multihost/router.json5 does the same
job where it is installed. It prints ``router listening on ...`` once open and runs until
SIGINT or SIGTERM (exit 0).
"""

from __future__ import annotations

import argparse
import json
import sys

import zenoh

from bus.errors import BusError
from bus.session import check_endpoint, zenoh_reason
from bus.stopflag import StopFlag


class RouterError(BusError):
    """The router's configuration was refused or its session could not open."""


def router_entries(listen: tuple[str, ...], on_file: bool) -> list[tuple[str, str]]:
    """The (key, JSON5 value) pairs put over Zenoh's defaults (or over a file)."""
    entries = [("mode", json.dumps("router")), ("scouting/multicast/enabled", "false")]
    if listen or not on_file:
        entries.append(("listen/endpoints", json.dumps(list(listen or ("tcp/0.0.0.0:7447",)))))
    return entries


def router_config(listen: tuple[str, ...], config_file: str | None = None) -> zenoh.Config:
    """The router's ``zenoh.Config``; RouterError if Zenoh refuses it."""
    for endpoint in listen:
        check_endpoint(endpoint, listening=True)
    try:
        conf = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        for key, value in router_entries(listen, config_file is not None):
            conf.insert_json5(key, value)
    except zenoh.ZError as exc:
        raise RouterError(f"zenoh refused the router configuration: {zenoh_reason(exc)}") from None
    return conf


def serve(conf: zenoh.Config, stop: StopFlag) -> None:
    """Open the router session, say so on stdout, and hold it until ``stop`` is set."""
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise RouterError(f"cannot open the router session: {zenoh_reason(exc)}") from None
    with session:
        listening = json.loads(conf.get_json("listen/endpoints"))
        print(f"router listening on {' '.join(map(str, listening))}", flush=True)
        while not stop.wait(0.2):
            pass


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.multihost.router", description=__doc__)
    parser.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="an endpoint to listen on (repeatable; default tcp/0.0.0.0:7447)",
    )
    parser.add_argument(
        "--zenoh-config", default=None, metavar="FILE", help="a Zenoh JSON5 configuration"
    )
    args = parser.parse_args(argv)
    try:
        serve(router_config(tuple(args.listen or ()), args.zenoh_config), StopFlag.install())
    except BusError as exc:
        print(f"router: {exc}", file=sys.stderr, flush=True)
        return 2 if isinstance(exc, ValueError) else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
