"""recorder.logfile.indexed against read_log: the same messages of the topics asked for, in
the same order, through the indexes of a finished log; NotIndexed for each file whose
indexes cannot vouch for that (no summary, a record not where its index says, a message
left out of the indexes, a chunk that does not decompress)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from damaged_indexes import damaged
from mcap.writer import Writer
from run_logs import write_run_logs

from bus import keys
from recorder.evaluate.metric import metric_topics
from recorder.logfile.indexed import IndexedLog, NotIndexed
from recorder.logfile.log import read_log

HEAD = 12


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A run log with its viewing channels, and its messages again in many small chunks."""
    return write_run_logs(tmp_path_factory.mktemp("logs"), "ix")


TOPICS = {
    "metric": metric_topics,
    "state": lambda config: {keys.world_state(config.run_id)},
    "every": None,
}


@pytest.mark.parametrize("name", ["run", "chunked"])
@pytest.mark.parametrize("topics", list(TOPICS))
def test_the_messages_are_read_logs(logs, name, topics):
    path = logs / f"{name}.mcap"
    whole = read_log(path)
    chosen = TOPICS[topics] or (lambda _config: {m.topic for m in whole.messages})
    expected = [m for m in whole.messages if m.topic in chosen(whole.config)]
    found = IndexedLog(path, chosen, head=HEAD)
    assert len(found) == len(expected) > 0
    assert found.config == whole.config
    assert found.messages(np.ones(len(found), bool)) == expected
    assert [found.topics[t] for t in found.topic] == [m.topic for m in expected]
    assert found.log_time.tolist() == [m.log_time for m in expected]
    assert found.size.tolist() == [len(m.data) for m in expected]
    assert [bytes(h) for h in found.heads] == [m.data[:HEAD].ljust(HEAD, b"\0") for m in expected]
    some = np.arange(len(found)) % 7 == 3  # a few messages of each chunk
    assert found.messages(some) == [m for m, s in zip(expected, some, strict=True) if s]


@pytest.mark.parametrize("name", ["run", "chunked"])
def test_a_log_whose_indexes_cannot_vouch_is_not_indexed(logs, name, tmp_path):
    path = logs / f"{name}.mcap"
    config = read_log(path).config
    bad = tmp_path / "bad.mcap"
    for why, (data, reason) in damaged(path.read_bytes(), config).items():
        bad.write_bytes(data)
        with pytest.raises(NotIndexed, match=reason):
            IndexedLog(bad, metric_topics)
            pytest.fail(f"{why}: read through its indexes")


def test_a_log_of_messages_outside_chunks_is_not_indexed(logs, tmp_path):
    log = read_log(logs / "run.mcap")
    path = tmp_path / "flat.mcap"
    with open(path, "wb") as f:
        writer = Writer(f, use_chunking=False)
        writer.start()
        writer.add_metadata("run", {"config": json.dumps(log.config.to_wire())})
        channels: dict[str, int] = {}
        for m in log.messages:
            if m.topic not in channels:
                channels[m.topic] = writer.register_channel(m.topic, "msgpack", 0)
            writer.add_message(channels[m.topic], m.log_time, m.data, m.log_time)
        writer.finish()
    assert (
        read_log(path, topics=metric_topics).messages
        == read_log(logs / "run.mcap", topics=metric_topics).messages
    )
    with pytest.raises(NotIndexed, match="statistics count"):
        IndexedLog(path, metric_topics)
