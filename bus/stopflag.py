"""The stop flag of a node: SIGINT and SIGTERM set it, the node's loops and waits read it.

Free of heavy imports, so that a node's ``__main__`` can install it first: a Ctrl-C
during the imports of Zenoh or numpy is then a clean stop, not a traceback.
"""

from __future__ import annotations

import os
import select
import signal
import threading
from collections.abc import Callable
from typing import ClassVar

from bus.errors import BusError


def interrupt_on(*signals: int) -> None:
    """Make each of ``signals`` raise KeyboardInterrupt here, as Python's default SIGINT
    handler does, also in a process started with SIGINT ignored (every background job of
    a script, and whatever it starts, inherits that; Python then leaves it ignored, and a
    Ctrl-C or ``kill -INT`` would let a tool run to its end). For tools that stop on
    KeyboardInterrupt (SIGINT, or SIGINT and SIGTERM); nodes install a StopFlag instead."""
    for signum in signals:
        signal.signal(signum, signal.default_int_handler)


def join(thread: threading.Thread) -> None:
    """``thread.join()`` in short waits, so that a signal's handler runs (and a
    KeyboardInterrupt is raised) in the waiting main thread at once: a wait without a
    timeout does not wake for a signal that the kernel gave to another thread, and a
    Condition's wait (concurrent.futures) interrupted inside can leave its lock broken."""
    while thread.is_alive():
        thread.join(0.05)


class Background:
    """``fn(*args)`` on a daemon thread (which does not hold the exit of an interrupted
    process); ``result()`` waits for it with ``join`` and returns its value or raises
    its exception."""

    def __init__(self, fn: Callable[..., object], *args: object, name: str = "background"):
        self._value: object = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(fn, args), daemon=True, name=name)
        self._thread.start()

    def _run(self, fn: Callable[..., object], args: tuple[object, ...]) -> None:
        try:
            self._value = fn(*args)
        except BaseException as exc:  # handed to whoever asks for the result
            self._error = exc

    def result(self) -> object:
        join(self._thread)
        if self._error is not None:
            raise self._error
        return self._value


def signal_status(signum: int | None) -> int:
    """The shell's exit status of a process stopped by ``signum`` (SIGINT if None): 130 for
    SIGINT, 143 SIGTERM, 129 SIGHUP, 141 SIGPIPE. Every node and tool exits with it."""
    return 128 + int(signum or signal.SIGINT)


class StopFlag:
    """A flag that SIGINT and SIGTERM set (install in the main thread), and any thread.

    ``StopFlag.current`` is the flag installed last: the waits below use it when they
    are given none, so that a node stops at once even while it waits for the world.

    The signal handler takes no lock: it writes a byte to a pipe that ``wait`` polls.
    A handler that set a threading.Event could deadlock, since it runs in the main thread
    between two bytecodes, also inside that Event's own ``wait`` while its lock is held
    (an agent stopped by SIGTERM hung so, for good).
    """

    current: ClassVar[StopFlag | None] = None

    def __init__(self) -> None:
        self.signal: int | None = None
        self._set = False
        self._read, self._write = os.pipe()
        for fd in (self._read, self._write):
            os.set_blocking(fd, False)
        self._pid = os.getpid()

    @classmethod
    def install(cls) -> StopFlag:
        """The process's flag, with the handlers installed (once: a second call returns
        the first flag, with any signal it already holds; a forked child gets its own)."""
        if cls.current is not None and cls.current._pid == os.getpid():
            return cls.current
        flag = cls()

        def handler(signum: int, _frame: object) -> None:
            flag.signal = signum
            flag.set()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        cls.current = flag
        return flag

    def set(self) -> None:
        self._set = True
        try:
            os.write(self._write, b"!")  # the pipe stays readable: every wait returns
        except (BlockingIOError, OSError):  # full (it is never read), or closed
            pass

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float) -> bool:
        """True once the flag is set, at once; False after ``timeout`` seconds."""
        if not self._set:
            poller = select.poll()  # not select(): no limit on the descriptor's number
            poller.register(self._read, select.POLLIN)
            poller.poll(max(0.0, timeout) * 1000.0)
        return self._set

    def __del__(self) -> None:
        for fd in (getattr(self, "_read", None), getattr(self, "_write", None)):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass


class Stopped(BusError):
    """SIGINT or SIGTERM arrived while the node waited; ``signal`` says which (or None)."""

    def __init__(self, what: str, signum: int | None) -> None:
        name = signal.Signals(signum).name if signum else "a stop request"
        super().__init__(f"stopped by {name} while {what}")
        self.signal = signum

    @property
    def exit_status(self) -> int:
        """128 + the signal, as a shell reports a process it stopped (130, 143)."""
        return signal_status(self.signal)
