"""The multi-process swarm: one world, one recorder and N agent processes on loopback.

``run_swarm`` starts them as separate OS processes (never forked from a process that
holds a session; the agents forked from a warm parent that has imported their modules
and opened nothing, ``deploy.warmstart``), in a star around the world, waits for the
world to report every agent ready, shows progress, watches the processes (restarting a
dead recorder or agent where asked), and stops everything within ``shutdown_timeout`` at
the end, on a failure, or on SIGINT/SIGTERM, leaving no process behind. The signal
handler only sets a flag; the loop here looks at it ten times a second. Each process's
output goes to ``<log>.logs/<name>.log``, the run configuration to ``run.json`` and the
pids to ``pids.json`` there.
"""

from __future__ import annotations

import compileall
import contextlib
import importlib.util
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from tqdm import tqdm

from agents.runconfig import RunConfig
from bus.security import with_protocol
from bus.session import HUB_RUNTIME, SPOKE_RUNTIME, free_tcp_port, local_connect_endpoint
from bus.signing import SECRET_ENV, new_secret
from deploy.children import release_tail, reserve_tail, spawn, write_pids
from deploy.runid import logs_dir, reserve
from deploy.secure import prepare
from deploy.signals import SignalFlag
from deploy.summary import describe_exit
from deploy.warmstart import ForkedProcess, WarmParent, WarmStartError, agent_args, set_subreaper
from world.stdout import LineKind, parse_line

POLL = 0.1  # seconds between looks at the flag, the world's output and the processes
WORLD_STOP = 3.0  # seconds the world gets to end its run cleanly after SIGTERM
MCAP_MAGIC = b"\x89MCAP0\r\n"
REFUSED = 2  # a node's exit status for input it refuses (another run's configuration)
READY_GRACE = 10.0  # s beyond --ready-timeout for a world that never says ready or not


@dataclass(frozen=True)
class SwarmOptions:
    endpoint: str | None = None  # where the world listens; default a free loopback port
    ready_timeout: float = 30.0
    recorder_timeout: float = 10.0  # the world's: a lost or stuck recorder fails the run
    shutdown_timeout: float = 5.0
    progress: bool = True
    restart: frozenset[str] = frozenset()  # "recorder", "agents": restart when they die
    record: tuple[str, ...] | None = None  # the recorder's --record key kinds
    reserved: bool = False  # the caller made the log folder (deploy.runid.reserve)
    max_restarts: int = 3  # per process
    view: int | None = None  # the recorder serves the viewing channels live on this port
    profile: str = "plain"  # "secure": mutual TLS (or usrpwd) and access control
    secure_dir: Path | None = None  # the secure profile's keys; default new ones in logs/secure
    auth: str = "mtls"  # the secure profile's: "mtls" or "usrpwd"
    warm_start: bool = True  # fork the agents from a warm parent (Linux); False: exec each
    pace: float | None = None  # the world's --pace: lockstep steps a second at most


@dataclass
class SwarmResult:
    path: Path
    logs: Path
    ready_seconds: float | None = None  # launch until the world saw every process
    run_seconds: float | None = None  # step 0 until the world's last step, as the world saw it
    world_status: int | None = None
    statuses: dict[str, int | None] = field(default_factory=dict)
    interrupted: bool = False
    signal: int | None = None  # SIGINT or SIGTERM that stopped the launcher
    summary: dict[str, Any] | None = None  # the world's summary line
    failure: str | None = None  # why the launcher stopped the run
    died: dict[str, int] = field(default_factory=dict)  # processes that died mid-run
    restarts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # what happened on the way, in order

    @property
    def log_complete(self) -> bool:
        return log_is_complete(self.path)


def log_is_complete(path: Path) -> bool:
    """An MCAP file that its writer finished: it ends with the magic bytes."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MCAP_MAGIC):
                return False
            f.seek(-len(MCAP_MAGIC), os.SEEK_END)
            return f.read() == MCAP_MAGIC
    except OSError:
        return False


def log_written(path: Path) -> bool:
    """The recorder has written something to ``path`` (else the launcher names no log)."""
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


LOG_PREFIX = re.compile(r"^\d\d:\d\d:\d\d [\w-]+: ")  # bus.shell.log's "12:00:00 world: "
TAIL_BYTES = 4096


def last_line(path: Path) -> str | None:
    """The last line of a node's output file, without its time and name; None if none."""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - TAIL_BYTES))
            lines = f.read().decode("utf-8", "replace").splitlines()
    except OSError:
        return None
    for line in reversed(lines):
        if line.strip() and not line.startswith("---"):
            return LOG_PREFIX.sub("", line.strip())
    return None


def why_it_died(path: Path) -> str:
    """``: <its last line>`` for a failure line, a busy port said as such; "" if none."""
    line = last_line(path)
    if line is None:
        return ""
    if "Address already in use" in line:
        listen = re.search(r"listen (\S+?)\)", line)
        where = listen.group(1) if listen else "its endpoint"
        return f": cannot listen on {where}: address in use (another world or program there)"
    return f": {line[:300]}"


def not_ready(world_log: Path) -> list[str]:
    """The processes that the world's "not ready after" line names as missing."""
    try:
        text = world_log.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    found = re.findall(r"not ready after .*: agents \[([\d, ]*)\] missing, recorder (\w+)", text)
    if not found:
        return []
    agents, recorder = found[-1]
    names = [f"agent-{i.strip()}" for i in agents.split(",") if i.strip()]
    return (["recorder"] if recorder == "missing" else []) + names


class LineReader:
    """The world's stdout, read in a thread: the main loop never blocks on it."""

    EOF = object()

    def __init__(self, stream: IO[str]) -> None:
        self.lines: queue.Queue = queue.Queue()
        self.thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.thread.start()

    def _read(self, stream: IO[str]) -> None:
        try:
            for line in stream:
                self.lines.put(line)
        except (OSError, ValueError):
            pass
        self.lines.put(self.EOF)

    def get(self, timeout: float):
        try:
            return self.lines.get(timeout=timeout)
        except queue.Empty:
            return None


class Swarm:
    """The child processes of one run."""

    def __init__(self, config: RunConfig, out: Path, options: SwarmOptions) -> None:
        self.config = config
        self.out = out
        self.options = options
        self.logs = logs_dir(out) if options.reserved else reserve(out)
        self.config_file = self.logs / "run.json"
        config.to_file(self.config_file)
        self.pids_file = self.logs / "pids.json"
        self.endpoint = options.endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"  # the world's
        self.zenoh_configs: dict[str, Path] = {}  # the secure profile's, per process name
        if options.profile == "secure":
            self.endpoint = with_protocol(self.endpoint, options.auth)
            self.zenoh_configs = prepare(config, self.logs, options.secure_dir, options.auth)
        self.connect = local_connect_endpoint(self.endpoint)  # everyone else's
        env = {k: v for k, v in os.environ.items() if k != SECRET_ENV}
        secret = new_secret()  # the world's and the recorder's only
        # the user's ZENOH_RUNTIME, if set, for every process; else one per role
        self.env = {
            "world": {
                **env,
                SECRET_ENV: secret,
                "ZENOH_RUNTIME": env.get("ZENOH_RUNTIME", HUB_RUNTIME),
            },
            "recorder": {
                **env,
                SECRET_ENV: secret,
                "ZENOH_RUNTIME": env.get("ZENOH_RUNTIME", SPOKE_RUNTIME),
            },
            "agent": {**env, "ZENOH_RUNTIME": env.get("ZENOH_RUNTIME", SPOKE_RUNTIME)},
        }
        self.processes: dict[str, subprocess.Popen | ForkedProcess] = {}
        self.warm: WarmParent | None = None  # the agents' warm parent, while it serves
        self.subreaper: bool | None = None  # the launcher's subreaper state before the run
        self.notes: list[str] = []  # what the launcher says of the start, once it is done
        self.signalled: set[int] = set()  # pids the launcher sent a signal to
        self.log_files: dict[str, IO] = {}
        self.write_error: str | None = None  # the first of the launcher's own writes that failed

    def argv(self, name: str, resume: bool = False) -> list[str]:
        cfg = str(self.config_file)
        if name == "world":
            args = ["-m", "world", "--config", cfg, "--listen", self.endpoint]
            args += ["--recorder-timeout", str(self.options.recorder_timeout)]
            if self.options.pace is not None:
                args += ["--pace", repr(self.options.pace)]
            return [*args, "--ready-timeout", str(self.options.ready_timeout)]
        if name == "recorder":
            args = ["-m", "recorder", "--config", cfg, "--connect", self.connect]
            args += ["--out", str(self.out)]
            if self.options.record is not None:
                args += ["--record", ",".join(self.options.record)]
            if self.options.view is not None:
                args += ["--view", str(self.options.view)]
            return args + (["--resume"] if resume else [])
        agent = name.removeprefix("agent-")
        args = ["-m", "agents", "--id", agent, "--run", self.config.run_id, "--config", cfg]
        return [*args, "--connect", self.connect]

    def secure_args(self, name: str) -> list[str]:
        config = self.zenoh_configs.get(name)
        return [] if config is None else ["--zenoh-config", str(config)]

    def _log_file(self, name: str) -> IO[str]:
        log_file = self.log_files.get(name)
        if log_file is None:
            # append mode: the launcher adds the world's stdout lines beside its stderr
            log_file = open(self.logs / f"{name}.log", "w", encoding="utf-8", buffering=1)  # noqa: SIM115
            reserve_tail(log_file)
            self.log_files[name] = log_file
        elif name in self.processes:  # not for one the warm parent could not start
            self.write_log(
                name, f"--- restarted by the launcher at {time.strftime('%H:%M:%S')} ---\n"
            )
        return log_file

    def _start(self, name: str, resume: bool = False) -> subprocess.Popen:
        role = name if name in ("world", "recorder") else "agent"
        process = spawn(
            [sys.executable, *self.argv(name, resume), *self.secure_args(name)],
            self._log_file(name),
            self.env[role],
            stdout_pipe=name == "world",
        )
        self.processes[name] = process
        self._write_pids()
        return process

    def _write_pids(self) -> None:
        pids = {n: p.pid for n, p in self.processes.items()}
        if self.warm is not None and len(pids) > 2:  # listed with the agents
            pids["agents-parent"] = self.warm.process.pid
        try:
            write_pids(self.pids_file, pids)
        except OSError as exc:  # a full disk: the processes are still the launcher's
            self.write_error = self.write_error or f"cannot write {self.pids_file}: {exc.strerror}"

    def _start_warm(self) -> None:
        """The agents' warm parent, with the launcher a subreaper (it adopts the agents)."""
        self.subreaper = set_subreaper(True)
        if self.subreaper is None:
            self.notes.append("agents started one by one (this system cannot adopt them)")
            return
        self.warm = WarmParent(self._log_file("agents-parent"), self.env["agent"])

    def _start_agents(self, names: list[str], stop: SignalFlag) -> None:
        """Fork the agents from the warm parent; those it cannot start, exec'd one by one."""
        left = list(names)
        if self.warm is not None:
            sent: list[str] = []
            try:
                for name in names:
                    args = [*agent_args(self.argv(name)), *self.secure_args(name)]
                    self.warm.send(name, args, self._log_file(name))
                    sent.append(name)
                pids: dict[str, int] = {}
                try:
                    errors = self.warm.answers(
                        len(sent), self.options.ready_timeout, lambda: stop.signal is not None, pids
                    )
                finally:
                    for name, pid in pids.items():
                        self.processes[name] = ForkedProcess(pid)
                left = [n for n in names if n not in pids]
                if errors:
                    name, why = next(iter(errors.items()))
                    self.notes.append(f"{len(errors)} agents started one by one ({name}: {why})")
            except (WarmStartError, OSError) as exc:
                self.notes.append(f"agents started one by one: {exc}")
                self.close_warm()
                left = [n for n in names if n not in self.processes]
            self._write_pids()
        for name in left:
            if stop.signal is not None:
                return
            self._start(name)

    def write_log(self, name: str, text: str) -> None:
        """A line into a node's output file; on a full disk it is dropped (and said once)."""
        try:
            self.log_files[name].write(text)
        except OSError as exc:
            self.write_error = self.write_error or f"cannot write {name}.log: {exc.strerror}"

    def start(self, stop: SignalFlag) -> subprocess.Popen | None:
        """Start every process, the world first; None if a signal came on the way."""
        _compile_packages()
        agents = [f"agent-{i}" for i in range(self.config.n_agents)]
        if self.options.warm_start and agents:
            self._start_warm()  # first: its imports overlap the world's start
        for name in ("world", "recorder"):
            if stop.signal is not None:
                return None
            self._start(name)
        self._start_agents(agents, stop)
        return None if stop.signal is not None else self.processes["world"]

    def restart(self, name: str) -> None:
        if name == "recorder":
            self._start(name, resume=True)
        else:
            self._start_agents([name], SignalFlag())

    def close_warm(self) -> None:
        """End the warm parent (its socket closed, it exits) and the subreaper state."""
        if self.warm is not None:
            self.warm.close()
            self.warm = None
        if self.subreaper is not None:
            set_subreaper(self.subreaper)
            self.subreaper = None

    def alive(self) -> list[str]:
        return [n for n, p in self.processes.items() if p.poll() is None]

    def _signal(self, process: subprocess.Popen, sig: int) -> None:
        if process.poll() is None:
            self.signalled.add(process.pid)
            process.send_signal(sig)

    def stop(self, timeout: float, started: bool = True) -> dict[str, int | None]:
        """SIGTERM to the world (it ends the run and its log cleanly), then the agents; the
        recorder finishes by itself when the world has gone, else gets SIGTERM a second
        before the deadline; SIGKILL whatever is left at the deadline. Before the run has
        ``started`` there is no log to finish: SIGTERM to every process at once."""
        deadline = time.monotonic() + timeout
        if not started:
            for process in self.processes.values():
                self._signal(process, signal.SIGTERM)
        world = self.processes.get("world")
        if world is not None and world.poll() is None:
            self._signal(world, signal.SIGTERM)
            _wait(world, min(WORLD_STOP, deadline - time.monotonic() - 1.5))
        for name, process in self.processes.items():
            if name.startswith("agent-"):
                self._signal(process, signal.SIGTERM)
        recorder = self.processes.get("recorder")
        if recorder is not None:
            _wait(recorder, deadline - time.monotonic() - 1.0)
        for process in self.processes.values():
            self._signal(process, signal.SIGTERM)
        for process in self.processes.values():
            _wait(process, deadline - time.monotonic())
        for process in self.processes.values():
            self._signal(process, signal.SIGKILL)
            process.wait()
        self.close_warm()
        return {name: p.returncode for name, p in self.processes.items()}

    def died_unasked(self) -> dict[str, int]:
        """The processes (not the world) that ended with an error the launcher did not
        cause: a signal it did not send, or a non-zero exit."""
        return {
            name: p.returncode
            for name, p in self.processes.items()
            if name != "world" and p.returncode not in (0, None) and p.pid not in self.signalled
        }

    def close_files(self) -> None:
        for f in self.log_files.values():
            try:
                f.flush()
                release_tail(f)
            except OSError:
                pass
            finally:
                with contextlib.suppress(OSError):
                    f.close()


def _compile_packages() -> None:
    """Byte-compile the project once, so that N processes starting at once do not compile
    it N times (where PYTHONDONTWRITEBYTECODE is set, that is about 50 ms a process)."""
    for package in ("agents", "bus", "world", "recorder"):
        spec = importlib.util.find_spec(package)
        for location in (spec.submodule_search_locations or []) if spec else []:
            compileall.compile_dir(location, quiet=1)


def _wait(process: subprocess.Popen, timeout: float) -> None:
    try:
        process.wait(timeout=max(0.0, timeout))
    except subprocess.TimeoutExpired:
        pass


class Run:
    """One run's loop: the world's lines, the flag, the processes."""

    def __init__(self, swarm: Swarm, result: SwarmResult, stop: SignalFlag, bar: tqdm) -> None:
        self.swarm = swarm
        self.result = result
        self.stop = stop
        self.bar = bar
        self.options = swarm.options
        self.k = 0
        self.ready = False
        self.launched = time.monotonic()
        self.dead: set[str] = set()  # died and not restarted
        self.ended: float | None = None  # when the world's output ended
        self.ready_at: float | None = None

    def note(self, text: str) -> None:
        self.result.notes.append(text)
        self.bar.write(f"launcher: {text}", file=sys.stderr)

    def line(self, line: str) -> None:
        said = parse_line(line)
        if said.kind is LineKind.STEP:
            self.k = said.k
            self.bar.update(self.k - self.bar.n)
        elif said.kind is LineKind.READY:
            self.ready = True
            self.ready_at = time.monotonic()
            self.result.ready_seconds = self.ready_at - self.launched
            self.bar.reset(total=self.swarm.config.steps)  # its rate counts from step 0
        elif said.kind is LineKind.SUMMARY:
            summary = self.result.summary = said.summary
            steps = summary.get("steps")
            if isinstance(steps, int):  # the bar ends where the summary's rate does
                self.bar.update(steps - self.bar.n)
            self.bar.close()
            self.swarm.write_log("world", line)
        elif said.kind in (LineKind.PAUSED, LineKind.RESUMED):
            self.note(f"world {said.text} at step {self.k}")
            self.swarm.write_log("world", line)
        else:
            self.swarm.write_log("world", line)

    def check_children(self) -> str | None:
        """Restart what ended before the run where asked; the failure that ends the run, if
        any. A recorder that exits 0 has ended (the world's token went): not a death; an
        agent that exits 0 mid-run is restarted under ``--restart agents`` all the same."""
        if self.swarm.processes["world"].poll() is not None or self.result.summary is not None:
            return None
        limit = self.options.ready_timeout + READY_GRACE
        if not self.ready and time.monotonic() - self.launched > limit:
            log = self.swarm.logs / "world.log"
            return f"the world did not say ready within {limit:g} s (frozen? see {log})"
        for name, process in list(self.swarm.processes.items()):
            code = process.poll()
            if name == "world" or name in self.dead or code is None:
                continue
            if code == 0 and not (name.startswith("agent-") and "agents" in self.options.restart):
                continue
            if code != 0:
                self.result.died[name] = code
            kind = "recorder" if name == "recorder" else "agents"
            done = self.result.restarts.get(name, 0)
            how = describe_exit(code)
            refused = code == REFUSED  # bad input (another run's --config): again refused
            if kind in self.options.restart and done < self.options.max_restarts and not refused:
                self.result.restarts[name] = done + 1
                self.swarm.restart(name)
                what = "ended" if code == 0 else "died"
                self.note(f"{name} {what} ({how}) at step {self.k}: restarted ({done + 1})")
                continue
            self.dead.add(name)
            log = self.swarm.logs / f"{name}.log"
            why = why_it_died(log) if code > 0 else ""  # a kill says nothing in the log
            if not self.ready:
                return f"{name} died ({how}) before the run started{why} (see {log})"
            if name == "recorder" and "recorder.recover" in why:  # it said what was kept
                return f"the recorder died ({how}) at step {self.k}{why} (see {log})"
            if name == "recorder":
                ends = (
                    f"the log ends there ({self.swarm.out})"
                    if log_written(self.swarm.out)
                    else "no log was written"
                )
                return (
                    f"the recorder died ({how}) at step {self.k}{why}; {ends} "
                    f"(see {log}; --restart recorder restarts it)"
                )
            self.note(f"{name} died ({how}) at step {self.k}{why}; the others run on (see {log})")
        return None

    def loop(self, reader: LineReader) -> bool:
        """Until the world's output ends (True), a signal or a failure (False)."""
        while self.stop.signal is None:
            item = reader.get(POLL)
            while item is not None:
                if item is LineReader.EOF:
                    self.ended = time.monotonic()
                    return True
                self.line(item)
                try:
                    item = reader.lines.get_nowait()
                except queue.Empty:
                    item = None
            failure = self.check_children()
            if failure is not None:
                self.result.failure = failure
                return False
        return False

    def drain(self, reader: LineReader, timeout: float) -> None:
        """The world's last lines (its summary), once it has gone."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            item = reader.get(POLL)
            if item is LineReader.EOF:
                return
            if item is not None:
                self.line(item)

    def wait_all(self, timeout: float) -> dict[str, int | None]:
        """After the world's end: the others leave by themselves (the recorder finishes its
        log); a signal meanwhile, or the deadline, stops the rest."""
        deadline = time.monotonic() + timeout
        if (self.result.summary or {}).get("outcome") == "recorder-lost":
            deadline = time.monotonic()  # a recorder that is there but stuck: no waiting
        while self.swarm.alive() and time.monotonic() < deadline:
            if self.stop.signal is not None:
                break
            time.sleep(POLL)
        return self.swarm.stop(max(1.5, deadline - time.monotonic()))


def run_swarm(
    config: RunConfig,
    out: str | Path,
    options: SwarmOptions | None = None,
    stop: SignalFlag | None = None,
) -> SwarmResult:
    """Run ``config`` as a swarm of OS processes; the log is written to ``out``.

    ``stop``: a flag whose handler the caller installed; else one is installed here for
    the run and the previous handlers are put back at the end.
    """
    options = options or SwarmOptions()
    previous = None
    if stop is None:
        stop = SignalFlag()
        previous = stop.install()
    swarm = Swarm(config, Path(out), options)
    result = SwarmResult(path=swarm.out, logs=swarm.logs)
    bar = tqdm(
        total=config.steps,
        disable=not options.progress,
        unit="step",
        mininterval=0.5,
        smoothing=0,  # the average rate since step 0: the summary's steps/s
    )
    run = Run(swarm, result, stop, bar)
    try:
        world = swarm.start(stop)
        if world is None:
            result.statuses = swarm.stop(options.shutdown_timeout, started=False)
        else:
            reader = LineReader(world.stdout)
            if run.loop(reader):
                result.world_status = world.wait()
                result.statuses = run.wait_all(options.shutdown_timeout)
            else:
                result.statuses = swarm.stop(options.shutdown_timeout, started=run.ready)
                run.drain(reader, 1.0)
            result.world_status = result.statuses.get("world")
    finally:
        bar.close()
        if swarm.alive():
            swarm.stop(0.0)
        swarm.close_warm()
        swarm.close_files()
        if previous is not None:
            SignalFlag.restore(previous)
    for text in swarm.notes:
        run.note(text)
    if swarm.write_error:
        run.note(f"{swarm.write_error} (disk full?)")
    for name, code in swarm.died_unasked().items():
        result.died.setdefault(name, code)
    if (result.summary or {}).get("outcome") == "not-ready" and result.failure is None:
        missing = not_ready(swarm.logs / "world.log")
        if missing:
            result.failure = (
                f"not every process was ready in time: {', '.join(missing)} never came "
                f"(see {swarm.logs / (missing[0] + '.log')})"
            )
    world = result.world_status
    if world is not None and world > 0 and result.summary is None and result.failure is None:
        why = why_it_died(swarm.logs / "world.log")
        if why and stop.signal is None:
            result.failure = f"the world died ({describe_exit(world)}){why}"
    result.signal = stop.signal
    result.interrupted = stop.signal is not None
    seconds = (result.summary or {}).get("run_seconds")
    if isinstance(seconds, (int, float)) and seconds > 0:
        result.run_seconds = float(seconds)
    elif result.summary is None and result.world_status == 0 and run.ended and run.ready_at:
        result.run_seconds = run.ended - run.ready_at  # a world without a summary line
    return result
