"""recorder.logfile.follow against read_log: a log followed as it is written, in pieces of
any size, gives the messages read_log gives of the topics asked for (those its select
chooses), in the same order, and is finished only at its footer; a file it cannot vouch
for raises NotIndexed."""

from __future__ import annotations

import json

import numpy as np
import pytest
from damaged_indexes import damaged
from mcap.writer import Writer
from run_logs import write_run_logs

from bus import keys
from recorder.evaluate.metric import metric_topics
from recorder.logfile.follow import LogFollower
from recorder.logfile.indexed import NotIndexed
from recorder.logfile.log import read_log


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A run log with its viewing channels, and its messages again in many small chunks."""
    return write_run_logs(tmp_path_factory.mktemp("logs"), "fo")


def followed(data: bytes, path, topics, select, pieces) -> tuple[list, list[bool]]:
    """The messages of ``data`` written to ``path`` in ``pieces``, read after each piece;
    whether the follower was finished after each."""
    path.write_bytes(b"")
    out, finished = [], []
    with LogFollower(path, topics) as follower:
        for a, b in zip(pieces, pieces[1:], strict=False):
            with open(path, "ab") as f:
                f.write(data[a:b])
            out += follower.read(select)
            finished.append(follower.finished)
    return out, finished


def every(numbers, _heads, _sizes):
    return np.ones(len(numbers), bool)


@pytest.mark.parametrize("name", ["run", "chunked"])
def test_a_log_followed_in_pieces_gives_read_logs_messages(logs, name, tmp_path):
    path = logs / f"{name}.mcap"
    data = path.read_bytes()
    whole = read_log(path)
    topics = metric_topics(whole.config)
    expected = [m for m in whole.messages if m.topic in topics]
    rng = np.random.default_rng(3)
    for sizes in ([len(data)], [1] * 40 + [len(data)], rng.integers(1, 9000, 400).tolist()):
        pieces = sorted({0, len(data), *(p for p in np.cumsum(sizes).tolist() if p < len(data))})
        messages, finished = followed(data, tmp_path / "grows.mcap", topics, every, pieces)
        assert messages == expected
        assert finished[-1] and not any(finished[:-1])


def test_select_chooses_from_the_payloads_first_bytes(logs, tmp_path):
    path = logs / "chunked.mcap"
    whole = read_log(path)
    state = keys.world_state(whole.config.run_id)
    follower_topics: list[str] = []

    def odd_states(numbers, heads, sizes):  # state payloads whose step (k < 128) is odd
        is_state = np.array([follower_topics[n] == state for n in numbers], bool)
        return is_state & (heads[:, 3] % 2 == 1) & (sizes > 3)

    path_copy = tmp_path / "copy.mcap"
    path_copy.write_bytes(path.read_bytes())
    with LogFollower(path_copy, {state}) as follower:
        follower_topics = follower.topics
        got = follower.read(odd_states)
        assert follower.finished
    expected = [m for m in whole.messages if m.topic == state and m.data[3] % 2 == 1]
    assert got == expected and len(got) == 60


def test_a_cut_log_never_finishes_and_a_strange_one_is_refused(logs, tmp_path):
    data = (logs / "chunked.mcap").read_bytes()
    topics = metric_topics(read_log(logs / "chunked.mcap").config)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with LogFollower(cut, topics) as follower:
        assert follower.read(every) and not follower.finished
    flat = tmp_path / "flat.mcap"  # messages outside chunks: not what the recorder writes
    with open(flat, "wb") as f:
        writer = Writer(f, use_chunking=False)
        writer.start()
        writer.add_metadata("run", {"config": json.dumps({})})
        channel = writer.register_channel(sorted(topics)[0], "msgpack", 0)
        writer.add_message(channel, 0, b"\x80", 0)
        writer.finish()
    with LogFollower(flat, topics) as follower, pytest.raises(NotIndexed, match="outside a chunk"):
        follower.read(every)


def test_a_log_whose_indexes_cannot_vouch_is_refused(logs, tmp_path):
    path = logs / "chunked.mcap"
    config = read_log(path).config
    bad = tmp_path / "bad.mcap"
    for why, (data, _reason) in damaged(path.read_bytes(), config).items():
        bad.write_bytes(data)
        with LogFollower(bad, metric_topics(config)) as follower:
            if why == "no summary":
                assert follower.read(every) and not follower.finished
                continue
            with pytest.raises(NotIndexed):
                follower.read(every)
                pytest.fail(f"{why}: followed")
