"""The recorder node: every message of a run into its MCAP log (docs/log.md).

It subscribes to ``swarm/<run>/**``, holds the recorder's liveliness token (the
world waits for it), and watches the world's. Every message is checked
(recorder.record.checks: a bad one is counted and kept out of the run's channels, on the
quarantine channel) and logged by the core (recorder.record.core: lockstep steps in their
canonical order at ``k * dt``, recorder.record.steps; realtime at arrival). A restart
continues the old log (recorder.record.resume).

It finishes its log at once when the world's token goes away, after a trusted
``run-end`` (signed by the world; without a secret: sent while the world's
token is there) when the bus is quiet, or on SIGINT or SIGTERM; a
``recorder-drops`` event with its counts closes the log.

    python -m recorder --config run.json --connect tcp/127.0.0.1:7447 --out run.mcap
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, replace
from pathlib import Path

import zenoh

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Flushed
from bus.session import BusConfig, SessionError, node_zid
from bus.shell import log, open_when_ready
from bus.signing import Signer
from bus.stopflag import StopFlag
from recorder.record.checks import ALWAYS_RECORDED, RECORDABLE, VIEWING
from recorder.record.core import Recorder
from recorder.record.resume import ResumeError, open_log
from recorder.view.foxglove import ViewBuilder
from recorder.view.live import LiveView, Tap, ViewError

NAME = "recorder"
# The subscriber's channel holds this many steps of messages (3 N + 4 a step). Full, it
# makes Zenoh wait: the link's TCP buffers (bus.session) fill, then the world's reliable,
# blocking puts wait. What a killed recorder loses: docs/log.md.
CHANNEL_STEPS = 64
# an idle loop naps, from IDLE_FIRST doubling up to IDLE_LONGEST while nothing comes (a
# recorder between paced steps woke 1,000 times a second); in a flat-out run the channel
# is never empty for long, and the world may run recorder_lead steps ahead of it
IDLE_FIRST = 0.001
IDLE_LONGEST = 0.016
HOUSEKEEPING_EVERY = 64  # messages between looks at the clock, the world's token, signals
REPORT_EVERY = 0.25  # seconds: the flushed report again (one the world missed is not lost)


def channel_capacity(n_agents: int) -> int:
    """Samples the subscriber's channel holds: CHANNEL_STEPS steps of a run of N agents."""
    return CHANNEL_STEPS * (3 * n_agents + 4)


@dataclass(frozen=True)
class RecorderNodeConfig:
    run_config: RunConfig
    bus: BusConfig
    out: Path
    flush_interval: float = 1.0  # realtime: seconds between flushes
    flush_steps: int = 100  # lockstep: steps between flushes
    hold: float = 0.1  # lockstep: seconds a step stays open after a later state came
    quiet_after_end: float = 0.3  # seconds of silence after a trusted run-end
    wait: float = 30.0  # seconds to wait for the hub and the world
    record: frozenset[str] = frozenset(RECORDABLE)  # key kinds, and VIEWING: the viewing channels
    resume: bool = False
    secret: bytes | None = None
    view: int | None = None  # serve the viewing channels live on this port


# --- the node ------------------------------------------------------------------------------


def main(cfg: RecorderNodeConfig) -> int:
    stop = StopFlag.install()
    signer = Signer(cfg.secret) if cfg.secret is not None else None
    if signer is None:
        log(NAME, "no world secret: world messages are trusted as they come")
    left_out = sorted(set(RECORDABLE) - cfg.record - ALWAYS_RECORDED)
    if left_out:
        log(NAME, f"leaving out {', '.join(left_out)}")
        if "telemetry" in left_out:
            log(NAME, "without telemetry the evaluator cannot score this log")
    session = _open_session(cfg, stop)
    if session is None:
        log(NAME, f"stopped by signal {stop.signal} before the bus was there; no log written")
        return 0
    with session, contextlib.ExitStack() as stack:
        try:
            live = None if cfg.view is None else stack.enter_context(LiveView(cfg.view))
            logged = VIEWING in cfg.record
            views = None
            if logged or live is not None:
                views = Tap(ViewBuilder(cfg.run_config), live, log=logged)
            writer, last_k = open_log(cfg.out, cfg.run_config, cfg.resume, views)
        except (ResumeError, FileExistsError, ViewError) as exc:
            log(NAME, str(exc))
            return 2
        if live is not None:
            log(NAME, f"serving /scene, /events and /metrics on {live.url}")
        with writer:
            recorder = Recorder(
                writer, cfg.run_config, record=cfg.record, signer=signer, hold=cfg.hold,
                flush_steps=cfg.flush_steps, flush_interval=cfg.flush_interval, start_step=last_k,
                say=lambda text: log(NAME, text),
            )  # fmt: skip
            status, why = _record(cfg, session, recorder, stop)
        log(NAME, f"{why}; {writer.count} messages written to {cfg.out}; {recorder.summary()}; "
                  f"cpu {time.process_time():.2f} s")  # fmt: skip
    return status


def _open_session(cfg: RecorderNodeConfig, stop: StopFlag) -> zenoh.Session | None:
    """The session, once the hub listens (at most ``cfg.wait``); None if stopped first."""
    deadline = time.monotonic() + cfg.wait
    bus = replace(cfg.bus, zid=node_zid(cfg.run_config.run_id, NAME))
    while True:
        try:
            return open_when_ready(bus, 0.0)  # one try
        except SessionError:
            if time.monotonic() >= deadline:
                raise
        if stop.wait(0.05):
            return None


def _record(
    cfg: RecorderNodeConfig, session: zenoh.Session, recorder: Recorder, stop: StopFlag
) -> tuple[int, str]:
    """Record until the run is over; the log is finished (not closed) on return."""
    run = cfg.run_config.run_id
    capacity = channel_capacity(cfg.run_config.n_agents)
    # a channel, not a callback: the loop takes samples in its own thread, no GIL hand-over
    subscriber = session.declare_subscriber(
        keys.everything(run), zenoh.handlers.FifoChannel(capacity)
    )
    world = session.liveliness().declare_subscriber(
        keys.world_token(run), zenoh.handlers.FifoChannel(64), history=True
    )
    token = session.liveliness().declare_token(keys.recorder_token(run))
    flushed_key = keys.recorder_flushed(run)
    # to the world only: delivered to this recorder's own full channel, a put would block
    flushed_pub = session.declare_publisher(
        flushed_key,
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
        allowed_destination=zenoh.Locality.REMOTE,
    )
    reported = recorder.flushed  # the log's header is on disk (LogWriter), and what it copied
    flushed_pub.put(Flushed(reported).encode())
    started = reported_at = time.monotonic()
    world_seen = False
    status, why = 0, "stopped"

    def take(sample: zenoh.Sample, now: float) -> None:
        if str(sample.key_expr) == flushed_key:  # its own report to the world: not logged
            return
        tag = sample.attachment
        recorder.receive(
            str(sample.key_expr),
            sample.payload.to_bytes(),
            None if tag is None else tag.to_bytes(),
            now,
        )

    def watch_world() -> None:
        nonlocal world_seen
        while (change := world.try_recv()) is not None:
            present = change.kind == zenoh.SampleKind.PUT
            world_seen = world_seen or present
            recorder.world_present = present

    try:
        count = 0
        nap = IDLE_FIRST
        while True:
            sample = subscriber.try_recv()
            now = time.monotonic()
            if sample is not None:
                nap = IDLE_FIRST
                if not world_seen:
                    watch_world()  # the world's token before its first message (its run-end)
                take(sample, now)
                count += 1
                if count % HOUSEKEEPING_EVERY:
                    continue
            watch_world()
            if world_seen and not recorder.world_present:
                why = "the world's token is gone"
                break
            recorder.poll(now)
            if recorder.flushed != reported or now - reported_at > REPORT_EVERY:
                reported, reported_at = recorder.flushed, now
                flushed_pub.put(Flushed(reported).encode())
            if stop.is_set():
                why = f"stopped by signal {stop.signal}"
                break
            if recorder.ended_at is not None and (
                now - max(recorder.ended_at, recorder.last_accepted) > cfg.quiet_after_end
            ):
                why = "the run has ended"
                break
            if not world_seen and now - started > cfg.wait:
                why, status = f"no world on {keys.world_token(run)} within {cfg.wait:g} s", 1
                break
            if sample is None:
                stop.wait(nap)  # a signal ends the nap
                nap = min(2 * nap, IDLE_LONGEST)
    finally:
        for _ in range(capacity):  # what is already here, not a flood's worth more
            sample = subscriber.try_recv()
            if sample is None:
                break
            take(sample, time.monotonic())
        subscriber.undeclare()
        world.undeclare()
        flushed_pub.undeclare()
        recorder.finish()
        token.undeclare()  # the world waits for this: after the log's last message
    return status, why
