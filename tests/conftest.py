"""Helpers shared by the tests: waiting for a thing with a deadline, the processes a
launcher started (its ``pids.json``, never a command-line pattern), and a bus watcher.

Test modules import them by name (``from conftest import wait_for``): pytest puts this
directory on ``sys.path`` when it loads this file.
"""

from __future__ import annotations

import atexit
import gc
import importlib
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import pytest

T = TypeVar("T")

# Bytecode caches, even where PYTHONDONTWRITEBYTECODE is set (as on the 2-core machine):
# without them every run (and every xdist worker, and every Python process a test starts)
# compiles the packages and pytest rewrites the asserts of every test module again, about
# 4 s of each worker's collection. They go to the __pycache__ folders (.gitignore).
sys.dont_write_bytecode = False

#: seconds a test waits for something that takes well under a second on an idle machine
#: (2 loaded cores shared with other test runs stretch that by up to a factor of 20)
DEADLINE = 30.0


# The test files that take longest, first: with -n (files handed out in collection order,
# pyproject's addopts) each goes to a worker at the start, rather than last to a worker
# that the others then wait for. The isolation tests are paced by the wall clock (about
# 1.5 minutes, mostly asleep: a 12 s wait and a 12 s freeze), and so are the real-rover
# swarms (about a minute: three at once); the paper report's quick run keeps both cores
# busy meanwhile. Three files, one a worker of `-n 4`. After them the longest files of the
# fast set (-m "not processes", where the three are not there), so that none of those is
# handed out last, to one worker while the others wait.
LONGEST_FIRST = (
    "deploy/test_isolation_processes.py",
    "deploy/test_paper_processes.py",
    "world/test_robots_swarm_processes.py",
    "recorder/view/test_render.py",
    "deploy/test_evaluation.py",
    "recorder/evaluate/test_evaluate.py",
    "recorder/evaluate/test_metric.py",
    "recorder/evaluate/test_evaluate_faults.py",
    "deploy/test_sweep.py",
    "deploy/test_swarm_equivalence.py",
    "deploy/test_inproc.py",
    "agents/test_examples.py",
    "recorder/logfile/test_mcap_reader.py",
    "deploy/test_launcher.py",
)

#: the README's fast set; a module of process tests (``*_processes.py``, every test in it
#: marked: tests/test_layout.py) then has nothing to give, and is not even imported
FAST_SET = "not processes"


def pytest_ignore_collect(collection_path: Path, config) -> bool | None:
    """With ``-m "not processes"``, skip the process modules' import (about a second of
    each worker's collection: cryptography, imageio, their helpers)."""
    fast = " ".join(str(config.getoption("markexpr") or "").split()) == FAST_SET
    return True if fast and collection_path.name.endswith("_processes.py") else None


# The garbage collector: each of its full passes walks every object alive, and a worker
# holds millions (the modules, the test items, numba's and matplotlib's caches), nearly all
# alive to the end. gc.freeze() moves the objects alive now out of its reach: after each
# module's collection (its imports), and after each test file (its module fixtures torn
# down and its garbage collected first, so that only what survives it is frozen). Measured:
# 2.8 s of GC over both workers of the fast set before, about 1 s after.


def pytest_configure(config) -> None:
    """Young collections 30 times rarer than the default (every 20,000 allocations, not
    700): the tests allocate in bursts (a run's messages, a log's records) that live until
    the test ends. Measured in turns against the default: the fast set 0.45 CPU-s less."""
    gc.set_threshold(20_000, 20, 20)
    gc.freeze()


def pytest_collectstart(collector) -> None:
    gc.freeze()


def pytest_collection_finish(session) -> None:
    gc.freeze()


@pytest.hookimpl(trylast=True)  # after the runner's teardown of the module's fixtures
def pytest_runtest_teardown(item, nextitem) -> None:
    if nextitem is None or nextitem.path != item.path:
        gc.collect()
        gc.freeze()


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config) -> None:
    """An xdist worker, its results sent, exits without the interpreter's teardown (which
    frees every object and module one by one: about 0.4 s of a worker that has loaded
    numba and matplotlib, and the controller waits for it). Registered last, its exit
    handler runs first: it runs every other handler once, flushes, and ends the process."""
    if hasattr(config, "workerinput"):
        atexit.register(_exit_after_handlers)


def _exit_after_handlers() -> None:
    atexit.unregister(_exit_after_handlers)
    atexit._run_exitfuncs()  # the others, as the interpreter would run them after this one
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(0)  # a worker's own status: its failures went to the controller as results


@pytest.hookimpl(optionalhook=True)
def pytest_testnodeready(node) -> None:
    """xdist's controller, as each worker starts: hypothesis's plugin, which never runs a
    test there, imports hypothesis for its summary after the last test (0.2 s that then
    keeps the run from ending; now, while the workers collect, it costs half that)."""
    importlib.import_module("hypothesis.internal.observability")


def pytest_collection_modifyitems(items: list) -> None:
    """Collection order, but the LONGEST_FIRST files before every other."""
    here = Path(__file__).parent

    def rank(item) -> int:
        name = Path(item.path).relative_to(here).as_posix()
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)

    items.sort(key=rank)  # stable: the order within each file and among the rest stays


def assert_inside_and_apart(boxes: list, page) -> None:
    """Every one of ``boxes`` (matplotlib Bboxes, in pixels) inside ``page``, and no two
    overlapping: a figure's parts, laid out without a layout engine."""
    for i, box in enumerate(boxes):
        assert page.x0 <= box.x0 and box.x1 <= page.x1, (i, box)
        assert page.y0 <= box.y0 and box.y1 <= page.y1, (i, box)
        for j, other in enumerate(boxes[:i]):
            assert not box.overlaps(other), (i, j, box, other)


def with_sigint_ignored(argv: list[str]) -> list[str]:
    """``argv`` started with SIGINT ignored, as every background job of a script is (and
    whatever the test harness itself runs in the background): a tool that promises to stop
    on Ctrl-C must install its handler, not count on Python's default."""
    return ["bash", "-c", 'trap "" INT; exec "$@"', "bash", *argv]


def wait_for(
    condition: Callable[[], T | None],
    what: str,
    timeout: float = DEADLINE,
    interval: float = 0.02,
    *,
    unless: Callable[[], str | None] | None = None,
) -> T:
    """Call ``condition`` until it returns something truthy, and return that.

    At the deadline, raise AssertionError naming ``what``. ``unless`` is checked
    between calls: a string from it (a reason the wait is hopeless, such as "the
    launcher exited") fails the wait at once.
    """
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if unless is not None and (reason := unless()):
            raise AssertionError(f"gave up waiting for {what}: {reason}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout:g} s")
        time.sleep(interval)


# --- processes, by the pids their launcher wrote ---------------------------------------


def agent_command(agent: int, run: str, endpoint: str, *extra: str) -> list[str]:
    """The command line of one agent node that takes its configuration from the world."""
    return [sys.executable, "-m", "agents", "--id", str(agent), "--run", run,
            "--connect", endpoint, *extra]  # fmt: skip


def logs_dir(out: Path) -> Path:
    """The launcher's folder beside the log ``out``: ``<stem>.logs/``."""
    return out.parent / f"{out.stem}.logs"


def _stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return text[text.rindex(")") + 2 :].split()  # the name may hold spaces and ')'


@dataclass(frozen=True)
class Proc:
    """One process, told apart from a later one that reuses its pid by its start time."""

    name: str
    pid: int
    started: str  # /proc/<pid>/stat field 22: clock ticks after boot

    @classmethod
    def of(cls, name: str, pid: int) -> Proc | None:
        fields = _stat(pid)
        return None if fields is None else cls(name, pid, fields[19])

    def running(self) -> bool:
        """True while this process exists and has not exited (a zombie has exited)."""
        fields = _stat(self.pid)
        return fields is not None and fields[19] == self.started and fields[0] not in "ZX"

    def threads(self) -> set[str]:
        """The names of its threads (/proc/<pid>/task/*/comm)."""
        return {p.read_text().strip() for p in Path(f"/proc/{self.pid}/task").glob("*/comm")}


def read_pids(logs: Path) -> dict[str, int]:
    """``pids.json`` in a launcher's logs folder ({name: pid}); {} while it is not there."""
    try:
        data = json.loads((logs / "pids.json").read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return {}
    if not isinstance(data, dict):
        raise AssertionError(f"pids.json is not a JSON object: {data!r}")
    return {str(name): int(pid) for name, pid in data.items()}


def launcher_exited(launcher: subprocess.Popen | None) -> Callable[[], str | None]:
    """For ``wait_for(unless=...)``: a reason while ``launcher`` has exited."""

    def check() -> str | None:
        if launcher is None or launcher.poll() is None:
            return None
        return f"the launcher exited with status {launcher.returncode}"

    return check


def wait_for_processes(
    logs: Path,
    names: Iterable[str],
    launcher: subprocess.Popen | None = None,
    timeout: float = DEADLINE,
) -> dict[str, Proc]:
    """Every process of ``names`` in ``logs/pids.json``, each running; {name: Proc}."""
    names = list(names)

    def found() -> dict[str, Proc] | None:
        pids = read_pids(logs)
        procs = {n: Proc.of(n, pids[n]) for n in names if n in pids}
        if len(procs) == len(names) and all(p is not None and p.running() for p in procs.values()):
            return procs
        return None

    return wait_for(found, f"processes {names} in {logs / 'pids.json'}", timeout,
                    interval=0.05, unless=launcher_exited(launcher))  # fmt: skip


def left_behind(procs: Iterable[Proc]) -> list[Proc]:
    """Those of ``procs`` still running."""
    return [p for p in procs if p.running()]


# --- the bus, as a client of the world's hub -------------------------------------------


class StateWatch:
    """A Zenoh client on the world's endpoint that keeps the latest ``world/state``.

    The subscriber keeps the newest few samples only (a ring), so that a slow test never
    holds up the world's links. Use it as a context manager.
    """

    def __init__(self, port: int, run: str, unless: Callable[[], str | None] | None = None):
        self.port = port
        self.run = run
        self.unless = unless  # a reason to stop waiting (see wait_for)
        self.latest = None  # the newest WorldState seen
        self.seen: list[tuple[float, int]] = []  # (monotonic time of a poll, newest k then)

    def __enter__(self) -> StateWatch:
        import zenoh

        from bus import keys
        from bus.errors import BusError
        from bus.session import open_session, spoke_config

        def opened():
            try:  # a client raises while nobody listens: the world is not up yet
                return open_session(spoke_config(self.port, mode="client"))
            except BusError:
                return None

        self._session = wait_for(opened, f"a world listening on port {self.port}",
                                 interval=0.1, unless=self.unless)  # fmt: skip
        self._subscriber = self._session.declare_subscriber(
            keys.world_state(self.run), zenoh.handlers.RingChannel(8)
        )
        return self

    def __exit__(self, *_exc: object) -> None:
        self._subscriber.undeclare()
        self._session.close()

    def poll(self):
        """The newest state received so far (None before the first)."""
        from bus.messages import WorldState

        while (sample := self._subscriber.try_recv()) is not None:
            self.latest = WorldState.decode(sample.payload.to_bytes())
        if self.latest is not None:
            self.seen.append((time.monotonic(), self.latest.k))
        return self.latest

    def k_before(self, t: float) -> int:
        """The newest step seen by monotonic time ``t`` (a lower bound on the world's)."""
        return max((k for seen, k in self.seen if seen <= t), default=-1)

    def wait(self, condition: Callable, what: str, timeout: float = DEADLINE, **kwargs):
        """The first newest state for which ``condition(state)`` holds."""

        def check():
            state = self.poll()
            return state if state is not None and condition(state) else None

        kwargs.setdefault("unless", self.unless)
        return wait_for(check, what, timeout, **kwargs)

    def wait_step(self, k: int, timeout: float = DEADLINE, **kwargs):
        """The newest state once the world has published step ``k`` or later."""
        return self.wait(lambda s: s.k >= k, f"world state of step {k}", timeout, **kwargs)
