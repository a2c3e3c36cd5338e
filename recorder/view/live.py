"""Live viewing: the viewing channels (``recorder.view.foxglove``) on a Foxglove WebSocket server.

``LiveView(port)`` starts a server (foxglove-sdk's ``start_server``, its own context, so
that nothing else in the process publishes on it) at ``ws://HOST:PORT``; ``publish``
sends one message of a viewing channel to every connected client (the SDK queues up to
its backlog per client and drops the oldest beyond it: a slow viewer never holds a run
up). ``Tap`` puts a ``ViewBuilder`` between a ``LogWriter`` and a ``LiveView``: what the
builder makes is written to the log and published, scenes at most LIVE_SCENE_HZ a second.

In Foxglove: Open connection, Foxglove WebSocket, ``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import argparse
import math
import socket
import threading
import time
from collections.abc import Callable

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from recorder.errors import RecorderError
from recorder.view.foxglove import SCENE_TOPIC, SCHEMAS, BaseViewBuilder, ViewMessage

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
LIVE_SCENE_HZ = 30.0  # scenes a second at most to a live viewer (the log has every step)


class ViewError(RecorderError):
    """The live view's server could not start (a port in use, a bad host)."""


def view_port(text: str) -> int:
    """``--view``'s PORT: an integer in 0..65535 (0: any free port)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--view: {text!r} is not a port number") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"--view: port {port} is not in 0..65535")
    return port


def check_view_port(port: int, host: str = DEFAULT_HOST) -> None:
    """ViewError if ``port`` cannot be served on ``host`` now (in use): said before a run
    starts rather than by a recorder that cannot start."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as exc:
            raise ViewError(f"--view: cannot serve on {host}:{port}: {exc.strerror}") from None


def add_view_option(parser: argparse.ArgumentParser) -> None:
    """``--view [PORT]``: serve the viewing channels live (args.view: the port or None)."""
    parser.add_argument(
        "--view",
        nargs="?",
        const=DEFAULT_PORT,
        default=None,
        type=view_port,
        metavar="PORT",
        help=f"serve /scene, /events and /metrics live to Foxglove on ws://{DEFAULT_HOST}:PORT "
        f"(default port {DEFAULT_PORT}) while the run goes",
    )


class LiveView:
    """A Foxglove WebSocket server for the viewing channels; ``close`` (or ``with``) stops it."""

    def __init__(self, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST, name: str = "swarm"):
        if not 0 <= port <= 65535:
            raise ViewError(f"--view: port {port} is not in 0..65535")
        self.context = foxglove.Context()
        self._subscriptions = 0
        self._lock = threading.Lock()
        try:
            self.server = foxglove.start_server(
                name=name, host=host, port=port, context=self.context,
                server_listener=_Subscriptions(self),
            )  # fmt: skip
        except Exception as exc:  # the SDK raises its own RuntimeError-like types
            raise ViewError(f"--view: cannot serve on {host}:{port}: {exc}") from None
        self.host = host
        self.channels: dict[str, foxglove.Channel] = {}
        for topic in SCHEMAS:  # all at once, before any client: advertised as it connects
            self._channel(topic)

    def watched(self) -> bool:
        """A client is subscribed to a viewing channel."""
        with self._lock:
            return self._subscriptions > 0

    def _count(self, change: int) -> None:
        with self._lock:
            self._subscriptions = max(0, self._subscriptions + change)

    @property
    def port(self) -> int:
        """The port served (the one chosen when 0 was asked for)."""
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _channel(self, topic: str) -> foxglove.Channel:
        channel = self.channels.get(topic)
        if channel is None:
            schema = SCHEMAS.get(topic)
            if schema is None:
                raise ViewError(f"{topic!r} is not a viewing channel ({', '.join(SCHEMAS)})")
            channel = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=schema.name, encoding=schema.encoding, data=schema.data
                ),  # fmt: skip
                message_encoding=schema.message_encoding,
                context=self.context,
            )
            self.channels[topic] = channel
        return channel

    def publish(self, topic: str, log_time: int, data: bytes) -> None:
        """One message of viewing channel ``topic`` (``/scene``, ``/events``, ``/metrics``),
        encoded as in the log; ``log_time`` in nanoseconds."""
        self._channel(topic).log(data, log_time=log_time)

    def close(self) -> None:
        self.server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Subscriptions(ServerListener):
    """Counts the clients' subscriptions (the SDK calls these from its own threads)."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.view._count(1)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.view._count(-1)


class Tap:
    """A ``ViewBuilder`` (or ``ReferenceViewBuilder``) whose messages are also published on
    a ``LiveView`` (if any).

    The log gets every step's scene; the live view at most ``scene_hz`` a second (a
    lockstep run makes hundreds a second, more than a viewer draws: each SceneUpdate is
    the whole scene, so one left out loses nothing). /events and /metrics all go live,
    and the last scene held back goes at ``finish``.
    """

    def __init__(
        self,
        builder: BaseViewBuilder,
        live: LiveView | None = None,
        scene_hz: float = LIVE_SCENE_HZ,
        clock: Callable[[], float] = time.monotonic,
        log: bool = True,
    ) -> None:
        """``log`` False: the viewing messages go live only, none to the log."""
        self.builder = builder
        self.log = log
        self.live = live
        self.period = 1.0 / scene_hz
        self.clock = clock
        self.last_scene = -math.inf
        self.held: ViewMessage | None = None
        self.topics = builder.topics  # the topics whose messages can make anything
        if live is None and log:  # nothing to publish: the builder's own take, one call less
            self.take = builder.take

    def _publish(self, messages: list[ViewMessage]) -> list[ViewMessage]:
        live = self.live
        if live is not None:
            for m in messages:
                if m.topic == SCENE_TOPIC:
                    now = self.clock()
                    if now - self.last_scene < self.period:
                        self.held = m
                        continue
                    self.last_scene, self.held = now, None
                live.publish(m.topic, m.log_time, m.data)
        return messages if self.log else []

    def take(self, topic: str, log_time: int, payload: bytes) -> list[ViewMessage]:
        return self._publish(self.builder.take(topic, log_time, payload))

    def finish(self) -> list[ViewMessage]:
        out = self._publish(self.builder.finish())
        if self.live is not None and self.held is not None:
            self.live.publish(self.held.topic, self.held.log_time, self.held.data)
            self.held = None
        return out
