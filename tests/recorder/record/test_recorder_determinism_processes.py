"""Two lockstep runs of one configuration log the same file (real world, agents, recorder).

Every message, its channel, order, sequence number and log time (k * dt of the step in
which it was published) is the same, and so is every byte of the file: the world's
``run-summary`` event leaves its wall-clock figures out of a lockstep log (they are on
the world's ``summary`` line).
"""

import hashlib
import json
import time

import pytest
from mcap.reader import make_reader
from recorder_procs import run_once

from agents.runconfig import RunConfig
from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Event, Sensor, WorldState
from recorder.logfile.log import read_log
from recorder.record.steps import step_ns

pytestmark = pytest.mark.processes

WALL_CLOCK_FIELDS = {"run_seconds", "step_ms", "ticks", "paused_seconds"}


def masked(log):
    """(topic, log time, data) of every message, the run summary's wall-clock figures out."""
    out = []
    for m in log.messages:
        data = m.data
        if m.topic == keys.event(log.config.run_id):
            event = Event.decode(data)
            if event.kind == "run-summary":
                summary = json.loads(event.detail)
                kept = {k: v for k, v in summary.items() if k not in WALL_CLOCK_FIELDS}
                data = (event.kind, json.dumps(kept, sort_keys=True))
        out.append((m.topic, m.log_time, data))
    return out


def last_chunk_start(path):
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
    return max(c.chunk_start_offset for c in indexes), len(indexes)


@pytest.mark.parametrize(
    "links",
    [None, LinkTable.from_options(3, latency=0.12, jitter=0.1, dropout=0.2).to_wire()],
    ids=["ideal", "latency-dropout"],
)
def test_two_lockstep_runs_log_the_same_file(tmp_path, links):
    config = RunConfig(run_id="same", n_agents=3, steps=250, seed=7, method=2, links=links)
    a = run_once(tmp_path, config, "a")
    b = run_once(tmp_path, config, "b")
    log_a, log_b = read_log(a), read_log(b)
    assert not log_a.truncated and not log_b.truncated
    assert masked(log_a) == masked(log_b)
    start, chunks = last_chunk_start(a)
    assert (start, chunks) == last_chunk_start(b)
    assert chunks == 4  # step 0 at once, then whole blocks: steps 1-99, 100-199, 200-250
    assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()

    # the log time of every message is the emulated time of its step
    dt = config.dt
    sent_in = {}
    for m in log_a.messages:
        if m.topic == keys.world_state("same"):
            assert m.log_time == step_ns(WorldState.decode(m.data).k, dt)
    for i in range(3):
        for m in log_a.on(keys.sensor("same", i)):
            sent_in[(i, Sensor.decode(m.data).k)] = m.log_time
            assert m.log_time >= step_ns(Sensor.decode(m.data).k, dt)  # latency: later
        for m in log_a.on(keys.cmd("same", i)):
            assert m.log_time == sent_in[(i, Command.decode(m.data).k)]
    if links is not None:
        assert any(t > step_ns(k, dt) for (_, k), t in sent_in.items())  # delayed readings


def test_realtime_logs_wall_clock_times(tmp_path):
    config = RunConfig(run_id="wall", n_agents=2, steps=20, clock="realtime", rate=40.0)
    before = time.time_ns()
    log = read_log(run_once(tmp_path, config, "rt"))
    after = time.time_ns()
    times = [m.log_time for m in log.on(keys.world_state("wall"))]
    assert len(times) == 21
    assert before < times[0] < times[-1] < after
    assert times[-1] - times[0] >= 0.8 * 20 / 40 * 1e9  # 20 ticks at 40 Hz
