"""python -m recorder.replay LOG.mcap: a run's log back onto the bus, as ``ros2 bag play`` does.

Every message of the log's record channels (the msgpack channels whose topic is a key of
the swarm scheme, docs/log.md) is published again on its own key expression, byte for
byte, in log-time order (a stable sort: messages of one log time keep their file order).
Viewing channels (``.../json``, Foxglove's) and the recorder's quarantine are not replayed:
they are copies of the record, or messages the recorder refused. Publishers are reliable
and block rather than drop, so ``--speed 0`` goes as fast as the slowest subscriber takes
the messages and loses none.

    python -m recorder.replay run.mcap [--speed X] [--from K] [--to K] [--topics GLOB]
        [--loop] [--no-wait] [--listen ENDPOINT | --connect ENDPOINT]

With ``--drive-agent I --out CF.mcap`` it feeds agent I's recorded readings to a new agent
node instead (``recorder.replay.drive``). Exit status: 0 done, 1 a bus or log error, 2 bad
options, 130/143 stopped by SIGINT/SIGTERM.
"""

import argparse
import contextlib
import fnmatch
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import msgpack
import zenoh
from tqdm import tqdm

from bus import keys
from bus.cli import OneLineErrors, add_bus_options, bus_config
from bus.errors import BusError
from bus.session import BusConfig, describe
from bus.shell import log, open_bus, reliable_publisher
from bus.stopflag import StopFlag, Stopped, signal_status
from recorder.errors import RecorderError
from recorder.logfile.log import LogMessage, LogReader
from recorder.replay.drain import in_flight
from recorder.replay.drive import drive, parse_drive
from recorder.view.foxglove import ViewBuilder
from recorder.view.live import LiveView, Tap, add_view_option

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"  # the world's default: tools that look for a run look here
WAIT_POLL = 0.05  # seconds between looks for a matching subscriber
LINGER = 0.5  # seconds to wait for the peers to read the last messages, where Linux cannot tell
DRAIN_POLL = 0.02  # seconds between looks at the TCP queues after the last message
DRAIN_QUIET = 5  # looks in a row with nothing in flight (Zenoh's own queue drains meanwhile)
DRAIN_STUCK = 30.0  # seconds without progress: a subscriber that reads no more is left
NAME = "replay"
MAX_PAUSE = 5.0  # seconds of replay between two messages: a longer gap in the log is cut to it


class ReplayError(RecorderError):
    """Options that select nothing of the log (exit 2: nothing has started)."""


# --- the pure part: what is replayed, and when -------------------------------------------------


@dataclass(frozen=True)
class Selection:
    """Which messages a replay publishes: steps ``start``..``stop`` (inclusive, None: open)
    of the topics matching any of ``topics`` (fnmatch globs, ``*`` crosses ``/``; empty: all)."""

    start: int | None = None
    stop: int | None = None
    topics: tuple[str, ...] = ()

    def wants_topic(self, topic: str) -> bool:
        """A record channel matching a glob; ``world/run`` (the configuration, which a
        node that joins needs) whatever the globs."""
        if not is_record(topic):
            return False
        if not self.topics or keys.parse(topic).kind == "run":
            return True
        return any(fnmatch.fnmatchcase(topic, g) for g in self.topics)

    def wants_step(self, step: int | None) -> bool:
        """A message without a step (``world/run``, the configuration) is always wanted."""
        if step is None:
            return True
        return (self.start is None or step >= self.start) and (
            self.stop is None or step <= self.stop
        )


def is_record(topic: str) -> bool:
    """True for a topic that is a key of the scheme (a record channel of the log)."""
    try:
        keys.parse(topic)
    except keys.KeyExprError:
        return False
    return True


def message_step(data: bytes) -> int | None:
    """The step ``k`` a payload names, or None (no msgpack map, no integer ``k``)."""
    try:
        value = msgpack.unpackb(data, raw=False, strict_map_key=False)
    except (ValueError, TypeError, msgpack.UnpackException):
        return None
    k = value.get("k") if isinstance(value, dict) else None
    return k if type(k) is int else None


def select(messages: Iterable[LogMessage], selection: Selection) -> list[LogMessage]:
    """The selected messages in log-time order (stable: file order within one log time)."""
    chosen = [
        m
        for m in messages
        if selection.wants_topic(m.topic) and selection.wants_step(message_step(m.data))
    ]
    chosen.sort(key=lambda m: m.log_time)
    return chosen


def due_times(messages: Sequence[LogMessage], speed: float) -> list[float]:
    """Seconds after the start at which each message is due (all 0 at ``speed`` 0); a
    pause between two messages is at most MAX_PAUSE (``long_pauses`` counts them)."""
    if speed == 0 or not messages:
        return [0.0] * len(messages)
    due, t, previous = [], 0.0, messages[0].log_time
    for m in messages:
        t += min((m.log_time - previous) / 1e9 / speed, MAX_PAUSE)
        previous = m.log_time
        due.append(t)
    return due


def long_pauses(messages: Sequence[LogMessage], speed: float) -> int:
    """The pauses longer than MAX_PAUSE that ``due_times`` cuts short."""
    if speed == 0:
        return 0
    limit = MAX_PAUSE * speed * 1e9
    return sum(1 for a, b in zip(messages, messages[1:]) if b.log_time - a.log_time > limit)


# --- the shell: publishing ---------------------------------------------------------------------


@dataclass(frozen=True)
class ReplayConfig:
    path: str
    bus: BusConfig
    selection: Selection = Selection()
    speed: float = 1.0
    loop: bool = False
    wait: bool = True
    progress: bool = True
    view: int | None = None  # serve the viewing channels, built from the replayed record


@dataclass(frozen=True)
class PassResult:
    published: int
    seconds: float


class Player:
    """One reliable, blocking publisher per topic of the replay."""

    def __init__(
        self, session: zenoh.Session, topics: Iterable[str], live: LiveView | None = None
    ) -> None:
        self.publishers = {t: reliable_publisher(session, t) for t in sorted(set(topics))}
        self.live = live  # --view: a Foxglove client subscribed counts as a subscriber
        self.tap: Tap | None = None

    def matched(self) -> bool:
        if self.live is not None and self.live.watched():
            return True
        return any(p.matching_status.matching for p in self.publishers.values())

    def wait_for_subscriber(self, stop: StopFlag, where: str) -> None:
        """Until a subscriber matches one of the topics; Stopped on a stop request."""
        told = False
        while not self.matched():
            if stop.is_set():
                raise Stopped("waiting for a subscriber", stop.signal)
            if not told:
                told = True
                log(NAME, f"waiting for a subscriber ({where}); --no-wait starts at once")
            stop.wait(WAIT_POLL)

    def play(
        self, messages: Sequence[LogMessage], speed: float, stop: StopFlag, bar: tqdm
    ) -> PassResult:
        """Publish ``messages`` on time; stops early (at a message boundary) on ``stop``."""
        due = due_times(messages, speed)
        start = time.monotonic()
        published = 0
        for m, t in zip(messages, due):
            if speed:
                delay = start + t - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
            if stop.is_set():
                break
            self.publishers[m.topic].put(m.data)
            if self.tap is not None:
                self.tap.take(m.topic, m.log_time, m.data)
            published += 1
            bar.update()
        return PassResult(published, time.monotonic() - start)


def wait_until_read(stop: StopFlag) -> None:
    """Until the peers have read every byte sent (closing the session would drop the rest)."""
    quiet, last, since = 0, None, time.monotonic()
    while quiet < DRAIN_QUIET and not stop.is_set():
        left = in_flight()
        if left is None:  # not Linux: a fixed wait
            stop.wait(LINGER)
            return
        now = time.monotonic()
        quiet = quiet + 1 if left == 0 else 0
        if left != last:
            last, since = left, now
        elif left and now - since > DRAIN_STUCK:
            log(NAME, f"{left} bytes unread by a subscriber for {DRAIN_STUCK:g} s: closing")
            return
        stop.wait(DRAIN_POLL)


def run(cfg: ReplayConfig, stop: StopFlag) -> int:
    reader = LogReader(cfg.path)
    run_id = reader.config.run_id
    messages = select(reader.messages(), cfg.selection)
    if reader.truncated:
        log(
            NAME,
            f"{cfg.path}: the log ends early (its writer was killed, or the file is damaged "
            f"there: {reader.cut}): replaying what is there",
        )
    ranged = cfg.selection.start is not None or cfg.selection.stop is not None
    if ranged and not any(message_step(m.data) is not None for m in messages):
        messages = []  # world/run alone: the range holds no step of the run
    if all(keys.parse(m.topic).kind == "run" for m in messages):
        messages = []  # world/run alone (it goes whatever --topics): the globs match nothing
    if not messages:
        raise ReplayError(
            f"{cfg.path}: no message of run {run_id!r} is selected (see --from, --to, --topics)"
        )
    cut = long_pauses(messages, cfg.speed)
    if cut:
        log(NAME, f"{cut} pause(s) of the log longer than {MAX_PAUSE:g} s: each cut to that")
    with open_bus(cfg.bus, stop) as session, contextlib.ExitStack() as viewing:
        live = None if cfg.view is None else viewing.enter_context(LiveView(cfg.view))
        if live is not None:
            log(NAME, f"serving /scene, /events and /metrics on {live.url}")
        player = Player(session, (m.topic for m in messages), live)
        if cfg.wait:
            player.wait_for_subscriber(stop, f"{keys.everything(run_id)} on {describe(cfg.bus)}")
        total = 0
        seconds = 0.0
        passes = 0
        while not stop.is_set():
            passes += 1
            with tqdm(
                total=len(messages),
                unit="msg",
                desc=f"pass {passes}" if cfg.loop else "replay",
                disable=not cfg.progress,
                mininterval=0.5,
                file=sys.stderr,
            ) as bar:
                if live is not None:  # each pass's views anew, from its first state
                    player.tap = Tap(ViewBuilder(reader.config), live)
                result = player.play(messages, cfg.speed, stop, bar)
                if player.tap is not None:
                    player.tap.finish()
            total += result.published
            seconds += result.seconds
            if not cfg.loop:
                break
        wait_until_read(stop)
    rate = total / seconds if seconds > 0 else float("inf")
    log(
        NAME, f"published {total} messages in {seconds:.3f} s ({rate:.0f} msg/s), {passes} pass(es)"
    )
    if stop.is_set():
        return signal_status(stop.signal)
    return 0


# --- the command line ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        prog="python -m recorder.replay",
        description="Publish a run's log back onto the bus, in log-time order and byte for "
        "byte (as ros2 bag play does); or, with --drive-agent, feed an agent's recorded "
        "readings to a new agent node and compare its commands with the recorded ones.",
        epilog=f"The bus: listens on {DEFAULT_LISTEN} (as the world does) unless --listen, "
        "--connect or --zenoh-config say otherwise; --drive-agent uses a private free "
        "loopback port unless --listen names one. Exit status: 0 done, 1 a bus or log "
        "error (or an unanswered reading), 2 a bad option, 130/143 stopped by SIGINT/SIGTERM.",
    )
    parser.add_argument("log", metavar="LOG.mcap", help="a run log written by the recorder")
    play = parser.add_argument_group("replay onto the bus")
    play.add_argument(
        "--speed",
        type=float,
        default=None,
        help="X times the recorded pace (default 1); 0: as fast as subscribers take them",
    )
    play.add_argument(
        "--from",
        dest="start",
        type=int,
        default=None,
        metavar="K",
        help="the first step to replay (messages without a step always go)",
    )
    play.add_argument(
        "--to",
        dest="stop",
        type=int,
        default=None,
        metavar="K",
        help="the last step to replay (inclusive)",
    )
    play.add_argument(
        "--topics",
        action="append",
        default=None,
        metavar="GLOB",
        help="replay only topics matching GLOB, e.g. 'swarm/*/agent/3/*' "
        "(fnmatch: * also crosses /; repeatable)",
    )
    play.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    play.add_argument(
        "--no-wait",
        action="store_true",
        help="start at once, not when a subscriber matches the topics",
    )
    play.add_argument("--quiet", action="store_true", help="no progress bar")
    add_view_option(play)
    drive = parser.add_argument_group("drive a new agent with a recorded stream (open loop)")
    drive.add_argument(
        "--drive-agent",
        default=None,
        metavar="I",
        help="feed agent I's recorded readings to a new agent node; 'all': every agent",
    )
    drive.add_argument(
        "--set",
        action="append",
        default=None,
        metavar="KEY=VALUE",
        help="change the new agent's run configuration, e.g. alpha=0.1, "
        "beta=achievement-increase (VALUE is JSON, or else a string; repeatable)",
    )
    drive.add_argument(
        "--out",
        default=None,
        metavar="CF.mcap",
        help="the counterfactual log to write (required with --drive-agent)",
    )
    add_bus_options(parser, mode="peer")
    return parser


def parse(argv: list[str] | None = None):
    """A ReplayConfig, or a DriveConfig with --drive-agent; exit 2 naming a bad option."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.drive_agent is not None:
        return parse_drive(parser, args)  # the drive's own checks
    for option in ("set", "out"):
        if getattr(args, option) is not None:
            parser.error(f"--{option} needs --drive-agent")
    if args.speed is None:
        args.speed = 1.0
    if not 0 <= args.speed < float("inf"):  # also nan
        parser.error(f"--speed must be a finite number >= 0, got {args.speed}")
    for option in ("start", "stop"):
        value = getattr(args, option)
        if value is not None and value < 0:
            parser.error(f"--{'from' if option == 'start' else 'to'} must be >= 0, got {value}")
    if args.start is not None and args.stop is not None and args.start > args.stop:
        parser.error(f"--from {args.start} is after --to {args.stop}")
    if not (args.listen or args.connect or args.zenoh_config):
        args.listen = [DEFAULT_LISTEN]
    try:
        reader = LogReader(args.log)
        reader.config  # noqa: B018 (a file that is no run log is a bad option: exit 2)
    except RecorderError as exc:
        parser.error(str(exc))
    return ReplayConfig(
        path=args.log,
        bus=bus_config(parser, args),
        selection=Selection(args.start, args.stop, tuple(args.topics or ())),
        speed=args.speed,
        loop=args.loop,
        wait=not args.no_wait,
        progress=not args.quiet,
        view=args.view,
    )


def main(argv: list[str] | None = None) -> int:
    cfg = parse(argv)
    stop = StopFlag.install()
    try:
        if isinstance(cfg, ReplayConfig):
            return run(cfg, stop)
        return drive(cfg, stop)
    except Stopped as exc:
        log(NAME, str(exc))
        return exc.exit_status
    except ReplayError as exc:  # the options select nothing: found before anything started
        log(NAME, str(exc))
        return 2
    except (BusError, RecorderError) as exc:
        log(NAME, str(exc))
        return 1
