"""Child processes of the launcher: started with subprocess, tied to its life, listed.

Each child runs in its own session (a Ctrl-C at the terminal reaches the launcher only,
which stops them in order) and gets ``PR_SET_PDEATHSIG`` = SIGTERM before exec, so that a
SIGKILLed launcher leaves no process behind: the kernel sends each child SIGTERM, a clean
stop. ``pids.json`` (process name -> pid) says which process is which.

The death signal is set in ``preexec_fn``: it calls one libc function resolved before the
fork and one system call, and takes no lock. A wrapper interpreter that sets it and execs
costs about 20 ms a child (0.6 s at N = 30, measured), for the same effect.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

PR_SET_PDEATHSIG = 1
FALLOC_FL_KEEP_SIZE = 1
TAIL_RESERVE = 64 * 1024  # bytes kept free for a node's last lines on a full disk


def _load_libc() -> ctypes.CDLL | None:
    """Linux's C library with the signatures of prctl and fallocate set; None elsewhere."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    except OSError:
        return None
    libc.prctl.argtypes = [ctypes.c_int, *[ctypes.c_ulong] * 4]
    libc.prctl.restype = ctypes.c_int
    libc.fallocate.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_long, ctypes.c_long]
    libc.fallocate.restype = ctypes.c_int
    return libc


LIBC = _load_libc()
_PRCTL = LIBC.prctl if LIBC is not None else None
_FALLOCATE = LIBC.fallocate if LIBC is not None else None


def reserve_tail(f: IO[str], size: int = TAIL_RESERVE) -> None:
    """Reserve ``size`` bytes of disk past the end of a node's output file (Linux
    ``fallocate`` with KEEP_SIZE: the file does not grow), so that its last lines are
    written even when the disk fills up; where that cannot be done, nothing."""
    if _FALLOCATE is not None:
        fd = f.fileno()
        _FALLOCATE(fd, FALLOC_FL_KEEP_SIZE, os.fstat(fd).st_size, size)


def release_tail(f: IO[str]) -> None:
    """Give back what ``reserve_tail`` kept and was not written (a truncate to the size)."""
    fd = f.fileno()
    os.ftruncate(fd, os.fstat(fd).st_size)


def _death_signal(parent: int) -> Callable[[], None] | None:
    """The preexec function: SIGTERM when the launcher dies; exit at once if it already has."""
    prctl = _PRCTL
    if prctl is None:
        return None
    term = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, term, 0, 0, 0)
        if os.getppid() != parent:  # the launcher died between fork and prctl
            os._exit(1)

    return preexec


def spawn(
    argv: list[str],
    log_file: IO[str],
    env: Mapping[str, str],
    *,
    stdout_pipe: bool = False,
    pass_fds: tuple[int, ...] = (),
) -> subprocess.Popen:
    """Start ``argv`` (call from the main thread: the death signal follows the thread
    that forked) with stderr, and stdout unless piped, into ``log_file``; ``pass_fds``
    stay open in the child."""
    return subprocess.Popen(
        argv,
        stdout=subprocess.PIPE if stdout_pipe else log_file,
        stderr=log_file,
        stdin=subprocess.DEVNULL,
        env=dict(env),
        start_new_session=True,
        pass_fds=pass_fds,
        preexec_fn=_death_signal(os.getpid()),  # noqa: PLW1509 (no lock taken: module doc)
        text=True,
    )


def write_pids(path: Path, pids: Mapping[str, int]) -> None:
    """``pids.json``, replaced atomically: a reader sees the old list or the new one."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(dict(pids), indent=1), encoding="utf-8")
    os.replace(tmp, path)
