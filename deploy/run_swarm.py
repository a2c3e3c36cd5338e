"""Start a swarm run: `python deploy/run_swarm.py --agents 30` (see --help).

Exit status: 0 for a complete run with a complete log; 3 for one that lost an agent
(docs/architecture.md); 1 for a failed run (a dead
recorder or world, every agent lost, rovers that never moved, an incomplete log); 2 for a
bad option (nothing started, nothing written); 130 after SIGINT, 143 after SIGTERM, 129
after SIGHUP (a closed terminal).
"""

from __future__ import annotations

import signal
import sys

from deploy.signals import SignalFlag, SignalsSeen, interrupting

EARLY = SignalFlag()  # a signal while the modules below load (zenoh's take a while)
if __name__ == "__main__":
    EARLY.install()

import argparse  # noqa: E402
import contextlib  # noqa: E402
import errno  # noqa: E402
import re  # noqa: E402
import socket  # noqa: E402
from pathlib import Path  # noqa: E402

from bus.cli import OneLineErrors  # noqa: E402
from bus.cli import print_quietly as say  # noqa: E402
from bus.errors import BusError  # noqa: E402
from bus.links import LinkTable, parse_per_agent  # noqa: E402
from bus.session import check_endpoint, local_connect_endpoint  # noqa: E402
from bus.stopflag import signal_status  # noqa: E402
from deploy.options import (  # noqa: E402
    RUNS_DIR,
    add_output_options,
    add_run_options,
    add_swarm_options,
    check_options,
    fail,
    run_config,
)
from deploy.output import threaded_output  # noqa: E402
from deploy.report import report_inproc, report_swarm  # noqa: E402
from deploy.runid import RunIdError, default_run_id, reserve, reserve_default  # noqa: E402
from deploy.secure import add_profile_options, check_secure_dir  # noqa: E402
from deploy.swarm import SwarmOptions, run_swarm  # noqa: E402
from recorder.record.resume import cannot_write  # noqa: E402
from recorder.view.live import LiveView, ViewError, add_view_option, check_view_port  # noqa: E402
from world.node.config import pace_problem  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        prog="run_swarm.py",
        description="Cyclic-pursuit swarm: N agent processes, the world and the recorder on "
        "Zenoh (or, with --inproc, everything in this process). Exit status: 0 done, "
        "3 done with lost agents, 1 failed run, 2 bad option, 130/143/129 stopped by "
        "SIGINT/SIGTERM/SIGHUP.",
    )
    parser.add_argument(
        "--inproc",
        action="store_true",
        help="run every controller and the world in this process, no bus (lockstep only)",
    )
    add_run_options(parser)
    add_swarm_options(parser)
    add_output_options(parser)
    add_view_option(parser)
    add_profile_options(parser)
    return parser


def link_table(parser: argparse.ArgumentParser, args: argparse.Namespace) -> LinkTable:
    values = {}
    for name in ("latency", "jitter", "dropout"):
        try:
            values[name] = parse_per_agent(getattr(args, name))
        except BusError as exc:
            fail(parser, f"--{name}: {exc}")
    try:
        if args.link_config is not None:
            table = LinkTable.from_file(args.link_config, args.agents)
        else:
            table = LinkTable.from_options(args.agents, **values)
    except BusError as exc:
        option = "--link-config" if args.link_config is not None else "links"
        fail(parser, f"{option}: {exc}")
    return table


def port_in_use(endpoint: str) -> str | None:
    """Why the world could not listen on a tcp or tls ``endpoint`` now ("address in use"),
    tried with a socket bound and closed at once; None if it could (or is not tcp/tls)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = re.split(r"[?#]", rest, maxsplit=1)[0].rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit() or int(port) == 0:
        return None
    host = host.strip("[]")
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener
        try:
            probe.bind((host, int(port)))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return "address in use"
            return None  # a name to resolve, an address not here: Zenoh's to report
    return None


def cannot_move(table: LinkTable, run_seconds: float) -> bool:
    """No rover can ever get a command: every agent's readings or commands are all
    dropped, or the round trip is longer than the run."""
    for down, up in zip(table.down, table.up):
        if down.dropout < 1.0 and up.dropout < 1.0:
            shortest = max(0.0, down.latency - down.jitter) + max(0.0, up.latency - up.jitter)
            if shortest < run_seconds:
                return False
    return True


def main(argv: list[str] | None = None) -> int:
    stop = SignalFlag()
    previous = stop.install()  # first of all: a Ctrl-C during start-up is a clean stop too
    stop.signal = EARLY.signal
    try:
        with threaded_output():  # a full pipe or a full disk never blocks the loop
            return _main(argv, stop)
    finally:
        SignalFlag.restore(previous)


def _main(argv: list[str] | None, stop: SignalFlag) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_options(parser, args)
    if args.endpoint is not None:
        try:
            check_endpoint(args.endpoint, listening=True)
        except BusError as exc:
            fail(parser, f"--endpoint: {exc}")
        busy = port_in_use(args.endpoint)
        if busy:
            fail(parser, f"--endpoint {args.endpoint}: {busy} (another world or program there)")
    if args.profile == "secure" and args.inproc:
        fail(parser, "--profile secure: --inproc has no bus to secure")
    if args.robots and args.inproc:
        fail(parser, "--robots: --inproc has no bus for real rovers")
    if args.secure_dir is not None:
        host = local_connect_endpoint(args.endpoint or "tcp/127.0.0.1:0").partition("/")[2]
        host = re.split(r"[?#]", host, maxsplit=1)[0].rpartition(":")[0]
        problem = check_secure_dir(args.secure_dir, args.agents, args.profile, args.auth, host)
        if problem:
            fail(parser, f"--secure-dir: {problem}")
    if args.view:
        try:
            check_view_port(args.view)
        except ViewError as exc:
            fail(parser, str(exc))
    extra = {"clock": args.clock, "rate": args.rate, "step_timeout": args.step_timeout}
    if args.clock == "realtime":
        extra["dt"] = 1.0 / args.rate

    def fresh_id() -> str:
        return default_run_id(args.method, args.agents, args.shape, args.seed)

    config = run_config(parser, args, args.run_id or fresh_id(), **extra)
    if args.pace is not None and (problem := pace_problem(args.pace, config)):
        fail(parser, f"--pace: {problem}")
    links = link_table(parser, args)
    if not links.is_ideal:
        config = config.replace(links=links.to_wire())
    if args.write_config is not None:
        args.write_config.parent.mkdir(parents=True, exist_ok=True)
        config.to_file(args.write_config)
        say(f"run configuration of run {config.run_id}: {args.write_config}")
        return 0
    if not links.is_ideal and cannot_move(links, config.steps * config.dt):
        say(
            "launcher: no rover can move: every agent's links drop everything or take longer "
            f"than the run ({config.steps * config.dt:g} s); the run will be reported failed",
            file=sys.stderr,
        )
    if stop.signal is not None:
        return signal_status(stop.signal)  # nothing started, nothing written
    try:
        if args.out is None and args.run_id is None:
            run_id, out, folder = reserve_default(RUNS_DIR, fresh_id)
            config = config.replace(run_id=run_id)
        else:
            out = args.out if args.out is not None else RUNS_DIR / f"{config.run_id}.mcap"
            folder = reserve(out, force=args.force)
    except (RunIdError, OSError) as exc:
        option = "--out" if args.out is not None else "--run-id" if args.run_id else "runs/"
        fail(parser, f"{option}: {exc}")
    try:
        config.to_file(folder / "run.json")
    except OSError as exc:
        say(f"failed: cannot write {folder / 'run.json'}: {exc.strerror}; nothing started")
        return 1
    if args.inproc:
        return _inproc(args, config, out, stop)
    if args.profile == "secure":
        how = "mutual TLS" if args.auth == "mtls" else "user/password (not encrypted)"
        keys_dir = args.secure_dir or folder / "secure"
        say(f"secure profile: {how}, access control on the world; keys: {keys_dir}")
    with _scorer(args) as scoring:  # warm while the run goes, so d(s) is quick at its end
        return _swarm(args, config, out, stop, scoring)


def _scorer(args: argparse.Namespace):
    """A ``deploy.scorer.ScorerProcess`` for the summary's d(s), if it is asked for (not
    --no-eval, not --plot: the figure's periods are scored after the run, here)."""
    if args.no_eval or args.plot is not None:
        return contextlib.nullcontext(None)
    from deploy.scorer import ScorerProcess

    return ScorerProcess(note=lambda text: say(text, file=sys.stderr))


def _swarm(args: argparse.Namespace, config, out: Path, stop: SignalFlag, scoring) -> int:
    if scoring is not None:  # the summary's periods scored from the log as it is written
        scoring.follow(config, out)
    result = run_swarm(
        config,
        out,
        SwarmOptions(
            endpoint=args.endpoint,
            ready_timeout=args.ready_timeout,
            recorder_timeout=args.recorder_timeout,
            progress=not args.no_progress,
            restart=args.restart,
            record=args.record,
            reserved=True,
            view=args.view,
            profile=args.profile,
            secure_dir=args.secure_dir,
            auth=args.auth,
            pace=args.pace,
        ),
        stop,
    )
    return report_swarm(args, config, result, stop, scoring)


def _inproc(args: argparse.Namespace, config, out: Path, stop: SignalFlag) -> int:
    with _scorer(args) as scoring:
        return _inproc_scored(args, config, out, stop, scoring)


def _inproc_scored(args: argparse.Namespace, config, out: Path, stop: SignalFlag, scoring) -> int:
    from deploy.inproc import run_inproc

    summary = None
    tap = None
    if scoring is not None:  # the summary's periods, scored as they come
        from deploy.evaluation import SummaryTap

        tap = SummaryTap(config, scoring)
    with SignalsSeen() as seen, contextlib.ExitStack() as viewing:  # run_inproc: its own flag
        try:
            # once: a second signal must not break the log's finishing
            with interrupting(stop):
                live = None if args.view is None else viewing.enter_context(LiveView(args.view))
                if live is not None:
                    say(f"serving /scene, /events and /metrics on {live.url}")
                summary = run_inproc(
                    config, out, progress=not args.no_progress, live=live, watch=tap
                )
        except KeyboardInterrupt:
            pass
        except OSError as exc:  # the log's disk is full: one line, no traceback
            say(f"failed: {cannot_write(out, exc)}")
            return 1
    for signum in seen.signals:
        stop.handler(signum, None)
    if stop.signal is None and (summary is None or getattr(summary, "interrupted", False)):
        stop.signal = signal.SIGINT  # interrupted, by what this process could not see
    return report_inproc(args, config, out, summary, stop, tap)


if __name__ == "__main__":
    sys.exit(main())
