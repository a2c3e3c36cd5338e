"""The world node and its recorder: the run pauses while the recorder is gone, and a
lockstep world keeps at most ``recorder_lead`` steps ahead of what it has flushed."""

from __future__ import annotations

import time

from bus.cli import print_quietly
from bus.shell import log
from bus.stopflag import StopFlag
from world.node.config import NAME, PAUSE_POLL, RunStatus
from world.node.inbox import Inbox
from world.node.outbox import Outbox
from world.node.rovers import RealRovers
from world.stdout import PAUSED, RESUMED


class RecorderGate:
    """Holds the run for its recorder. ``timeout``: seconds a run waits for a lost (or a
    stuck) recorder before it fails; ``lead``: lockstep steps the world may run ahead of
    the recorder's flushed step. ``enabled`` False (``--no-recorder``): never holds."""

    def __init__(
        self,
        inbox: Inbox,
        outbox: Outbox,
        rovers: RealRovers,
        status: RunStatus,
        stop: StopFlag,
        *,
        enabled: bool,
        timeout: float,
        lead: int,
    ) -> None:
        self.inbox = inbox
        self.outbox = outbox
        self.rovers = rovers
        self.status = status
        self.stop = stop
        self.enabled = enabled
        self.timeout = timeout
        self.lead = lead

    @property
    def missing(self) -> bool:
        """The run waits for a recorder and has none."""
        return self.enabled and not self.inbox.recorder

    def hold(self, k: int) -> bool:
        """Pause while the recorder is gone; False when it stayed away too long (the run
        failed) or a stop came. The time paused is added to ``paused_seconds``."""
        if not self.enabled:
            return True
        inbox = self.inbox
        with inbox.changed:
            if inbox.recorder:
                return True
        began = time.monotonic()
        self.outbox.event("recorder-lost", k, detail="recorder token gone: paused")
        print_quietly(PAUSED)
        self.rovers.stop_all(k)  # real rovers stand still while nothing records them
        log(NAME, f"step {k}: recorder lost; paused for at most {self.timeout:g} s")
        deadline = began + self.timeout
        with inbox.changed:
            while not inbox.recorder and not self.stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                inbox.changed.wait(min(left, PAUSE_POLL))
            back = inbox.recorder
        paused = time.monotonic() - began
        self.status.paused_seconds += paused
        if self.stop.is_set():
            return False
        if not back:
            self.status.outcome = "recorder-lost"
            log(NAME, f"step {k}: no recorder for {self.timeout:g} s: run failed")
            return False
        self.outbox.event("recorder-back", k, detail=f"paused {paused:.2f} s at step {k}")
        print_quietly(RESUMED)
        log(NAME, f"step {k}: a recorder is back after {paused:.2f} s; resumed")
        return True

    def keep_lead(self, k: int) -> bool:
        """Lockstep: wait before step k while it would be more than ``lead`` steps ahead of
        what the recorder has flushed (or of the step before it came, -1 at the start), so
        that a killed recorder loses at most that many steps. False if a stop came (the
        caller holds for a recorder that went meanwhile), or if the recorder's flushed
        step stood still for ``timeout`` (a recorder that is there but does not record:
        the run fails as for a lost one)."""
        inbox, lead = self.inbox, self.lead
        with inbox.changed:
            if inbox.recorder_new:
                inbox.recorder_new, inbox.recorder_base = False, k
            flushed, deadline = inbox.flushed, time.monotonic() + self.timeout
            while (
                inbox.recorder
                and k - max(inbox.flushed, inbox.recorder_base - 1) > lead
                and not self.stop.is_set()
            ):
                if inbox.flushed != flushed:
                    flushed, deadline = inbox.flushed, time.monotonic() + self.timeout
                elif time.monotonic() >= deadline:
                    break
                inbox.changed.wait(PAUSE_POLL)
            else:
                return not self.stop.is_set()
        self.status.outcome = "recorder-lost"  # the event outside the lock: a put may wait
        detail = f"no flush past step {flushed} in {self.timeout:g} s"
        self.outbox.event("recorder-lost", k, detail=f"recorder stuck: {detail}")
        log(NAME, f"step {k}: recorder stuck, {detail}: run failed")
        return False

    def wait_to_finish(self, timeout: float) -> None:
        """After the run: wait (at most ``timeout``) for the recorder to leave, its log
        finished."""
        deadline = time.monotonic() + timeout
        with self.inbox.changed:
            while self.inbox.recorder and time.monotonic() < deadline:
                self.inbox.changed.wait(deadline - time.monotonic())
