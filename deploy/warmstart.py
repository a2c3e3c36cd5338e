"""Agents forked from a warm parent: the launcher's fast start of N agent processes.

Started one by one, each agent process spends most of its start importing (about 50 ms of
CPU each, seconds for N = 100 on 2 cores). The warm parent, ``python -m deploy.warmstart
--control FD``, is started by the launcher like any child; it imports the agent's modules
once (Zenoh among them: importing it starts no thread and opens nothing), and then, for
the requests waiting on its control socket, forks agent processes. Nothing in the warm parent
ever opens a session or starts a thread (it checks that it has one thread before each
fork): each agent opens its own session after the fork, as an agent started by hand does.

Each agent is still its own OS process and the launcher's own child: the warm parent forks
an intermediate that forks one agent per request and exits, and the launcher, a child
subreaper (``PR_SET_CHILD_SUBREAPER``) for the run, adopts the agents (which wait until
the intermediate has gone, so that forking is not slowed by agents opening sessions).
The launcher therefore waits for each, reads its exit status and signals it by pid
exactly as a process it started with subprocess (``ForkedProcess``). Once adopted, the
agent sets its parent-death signal (SIGTERM when the launcher dies); before, it started
its own session (``setsid``) and took the log file the launcher sent with the request
(``SCM_RIGHTS``) as stdout and stderr. Then it runs ``python -m agents`` with the
request's arguments.

A request is one JSON message ``{"name": "agent-3", "args": [...]}`` with the log file's
descriptor; the answer ``{"name": ..., "pid": P}`` or ``{"name": ..., "error": "..."}``.
The warm parent exits when the launcher closes the socket, and with the launcher.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Mapping
from typing import IO

from bus.shell import log
from deploy.children import LIBC, PR_SET_PDEATHSIG, spawn

PR_SET_CHILD_SUBREAPER = 36
PR_GET_CHILD_SUBREAPER = 37
MESSAGE = 64 * 1024  # bytes: the largest request or answer
ADOPTED_WITHIN = 5.0  # s: an agent not adopted by the launcher by then exits 1


class WarmStartError(Exception):
    """The warm parent cannot start an agent (the launcher then starts it with exec)."""


def set_subreaper(on: bool) -> bool | None:
    """Make this process a child subreaper (or not); its previous state, None if it cannot."""
    if LIBC is None:
        return None
    was = ctypes.c_int(0)
    if LIBC.prctl(PR_GET_CHILD_SUBREAPER, ctypes.addressof(was), 0, 0, 0) != 0:
        return None
    if LIBC.prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) != 0:
        return None
    return bool(was.value)


def thread_count() -> int:
    """The threads of this process (1 is the only count at which a fork is safe)."""
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return 0  # unknown: not safe


# ---- the warm parent's side (python -m deploy.warmstart) -------------------------------


def _exit_code(exc: SystemExit) -> int:
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def run_agent(args: list[str]) -> int:
    """``python -m agents ARGS`` in this (forked) process: the agent's exit status."""
    from agents.__main__ import parse
    from agents.node import main
    from bus.shell import run_node
    from bus.stopflag import StopFlag

    StopFlag.install()
    sys.argv = ["agents", *args]
    try:
        return run_node("agent", main, parse(args))
    except SystemExit as exc:  # argparse's exit 2
        return _exit_code(exc)
    except BaseException:  # noqa: BLE001 (a traceback in the log and exit 1, as python does)
        traceback.print_exc()
        return 1


def _agent(args: list[str], log_fd: int, launcher: int, gate: int) -> None:
    """The forked agent: wait to be adopted by the launcher, tie to it, run; never returns."""
    code = 1
    try:
        os.dup2(log_fd, 1)
        os.dup2(log_fd, 2)
        os.close(log_fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        os.setsid()
        os.read(gate, 1)  # end of file once the intermediate has forked every agent and exited
        os.close(gate)
        deadline = time.monotonic() + ADOPTED_WITHIN
        while os.getppid() != launcher and time.monotonic() < deadline:
            time.sleep(0.001)  # the kernel reparents just after the intermediate's files close
        if LIBC is not None and os.getppid() == launcher:
            LIBC.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != launcher:  # the launcher died meanwhile, or never adopted it
            os._exit(1)
        code = run_agent(args)
    except BaseException:  # noqa: BLE001 (the forked process must not return into the parent)
        with contextlib.suppress(BaseException):
            traceback.print_exc()
    finally:
        with contextlib.suppress(BaseException):
            sys.stdout.flush()
            sys.stderr.flush()
        os._exit(code)


def fork_agents(batch: list[tuple[list[str], int]], keep: set[int]) -> list[int]:
    """Fork an intermediate that forks one agent per (args, log fd) of ``batch`` and exits:
    the agents' pids, in order (fewer if a fork failed). The agents wait until the
    intermediate has gone (they are the launcher's then), so that forking is not slowed by
    agents opening their sessions. ``keep``: descriptors the agents close."""
    threads = thread_count()
    if threads != 1:
        raise WarmStartError(f"the warm parent has {threads} threads: not safe to fork")
    launcher = os.getppid()
    read, write = os.pipe()
    gate, release = os.pipe()
    log_fds = [fd for _, fd in batch]
    sys.stdout.flush()
    sys.stderr.flush()
    intermediate = os.fork()
    if intermediate == 0:  # the intermediate
        pids: list[int] = []
        try:
            os.close(read)
            for args, log_fd in batch:
                agent = os.fork()
                if agent == 0:
                    for fd in (write, release, *keep, *(f for f in log_fds if f != log_fd)):
                        with contextlib.suppress(OSError):
                            os.close(fd)
                    _agent(args, log_fd, launcher, gate)
                pids.append(agent)
        finally:
            with contextlib.suppress(BaseException):
                os.write(write, " ".join(map(str, pids)).encode())
            os._exit(0)
    os.close(write)
    os.close(gate)
    os.close(release)
    with os.fdopen(read, "rb") as f:
        text = f.read()
    os.waitpid(intermediate, 0)  # the agents are the launcher's now
    return [int(pid) for pid in text.split()]


def _requests(control: socket.socket) -> list[tuple[bytes, list[int]]] | None:
    """Every request waiting (at least one: blocks for it); None once the socket closed."""
    got: list[tuple[bytes, list[int]]] = []
    control.setblocking(True)
    while True:
        try:
            data, fds, _, _ = socket.recv_fds(control, MESSAGE, 1)
        except BlockingIOError:
            return got
        except OSError:
            return got or None
        if not data:
            return got or None
        got.append((data, fds))
        control.setblocking(False)  # then only those already there


def serve(control: socket.socket) -> int:
    """Answer requests until the launcher closes the socket."""
    keep = {control.fileno()}
    forked = batches = 0
    while (requests := _requests(control)) is not None:
        answers = []
        batch: list[tuple[str, list[str], int]] = []
        for data, fds in requests:
            name = "?"
            try:
                request = json.loads(data)
                name = str(request["name"])
                if len(fds) != 1:
                    raise WarmStartError("a request without its log file")
                batch.append((name, [str(a) for a in request["args"]], fds[0]))
                fds = fds[1:]
            except (WarmStartError, ValueError, KeyError, TypeError) as exc:
                answers.append({"name": name, "error": str(exc) or type(exc).__name__})
            finally:
                for fd in fds:
                    os.close(fd)
        try:
            pids = fork_agents([(args, fd) for _, args, fd in batch], keep) if batch else []
            why = "the fork failed"
        except (WarmStartError, OSError) as exc:
            pids, why = [], str(exc)
        forked, batches = forked + len(pids), batches + bool(batch)
        for (name, _, fd), pid in itertools.zip_longest(batch, pids[: len(batch)]):
            os.close(fd)
            answers.append({"name": name, "pid": pid} if pid else {"name": name, "error": why})
        try:
            for answer in answers:
                control.send(json.dumps(answer).encode())
        except OSError:
            break
    with contextlib.suppress(OSError):  # a full disk: the launcher says so
        log("agents-parent", f"forked {forked} agents in {batches} batch(es); "
                             f"cpu {time.process_time():.2f} s")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m deploy.warmstart", description=__doc__)
    parser.add_argument("--control", type=int, required=True, help="the control socket's fd")
    args = parser.parse_args(argv)
    control = socket.socket(fileno=args.control)
    # what an agent imports, once; nothing here opens a session or starts a thread
    import agents.__main__  # noqa: F401
    import agents.node  # noqa: F401

    gc.collect()
    gc.freeze()  # the imported objects stay out of the children's collections (fewer copies)
    return serve(control)


# ---- the launcher's side ----------------------------------------------------------------


class ForkedProcess:
    """An agent the launcher adopted: what Swarm uses of subprocess.Popen."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not the launcher's child (never adopted)
                self.returncode = 1
                return self.returncode
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"agent {self.pid}", timeout or 0.0)
            time.sleep(0.005)
        return self.returncode  # type: ignore[return-value]

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # not reaped: the pid is still this process's
            os.kill(self.pid, sig)


class WarmParent:
    """The launcher's warm parent: start it (after ``set_subreaper(True)``), ``send`` it
    requests and read their ``answers``; ``close`` ends it."""

    def __init__(self, log_file: IO[str], env: Mapping[str, str]) -> None:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.control = ours
        argv = [sys.executable, "-m", "deploy.warmstart", "--control", str(theirs.fileno())]
        try:
            self.process = spawn(argv, log_file, env, pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()

    def send(self, name: str, args: list[str], log_file: IO[str]) -> None:
        """Ask for one agent (the answer comes with ``answers``)."""
        log_file.flush()
        message = json.dumps({"name": name, "args": args}).encode()
        socket.send_fds(self.control, [message], [log_file.fileno()])

    def answers(
        self, count: int, timeout: float, stop: Callable[[], bool], into: dict[str, int]
    ) -> dict[str, str]:
        """``count`` answers within ``timeout`` s (2 s once ``stop()``): the pids go
        ``into`` {name: pid} as they come; returns the errors {name: why}. WarmStartError
        for a warm parent that died or did not answer in time."""
        deadline = time.monotonic() + timeout
        errors: dict[str, str] = {}
        self.control.settimeout(0.1)
        while len(into) + len(errors) < count:
            if stop():
                deadline = min(deadline, time.monotonic() + 2.0)
            if time.monotonic() > deadline:
                raise WarmStartError(f"the warm parent answered {len(into) + len(errors)} "
                                     f"of {count} requests within {timeout:g} s")  # fmt: skip
            try:
                data = self.control.recv(MESSAGE)
            except TimeoutError:
                if self.process.poll() is not None:
                    raise WarmStartError(
                        f"the warm parent exited ({self.process.returncode})"
                    ) from None
                continue
            if not data:
                raise WarmStartError("the warm parent closed its socket")
            answer = json.loads(data)
            if "error" in answer:
                errors[str(answer["name"])] = str(answer["error"])
            else:
                into[str(answer["name"])] = int(answer["pid"])
        return errors

    def close(self, timeout: float = 1.0) -> None:
        with contextlib.suppress(OSError):
            self.control.close()
        try:
            self.process.wait(timeout=max(0.0, timeout))
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def agent_args(argv: list[str]) -> list[str]:
    """The arguments after ``-m agents`` of an agent's command line."""
    i = argv.index("agents")
    return argv[i + 1 :]


if __name__ == "__main__":
    sys.exit(main())
