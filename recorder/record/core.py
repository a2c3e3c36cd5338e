"""The recorder's pure core: what to log, when, and in which order (no bus).

Every accepted message, and every quarantine record, reaches the log through
``Recorder.log_message``. In ``lockstep`` a message is logged at the emulated time of
the step in which it was published (recorder.record.steps); in ``realtime`` at its wall-clock
arrival time, and the log is flushed every ``flush_interval``.
"""

from __future__ import annotations

import collections
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from bus.signing import Signer
from recorder.logfile.log import LogWriter, quarantine_topic
from recorder.record.checks import (
    ALWAYS_RECORDED,
    DATA_KINDS,
    QUARANTINE_BURST,
    QUARANTINE_RATE,
    Checker,
    DropTable,
    Rejected,
    TokenBucket,
    quarantine_record,
)
from recorder.record.steps import StepOrder, step_ns

UNSIGNED_WARNING = 10  # world states failing the signature check before any passed: say so


@dataclass
class Recorder:
    """``receive`` takes every message with the monotonic time of its arrival;
    ``poll`` writes the steps that are complete (lockstep) or flushes (realtime);
    ``finish`` writes the rest and the ``recorder-drops`` event.
    """

    writer: LogWriter
    config: RunConfig
    record: frozenset[str] = frozenset(DATA_KINDS)
    signer: Signer | None = None
    hold: float = 0.1
    max_hold: float = 5.0  # lockstep: a step is written this long after it opened, at most
    flush_steps: int = 100
    flush_interval: float = 1.0
    start_step: int = -1  # a resumed log: the last step of the copied part
    wall_ns: Callable[[], int] = time.time_ns
    drops: DropTable = field(default_factory=DropTable)
    world_present: bool = False  # the world's liveliness token is there
    ended_at: float | None = None  # when a trusted run-end came
    last_accepted: float = 0.0
    left_out: collections.Counter = field(default_factory=collections.Counter)
    quarantined: int = 0
    say: Callable[[str], None] = lambda text: None  # a line for the node's log
    states_taken: int = 0

    def __post_init__(self) -> None:
        self.lockstep = self.config.clock == "lockstep"
        self.checker = Checker(self.config, self.signer)
        self.quarantine_key = quarantine_topic(self.config.run_id)
        self.bucket = TokenBucket(QUARANTINE_RATE, QUARANTINE_BURST)
        self.flushed = self.start_step  # the newest step flushed to the file
        self.order = StepOrder(
            self.config.dt, self.log_message, self._flush_steps, hold=self.hold,
            max_hold=self.max_hold, flush_steps=self.flush_steps, start_step=self.start_step,
        )  # fmt: skip
        self.realtime_current = self.start_step  # realtime: the newest state's step
        self.last_flush = 0.0

    @property
    def current(self) -> int:
        """The newest state's step."""
        return self.order.current if self.lockstep else self.realtime_current

    @property
    def late(self) -> int:
        """Lockstep: messages that came after their step was written."""
        return self.order.late

    def log_message(self, topic: str, log_time: int, payload: bytes) -> None:
        """Write one message into the log: every message the recorder logs passes here
        (accepted ones, quarantine records, its own events)."""
        self.writer.write(topic, log_time, payload)

    def _flush_steps(self) -> None:
        """Lockstep: flush at a block boundary; every step written so far is on file."""
        self.writer.flush()
        self.flushed = max(self.flushed, self.order.written)

    # --- receiving -----------------------------------------------------------------------

    def receive(self, topic: str, payload: bytes, tag: bytes | None, now: float) -> None:
        try:
            checked = self.checker.check(topic, payload, tag)
            if checked.event is not None and checked.event.kind == "run-end":
                self._run_end(now)
        except Rejected as exc:
            self.reject(topic, payload, exc.kind, exc.reason, now)
            return
        self.last_accepted = now
        kind = checked.kind
        keep = kind in self.record or kind in ALWAYS_RECORDED
        if not keep:
            self.left_out[kind] += 1
        if kind == "state":
            self.states_taken += 1
        if self.lockstep:
            self.order.place(checked, topic, payload, keep, now)
            return
        if kind == "state":
            self.realtime_current = max(self.realtime_current, checked.k)
        if keep:
            self.log_message(topic, self.wall_ns(), payload)

    def _run_end(self, now: float) -> None:
        """Only the world may end a run: its tag verified (the checker saw to it), or,
        without a secret, its token there as the run-end comes."""
        if self.signer is None and not self.world_present:
            raise Rejected("event", "untrusted")
        self.ended_at = now

    def reject(self, topic: str, payload: bytes, kind: str, reason: str, now: float) -> None:
        """Count a rejected message; keep its head on the quarantine channel, rate-limited."""
        self.drops.add(kind, reason)
        if kind == "state" and reason in ("unsigned", "bad-signature") and not self.states_taken:
            if self.drops.counts["state"][reason] == UNSIGNED_WARNING:
                self.say(
                    f"the first {UNSIGNED_WARNING} world states were {reason}, none passed: "
                    "is this recorder's SWARM_WORLD_SECRET the world's?"
                )
        record = quarantine_record(topic, payload, reason)
        if not self.bucket.take(len(record), now):
            self.drops.add("quarantine", "over-rate")
            return
        self.quarantined += 1
        if self.lockstep:
            self.order.quarantine(self.quarantine_key, record, now)
        else:
            self.log_message(self.quarantine_key, self.wall_ns(), record)

    # --- writing -------------------------------------------------------------------------

    def poll(self, now: float) -> None:
        """Write what is complete (lockstep) or flush on time (realtime)."""
        if self.lockstep:
            self.order.poll(now)
        elif now - self.last_flush >= self.flush_interval:
            self.writer.flush()
            self.last_flush = now
            self.flushed = max(self.flushed, self.realtime_current)

    def finish(self) -> None:
        """Write everything held, then the ``recorder-drops`` event if anything was rejected."""
        if self.lockstep:
            self.order.write_all()
        if self.drops.total:
            step = max(self.current, self.order.written, 0)
            t = step_ns(step, self.config.dt) if self.lockstep else self.wall_ns()
            detail = json.dumps(self.drops.as_dict(), sort_keys=True)
            event = Event(kind="recorder-drops", k=step, detail=detail)
            self.log_message(keys.event(self.config.run_id), t, event.encode())

    def summary(self) -> str:
        parts = [f"rejected: {self.drops}"]
        if self.quarantined:
            parts.append(f"{self.quarantined} kept on {self.quarantine_key}")
        if self.late:
            parts.append(f"{self.late} came after their step was written")
        if self.left_out:
            parts.append(
                "left out: " + ", ".join(f"{k} {n}" for k, n in sorted(self.left_out.items()))
            )
        return "; ".join(parts)
