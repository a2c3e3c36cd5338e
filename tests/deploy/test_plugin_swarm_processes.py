"""A plug-in controller as a swarm of OS processes on loopback: its lockstep log is the
in-process run's bit for bit, and a faulty plug-in's agent reports it over the bus."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from log_compare import channels

from agents.plugin import controller_spec, load_plugin
from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Event
from deploy.inproc import run_inproc
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes

ROOT = Path(__file__).resolve().parents[2]
PLUGINS = ROOT / "tests" / "agents" / "plugins"


def config_of(path, **changes):
    spec = controller_spec(load_plugin(str(path)), {"gain": 0.1})
    return RunConfig(run_id="plug", n_agents=4, steps=80, seed=3, controller=spec, **changes)


def test_a_plugin_file_runs_the_same_over_the_bus_as_in_process(tmp_path):
    law = tmp_path / "law.py"  # a file outside the package, as a researcher's is
    shutil.copy(ROOT / "agents" / "examples" / "rotated_pursuit.py", law)
    links = LinkTable.from_options(4, latency=0.05, dropout=0.1).to_wire()
    config = config_of(law, initial="random", links=links)
    result = run_swarm(config, tmp_path / "swarm.mcap", SwarmOptions(progress=False))
    assert result.world_status == 0 and set(result.statuses.values()) == {0}, result.notes
    run_inproc(config, tmp_path / "inproc.mcap")
    swarm, inproc = read_log(tmp_path / "swarm.mcap"), read_log(tmp_path / "inproc.mcap")
    assert len(swarm.states()) == config.steps + 1
    assert channels(swarm) == channels(inproc)
    gaps = [t.get("gap") for t in swarm.telemetry(1)]
    assert len(gaps) > 50 and all(isinstance(g, float) for g in gaps)


def test_a_raising_plugin_is_reported_over_the_bus_and_named_in_the_summary(tmp_path):
    config = config_of(PLUGINS / "raises.py").replace(controller=controller_spec(
        load_plugin(str(PLUGINS / "raises.py")), {}), steps=20)  # fmt: skip
    result = run_swarm(config, tmp_path / "swarm.mcap", SwarmOptions(progress=False))
    assert result.world_status == 0
    errors = result.summary["controller_errors"]
    assert errors == {str(i): f"step 5: RuntimeError: agent {i} gave up" for i in range(4)}
    log = read_log(tmp_path / "swarm.mcap")
    reported = [Event.decode(m.data) for m in log.on(keys.event("plug"))]
    assert sorted(e.agent for e in reported if e.kind == "controller-error") == [0, 1, 2, 3]


def test_python_m_agents_refuses_a_local_plugin_that_is_not_the_configured_one(tmp_path):
    law = tmp_path / "law.py"
    shutil.copy(PLUGINS / "raises.py", law)
    config = config_of(law).replace(controller=controller_spec(load_plugin(str(law)), {}))
    config.to_file(tmp_path / "run.json")
    other = tmp_path / "other.py"
    other.write_text(law.read_text() + "# another version\n")
    result = subprocess.run(
        [sys.executable, "-m", "agents", "--id", "0", "--run", "plug", "--config",
         str(tmp_path / "run.json"), "--controller", str(other), "--listen",
         "tcp/127.0.0.1:0", "--wait", "5"],
        capture_output=True, text=True, timeout=60, cwd=ROOT,
    )  # fmt: skip
    assert result.returncode == 2
    assert "not the configured code" in result.stderr


def test_a_plugin_runs_on_the_realtime_clock(tmp_path):
    config = config_of("agents.examples.rotated_pursuit", clock="realtime").replace(steps=40)
    result = run_swarm(config, tmp_path / "rt.mcap", SwarmOptions(progress=False))
    assert result.world_status == 0 and set(result.statuses.values()) == {0}, result.notes
    assert "controller_errors" not in result.summary and result.summary["moved"]
    log = read_log(tmp_path / "rt.mcap")
    assert all(len(log.telemetry(i)) > 20 for i in range(4))
    assert {t.get("gap") is not None for t in log.telemetry(0)} == {True}
