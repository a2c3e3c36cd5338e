"""The launcher's signal handling: a flag, and the signals seen under another's handler."""

from __future__ import annotations

import contextlib
import signal
import socket
import threading
from collections.abc import Iterator
from typing import Any

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: a closed terminal


class SignalFlag:
    """SIGINT, SIGTERM and SIGHUP only set this flag (the first one is kept, later ones
    counted)."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self.count = 0

    def handler(self, signum: int, _frame: object) -> None:
        self.count += 1
        if self.signal is None:
            self.signal = signum

    def install(self) -> dict[int, Any]:
        """Install the handler; returns the previous handlers for ``restore``."""
        return {s: signal.signal(s, self.handler) for s in STOP_SIGNALS}

    @staticmethod
    def restore(previous: dict[int, Any]) -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def flagging(flag: SignalFlag) -> Iterator[SignalFlag]:
    """Inside, a stop signal only sets ``flag``, for a loop that reads it between steps
    (so that a step is never cut in half); in the main thread only: elsewhere signals are
    left to their handlers."""
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return
    previous = flag.install()
    try:
        yield flag
    finally:
        SignalFlag.restore(previous)


@contextlib.contextmanager
def interrupting(flag: SignalFlag) -> Iterator[None]:
    """Inside, a stop signal sets ``flag`` and raises KeyboardInterrupt (the first one
    only): for work that has nothing to finish (the d(s) scoring of a finished log) and
    may sit in compiled code for seconds. Main thread only."""

    def handler(signum: int, frame: object) -> None:
        first = flag.signal is None
        flag.handler(signum, frame)
        if first:
            raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        SignalFlag.restore(previous)


class SignalsSeen:
    """The signals that reach this process while inside, whoever handles them: the C-level
    handler writes each one's number to the wakeup fd (main thread only; else none)."""

    def __init__(self) -> None:
        self.signals: list[int] = []

    def __enter__(self) -> SignalsSeen:
        self._r, self._w = socket.socketpair()
        for end in (self._r, self._w):
            end.setblocking(False)
        try:
            self._old = signal.set_wakeup_fd(self._w.fileno(), warn_on_full_buffer=False)
        except ValueError:  # not the main thread
            self._old = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.set_wakeup_fd(self._old)
            try:
                self.signals = list(self._r.recv(4096))
            except BlockingIOError:
                pass
        self._r.close()
        self._w.close()
