"""The launcher's own output, written by threads: the launcher never blocks on it.

A full pipe that nobody reads, a terminal that went away, a file on a full disk: the
main loop (which watches the signals and the processes) only puts text in a bounded
queue; a thread per stream writes it. What cannot be written is dropped and counted; a
stream that failed once (EPIPE, ENOSPC, EIO) is written no more. At the end the
launcher waits a moment for the queues to drain (``DRAIN_SECONDS``), never longer.
"""

from __future__ import annotations

import contextlib
import os
import queue
import sys
import threading
import time
from collections.abc import Iterator
from typing import IO

DRAIN_SECONDS = 1.0  # at exit, for the last lines to reach a slow reader
QUEUED_LINES = 10_000  # per stream; beyond it lines are dropped (a reader that stopped)


def ensure_std_fds() -> None:
    """Standard descriptors that were closed (``run_swarm.py >&-``) open on /dev/null,
    so that no file the launcher opens takes their number."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)


class ThreadedStream:
    """A text stream whose ``write`` queues; a daemon thread writes to ``target``."""

    def __init__(self, target: IO[str] | None) -> None:
        self.target = target
        self._fd = _fileno(target)  # written with os.write: no lock of the target's buffer
        self.dropped = 0
        self.failed: OSError | None = None
        self._queue: queue.Queue[str | None] = queue.Queue(QUEUED_LINES)
        self._thread = threading.Thread(target=self._write, daemon=True)
        self._thread.start()

    def write(self, text: str) -> int:
        if text and self.target is not None and self.failed is None:
            try:
                self._queue.put_nowait(text)
            except queue.Full:
                self.dropped += 1
        return len(text)

    def flush(self) -> None:
        """Nothing to wait for: the thread flushes after each write."""

    def isatty(self) -> bool:
        try:
            return self.target is not None and self.target.isatty()
        except (OSError, ValueError):
            return False

    def fileno(self) -> int:
        if self.target is None:
            raise OSError("no stream")
        return self.target.fileno()

    @property
    def encoding(self) -> str:
        return getattr(self.target, "encoding", None) or "utf-8"

    def _write(self) -> None:
        while (text := self._queue.get()) is not None:
            if self.failed is not None:
                continue
            try:
                if self._fd is None:
                    self.target.write(text)
                    self.target.flush()
                else:
                    data = text.encode(self.encoding, "replace")
                    while data:
                        data = data[os.write(self._fd, data) :]
            except (OSError, ValueError) as exc:
                self.failed = exc if isinstance(exc, OSError) else OSError(str(exc))
                self._silence()

    def _silence(self) -> None:
        """The stream failed: later writes to its descriptor (the interpreter's last flush
        included) go to /dev/null rather than fail again."""
        if self._fd is not None:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, self._fd)
            os.close(null)

    def close(self, deadline: float) -> bool:
        """Let the thread write what is queued until ``deadline`` (time.monotonic());
        True if it did. A thread still blocked then is left behind (a daemon)."""
        try:
            self._queue.put(None, timeout=max(0.0, deadline - time.monotonic()))
        except queue.Full:
            return False
        self._thread.join(max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive()


def _fileno(stream: IO[str] | None) -> int | None:
    """The descriptor of a real file or pipe; None for in-memory streams (tests' capture)."""
    try:
        return None if stream is None else stream.fileno()
    except (OSError, ValueError, AttributeError):
        return None


@contextlib.contextmanager
def threaded_output(timeout: float = DRAIN_SECONDS) -> Iterator[tuple[ThreadedStream, ...]]:
    """sys.stdout and sys.stderr through ThreadedStreams inside; put back on the way out."""
    ensure_std_fds()
    saved = sys.stdout, sys.stderr
    streams = ThreadedStream(sys.stdout), ThreadedStream(sys.stderr)
    sys.stdout, sys.stderr = streams
    try:
        yield streams
    finally:
        sys.stdout, sys.stderr = saved
        deadline = time.monotonic() + timeout
        for stream in streams:
            stream.close(deadline)
