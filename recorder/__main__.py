"""python -m recorder --config FILE --connect ENDPOINT --out FILE.mcap: the recorder node.

The world's secret (to tell the world's messages from forged ones) comes from the
environment variable SWARM_WORLD_SECRET, which the launcher sets.
"""

from bus.stopflag import StopFlag

if __name__ == "__main__":
    StopFlag.install()  # first: a Ctrl-C during the imports below (zenoh's) is a clean stop

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from agents.cli import config_option  # noqa: E402
from bus.cli import add_bus_options, bus_config  # noqa: E402
from bus.keys import KINDS  # noqa: E402
from bus.shell import log, run_node  # noqa: E402
from bus.signing import SigningError, secret_from_env  # noqa: E402
from recorder.record.checks import ALWAYS_RECORDED, RECORDABLE, VIEWING  # noqa: E402
from recorder.record.node import RecorderNodeConfig, main  # noqa: E402
from recorder.record.resume import cannot_write, previous_path  # noqa: E402
from recorder.view.live import add_view_option  # noqa: E402


def record_option(parser: argparse.ArgumentParser, text: str | None) -> frozenset[str]:
    """The kinds of --record KINDS (comma list), or exit 2 naming the one that is not."""
    if text is None:
        return frozenset(RECORDABLE)
    kinds = {k.strip() for k in text.split(",") if k.strip()}
    for kind in sorted(kinds):
        if kind not in RECORDABLE:
            what = "a liveliness token, not a channel" if kind in KINDS else "not a key kind"
            parser.error(f"--record: {kind!r} is {what}; choose from {', '.join(RECORDABLE)}")
    if not kinds:
        parser.error("--record: name at least one kind")
    return frozenset(kinds)


def parse(argv: list[str] | None = None) -> RecorderNodeConfig:
    parser = argparse.ArgumentParser(prog="python -m recorder", description=__doc__)
    parser.add_argument("--config", required=True, metavar="FILE", help="the run configuration")
    parser.add_argument(
        "--out", required=True, type=Path, help="the MCAP log to write (must not exist)"
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="--out holds the log of this run from a recorder that was stopped or killed: "
        "copy its complete messages and go on recording into it",
    )
    parser.add_argument(
        "--record",
        metavar="KINDS",
        default=None,
        help=f"comma list of the channels to log, of {', '.join(RECORDABLE)} (default: all; "
        f"{VIEWING}: Foxglove's /scene, /events, /metrics); "
        f"{', '.join(sorted(ALWAYS_RECORDED))} are always logged",
    )
    parser.add_argument(
        "--flush-interval",
        type=float,
        default=1.0,
        metavar="SECONDS",
        help="realtime: seconds between flushes, in (0, 1] (default 1): a kill loses about "
        "this much and what was still in transit",
    )
    parser.add_argument(
        "--flush-steps",
        type=int,
        default=100,
        metavar="STEPS",
        help="lockstep: steps between flushes, in [1, 10000] (default 100): a kill loses up to "
        "this many steps, the steps held open (0.1 s) and what was still in transit",
    )
    add_view_option(parser)
    add_bus_options(parser, mode="client")
    args = parser.parse_args(argv)
    if not 0 < args.flush_interval <= 1.0:
        parser.error(f"--flush-interval must lie in (0, 1], got {args.flush_interval}")
    if not 1 <= args.flush_steps <= 10_000:
        parser.error(f"--flush-steps must lie in [1, 10000], got {args.flush_steps}")
    out: Path = args.out
    if out.is_dir():
        parser.error(f"--out {out} is a directory")
    if not args.resume and (out.exists() or previous_path(out).exists()):
        parser.error(
            f"--out {out} exists: a recorder never writes over a log (--resume continues it)"
        )
    try:
        secret = secret_from_env()
    except SigningError as exc:
        parser.error(str(exc))
    run_config = config_option(parser, args.config)
    return RecorderNodeConfig(
        run_config=run_config,
        bus=bus_config(parser, args),
        out=out,
        flush_interval=args.flush_interval,
        flush_steps=args.flush_steps,
        record=record_option(parser, args.record),
        resume=args.resume,
        secret=secret,
        view=args.view,
    )


if __name__ == "__main__":
    config = parse()
    try:
        sys.exit(run_node("recorder", main, config))
    except OSError as exc:  # the log's disk is full, or gone: one line, not a traceback
        log("recorder", cannot_write(config.out, exc))
        sys.exit(1)
