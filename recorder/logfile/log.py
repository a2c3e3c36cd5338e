"""The run log: one MCAP file per run (docs/log.md).

One channel per key expression (topic = the key, message encoding msgpack,
payload = the bus message as published), the run configuration as the MCAP
metadata record ``run`` (key ``config``, a JSON string), and, for viewing in
Foxglove, the viewing channels of ``recorder.view.foxglove`` where a writer is given them.

``read_log`` streams a file once from the start, so a log whose writer was
killed before ``finish()`` is read up to its last complete chunk
(``RunLog.truncated`` tells).
"""

from __future__ import annotations

import functools
import json
import os
import stat
from collections import Counter
from collections.abc import Callable, Container, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING

import numpy as np

from agents.errors import AgentsError
from agents.plugin import recorded_source
from agents.runconfig import RunConfig, RunConfigError
from bus import keys
from bus.errors import BusError
from bus.messages import Event, Telemetry, WorldState
from recorder.errors import LogError
from recorder.logfile.mcap_reader import CHANNEL, DAMAGED, MESSAGE, read_records
from recorder.logfile.mcap_writer import FastWriter

if TYPE_CHECKING:
    from recorder.view.foxglove import ViewBuilder, ViewMessage
    from recorder.view.live import Tap

    Views = ViewBuilder | Tap | None
else:
    Views = object

LIBRARY = "cyclic-pursuit-emulator"
CONTROLLER_MEDIA_TYPE = "text/x-python"  # the attachment of a plug-in's source


def json_topic(topic: str) -> str:
    """The JSON copy of a state's channel that older logs have (viewing is /scene now)."""
    return topic + "/json"


def quarantine_topic(run: str) -> str:
    """The recorder's channel for messages it rejected: msgpack maps of
    ``key`` (str), ``reason`` (str), ``size`` (bytes as received) and ``payload``
    (its first QUARANTINE_PAYLOAD_BYTES bytes)."""
    return f"{keys.PREFIX}/{keys.check_run(run)}/quarantine"


def run_label(config: RunConfig) -> str:
    """A short label of a run's configuration, for tables and legends."""
    shape = config.shape.get("name", config.shape.get("kind", "shape"))
    plugin = config.controller
    if plugin is not None:  # a plug-in: its file (or module) and parameters
        name = plugin["ref"].rpartition("/")[2]
        params = "".join(f" {k}={v:g}" if isinstance(v, float) else f" {k}={v}"
                         for k, v in plugin["params"].items())  # fmt: skip
        text = f"{name}{params}, N={config.n_agents}, {shape}"
    else:
        text = f"method {config.method}, N={config.n_agents}, {shape}"
        if config.method == 2:
            text += f", {config.beta}"
    return text + f", alpha={config.alpha:g}, seed={config.seed}"


class LogWriter:
    """Writes one run's MCAP log; use as a context manager (``finish`` on exit)."""

    def __init__(
        self,
        path: str | Path,
        config: RunConfig,
        *,
        exclusive: bool = False,
        views: Views = None,
        controller_source: bytes | None = None,
        watch: Callable[[str, int, bytes], None] | None = None,
    ) -> None:
        """Start the log at ``path``; ``exclusive``: refuse (FileExistsError) a file that exists.
        ``views`` (a ``recorder.view.foxglove.ViewBuilder`` or ``recorder.view.live.Tap``) makes the
        viewing channels from every message written; None: the log has none.
        ``controller_source``: the plug-in's source if the caller has it (default: found
        from the configuration). ``watch`` is called with (topic, log time, payload) of
        every message written (not the views)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._closed = True  # until the file is open: close() has nothing to finish
        self._file: IO[bytes] = open(self.path, "xb" if exclusive else "wb")  # noqa: SIM115
        try:
            self._writer = FastWriter(self._file)
            self._writer.start(profile="", library=LIBRARY)
            config_json = json.dumps(config.to_wire(), sort_keys=True)
            self._writer.add_metadata("run", {"config": config_json})
            self._attach_controller(config, controller_source)
            self._writer.flush()  # a readable run log from here on, even if killed at once
            self._channels: dict[str, int] = {}
            self._sequence: dict[int, int] = {}
            self._views = views
            self._watch = watch
            self._schemas: dict[str, int] = {}
        except BaseException:  # a half-started log: the file is closed, never left open
            self._file.close()
            raise
        self.count = 0
        self._closed = False

    def _attach_controller(self, config: RunConfig, source: bytes | None) -> None:
        """A plug-in's source as the attachment named by its file (CONTROLLER_MEDIA_TYPE),
        so that the log says which code made it and can run it again; where the source
        cannot be found here (a recorder on another host), the configuration's sha256
        alone names it, and the metadata ``controller`` says why it is missing."""
        try:
            source = source if source is not None else recorded_source(config)
        except AgentsError as exc:
            self._writer.add_metadata("controller", {"missing": str(exc)})
            return
        if source is not None:
            name = config.controller["file"]
            self._writer.add_attachment(0, 0, name, CONTROLLER_MEDIA_TYPE, source)

    def _channel(self, topic: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._writer.register_channel(topic, message_encoding="msgpack", schema_id=0)
            self._channels[topic] = channel
            self._sequence[channel] = 0
        return channel

    def write(
        self, topic: str, log_time: int, payload: bytes, publish_time: int | None = None
    ) -> None:
        """One message as published on ``topic``; times in nanoseconds."""
        channel = self._channel(topic)
        sequence = self._sequence[channel]
        self._sequence[channel] = sequence + 1
        publish = log_time if publish_time is None else publish_time
        self._writer.add_message(channel, log_time, payload, publish, sequence)
        self.count += 1
        if self._watch is not None:
            self._watch(topic, log_time, payload)
        if self._views is not None:
            for view in self._views.take(topic, log_time, payload):
                self._write_view(view)

    def _write_view(self, view: ViewMessage) -> None:
        """A viewing channel's message, on its own channel with its schema."""
        channel = self._channels.get(view.topic)
        if channel is None:
            schema = view.schema
            schema_id = self._schemas.get(schema.name)
            if schema_id is None:
                schema_id = self._writer.register_schema(schema.name, schema.encoding, schema.data)
                self._schemas[schema.name] = schema_id
            channel = self._writer.register_channel(view.topic, schema.message_encoding, schema_id)
            self._channels[view.topic] = channel
            self._sequence[channel] = 0
        sequence = self._sequence[channel]
        self._sequence[channel] = sequence + 1
        self._writer.add_message(channel, view.log_time, view.data, view.log_time, sequence)

    def flush(self) -> None:
        """Write out the chunk in progress, so that a killed process loses nothing before it."""
        self._writer.flush()

    def sync(self) -> None:
        """``flush``, then to the disk itself (os.fsync): it survives a crash of the machine."""
        self._writer.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                if self._views is not None:
                    for view in self._views.finish():
                        self._write_view(view)
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True, slots=True)
class LogMessage:
    topic: str
    log_time: int
    data: bytes


# why a message that the reading methods skip was skipped (besides the decoders' reasons)
WRONG_AGENTS = "wrong-agents"  # a world state of another number of rovers than the run's
BEYOND_RUN = "beyond-run"  # a step index larger than the run's steps
FAR_AWAY = "far-away"  # a position beyond MAX_POSITION, which no rover reaches
CONFLICTING = "conflicting"  # a state of a step that has another, different state
MAX_POSITION = 1e15  # shape units; its square still sums without overflow in the metric


@dataclass
class RunLog:
    """Everything in a log, in file order.

    The reading methods (``states``, ``telemetry``, ``events``) skip a message that does
    not decode, or that cannot belong to the run (a state of the wrong number of rovers,
    a step beyond the run's last, a position beyond MAX_POSITION, states of one step that
    disagree), and count it in ``rejected``.
    """

    path: Path
    config: RunConfig
    messages: list[LogMessage] = field(default_factory=list)
    truncated: bool = False
    cut: str = ""  # where truncated: the error at which the log stops

    def on(self, topic: str) -> Iterator[LogMessage]:
        """The messages of one topic, in file order."""
        return iter(self._by_topic.get(topic, ()))

    @functools.cached_property
    def _by_topic(self) -> dict[str, list[LogMessage]]:
        by_topic: dict[str, list[LogMessage]] = {}
        for m in self.messages:
            by_topic.setdefault(m.topic, []).append(m)
        return by_topic

    @functools.cached_property
    def _rejected(self) -> dict[str, Counter[str]]:
        return {}

    def _reject(self, kind: str, reason: str, count: int = 1) -> None:
        self._rejected.setdefault(kind, Counter())[reason] += count

    @functools.cached_property
    def _states(self) -> tuple[WorldState, ...]:
        seen: dict[int, WorldState] = {}
        conflicting: set[int] = set()
        n = self.config.n_agents
        for m in self.on(keys.world_state(self.config.run_id)):
            state = self._decode(WorldState, m, "state")
            if state is None:
                continue
            if len(state.pos) != n:
                self._reject("state", WRONG_AGENTS)
            elif state.k > self.config.steps:
                self._reject("state", BEYOND_RUN)
            elif not all(abs(x) <= MAX_POSITION and abs(y) <= MAX_POSITION for x, y in state.pos):
                self._reject("state", FAR_AWAY)
            elif state.k in conflicting:
                self._reject("state", CONFLICTING)
            else:
                first = seen.setdefault(state.k, state)
                if first != state:  # two worlds, or a forger: no state of this step is sure
                    conflicting.add(state.k)
                    del seen[state.k]
                    self._reject("state", CONFLICTING, 2)
        return tuple(seen[k] for k in sorted(seen))

    def states(self) -> list[WorldState]:
        """The world states in step order: a step repeated with the same state keeps one; a
        step whose states differ keeps none (each is counted as CONFLICTING)."""
        return list(self._states)

    def telemetry(self, agent: int) -> list[Telemetry]:
        """Agent ``agent``'s telemetry in file order, malformed ones skipped."""
        return list(self._telemetry(agent))

    @functools.cached_property
    def _telemetry_of(self) -> dict[int, tuple[Telemetry, ...]]:
        return {}

    def _telemetry(self, agent: int) -> tuple[Telemetry, ...]:
        cached = self._telemetry_of.get(agent)
        if cached is not None:
            return cached
        out = []
        for m in self.on(keys.telemetry(self.config.run_id, agent)):
            t = self._decode(Telemetry, m, "telemetry")
            if t is None:
                continue
            if t.k > self.config.steps:
                self._reject("telemetry", BEYOND_RUN)
            else:
                out.append(t)
        self._telemetry_of[agent] = tuple(out)
        return self._telemetry_of[agent]

    @functools.cached_property
    def _events(self) -> tuple[Event, ...]:
        decoded = (self._decode(Event, m, "event") for m in self.on(keys.event(self.config.run_id)))
        return tuple(e for e in decoded if e is not None)

    def events(self) -> list[Event]:
        """The run's events in file order, malformed ones skipped."""
        return list(self._events)

    @property
    def rejected(self) -> dict[str, dict[str, int]]:
        """{key kind: {reason: count}} of the messages that the reading methods skipped."""
        self._states  # noqa: B018 (decode everything once, counting what is skipped)
        self._events  # noqa: B018
        for i in range(self.config.n_agents):
            self._telemetry(i)
        return {kind: dict(sorted(c.items())) for kind, c in sorted(self._rejected.items())}

    def _decode(self, record, message: LogMessage, kind: str):
        try:
            return record.decode(message.data)
        except BusError as exc:
            self._reject(kind, getattr(exc, "reason", type(exc).__name__))
        except (ValueError, TypeError, RecursionError, OverflowError) as exc:
            self._reject(kind, type(exc).__name__)  # a decoder's gap: still only this message
        return None

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(ks, pos): the state steps (T,) and the world positions (T, N, 2)."""
        states = self._states
        if not states:
            kinds = self.rejected.get("state")
            why = f" that can be read (skipped: {kinds})" if kinds else ""
            raise LogError(f"{self.path}: no {keys.world_state(self.config.run_id)} messages{why}")
        n = self.config.n_agents
        pos = np.array([s.pos for s in states], dtype=float).reshape(len(states), n, 2)
        return np.array([s.k for s in states]), pos

    def phases(self, ks: np.ndarray) -> np.ndarray:
        """tau (T, N) at the state steps ``ks``, from each agent's telemetry.

        A step without telemetry while the rover is alive (a dropped reading: the
        agent had nothing to answer) takes the agent's phase clock forward from
        its nearest report: tau(k) = tau(k') + (k - k') eta mod 1. NaN where the
        rover is lost, or the agent never reported.
        """
        ks = np.asarray(ks)
        alive = self._alive_at(ks)
        tau = np.full((len(ks), self.config.n_agents), np.nan)
        eta = self.config.eta
        for i in range(self.config.n_agents):
            reports = self._telemetry(i)
            if not reports:
                continue
            rk = np.array([t.k for t in reports])
            rtau = np.array([t.tau for t in reports])
            order = np.argsort(rk, kind="stable")
            rk, rtau = rk[order], rtau[order]
            j = np.clip(np.searchsorted(rk, ks), 1, max(len(rk) - 1, 1))
            previous = np.clip(j - 1, 0, len(rk) - 1)
            following = np.clip(j, 0, len(rk) - 1)
            nearest = np.where(
                np.abs(ks - rk[previous]) <= np.abs(rk[following] - ks), previous, following
            )
            values = (rtau[nearest] + (ks - rk[nearest]) * eta) % 1.0
            tau[:, i] = np.where(alive[:, i], values, np.nan)
        return tau

    def _alive_at(self, ks: np.ndarray) -> np.ndarray:
        alive = {s.k: s.alive for s in self._states}
        n = self.config.n_agents
        return np.array([alive.get(int(k), (True,) * n) for k in ks], dtype=bool).reshape(-1, n)


class LogReader:
    """A log read lazily, for logs too large to hold: ``messages()`` streams them.

    ``config`` reads the file only as far as the ``run`` metadata record (the writer puts
    it before the first message). Each ``messages()`` call is one pass over the file;
    ``truncated`` is set when a pass meets the end of a log whose writer was killed.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        check_input(self.path)
        self.truncated = False
        self.cut = ""  # why a pass ended early: the error where the log stops
        self._config: RunConfig | None = None

    @property
    def config(self) -> RunConfig:
        """The run configuration; LogError if the file is not a run log."""
        if self._config is None:
            for _ in self._records(stop_at_config=True):
                pass
        if self._config is None:
            raise LogError(f"{self.path}: no 'run' metadata record: not a run log of this project")
        return self._config

    def messages(self, topics: Container[str] | None = None) -> Iterator[LogMessage]:
        """The messages (of ``topics``, default all) in file order, as they are read."""
        return self._records(stop_at_config=False, topics=topics)

    def _records(
        self, stop_at_config: bool, topics: Container[str] | None = None
    ) -> Iterator[LogMessage]:
        channels: dict[int, str | None] = {}  # id -> topic; None: a topic not asked for
        seen = False
        with open(self.path, "rb") as f:
            try:
                # tuples (recorder.logfile.mcap_reader): (MESSAGE, channel, log_time, data),
                # (CHANNEL, channel, topic), (METADATA, name, metadata)
                for record in read_records(f):
                    kind = record[0]
                    if kind == MESSAGE:
                        try:
                            topic = channels[record[1]]
                        except KeyError:
                            raise LogError(
                                f"{self.path}: message on unknown channel {record[1]}"
                            ) from None
                        seen = True
                        if topic is not None:
                            yield LogMessage(topic, record[2], record[3])
                    elif kind == CHANNEL:
                        topic = record[2]
                        channels[record[1]] = topic if topics is None or topic in topics else None
                    elif record[1] == "run":  # a metadata record
                        self._config = _config_from_metadata(self.path, record[2])
                        if stop_at_config:
                            return
            except LogError:
                raise
            except DAMAGED as exc:
                if self._config is None and not seen:
                    raise LogError(
                        f"{self.path}: not an MCAP log ({type(exc).__name__}: {exc})"
                    ) from exc
                self.truncated = True
                self.cut = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def check_input(path: Path) -> None:
    """LogError naming why ``path`` cannot be read as a log: missing, a loop of symbolic
    links, a directory, not a regular file (a FIFO or a device would never end)."""
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except OSError as exc:  # ELOOP: a symbolic link loop; EACCES; ENAMETOOLONG ...
        raise LogError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise LogError(f"{path}: is a directory, not a log")
    if not stat.S_ISREG(mode):
        raise LogError(f"{path}: not a regular file (a log is an MCAP file)")


def real_path(path: str | Path) -> Path:
    """``path`` with its links resolved as far as they go: a loop of links is left as it
    is (``Path.resolve`` raises RuntimeError there), for ``check_input`` to name."""
    return Path(os.path.realpath(path))


def read_log(
    path: str | Path, topics: Callable[[RunConfig], Container[str]] | None = None
) -> RunLog:
    """Read a log into memory (only the messages of ``topics(config)``, if given); LogError
    if it is not an MCAP run log."""
    reader = LogReader(path)
    messages = list(reader.messages(None if topics is None else topics(reader.config)))
    return RunLog(
        path=reader.path,
        config=reader.config,
        messages=messages,
        truncated=reader.truncated,
        cut=reader.cut,
    )


def _config_from_metadata(path: Path, metadata: dict[str, str]) -> RunConfig:
    try:
        return RunConfig.from_wire(json.loads(metadata["config"]))
    except (KeyError, json.JSONDecodeError, RunConfigError) as exc:
        raise LogError(f"{path}: the 'run' metadata is not a run configuration: {exc}") from exc
