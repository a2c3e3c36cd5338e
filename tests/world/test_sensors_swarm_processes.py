"""Unicycles with noisy, range-limited sensors over the bus: a lockstep swarm of OS
processes records what the in-process runner records, byte for byte (the noise is a
pure function of seed, agent and step, whichever process draws it)."""

import pytest

from agents.runconfig import RunConfig
from bus import keys
from deploy.inproc import run_inproc
from deploy.runid import logs_dir
from deploy.swarm import SwarmOptions, run_swarm
from recorder.logfile.log import read_log

pytestmark = pytest.mark.processes


def record_channels(log):
    """The record's data channels (not the events, whose details name the clock; not
    world/run, compared decoded), as (log time, payload) in order."""
    run = log.config.run_id
    data = {keys.world_state(run)} | {
        f(run, i)
        for i in range(log.config.n_agents)
        for f in (keys.sensor, keys.cmd, keys.telemetry)
    }
    out = {}
    for m in log.messages:
        if m.topic in data:
            out.setdefault(m.topic, []).append((m.log_time, m.data))
    return out


def test_a_noisy_unicycle_swarm_is_the_inproc_run(tmp_path):
    config = RunConfig(
        run_id="noisy",
        n_agents=3,
        method=2,
        beta="achievement-decrease",
        steps=120,
        seed=9,
        kinematics="unicycle",
        range_noise=2.0,
        bearing_noise=0.01,
        max_range=60.0,  # the rovers start 26 u apart and spread: some readings are lost
    )
    result = run_swarm(config, tmp_path / "swarm.mcap", SwarmOptions(progress=False))
    world_log = logs_dir(tmp_path / "swarm.mcap") / "world.log"
    assert result.world_status == 0, world_log.read_text()
    run_inproc(config, tmp_path / "inproc.mcap")
    swarm, inproc = read_log(tmp_path / "swarm.mcap"), read_log(tmp_path / "inproc.mcap")
    assert swarm.config == inproc.config == config
    assert record_channels(swarm) == record_channels(inproc)
    sensors = [len(v) for k, v in record_channels(inproc).items() if k.endswith("/sensor")]
    assert 0 < sum(sensors) < 3 * config.steps  # some readings were lost to the range
