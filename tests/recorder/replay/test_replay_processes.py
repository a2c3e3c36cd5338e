"""recorder.replay: a log back onto Zenoh, received by a real subscriber on loopback."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import DEADLINE, wait_for

from agents.runconfig import RunConfig
from bus import keys
from bus.callbacks import direct
from bus.session import BusConfig, free_tcp_port
from bus.shell import open_when_ready
from deploy.inproc import run_inproc
from recorder.logfile.log import LogReader, quarantine_topic
from recorder.replay.play import Selection, is_record, message_step, select

pytestmark = pytest.mark.processes

RUN = "replay3"


@pytest.fixture(scope="module")
def log3(tmp_path_factory) -> Path:
    """A 3-agent lockstep log (the in-process runner's log equals the swarm's byte for byte)."""
    out = tmp_path_factory.mktemp("replay") / "run.mcap"
    run_inproc(RunConfig(run_id=RUN, n_agents=3, steps=120, method=2), out)
    return out


def record_keys(config: RunConfig) -> set[str]:
    """The keys of docs/protocol.md that a run's log records (viewing channels are extra)."""
    run = config.run_id
    agents = range(config.n_agents)
    return {keys.world_run(run), keys.world_state(run), keys.event(run)} | {
        f(run, i) for i in agents for f in (keys.sensor, keys.cmd, keys.telemetry)
    }


def recorded(path: Path) -> list[tuple[str, bytes]]:
    """The record channels of a log in log-time order (stable), computed here independently."""
    reader = LogReader(path)
    wanted = record_keys(reader.config)
    messages = [m for m in reader.messages() if m.topic in wanted]
    messages.sort(key=lambda m: m.log_time)
    return [(m.topic, m.data) for m in messages]


class Subscriber:
    """A client on the replay's port that keeps every sample on ``key``, in arrival order."""

    def __init__(self, port: int, key: str = "swarm/**", pause: float = 0.0) -> None:
        self.bus = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))
        self.key = key
        self.pause = pause  # seconds each sample holds Zenoh's receiving thread
        self.got: list[tuple[str, bytes, float]] = []
        self._lock = threading.Lock()

    def __enter__(self) -> Subscriber:
        self.session = open_when_ready(self.bus, DEADLINE)
        self.sub = self.session.declare_subscriber(self.key, direct(self._on))
        return self

    def _on(self, sample) -> None:
        if self.pause:
            time.sleep(self.pause)
        with self._lock:
            self.got.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    def messages(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return [(k, p) for k, p, _ in self.got]

    def __exit__(self, *exc: object) -> None:
        self.sub.undeclare()
        self.session.close()


def replay(path: Path, port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "recorder.replay", str(path), "--listen",
         f"tcp/127.0.0.1:{port}", "--quiet", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
    )  # fmt: skip


def listening(port: int) -> bool:
    with socket.socket() as sock:
        return sock.connect_ex(("127.0.0.1", port)) == 0


def finish(proc: subprocess.Popen, timeout: float = DEADLINE) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        raise AssertionError(f"replay still running after {timeout} s: {err}") from None
    return proc.returncode, err


def replayed(log: Path, expected: list[tuple[str, bytes]], *args: str) -> str:
    """Replay ``log`` with ``args`` to a subscriber; it gets ``expected`` and nothing more.
    The replay's stderr."""
    port = free_tcp_port()
    proc = replay(log, port, *args)
    with Subscriber(port) as sub:
        rc, err = finish(proc)
        assert rc == 0, err
        wait_for(lambda: len(sub.messages()) >= len(expected), "the replayed messages")
        time.sleep(0.2)  # nothing more comes
        assert sub.messages() == expected
    return err


def test_every_message_in_order_byte_for_byte(log3):
    expected = recorded(log3)
    assert len(expected) > 120 * 10  # states, 3 x (sensor, cmd, telemetry), events, world/run
    err = replayed(log3, expected, "--speed", "0")
    assert "waiting for a subscriber" in err
    assert f"published {len(expected)} messages" in err


def test_from_to_and_topics_select_what_they_say(log3):
    expected = [
        (t, d)
        for t, d in recorded(log3)
        if t == f"swarm/{RUN}/world/run"  # always sent (docs/replay.md), whatever --topics
        or t.startswith(f"swarm/{RUN}/agent/1/")
        and 30 <= message_step(d) <= 60
    ]
    assert {t.rsplit("/", 1)[1] for t, _ in expected} == {"run", "sensor", "cmd", "telemetry"}
    assert sorted({message_step(d) for _, d in expected} - {None}) == list(range(30, 61))
    replayed(log3, expected, "--speed", "0", "--from", "30", "--to", "60",
             "--topics", f"swarm/{RUN}/agent/1/*")  # fmt: skip


def test_two_topic_globs_and_world_run_without_a_step(log3):
    globs = (f"swarm/{RUN}/world/*", f"swarm/{RUN}/agent/2/cmd")
    expected = [
        (t, d)
        for t, d in recorded(log3)
        if (t.startswith(f"swarm/{RUN}/world/") or t == f"swarm/{RUN}/agent/2/cmd")
        and (message_step(d) is None or message_step(d) >= 100)
    ]
    assert expected[0][0] == f"swarm/{RUN}/world/run"  # no step: always replayed
    replayed(log3, expected, "--speed", "0", "--from", "100", "--topics", globs[0],
             "--topics", globs[1])  # fmt: skip


def test_recorded_pace_scaled_by_speed(log3):
    # 120 steps of 0.05 s: 6 s recorded; at --speed 6 the replay spans about 1 s
    config = LogReader(log3).config
    span = config.steps * config.dt / 6
    port = free_tcp_port()
    proc = replay(log3, port, "--speed", "6", "--topics", f"swarm/{RUN}/world/state")
    with Subscriber(port) as sub:
        rc, err = finish(proc)
        assert rc == 0, err
        wait_for(lambda: len(sub.got) >= config.steps + 1, "every state")
        times = [t for _, _, t in sub.got]
    assert times[-1] - times[0] >= 0.9 * span  # never early (late is the machine's load)


def test_no_wait_starts_without_a_subscriber(log3):
    proc = replay(log3, free_tcp_port(), "--speed", "0", "--no-wait")
    rc, err = finish(proc)
    assert rc == 0, err
    assert "waiting for a subscriber" not in err


def test_loop_repeats_until_ctrl_c(log3):
    wanted = (f"swarm/{RUN}/world/state", f"swarm/{RUN}/world/run")  # world/run: always sent
    one_pass = [(t, d) for t, d in recorded(log3) if t in wanted]
    port = free_tcp_port()
    proc = replay(log3, port, "--speed", "0", "--loop", "--topics", f"swarm/{RUN}/world/state")
    with Subscriber(port) as sub:
        wait_for(lambda: len(sub.got) >= 3 * len(one_pass), "three passes")
        proc.send_signal(signal.SIGINT)
        rc, err = finish(proc)
        got = sub.messages()
    assert rc == 130, err
    passes = len(got) // len(one_pass)
    assert got[: passes * len(one_pass)] == one_pass * passes


def test_ctrl_c_while_waiting_for_a_subscriber_is_a_clean_stop(log3):
    proc = replay(log3, free_tcp_port())
    time.sleep(1.0)  # a stop at any moment is clean: during the imports too
    proc.send_signal(signal.SIGINT)
    rc, err = finish(proc)
    assert rc == 130, err
    assert "Traceback" not in err


@pytest.mark.parametrize(
    "args, says",
    [
        (["--speed", "-1"], "--speed"),
        (["--speed", "nan"], "--speed"),
        (["--from", "50", "--to", "10"], "--from 50 is after --to 10"),
        (["--from", "-3"], "--from"),
        (["--set", "alpha=0.1"], "--set needs --drive-agent"),
        (["--listen", "tcp/nohost"], "listen"),
        (["--topics", "swarm/*/nothing"], "no message of run 'replay3' is selected"),
        (["--from", "5000"], "is selected"),
    ],
)
def test_bad_options_exit_2_with_one_line(log3, args, says):
    proc = subprocess.run(
        [sys.executable, "-m", "recorder.replay", str(log3), *args],
        capture_output=True, text=True, timeout=DEADLINE,
    )  # fmt: skip
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert says in proc.stderr


def test_a_file_that_is_no_log_exits_2(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    for path in (bad, tmp_path / "missing.mcap"):
        proc = subprocess.run(
            [sys.executable, "-m", "recorder.replay", str(path)],
            capture_output=True, text=True, timeout=DEADLINE,
        )  # fmt: skip
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_topics_never_leave_out_world_run():
    selection = Selection(topics=(f"swarm/{RUN}/agent/1/*",))
    assert selection.wants_topic(keys.world_run(RUN))
    assert selection.wants_topic(keys.cmd(RUN, 1))
    assert not selection.wants_topic(keys.cmd(RUN, 2))
    assert not selection.wants_topic(keys.world_state(RUN))


def test_select_keeps_the_record_only(log3):
    reader = LogReader(log3)
    everything = {m.topic for m in reader.messages()}
    topics = {m.topic for m in select(reader.messages(), Selection())}
    assert topics == record_keys(reader.config)
    assert everything - topics  # the viewing channels are there, and left out
    assert not is_record(quarantine_topic(RUN))
    assert not is_record(f"swarm/{RUN}/agent/0/cmd/replayed")


def test_a_port_in_use_fails_at_once_naming_it(log3):
    port = free_tcp_port()
    first = replay(log3, port)  # waits for a subscriber, holding the port
    try:
        wait_for(lambda: listening(port), "the first replay listening")
        second = replay(log3, port, "--no-wait")
        rc, err = finish(second, timeout=10)
        assert rc == 1, err
        assert "Address already in use" in err and f"127.0.0.1:{port}" in err
    finally:
        first.send_signal(signal.SIGINT)
        assert finish(first)[0] == 130


def test_a_slow_subscriber_gets_every_message_before_the_replay_closes(tmp_path):
    """Closing a session drops what its peers have not read (a fixed 0.5 s wait lost 40 %
    of this log): the replay waits until they have read it. The callback runs on Zenoh's
    receiving thread (``direct``): while it sleeps, the messages wait in the TCP queues."""
    log = tmp_path / "run30.mcap"
    run_inproc(RunConfig(run_id="replay30", n_agents=30, steps=300), log)
    expected = recorded(log)
    port = free_tcp_port()
    proc = replay(log, port, "--speed", "0")
    with Subscriber(port, pause=0.0002) as sub:  # 27,305 messages: about 7 s
        rc, err = finish(proc, timeout=4 * DEADLINE)
        assert rc == 0, err
        wait_for(lambda: len(sub.messages()) >= len(expected), "every message")
        time.sleep(0.2)
        assert sub.messages() == expected
