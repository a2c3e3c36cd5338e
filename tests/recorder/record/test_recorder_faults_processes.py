"""The recorder under faults, with real world, agent and recorder processes on loopback."""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
from conftest import Proc, wait_for
from mcap.reader import make_reader
from recorder_procs import Procs, run_once

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event, WorldState, pack
from bus.session import guest_config
from bus.shell import open_when_ready
from bus.signing import new_secret
from recorder.errors import LogError
from recorder.logfile.log import quarantine_topic, read_log
from recorder.record.checks import QUARANTINE_BURST, QUARANTINE_RATE

pytestmark = pytest.mark.processes


def summarised(path: Path):
    """mcap's own reader can summarise the file: it is complete and indexed."""
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def started_recording(out: Path) -> bool:
    """Steps 0-99 are on file (the header and step 0 are there from the start)."""
    try:
        return len(read_log(out).states()) >= 100
    except LogError:  # not there yet
        return False


def long_run(tmp_path, run_id, secret=None, **kw):
    config = RunConfig(run_id=run_id, n_agents=2, steps=kw.pop("steps", 200_000), **kw)
    return Procs(tmp_path, config, secret), tmp_path / f"{run_id}.mcap"


def test_the_log_is_finished_at_once_when_the_world_dies(tmp_path):
    procs, out = long_run(tmp_path, "worlddies")
    try:
        procs.world()
        procs.recorder(out)
        procs.agents()
        wait_for(lambda: started_recording(out), what="recording")
        procs.signal("world", signal.SIGKILL)
        killed = time.monotonic()
        assert procs.wait("recorder", 10) == 0
        took = time.monotonic() - killed
    finally:
        procs.close()
    print(f"the recorder finished {took:.2f} s after the world was killed")
    # finished before a launcher's 5 s of grace run out (well under a second when idle)
    assert took < 5.0, f"the recorder took {took:.1f} s"
    assert "the world's token is gone" in procs.output("recorder")
    assert summarised(out).statistics.message_count > 0
    log = read_log(out)
    assert not log.truncated and len(log.states()) > 100


@pytest.mark.parametrize("how", ["sigterm", "sigint", "parent-death"])
def test_a_signal_finishes_the_log(tmp_path, how):
    procs, out = long_run(tmp_path, f"sig{how.replace('-', '')}")
    try:
        procs.world()
        procs.agents()
        if how == "parent-death":  # as the launcher starts it: PR_SET_PDEATHSIG = SIGTERM
            parent = (
                "import ctypes, signal, subprocess, sys\n"
                "p = subprocess.Popen(sys.argv[1:], preexec_fn=lambda: "
                "ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM))\n"
                "print(p.pid, flush=True)\n"
                "p.wait()\n"
            )
            args = ["-m", "recorder", "--config", str(procs.config_file)]
            args += ["--connect", procs.connect, "--out", str(out)]
            launcher = subprocess.Popen(
                [sys.executable, "-c", parent, sys.executable, *args],
                stdout=subprocess.PIPE,
                stderr=open(tmp_path / "recorder.log", "w"),  # noqa: SIM115
                text=True,
                env=procs._env("spoke", True),
                start_new_session=True,
            )
            recorder = Proc.of("recorder", int(launcher.stdout.readline()))
            procs.started["launcher"] = launcher
            wait_for(lambda: started_recording(out), what="recording")
            launcher.kill()
            launcher.wait()
            wait_for(lambda: recorder is None or not recorder.running(), "recorder exit", 10)
            output = (tmp_path / "recorder.log").read_text()
        else:
            procs.recorder(out)
            wait_for(lambda: started_recording(out), what="recording")
            procs.signal("recorder", signal.SIGTERM if how == "sigterm" else signal.SIGINT)
            assert procs.wait("recorder", 10) == 0
            output = procs.output("recorder")
    finally:
        procs.close()
    assert "stopped by signal" in output and "Traceback" not in output
    assert summarised(out).statistics.message_count > 0
    assert not read_log(out).truncated


def test_a_restarted_recorder_continues_the_log(tmp_path):
    procs, out = long_run(tmp_path, "resume", steps=3000)
    try:
        procs.world("--recorder-timeout", "30")
        procs.recorder(out)
        procs.agents()
        wait_for(lambda: started_recording(out), what="recording")
        procs.signal("recorder", signal.SIGKILL)
        procs.wait("recorder")
        before = read_log(out)
        assert before.truncated  # killed: cut inside its last chunk
        refused = procs.recorder(out, name="refused")  # without --resume: never over a log
        assert refused.wait(30) == 2 and "exists" in procs.output("refused")
        procs.recorder(out, "--resume", name="restarted")
        assert procs.wait("world", 60) == 0, procs.output("world")
        assert procs.wait("restarted", 20) == 0, procs.output("restarted")
    finally:
        procs.close()
    assert not (tmp_path / "resume.mcap.prev").exists()
    assert summarised(out).statistics.message_count > 0
    log = read_log(out)
    assert not log.truncated
    assert log.messages[: len(before.messages)] == before.messages  # the old part, as it was
    events = [Event.decode(m.data) for m in log.on(keys.event("resume"))]
    kinds = [e.kind for e in events]
    assert kinds.count("recorder-segment") == 1 and kinds[-1] == "run-end"
    ks = [s.k for s in log.states()]
    assert ks[-1] == 3000
    gaps = [b - a - 1 for a, b in zip(ks, ks[1:]) if b - a > 1]
    print(f"steps lost to the kill: {gaps}")  # the unflushed block, and the pause's start
    assert len(gaps) <= 1 and sum(gaps) <= 100 + 600  # --flush-steps, and the 0.2 s hold


class Rogue:
    """A stranger on the bus, sending forged and malformed messages until stopped."""

    def __init__(self, port: int, run: str) -> None:
        self.port, self.run = port, run
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._send, daemon=True)
        self.thread.start()

    def _send(self) -> None:
        run = self.run
        forged_state = WorldState(
            k=5, t=0.0, pos=((99.0, 99.0),) * 2, psi=(0.0,) * 2, alive=(True,) * 2, last_cmd=(0, 0)
        ).encode()
        junk = [
            (keys.world_state(run), forged_state),
            (keys.event(run), Event("run-end", 1).encode()),
            (keys.world_run(run), pack({"run_id": run})),
            (keys.cmd(run, 0), pack({"k": 1, "v": [1e300, 0.0]})),
            (keys.sensor(run, 1), b"\xc1\xc1"),
            (keys.telemetry(run, 0), pack({"k": -4, "tau": 0.1, "rotated": False})),
            (keys.event(run), pack({"kind": ["x"], "k": 0})),
        ]
        with open_when_ready(guest_config(self.port, run), 20) as session:  # admitted
            n = 0
            while not self.stop.is_set():
                for key, payload in junk:
                    session.put(key, payload)
                session.put(f"swarm/{run}/unknown/{n % 3000}", b"\x00" * 64)
                n += 1
                self.sent += len(junk) + 1
                time.sleep(0.002)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)


def test_forged_and_malformed_traffic_stays_out_of_the_run(tmp_path):
    config = RunConfig(run_id="rogue", n_agents=2, steps=1500, seed=3)
    secret = new_secret()
    clean = read_log(run_once(tmp_path, config, "clean", secret=secret))
    procs = Procs(tmp_path, config, secret)
    out = tmp_path / "attacked.mcap"
    rogue = None
    try:
        procs.world()
        procs.recorder(out)
        rogue = Rogue(procs.port, "rogue")
        began = time.monotonic()
        procs.agents()
        assert procs.wait("world", 60) == 0, procs.output("world")
        assert procs.wait("recorder", 20) == 0, procs.output("recorder")
    finally:
        if rogue is not None:
            rogue.close()
        flooded = time.monotonic() - began
        procs.close()
    assert rogue.sent > 1000
    # the world's own messages, tagged, all pass: nothing rejected in the clean run
    clean_kinds = [Event.decode(m.data).kind for m in clean.on(keys.event("rogue"))]
    assert "recorder-drops" not in clean_kinds and "run-summary" in clean_kinds
    assert len(list(clean.on(keys.world_run("rogue")))) == 1
    assert quarantine_topic("rogue") not in {m.topic for m in clean.messages}
    log = read_log(out)
    assert not log.truncated
    # the world's own states only, bit for bit those of the run without the stranger
    assert [s.to_wire() for s in log.states()] == [s.to_wire() for s in clean.states()]
    assert len(list(log.on(keys.world_state("rogue")))) == config.steps + 1
    events = [Event.decode(m.data) for m in log.on(keys.event("rogue"))]
    assert [e.kind for e in events].count("run-end") == 1  # the forged ones went elsewhere
    drops = json.loads(events[-1].detail)
    assert events[-1].kind == "recorder-drops"
    assert drops["state"]["unsigned"] > 100 and drops["event"]["unsigned"] > 100
    assert drops["unknown"]["unknown-key"] > 100
    topics = {m.topic for m in log.messages}
    assert len(topics) <= 3 * 2 + 5 + 3  # no channel for the stranger's keys (3: viewing)
    kept = [msgpack.unpackb(m.data) for m in log.on(quarantine_topic("rogue"))]
    assert {"key", "reason", "size", "payload"} <= set(kept[0])
    # the quarantine is rate-limited: a flood costs the log at most its rate
    kept_bytes = sum(len(m.data) for m in log.on(quarantine_topic("rogue")))
    assert kept_bytes <= QUARANTINE_BURST + QUARANTINE_RATE * flooded


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_recorder_waiting_for_the_bus_stops_at_once(tmp_path, signum):
    procs = Procs(tmp_path, RunConfig(run_id="nobus", n_agents=2))  # no world listens
    out = tmp_path / "nobus.mcap"
    try:
        procs.recorder(out)
        # it is up (its first line comes just before it tries the hub)
        wait_for(lambda: "no world secret" in procs.output("recorder"), what="recorder up")
        procs.signal("recorder", signum)
        signalled = time.monotonic()
        assert procs.wait("recorder", 10) == 0
        assert time.monotonic() - signalled < 2.0
    finally:
        procs.close()
    output = procs.output("recorder")
    assert "Traceback" not in output and "no log written" in output
    assert not out.exists()
