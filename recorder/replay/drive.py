"""Drive a new agent with a recorded stream: ``python -m recorder.replay LOG --drive-agent I``.

Open loop: agent I's unchanged node (``python -m agents``, a subprocess) gets agent I's
recorded readings in their recorded order, on a private bus (a free loopback port, unless
``--listen`` names one) where this process stands in for the world (it holds the world's
liveliness token). Its commands move nothing: the readings are the recorded ones whatever
it answers. With the run's own configuration the new node answers exactly as the recorded
one did; with ``--set KEY=VALUE`` (a RunConfig field) the difference shows what that
change would have commanded in the same situations.

CF.mcap holds agent I's recorded readings, commands and telemetry on their own topics, the
new node's commands and telemetry beside them on ``<key>/replayed`` (at the log time of the
reading they answer), ``world/run`` (the run's configuration), ``world/run/replayed`` (the
new node's) and the run metadata of the original log.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh
from mcap.exceptions import McapError
from mcap.records import Attachment, Chunk, Message
from mcap.stream_reader import StreamReader

from agents.runconfig import RunConfig
from agents.window import StepWindow
from bus import keys
from bus.cli import bus_config
from bus.errors import MessageError
from bus.messages import Command, Event, Sensor, Telemetry
from bus.session import SPOKE_RUNTIME, BusConfig, free_tcp_port, local_connect_endpoint
from bus.shell import log, open_bus, reliable_publisher
from bus.stopflag import StopFlag, Stopped, signal_status
from recorder.errors import RecorderError
from recorder.logfile.log import LogMessage, LogWriter, read_log

NAME = "replay"
REPLAYED = "/replayed"  # the suffix of the new node's topics in CF.mcap
ANSWER_TIMEOUT = 10.0  # seconds an agent has to answer a fresh reading
START_TIMEOUT = 60.0  # seconds for every new node to hold its token (N imports on 2 cores)
STOP_TIMEOUT = 10.0  # seconds for the nodes to end once the run has ended
FIXED = frozenset({"run_id"})  # the new node keeps the run's keys


class DriveError(RecorderError):
    """A counterfactual run that cannot be done (an agent that does not start or answer)."""


# --- the pure part ------------------------------------------------------------------------------


def replayed_topic(topic: str) -> str:
    return topic + REPLAYED


def parse_set(items: Iterable[str]) -> dict[str, Any]:
    """``KEY=VALUE`` items as {key: value}: VALUE as JSON if it is JSON, else the string."""
    changes: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
        try:
            value = json.loads(text)
        except ValueError:
            value = text
        changes[key] = value
    return changes


def changed_config(config: RunConfig, changes: dict[str, Any]) -> RunConfig:
    """``config`` with ``changes``, checked by RunConfig (RunConfigError, or ValueError for a
    field the new node must keep)."""
    fixed = sorted(FIXED & set(changes))
    if fixed:
        raise ValueError(f"--set cannot change {', '.join(fixed)} (the replayed run's keys)")
    return RunConfig.from_wire({**config.to_wire(), **changes})


@dataclass(frozen=True)
class PeriodDistance:
    """How far the new commands are from the recorded ones in one period of the shape."""

    period: int
    first: int  # step
    last: int
    count: int  # commands of both
    mean: float  # mean |v_new - v_recorded|
    max: float


def distances(
    recorded: dict[tuple[int, int], Command],
    replayed: dict[tuple[int, int], Command],
    period: int,
) -> list[PeriodDistance]:
    """Per period (steps ``p*period`` to ``(p+1)*period - 1``) of the (agent, k) pairs that
    both have: the mean and max norm of the difference of the displacements."""
    by_period: dict[int, list[float]] = {}
    for key in sorted(recorded.keys() & replayed.keys(), key=lambda ak: (ak[1], ak[0])):
        a, b = recorded[key].v, replayed[key].v
        by_period.setdefault(key[1] // period, []).append(math.hypot(b[0] - a[0], b[1] - a[1]))
    return [
        PeriodDistance(p, p * period, (p + 1) * period - 1, len(d), sum(d) / len(d), max(d))
        for p, d in sorted(by_period.items())
    ]


def decode_commands(messages: Iterable[tuple[int, bytes]]) -> dict[tuple[int, int], Command]:
    """{(agent, k): Command} of (agent, payload) pairs; a command that does not decode is
    left out (the first of a repeated k stays)."""
    out: dict[tuple[int, int], Command] = {}
    for agent, payload in messages:
        try:
            command = Command.decode(payload)
        except MessageError:
            continue
        out.setdefault((agent, command.k), command)
    return out


# --- the command line ---------------------------------------------------------------------------


METHOD_2_FIELDS = ("beta", "beta_params", "estimator")  # what Method 1's agents never read


@dataclass(frozen=True)
class DriveConfig:
    path: str
    out: Path
    agents: tuple[int, ...]
    config: RunConfig  # the recorded run's
    new_config: RunConfig  # the new nodes'
    changes: tuple[tuple[str, Any], ...]
    bus: BusConfig
    progress: bool = True
    controller_source: bytes | None = None  # the recorded plug-in's, from the log


def recorded_controller(path: str | Path, config: RunConfig) -> bytes | None:
    """The source of the run's plug-in, from the log's attachment (written before the first
    chunk); None for a run of the paper's methods. DriveError when the log has none or it
    is not the recorded code (its sha256)."""
    spec = config.controller
    if spec is None:
        return None
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Attachment) and record.name == spec["file"]:
                    if hashlib.sha256(record.data).hexdigest() != spec["sha256"]:
                        break
                    return record.data
                if isinstance(record, Chunk | Message):
                    break
    except (OSError, McapError, ValueError) as exc:
        raise DriveError(f"{path}: cannot read the plug-in's attachment: {exc}") from None
    raise DriveError(
        f"{path}: the run's plug-in {spec['file']} (sha256 {spec['sha256'][:12]}...) is not "
        "attached to the log: its recorder could not find the source"
    )


def parse_drive(parser: argparse.ArgumentParser, args: argparse.Namespace) -> DriveConfig:
    """The DriveConfig of ``--drive-agent``'s options, or exit 2 naming a bad one."""
    for option, default in (
        ("speed", None), ("start", None), ("stop", None), ("topics", None), ("loop", False),
        ("no_wait", False), ("connect", None),
    ):  # fmt: skip
        if getattr(args, option) != default:
            name = {"start": "from", "stop": "to"}.get(option, option).replace("_", "-")
            parser.error(f"--{name} does not go with --drive-agent")
    if args.out is None:
        parser.error("--drive-agent needs --out CF.mcap")
    out = Path(args.out)
    if out.exists():
        parser.error(f"--out {out} exists (remove it first: nothing is overwritten)")
    try:
        reader_config = read_log(args.log, topics=lambda c: ()).config
    except RecorderError as exc:
        parser.error(str(exc))
    if out.resolve() == Path(args.log).resolve():
        parser.error("--out is the log itself")
    n = reader_config.n_agents
    if args.drive_agent == "all":
        agents = tuple(range(n))
    else:
        try:
            agent = int(args.drive_agent)
        except ValueError:
            parser.error(f"--drive-agent must be an agent index or 'all', got {args.drive_agent!r}")
        if not 0 <= agent < n:
            parser.error(f"--drive-agent {agent}: the run has agents 0 to {n - 1}")
        agents = (agent,)
    try:
        changes = parse_set(args.set or ())
        new_config = changed_config(reader_config, changes)
    except ValueError as exc:  # RunConfigError is one
        parser.error(str(exc))
    unused = [k for k in changes if k in METHOD_2_FIELDS] if new_config.method == 1 else []
    if unused:
        parser.error(
            f"--set {unused[0]}=...: the new agents run Method 1, which has no {unused[0]} "
            "(only Method 2 uses beta, beta_params and estimator; --set method=2 too "
            "changes the method)"
        )
    try:
        source = recorded_controller(args.log, new_config)
    except DriveError as exc:
        parser.error(str(exc))
    if not args.listen:
        args.listen = [f"tcp/127.0.0.1:{free_tcp_port()}"]  # a private bus: no live run hears it
    return DriveConfig(
        path=args.log,
        out=out,
        agents=agents,
        config=reader_config,
        new_config=new_config,
        changes=tuple(changes.items()),
        bus=bus_config(parser, args),
        progress=not args.quiet,
        controller_source=source,
    )


# --- the shell ----------------------------------------------------------------------------------


class Answers:
    """The new nodes' commands and telemetry, as they come (Zenoh callbacks)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.cmd: dict[tuple[int, int], bytes] = {}
        self.telemetry: dict[tuple[int, int], bytes] = {}

    def _add(self, table: dict, agent: int, payload: bytes, is_cmd: bool) -> None:
        try:
            k = Command.decode(payload).k if is_cmd else _step(payload)
        except MessageError:
            return
        with self.cond:
            table.setdefault((agent, k), payload)
            self.cond.notify_all()

    def on_cmd(self, agent: int):
        return lambda sample: self._add(self.cmd, agent, sample.payload.to_bytes(), True)

    def on_telemetry(self, agent: int):
        return lambda sample: self._add(self.telemetry, agent, sample.payload.to_bytes(), False)

    def wait(self, agent: int, k: int, timeout: float, stop: StopFlag) -> bool:
        """Until agent's command and telemetry for k are in; False after ``timeout``."""
        deadline = time.monotonic() + timeout
        key = (agent, k)
        with self.cond:
            while key not in self.cmd or key not in self.telemetry:
                left = deadline - time.monotonic()
                if left <= 0 or stop.is_set():
                    return False
                self.cond.wait(min(left, 0.1))
        return True


def _step(payload: bytes) -> int:
    return Telemetry.decode(payload).k


class Nodes:
    """The new agent nodes, started and stopped by this process (by their Popen objects)."""

    def __init__(self, cfg: DriveConfig, workdir: Path) -> None:
        self.workdir = workdir
        config_file = workdir / "run.json"
        cfg.new_config.to_file(config_file)
        connect = local_connect_endpoint(cfg.bus.listen[0])
        env = {**os.environ, "ZENOH_RUNTIME": SPOKE_RUNTIME}
        env.pop("SWARM_WORLD_SECRET", None)
        plugin: list[str] = []
        if cfg.controller_source is not None:  # the recorded plug-in, from the log alone
            source = workdir / "controller" / cfg.new_config.controller["file"]
            source.parent.mkdir()
            source.write_bytes(cfg.controller_source)
            plugin = ["--controller", str(source)]
        self.procs: dict[int, subprocess.Popen] = {}
        for i in cfg.agents:
            with open(workdir / f"agent-{i}.log", "wb") as output:
                self.procs[i] = subprocess.Popen(
                    [sys.executable, "-m", "agents", "--id", str(i), "--run", cfg.config.run_id,
                     "--config", str(config_file), "--connect", connect, "--wait", "30",
                     *plugin],
                    stdin=subprocess.DEVNULL, stdout=output, stderr=subprocess.STDOUT, env=env,
                    start_new_session=True,
                )  # fmt: skip

    def output(self, agent: int, lines: int = 5) -> str:
        text = (self.workdir / f"agent-{agent}.log").read_text(errors="replace").splitlines()
        return " | ".join(text[-lines:])

    def died(self) -> list[int]:
        return [i for i, p in self.procs.items() if p.poll() is not None]

    def stop(self) -> None:
        """Wait for the nodes to end (the world's token is gone by now); SIGTERM the slow."""
        deadline = time.monotonic() + STOP_TIMEOUT
        for p in self.procs.values():
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _wait_for_tokens(
    session: zenoh.Session, cfg: DriveConfig, nodes: Nodes, stop: StopFlag
) -> None:
    present: set[int] = set()
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        info = keys.parse(str(sample.key_expr))
        if sample.kind == zenoh.SampleKind.PUT and info.agent is not None:
            with lock:
                present.add(info.agent)

    watch = session.liveliness().declare_subscriber(
        keys.agent_tokens(cfg.config.run_id), on_token, history=True
    )
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            with lock:
                missing = sorted(set(cfg.agents) - present)
            if not missing:
                return
            if stop.is_set():
                raise Stopped("waiting for the new agent nodes", stop.signal)
            died = nodes.died()
            if died:
                raise DriveError(f"agent {died[0]}'s new node ended: {nodes.output(died[0])}")
            if time.monotonic() > deadline:
                raise DriveError(
                    f"agents {missing} did not start within {START_TIMEOUT:g} s: "
                    f"{nodes.output(missing[0])}"
                )
            stop.wait(0.05)
    finally:
        watch.undeclare()


def feed(
    session: zenoh.Session,
    cfg: DriveConfig,
    readings: list[tuple[int, LogMessage]],
    answers: Answers,
    stop: StopFlag,
) -> tuple[int, list[tuple[int, int]]]:
    """Publish the readings in order, each agent's next one once it answered its last
    fresh one; (readings published, the (agent, k) that got no answer in time)."""
    from tqdm import tqdm

    publishers = {
        i: reliable_publisher(session, keys.sensor(cfg.config.run_id, i)) for i in cfg.agents
    }
    windows = {i: StepWindow() for i in cfg.agents}  # what each node answers, as it decides
    pending: dict[int, int | None] = dict.fromkeys(cfg.agents)
    unanswered: list[tuple[int, int]] = []
    published = 0

    def settle(agent: int) -> None:
        k = pending[agent]
        if k is not None:
            pending[agent] = None
            if answers.wait(agent, k, ANSWER_TIMEOUT, stop):
                windows[agent].answered(k)
            elif not stop.is_set():
                unanswered.append((agent, k))

    with tqdm(total=len(readings), unit="reading", disable=not cfg.progress, mininterval=0.5,
              file=sys.stderr) as bar:  # fmt: skip
        for agent, message in readings:
            settle(agent)
            if stop.is_set():
                break
            try:
                k = Sensor.decode(message.data).k
            except MessageError:
                k = None  # published all the same: the node counts and drops it
            publishers[agent].put(message.data)
            published += 1
            if k is not None and windows[agent].admit(k) is None:
                pending[agent] = k
            bar.update()
        for agent in cfg.agents:
            settle(agent)
    return published, unanswered


def write_counterfactual(cfg: DriveConfig, log: list[LogMessage], answers: Answers) -> int:
    """CF.mcap: the recorded stream of the driven agents and the new answers beside it."""
    run = cfg.config.run_id
    reading_time: dict[tuple[int, int], int] = {}
    kinds = {}
    for i in cfg.agents:
        kinds[keys.sensor(run, i)] = (i, 0)
        kinds[keys.cmd(run, i)] = (i, 1)
        kinds[keys.telemetry(run, i)] = (i, 2)
    rows: list[tuple[int, int, str, bytes]] = []  # (log time, order, topic, payload)
    for m in log:
        agent, order = kinds[m.topic]
        rows.append((m.log_time, order, m.topic, m.data))
        if order == 0:
            try:
                reading_time.setdefault((agent, Sensor.decode(m.data).k), m.log_time)
            except MessageError:
                pass
    for table, topic_of, order in (
        (answers.cmd, keys.cmd, 3),
        (answers.telemetry, keys.telemetry, 4),
    ):
        for (agent, k), payload in table.items():
            t = reading_time.get((agent, k), 0)
            rows.append((t, order, replayed_topic(topic_of(run, agent)), payload))
    rows.sort(key=lambda r: (r[0], r[1]))  # stable: file order within a time and kind
    with LogWriter(
        cfg.out, cfg.config, exclusive=True, controller_source=cfg.controller_source
    ) as writer:
        writer.write(keys.world_run(run), 0, cfg.config.encode())
        writer.write(replayed_topic(keys.world_run(run)), 0, cfg.new_config.encode())
        for t, _, topic, payload in rows:
            writer.write(topic, t, payload)
        return writer.count


def report(lines: list[PeriodDistance], missing: int, extra: int) -> None:
    """The per-period table on stdout."""
    print("period  steps          commands  mean |new - recorded|  max |new - recorded|")
    for d in lines:
        print(
            f"{d.period:6d}  {d.first:6d}-{d.last:<6d}  {d.count:8d}  {d.mean:21.6g}  {d.max:20.6g}"
        )
    if missing or extra:
        print(f"recorded commands without a new one: {missing}; new without a recorded: {extra}")
    count = sum(d.count for d in lines)
    if count and not missing and not extra and all(d.max == 0.0 for d in lines):
        print(f"all {count} new commands equal the recorded ones")
    elif count:
        mean = sum(d.mean * d.count for d in lines) / count
        worst = max(d.max for d in lines)
        print(f"{count} commands: mean |new - recorded| {mean:.6g}, max {worst:.6g}")
    sys.stdout.flush()


def drive(cfg: DriveConfig, stop: StopFlag) -> int:
    run = cfg.config.run_id
    topics: set[str] = set()
    for i in cfg.agents:
        topics |= {keys.sensor(run, i), keys.cmd(run, i), keys.telemetry(run, i)}
    recorded = read_log(cfg.path, topics=lambda _c: topics)
    by_topic = {keys.sensor(run, i): i for i in cfg.agents}
    readings = [(by_topic[m.topic], m) for m in recorded.messages if m.topic in by_topic]
    if not readings:
        raise DriveError(
            f"{cfg.path}: no readings of agents {list(cfg.agents)} in the log "
            "(a run recorded without its sensor channels cannot drive an agent)"
        )
    if cfg.changes:
        log(NAME, "new configuration: " + ", ".join(f"{k}={v!r}" for k, v in cfg.changes))
    answers = Answers()
    unanswered: list[tuple[int, int]] = []
    with tempfile.TemporaryDirectory(prefix="replay-drive-") as tmp:
        with open_bus(cfg.bus, stop) as session:
            subs = []
            for i in cfg.agents:
                subs.append(session.declare_subscriber(keys.cmd(run, i), answers.on_cmd(i)))
                subs.append(
                    session.declare_subscriber(keys.telemetry(run, i), answers.on_telemetry(i))
                )
            token = session.liveliness().declare_token(keys.world_token(run))
            events = reliable_publisher(session, keys.event(run))
            # the world of this private bus: the new nodes' --config is its world/run
            run_key, run_payload = keys.world_run(run), cfg.new_config.encode()
            served = session.declare_queryable(
                run_key, lambda query: query.reply(run_key, run_payload)
            )
            nodes = Nodes(cfg, Path(tmp))
            try:
                _wait_for_tokens(session, cfg, nodes, stop)
                published, unanswered = feed(session, cfg, readings, answers, stop)
                log(NAME, f"fed {published} readings to {len(cfg.agents)} new node(s)")
            finally:
                # the run's end, then the world's token: the nodes stop at once, as at the
                # end of a run (a token gone without it is a lost world, waited for)
                events.put(Event(kind="run-end", k=cfg.config.steps, detail="replayed").encode())
                token.undeclare()
                served.undeclare()
                nodes.stop()
                for sub in subs:
                    sub.undeclare()
        count = write_counterfactual(cfg, recorded.messages, answers)
    log(NAME, f"wrote {count} messages to {cfg.out}")
    old = decode_commands((i, m.data) for i in cfg.agents for m in recorded.on(keys.cmd(run, i)))
    new = decode_commands(((a, p) for (a, _k), p in answers.cmd.items()))
    report(distances(old, new, cfg.config.period), len(old.keys() - new.keys()),
           len(new.keys() - old.keys()))  # fmt: skip
    if stop.is_set():
        return signal_status(stop.signal)
    if unanswered:
        agent, k = unanswered[0]
        log(NAME, f"{len(unanswered)} fresh readings got no answer within {ANSWER_TIMEOUT:g} s "
            f"(the first: agent {agent}, step {k})")  # fmt: skip
        return 1
    return 0
