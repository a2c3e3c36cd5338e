"""Comparing a swarm's log with the in-process runner's, channel by channel."""

from __future__ import annotations

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log


def channels(log):
    """Every channel but the events, as (log time, payload) in order; world/run decoded
    (its link table's keys come in the order of the route the configuration took)."""
    out = {}
    for m in log.messages:
        if m.topic == keys.world_run(log.config.run_id):
            out.setdefault(m.topic, []).append((m.log_time, RunConfig.decode(m.data)))
        elif m.topic not in (keys.event(log.config.run_id), "/events"):  # /events: a view of them
            out.setdefault(m.topic, []).append((m.log_time, m.data))
    return out


def assert_matches_inproc(tmp_path, config, log):
    """The swarm's log is the in-process runner's, byte for byte on every channel but the
    events (whose details name the clock and wall-clock figures) and the configuration."""
    run_inproc(config, tmp_path / "inproc.mcap")
    reference = read_log(tmp_path / "inproc.mcap")
    assert len(log.states()) == config.steps + 1
    assert channels(log) == channels(reference)
    kinds = [[Event.decode(m.data).kind for m in x.on(keys.event("t"))] for x in (log, reference)]
    assert kinds[0] == kinds[1], kinds
