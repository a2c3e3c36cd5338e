"""The recorder node: every message of a run into its MCAP log (SPEC section 10).

It subscribes to ``swarm/<run>/**``, holds the recorder's liveliness token
(the world waits for it before step 0 and for its end before leaving), writes
each message as it was published, flushes at least once a second, and
finishes the log when the world's ``run-end`` event has come and the bus has
gone quiet, or on SIGINT or SIGTERM.

    python -m recorder --config run.json --connect tcp/127.0.0.1:7447 --out run.mcap
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from bus import keys
from bus.errors import MessageError
from bus.messages import Event
from bus.runconfig import RunConfig
from bus.session import BusConfig
from bus.shell import StopFlag, log, open_when_ready
from recorder.log import LogWriter

NAME = "recorder"
CHANNEL_CAPACITY = 1 << 16  # full: Zenoh waits (reliable, nothing lost)
IDLE_SLEEP = 0.001


@dataclass(frozen=True)
class RecorderNodeConfig:
    run_config: RunConfig
    bus: BusConfig
    out: Path
    flush_interval: float = 1.0
    quiet_after_end: float = 0.3  # seconds of silence after run-end before finishing
    wait: float = 30.0


def main(cfg: RecorderNodeConfig) -> int:
    stop = StopFlag.install()
    run = cfg.run_config.run_id
    end_key = keys.event(run)
    with open_when_ready(cfg.bus, cfg.wait) as session, LogWriter(cfg.out, cfg.run_config) as out:
        # a channel, not a callback: the loop takes samples in its own thread, no GIL hand-over
        subscriber = session.declare_subscriber(
            keys.everything(run), zenoh.handlers.FifoChannel(CHANNEL_CAPACITY)
        )
        token = session.liveliness().declare_token(keys.recorder_token(run))
        last_flush = time.monotonic()
        ended_at: float | None = None  # when run-end came, or the last message after it

        def write(sample: zenoh.Sample) -> None:
            nonlocal ended_at
            topic, payload = str(sample.key_expr), sample.payload.to_bytes()
            out.write(topic, time.time_ns(), payload)
            if ended_at is not None or (topic == end_key and _is_run_end(payload)):
                ended_at = time.monotonic()

        try:
            while True:
                sample = subscriber.try_recv()
                if sample is not None:
                    write(sample)
                now = time.monotonic()
                if now - last_flush >= cfg.flush_interval:  # also while messages keep coming
                    out.flush()
                    last_flush = now
                if sample is None:
                    if stop.is_set() or (ended_at and now - ended_at > cfg.quiet_after_end):
                        break
                    time.sleep(IDLE_SLEEP)
        finally:
            while (sample := subscriber.try_recv()) is not None:  # what is already here
                write(sample)
            subscriber.undeclare()
            token.undeclare()
    log(NAME, f"{out.count} messages written to {cfg.out}; cpu {time.process_time():.2f} s")
    return 0


def _is_run_end(payload: bytes) -> bool:
    try:
        return Event.decode(payload).kind == "run-end"
    except MessageError:
        return False
