"""The run log: one MCAP file per run (SPEC section 10).

One channel per key expression (topic = the key, message encoding msgpack,
payload = the bus message as published), the run configuration as the MCAP
metadata record ``run`` (key ``config``, a JSON string), and, for viewing in
Foxglove, a JSON copy of ``world/state`` on ``<key>/json`` with a JSON schema.

``read_log`` streams a file once from the start, so a log whose writer was
killed before ``finish()`` is read up to its last complete chunk
(``RunLog.truncated`` tells).
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import orjson
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from bus import keys
from bus.errors import BusError, MessageError
from bus.messages import Telemetry, WorldState, unpack
from bus.runconfig import RunConfig
from recorder.errors import LogError
from recorder.mcap_writer import FastWriter

LIBRARY = "cyclic-pursuit-emulator"
STATE_JSON_SCHEMA = {
    "type": "object",
    "title": "world state",
    "properties": {
        "k": {"type": "integer"},
        "t": {"type": "number"},
        "pos": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
        "psi": {"type": "array", "items": {"type": "number"}},
        "alive": {"type": "array", "items": {"type": "boolean"}},
        "last_cmd": {"type": "array", "items": {"type": "integer"}},
    },
}


def json_topic(topic: str) -> str:
    return topic + "/json"


class LogWriter:
    """Writes one run's MCAP log; use as a context manager (``finish`` on exit)."""

    def __init__(self, path: str | Path, config: RunConfig) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        self._writer = FastWriter(self._file)
        self._writer.start(profile="", library=LIBRARY)
        self._writer.add_metadata("run", {"config": json.dumps(config.to_wire(), sort_keys=True)})
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._state_topic = keys.world_state(config.run_id)
        self._state_json = self._writer.register_channel(
            json_topic(self._state_topic),
            message_encoding="json",
            schema_id=self._writer.register_schema(
                "world_state", "jsonschema", json.dumps(STATE_JSON_SCHEMA).encode()
            ),
        )
        self.count = 0
        self._closed = False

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
        if topic == self._state_topic:
            try:  # the JSON copy is for viewing; a malformed state is logged as it came
                state = orjson.dumps(unpack(payload))
            except (MessageError, TypeError, ValueError):  # orjson's errors are TypeErrors
                return
            self._writer.add_message(self._state_json, log_time, state, publish, sequence)

    def flush(self) -> None:
        """Write out the chunk in progress, so that a killed process loses nothing before it."""
        self._writer.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(frozen=True)
class LogMessage:
    topic: str
    log_time: int
    data: bytes


@dataclass
class RunLog:
    """Everything in a log, in file order."""

    path: Path
    config: RunConfig
    messages: list[LogMessage] = field(default_factory=list)
    truncated: bool = False

    def on(self, topic: str) -> Iterator[LogMessage]:
        """The messages of one topic, in file order."""
        return iter(self._by_topic.get(topic, ()))

    @functools.cached_property
    def _by_topic(self) -> dict[str, list[LogMessage]]:
        by_topic: dict[str, list[LogMessage]] = {}
        for m in self.messages:
            by_topic.setdefault(m.topic, []).append(m)
        return by_topic

    def states(self) -> list[WorldState]:
        """The world states in step order (a repeated step keeps its first state)."""
        seen: dict[int, WorldState] = {}
        for m in self.on(keys.world_state(self.config.run_id)):
            state = _decode(WorldState, m)
            seen.setdefault(state.k, state)
        return [seen[k] for k in sorted(seen)]

    def telemetry(self, agent: int) -> list[Telemetry]:
        return [_decode(Telemetry, m) for m in self.on(keys.telemetry(self.config.run_id, agent))]

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(ks, pos): the state steps (T,) and the world positions (T, N, 2)."""
        states = self.states()
        if not states:
            raise LogError(f"{self.path}: no {keys.world_state(self.config.run_id)} messages")
        return np.array([s.k for s in states]), np.array([s.pos for s in states], dtype=float)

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
            reports = self.telemetry(i)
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
        alive = {s.k: s.alive for s in self.states()}
        n = self.config.n_agents
        return np.array([alive.get(int(k), (True,) * n) for k in ks], dtype=bool).reshape(-1, n)


def _decode(record, message: LogMessage):
    try:
        return record.decode(message.data)
    except BusError as exc:
        raise LogError(f"bad message on {message.topic} at {message.log_time} ns: {exc}") from exc


def read_log(path: str | Path) -> RunLog:
    """Read a whole log; LogError if it is not an MCAP run log."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    channels: dict[int, str] = {}
    config: RunConfig | None = None
    messages: list[LogMessage] = []
    truncated = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is None:
                        raise LogError(f"{path}: message on unknown channel {record.channel_id}")
                    messages.append(LogMessage(topic, record.log_time, record.data))
                elif isinstance(record, Metadata) and record.name == "run":
                    config = _config_from_metadata(path, record.metadata)
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            if config is None and not messages:
                raise LogError(f"{path}: not an MCAP log ({type(exc).__name__}: {exc})") from exc
            truncated = True
    if config is None:
        raise LogError(f"{path}: no 'run' metadata record: not a run log of this project")
    return RunLog(path=path, config=config, messages=messages, truncated=truncated)


def _config_from_metadata(path: Path, metadata: dict[str, str]) -> RunConfig:
    try:
        return RunConfig.from_wire(json.loads(metadata["config"]))
    except (KeyError, json.JSONDecodeError, BusError) as exc:
        raise LogError(f"{path}: the 'run' metadata is not a run configuration: {exc}") from exc
