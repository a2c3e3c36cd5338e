"""The recorder node: every message of a run into its MCAP log (SPEC section 10).

It subscribes to ``swarm/<run>/**``, holds the recorder's liveliness token
(the world waits for it before step 0 and for its end before leaving), writes
each message as it was published, flushes at least once a second, and
finishes the log when the world's ``run-end`` event has come and the bus has
gone quiet, or on SIGINT or SIGTERM.

    python -m recorder --config run.json --connect tcp/127.0.0.1:7447 --out run.mcap
"""

from __future__ import annotations

import queue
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
    inbox: queue.SimpleQueue[tuple[str, int, bytes]] = queue.SimpleQueue()
    end_key = keys.event(run)

    def on_sample(sample: zenoh.Sample) -> None:
        inbox.put((str(sample.key_expr), time.time_ns(), sample.payload.to_bytes()))

    with open_when_ready(cfg.bus, cfg.wait) as session, LogWriter(cfg.out, cfg.run_config) as out:
        subscriber = session.declare_subscriber(keys.everything(run), on_sample)
        token = session.liveliness().declare_token(keys.recorder_token(run))
        last_flush = time.monotonic()
        ended_at: float | None = None
        try:
            while True:
                try:
                    topic, log_time, payload = inbox.get(timeout=0.05)
                except queue.Empty:
                    now = time.monotonic()
                    if stop.is_set() or (ended_at and now - ended_at > cfg.quiet_after_end):
                        break
                else:
                    out.write(topic, log_time, payload)
                    if topic == end_key and _is_run_end(payload):
                        ended_at = time.monotonic()
                    elif ended_at is not None:
                        ended_at = time.monotonic()
                now = time.monotonic()
                if now - last_flush >= cfg.flush_interval:
                    out.flush()
                    last_flush = now
        finally:
            subscriber.undeclare()
            while True:  # what arrived before the subscriber went away
                try:
                    out.write(*inbox.get_nowait())
                except queue.Empty:
                    break
            token.undeclare()
    log(NAME, f"{out.count} messages written to {cfg.out}; cpu {time.process_time():.2f} s")
    return 0


def _is_run_end(payload: bytes) -> bool:
    try:
        return Event.decode(payload).kind == "run-end"
    except MessageError:
        return False
