"""recorder.replay --drive-agent: a recorded stream into new agent nodes (real processes)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import DEADLINE, wait_for

from agents.plugin import controller_spec, load_plugin
from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Sensor, Telemetry
from deploy.inproc import run_inproc
from recorder.logfile.log import LogReader, read_log
from recorder.replay.drive import REPLAYED, distances, parse_set, recorded_controller

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[3]


def make_log(tmp: Path, name: str, **fields) -> Path:
    out = tmp / f"{name}.mcap"
    run_inproc(RunConfig(run_id=name, n_agents=3, steps=150, **fields), out)
    return out


def drive(log: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "recorder.replay", str(log), "--out", str(out), "--quiet", *args],
        capture_output=True, text=True, timeout=3 * DEADLINE, stdin=subprocess.DEVNULL,
    )  # fmt: skip


def by_step(log, topic: str, record) -> dict[int, bytes]:
    out: dict[int, bytes] = {}
    for m in log.on(topic):
        k = record.decode(m.data).k
        assert k not in out, f"{topic}: step {k} twice"
        out[k] = m.data
    return out


def rows(stdout: str) -> list[list[str]]:
    """The per-period table's rows: period, steps, commands, mean, max."""
    table = [line.split() for line in stdout.splitlines()]
    return [r for r in table if len(r) == 5 and r[0].isdigit()]


def assert_replayed_exactly(original: Path, cf: Path, agents) -> None:
    """Every new command and telemetry equals the recorded one, byte for byte."""
    old, new = read_log(original), read_log(cf)
    assert new.config == old.config  # the run metadata
    run = old.config.run_id
    for i in agents:
        for topic, record in ((keys.cmd(run, i), Command), (keys.telemetry(run, i), Telemetry)):
            recorded = by_step(old, topic, record)
            assert recorded, f"nothing recorded on {topic}"
            assert by_step(new, topic, record) == recorded  # the recorded stream, copied
            assert by_step(new, topic + REPLAYED, record) == recorded, topic
        readings = [m.data for m in old.on(keys.sensor(run, i))]
        assert [m.data for m in new.on(keys.sensor(run, i))] == readings


def test_method_1_replays_exactly(tmp_path):
    log = make_log(tmp_path, "m1")
    proc = drive(log, tmp_path / "cf.mcap", "--drive-agent", "all")
    assert proc.returncode == 0, proc.stderr
    assert_replayed_exactly(log, tmp_path / "cf.mcap", range(3))
    table = rows(proc.stdout)
    assert [row[0] for row in table] == ["0", "1"]  # periods of 100 steps
    assert all(float(row[3]) == 0.0 and float(row[4]) == 0.0 for row in table)
    assert "all 450 new commands equal the recorded ones" in proc.stdout


@pytest.mark.parametrize("beta", ["constant", "time-increase"])
def test_method_2_with_rotations_replays_exactly(tmp_path, beta):
    log = make_log(tmp_path, "m2", method=2, beta=beta)
    rotations = [t.get("rotated") for i in range(3) for t in read_log(log).telemetry(i)]
    assert sum(rotations) >= 5  # the agents drew rotations: the draws must replay too
    proc = drive(log, tmp_path / "cf.mcap", "--drive-agent", "1")
    assert proc.returncode == 0, proc.stderr
    assert_replayed_exactly(log, tmp_path / "cf.mcap", [1])
    assert not list(read_log(tmp_path / "cf.mcap").on(keys.cmd("m2", 0) + REPLAYED))


def test_lockstep_latency_and_dropout_replay_exactly(tmp_path):
    links = LinkTable.from_options(3, latency=0.1, jitter=0.08, dropout=0.2).to_wire()
    log = make_log(tmp_path, "lossy", method=2, links=links)
    steps = [Sensor.decode(m.data).k for m in read_log(log).on(keys.sensor("lossy", 0))]
    assert len(steps) < 140  # readings were lost
    proc = drive(log, tmp_path / "cf.mcap", "--drive-agent", "all")
    assert proc.returncode == 0, proc.stderr
    assert_replayed_exactly(log, tmp_path / "cf.mcap", range(3))


def test_realtime_swarm_with_latency_and_dropout_replays_exactly(tmp_path):
    """A real swarm (launcher, world, recorder, agents) in realtime: readings late, lost,
    and overtaken on the way; the new nodes answer what the old ones answered."""
    log = tmp_path / "rt.mcap"
    launcher = subprocess.run(
        [sys.executable, str(ROOT / "deploy" / "run_swarm.py"), "--agents", "3", "--method", "2",
         "--clock", "realtime", "--rate", "40", "--steps", "120", "--latency", "0.04",
         "--jitter", "0.03", "--dropout", "0.15", "--out", str(log), "--no-eval",
         "--no-progress", "--run-id", "rt"],
        capture_output=True, text=True, timeout=4 * DEADLINE, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert launcher.returncode == 0, launcher.stdout + launcher.stderr
    proc = drive(log, tmp_path / "cf.mcap", "--drive-agent", "all")
    assert proc.returncode == 0, proc.stderr
    assert_replayed_exactly(log, tmp_path / "cf.mcap", range(3))


def test_a_changed_alpha_commands_otherwise(tmp_path):
    log = make_log(tmp_path, "alpha")
    cf = tmp_path / "cf.mcap"
    proc = drive(log, cf, "--drive-agent", "2", "--set", "alpha=0.1")
    assert proc.returncode == 0, proc.stderr
    new = read_log(cf)
    changed = RunConfig.decode(next(new.on(keys.world_run("alpha") + REPLAYED)).data)
    assert changed == new.config.replace(alpha=0.1)
    old_cmds = by_step(new, keys.cmd("alpha", 2), Command)
    new_cmds = by_step(new, keys.cmd("alpha", 2) + REPLAYED, Command)
    assert old_cmds.keys() == new_cmds.keys()
    differ = sum(old_cmds[k] != new_cmds[k] for k in old_cmds)
    assert differ > len(old_cmds) // 2
    table = rows(proc.stdout)
    assert len(table) == 2 and all(float(r[4]) > 0.0 for r in table)
    assert "150 commands: mean |new - recorded|" in proc.stdout
    # the telemetry's phase does not depend on alpha: the same clock, other moves
    taus = by_step(new, keys.telemetry("alpha", 2) + REPLAYED, Telemetry)
    assert {Telemetry.decode(p).tau for p in taus.values()} == {
        t.tau for t in read_log(log).telemetry(2)
    }


@pytest.mark.parametrize(
    "args, says",
    [
        (["--drive-agent", "3"], "the run has agents 0 to 2"),
        (["--drive-agent", "x"], "an agent index or 'all'"),
        (["--drive-agent", "0", "--set", "alpah=0.1"], "unknown fields alpah"),
        (["--drive-agent", "0", "--set", "beta=sometimes"], "beta"),
        (
            ["--drive-agent", "0", "--set", "beta=achievement-increase"],
            "--set beta=...: the new agents run Method 1, which has no beta",
        ),
        (["--drive-agent", "0", "--set", "estimator=paper"], "Method 1, which has no estimator"),
        (["--drive-agent", "0", "--set", "alpha=-1"], "alpha"),
        (["--drive-agent", "0", "--set", "alpha"], "KEY=VALUE"),
        (["--drive-agent", "0", "--set", "run_id=other"], "run_id"),
        (["--drive-agent", "0", "--speed", "2"], "--speed does not go with --drive-agent"),
        (["--drive-agent", "0", "--connect", "tcp/127.0.0.1:1"], "--connect"),
    ],
)
def test_bad_drive_options_exit_2_with_one_line(tmp_path, args, says):
    log = make_log(tmp_path, "bad")
    proc = drive(log, tmp_path / "cf.mcap", *args)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert says in proc.stderr
    assert not (tmp_path / "cf.mcap").exists()


def test_out_is_never_overwritten(tmp_path):
    log = make_log(tmp_path, "keep")
    cf = tmp_path / "cf.mcap"
    cf.write_bytes(b"precious")
    proc = drive(log, cf, "--drive-agent", "0")
    assert proc.returncode == 2 and "exists" in proc.stderr
    assert cf.read_bytes() == b"precious"
    proc = subprocess.run(
        [sys.executable, "-m", "recorder.replay", str(log), "--drive-agent", "0"],
        capture_output=True, text=True, timeout=DEADLINE,
    )  # fmt: skip
    assert proc.returncode == 2 and "--out" in proc.stderr
    assert LogReader(log).config.run_id == "keep"


def test_the_pure_parts():
    assert parse_set(["alpha=0.1", "beta=achievement-increase", 'beta_params={"gain": 2}']) == {
        "alpha": 0.1,
        "beta": "achievement-increase",
        "beta_params": {"gain": 2},
    }
    a, b = Command(0, (1.0, 0.0)), Command(0, (1.0, 1.0))
    lines = distances({(0, 0): a, (0, 150): a}, {(0, 0): b, (0, 150): a}, 100)
    assert [(d.period, d.count, d.mean, d.max) for d in lines] == [(0, 1, 1.0, 1.0), (1, 1, 0, 0)]


def children(pid: int) -> set[int]:
    """The processes whose parent is ``pid`` (from /proc, by parenthood, not command line)."""
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").glob("*/children"):
        found |= {int(c) for c in task.read_text().split()}
    return found


def test_ctrl_c_is_a_clean_stop_that_keeps_what_was_answered(tmp_path):
    log = tmp_path / "long.mcap"
    run_inproc(RunConfig(run_id="long", n_agents=3, steps=3000), log)
    cf = tmp_path / "cf.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "recorder.replay", str(log), "--drive-agent", "all",
         "--out", str(cf)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        nodes = wait_for(lambda: len(children(proc.pid)) == 3 and children(proc.pid), "3 nodes")
        seen = ""
        # the progress bar's first count: the nodes answer (9,000 readings take seconds)
        while not re.search(r"\b[1-9]\d*/9000 \[", seen):
            char = proc.stderr.read(1)
            assert char, seen
            seen += char
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=3 * DEADLINE)
        err = seen + err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert all(not Path(f"/proc/{pid}").exists() for pid in nodes)  # the nodes ended too
    new = read_log(cf)
    answered = list(new.on(keys.cmd("long", 0) + REPLAYED))
    assert 0 < len(answered) < 3000  # stopped part way, with what was answered
    recorded = by_step(new, keys.cmd("long", 0), Command)
    assert all(recorded[Command.decode(m.data).k] == m.data for m in answered)


def test_a_plugin_run_replays_exactly_from_the_log_alone(tmp_path):
    """The plug-in's source is attached to the log: a drive runs it with the file gone."""
    law = tmp_path / "law.py"
    law.write_bytes((ROOT / "agents" / "examples" / "constant_bearing.py").read_bytes())
    spec = controller_spec(load_plugin(str(law)), {"speed": 0.4})
    log = make_log(tmp_path, "plug", controller=spec, initial="random")
    law.unlink()
    proc = drive(log, tmp_path / "cf.mcap", "--drive-agent", "all")
    assert proc.returncode == 0, proc.stderr
    assert_replayed_exactly(log, tmp_path / "cf.mcap", range(3))
    assert "all 450 new commands equal the recorded ones" in proc.stdout
    source = (ROOT / "agents" / "examples" / "constant_bearing.py").read_bytes()
    assert recorded_controller(tmp_path / "cf.mcap", read_log(log).config) == source
