"""The summary's d(s) scored in a process of its own, started as the run starts.

The launcher starts it before the run (``ScorerProcess``): while the run goes, it imports
the evaluator and loads its compiled kernels, and scores each period as soon as it is
written: handed over by an in-process run, or read from a swarm's log, which it follows
as the recorder writes it (``ScorerProcess.follow``). When the run ends it scores what is
left of the periods the summary shows (from the messages handed over, or from the log)
and replies. So the launcher never imports numba, the run shares no GIL with the
scoring, and what the summary adds to a run is mostly the last period's score
(``benchmarks/bench_summary.py``). The scores are ``deploy.evaluation.LocalScoring``'s,
computed by the same code: a process that cannot start or fails leaves the scoring to
``LocalScoring`` in the launcher.

    python -m deploy.scorer     # started by ScorerProcess: requests on stdin

Requests and replies are pickled tuples (both ends are this module, of one installation):

- ``("period", config, messages, index)``: score period ``index`` from ``messages``; no reply.
- ``("follow", config, path)``: follow the swarm's log at ``path`` as the recorder writes
  it (``deploy.evaluation.FollowedLog``), its periods scored as they come; no reply.
- ``("scores", path, kept, handed)``: reply ``("scores", Scores, used_early)``,
  ``("skipped", why)`` (``EvaluationSkipped``) or ``("failed", what)``. ``kept`` holds only
  the messages after the first ``handed``, which the periods handed over were: the process
  puts them back in front (they are not pickled twice as the run ends). Without ``kept``,
  the followed log's (if it is the one at ``path`` and was read to its end).

At the end of its input the process leaves at once (``os._exit``): it has written its
last reply, and the interpreter's teardown with numba loaded takes about 0.5 s, which the
launcher would wait for.
"""

from __future__ import annotations

import os
import pickle
import select
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, NoReturn

from agents.runconfig import RunConfig
from bus.stopflag import Background
from deploy.evaluation import EvaluationSkipped, FollowedLog, Kept, LocalScoring
from deploy.summary import Scores
from recorder.logfile.log import LogMessage

POLL_SECONDS = 0.1  # how often a wait for the reply looks at the stop flag
CLOSE_SECONDS = 0.5  # how long ``close`` waits for the process to end before it kills it
# (it ends at once when idle; busy scoring, it holds nothing that a kill would lose)


class ScorerProcess:
    """``LocalScoring``'s ``period`` and ``scores``, done by ``python -m deploy.scorer``.
    Use it as a context manager: ``close`` ends the process. ``note`` is told when the
    process fails and the scoring is done here instead."""

    def __init__(self, note: Callable[[str], None] = print) -> None:
        self._note = note
        self.used_early: tuple[int, ...] = ()
        self._handed = 0  # messages handed over with the periods, which the process keeps
        root = str(Path(__file__).resolve().parents[1])  # this code, wherever it is run from
        path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
        self._gone = "it was closed"  # why there is no process, once there is none
        try:
            self._process: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-m", "deploy.scorer"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                cwd=root,  # ``-m`` looks in the working directory first: not a user's deploy/
                env={**os.environ, "PYTHONPATH": path},
            )
        except OSError as exc:  # no process to be had (too many open files, say)
            self._process, self._gone = None, f"it could not start: {exc.strerror}"

    def __enter__(self) -> ScorerProcess:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def period(self, config: RunConfig, messages: list[LogMessage], index: int) -> None:
        """Hand period ``index``'s messages over; it is scored at once."""
        if self._send(("period", config, messages, index)):
            self._handed += len(messages)

    def follow(self, config: RunConfig, path: Path) -> None:
        """Have the process follow the swarm's log at ``path`` as it is written, and score
        the summary's periods as they come (``scores`` then takes what it kept)."""
        self._send(("follow", config, Path(path).resolve()))

    def scores(
        self, path: Path, kept: Kept | None, stopped: Callable[[], bool] = lambda: False
    ) -> Scores:
        """The process's reply: ``LocalScoring.scores``, with the periods handed over."""
        rest = kept
        if kept is not None:  # the tap's messages begin with the periods handed over
            rest = Kept(kept.config, kept.messages[self._handed :], kept.periods)
        if not self._send(("scores", Path(path).resolve(), rest, self._handed)):
            what = self._ended()
        else:
            reply = self._reply(stopped)
            if reply is not None and reply[0] == "scores":
                self.used_early = reply[2]
                return reply[1]
            if reply is not None and reply[0] == "skipped":
                raise EvaluationSkipped(reply[1])
            what = reply[1] if reply is not None else self._ended()
        self._note(f"d(s): the scoring process failed ({what}); scoring here instead")
        return LocalScoring().scores(path, kept, stopped)

    def close(self) -> None:
        """End the process (its input closed; killed if it does not end in time)."""
        process, self._process = self._process, None
        if process is None:
            return
        try:
            process.stdin.close()
        except OSError:
            pass  # it has gone already
        try:
            process.wait(CLOSE_SECONDS)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
        process.stdout.close()

    def _send(self, request: tuple) -> bool:
        if self._process is None:
            return False
        try:
            pickle.dump(request, self._process.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self._process.stdin.flush()
        except OSError:  # the process has gone: ``scores`` says so and scores here
            return False
        return True

    def _reply(self, stopped: Callable[[], bool]) -> tuple | None:
        """The reply, waited for in short polls (a signal is seen at once); None if the
        process ended without one. EvaluationSkipped if ``stopped()`` turns true."""
        out = self._process.stdout
        while not select.select([out], [], [], POLL_SECONDS)[0]:
            if stopped():
                raise EvaluationSkipped("d(s): evaluation stopped")
            if self._process.poll() is not None:
                return None
        try:
            return pickle.load(out)
        except (EOFError, pickle.UnpicklingError):
            return None

    def _ended(self) -> str:
        if self._process is None:
            return self._gone
        return f"it exited with status {self._process.wait()} without a reply"


def serve(requests: BinaryIO, replies: BinaryIO) -> int:
    """Answer the requests until the input ends (module doc)."""
    scoring = LocalScoring()
    handed: list[LogMessage] = []  # every message of the periods handed over, in order
    followed: FollowedLog | None = None
    while True:
        try:
            request = pickle.load(requests)
        except EOFError:
            return 0
        if request[0] == "period":
            scoring.period(*request[1:])
            handed.extend(request[2])
            continue
        if request[0] == "follow":
            followed = FollowedLog(*request[1:], scoring)
            continue
        path, kept, count = request[1:]
        if kept is not None:
            # what the launcher kept: what it handed over, then the rest (if the counts
            # differ, something was lost on the way: the log is read instead)
            messages = [*handed, *kept.messages] if count == len(handed) else None
            kept = None if messages is None else Kept(kept.config, messages, kept.periods)
        try:
            if kept is None and followed is not None and followed.path == path:
                kept = followed.kept()  # the log is finished: the rest of it is read
            reply = ("scores", scoring.scores(path, kept), scoring.used_early)
        except EvaluationSkipped as exc:
            reply = ("skipped", str(exc))
        except Exception as exc:  # noqa: BLE001 - the launcher scores by itself and says why
            reply = ("failed", f"{type(exc).__name__}: {exc}")
        pickle.dump(reply, replies, protocol=pickle.HIGHEST_PROTOCOL)
        replies.flush()


def _warm() -> None:
    from recorder.evaluate.warm import compile_kernels

    compile_kernels()  # loads them from numba's cache: the first period does not wait


def main() -> NoReturn:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is the launcher's to handle
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print cannot spoil a reply
    Background(_warm, name="warm")
    with replies:
        status = serve(sys.stdin.buffer, replies)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)  # the last reply is written; no teardown to wait for (module doc)


if __name__ == "__main__":
    main()
