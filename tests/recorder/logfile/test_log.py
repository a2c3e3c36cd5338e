import io
import random

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import WorldState
from deploy.inproc import run_inproc
from recorder.errors import LogError
from recorder.logfile.log import LogWriter, read_log
from recorder.logfile.mcap_writer import FastWriter


def fill(writer):
    writer.start(profile="", library="test")
    writer.add_metadata("run", {"config": "{}"})
    writer.add_attachment(0, 0, "law.py", "text/x-python", b"def make_controller(c): ...\n")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    channels = [
        writer.register_channel(f"t/{i}", message_encoding="msgpack", schema_id=0) for i in range(4)
    ]
    channels.append(writer.register_channel("j", message_encoding="json", schema_id=schema))
    rng = random.Random(1)
    for k in range(30000):
        writer.add_message(
            rng.choice(channels),
            k * 1000 - rng.randint(0, 5000) % (k + 1),
            rng.randbytes(rng.randint(0, 200)),
            k * 1000,
            k,
        )
        if k in (500, 501, 9000):
            writer.flush()
    writer.finish()


def test_fast_writer_writes_what_the_reference_writes():
    reference, fast = io.BytesIO(), io.BytesIO()
    fill(Writer(reference))
    fill(FastWriter(fast))
    assert len(reference.getvalue()) > 1_000_000  # several chunks
    assert fast.getvalue() == reference.getvalue()


def test_log_is_readable_by_the_standard_reader(tmp_path):
    cfg = RunConfig(run_id="std", n_agents=3, steps=50)
    run_inproc(cfg, tmp_path / "a.mcap")
    with open(tmp_path / "a.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        assert counts[keys.world_state("std")] == 51
        assert counts[keys.sensor("std", 2)] == 50
        encodings = {c.message_encoding for c in summary.channels.values()}
        assert encodings == {"msgpack", "protobuf", "json"}  # protobuf, json: the viewing ones
        assert [m.name for m in reader.iter_metadata()] == ["run"]
        states = [
            WorldState.decode(m.data)
            for _, _, m in reader.iter_messages(topics=[keys.world_state("std")])
        ]
    assert [s.k for s in states] == list(range(51))


def test_a_killed_writer_leaves_a_log_readable_to_its_last_flush(tmp_path):
    path = tmp_path / "cut.mcap"
    cfg = RunConfig(run_id="cut", n_agents=3)
    writer = LogWriter(path, cfg)
    for k in range(100):
        state = WorldState(
            k=k, t=0.0, pos=((0.0, 0.0),) * 3, psi=(0.0,) * 3, alive=(True,) * 3, last_cmd=(-1,) * 3
        )
        writer.write(keys.world_state("cut"), k, state.encode())
        if k == 59:
            writer.flush()
    # no finish(): the process died; the chunk in progress (steps 60..99) never reached the file
    writer._file.flush()
    log = read_log(path)
    assert log.truncated
    assert [s.k for s in log.states()] == list(range(60))
    writer.close()
    assert not read_log(path).truncated


def test_a_log_is_readable_from_the_moment_its_writer_is_made(tmp_path):
    """A writer killed before its first flush leaves its header and run on file."""
    path = tmp_path / "early.mcap"
    cfg = RunConfig(run_id="early", n_agents=3)
    with LogWriter(path, cfg) as writer:
        writer.write(keys.event("early"), 0, b"\x80")  # in the chunk in progress: not on file
        log = read_log(path)  # read while the writer is still open, as after a kill
        assert log.truncated and log.config == cfg and log.messages == []


def test_not_a_log(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, world" * 10)
    with pytest.raises(LogError, match="not an MCAP log"):
        read_log(junk)
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "missing.mcap")
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(LogError, match="no 'run' metadata"):
        read_log(other)


def test_phases_fill_dropped_steps_from_the_phase_clock(tmp_path):
    from bus.links import LinkTable

    cfg = RunConfig(
        run_id="gap",
        n_agents=3,
        steps=200,
        seed=4,
        links=LinkTable.from_options(3, dropout=0.4).to_wire(),
    )
    run_inproc(cfg, tmp_path / "gap.mcap", viewing=False)
    log = read_log(tmp_path / "gap.mcap")
    ks, _ = log.positions()
    reported = {t.k for t in log.telemetry(1)}
    assert len(reported) < 150  # readings were dropped
    tau = log.phases(ks[:-1])
    ideal = RunConfig(run_id="ideal", n_agents=3, steps=200)
    run_inproc(ideal, tmp_path / "ideal.mcap", viewing=False)
    full = read_log(tmp_path / "ideal.mcap").phases(ks[:-1])
    assert np.all(np.isfinite(tau))
    assert np.allclose(tau, full, atol=1e-9)  # the clock is the same with or without readings
