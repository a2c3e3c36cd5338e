"""python -m recorder.info (issue 23 item 15): what a log holds, read from its summary and
indexes when it has them, streamed when it is truncated; the same answers both ways."""

import json
from collections import Counter

import pytest

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event
from deploy.inproc import run_inproc
from recorder.logfile.info import log_info, main
from recorder.logfile.log import LogWriter, read_log

RUN = "info"


@pytest.fixture(scope="module")
def complete(tmp_path_factory):
    path = tmp_path_factory.mktemp("info") / "run.mcap"
    run_inproc(RunConfig(run_id=RUN, n_agents=3, steps=200, seed=2), path)
    return path


def counts(path):
    return Counter(m.topic for m in read_log(path).messages)


def test_a_complete_log_is_told_from_its_summary(complete):
    info = log_info(complete)
    assert info.complete and info.indexed and not info.notes
    assert {c.topic: c.messages for c in info.channels} == counts(complete)
    assert info.messages == sum(counts(complete).values())
    assert (info.first_step, info.last_step, info.states) == (0, 200, 201)
    assert info.duration == pytest.approx(200 * 0.05)
    assert (info.outcome, info.steps_done, info.planned) == ("complete", 200, 200)
    assert info.lost == () and info.segments == 1 and info.ended
    assert info.config == read_log(complete).config.to_wire()
    scene = next(c for c in info.channels if c.topic == "/scene")
    assert scene.encoding == "protobuf" and scene.schema  # a viewing channel, with its schema


def test_a_truncated_log_is_streamed_and_says_so(complete, tmp_path):
    data = complete.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    info = log_info(cut)
    assert not info.complete and not info.indexed and info.cut
    assert {c.topic: c.messages for c in info.channels} == counts(cut)
    assert info.outcome is None and not info.ended
    assert any(n.startswith("truncated: read up to its last complete chunk") for n in info.notes)
    assert any("outcome is unknown" in n for n in info.notes)


def test_the_summary_and_the_stream_agree(complete, tmp_path):
    """The same log without its summary section (cut just after its data end)."""
    whole = log_info(complete)
    streamed = tmp_path / "streamed.mcap"
    log = read_log(complete)
    with LogWriter(streamed, log.config) as out:
        for m in log.messages:
            out.write(m.topic, m.log_time, m.data)
    data = streamed.read_bytes()
    streamed.write_bytes(data[: data.rindex(b"\x0f")])  # up to the data end record: no summary
    info = log_info(streamed)
    assert not info.indexed
    for name in ("first_step", "last_step", "states", "outcome", "steps_done", "lost", "segments"):
        assert getattr(info, name) == getattr(whole, name), name
    assert {c.topic: c.messages for c in info.channels} == {
        c.topic: c.messages for c in whole.channels
    }


def test_lost_agents_segments_and_outcome_come_from_the_events(complete, tmp_path):
    log = read_log(complete)
    event = keys.event(RUN)
    summary = {"outcome": "stopped", "steps": 120, "planned": 200, "lost": [1]}
    extra = [
        Event("agent-lost", 50, agent=1, detail="token gone"),
        Event("recorder-segment", 80, detail="resumed"),
        Event("agent-timeout", 90, agent=2),
        Event("run-summary", 120, detail=json.dumps(summary)),
    ]
    path = tmp_path / "events.mcap"
    with LogWriter(path, log.config) as out:
        for m in log.messages:
            if m.topic == event and b"run-summary" in m.data:
                continue
            out.write(m.topic, m.log_time, m.data)
        for e in extra:
            out.write(event, 10**12, e.encode())
    info = log_info(path)
    assert info.outcome == "stopped" and info.steps_done == 120 and info.lost == (1,)
    assert info.lost_events == ((1, 50, "agent-lost"), (2, 90, "agent-timeout"))
    assert info.segments == 2


def test_the_command_line_text_and_json(complete, capsys):
    assert main([str(complete)]) == 0
    text = capsys.readouterr().out
    for line in ("steps:       0 to 200 (201 states) of 200", "outcome:     complete, 200 of 200",
                 "lost agents: none", "segments:    1"):  # fmt: skip
        assert line in text, text
    config = next(x for x in text.splitlines() if x.startswith("config:"))
    assert json.loads(config.split(None, 1)[1]) == read_log(complete).config.to_wire()
    assert main([str(complete), "--json"]) == 0
    [record] = json.loads(capsys.readouterr().out)
    assert record["states"] == 201 and record["outcome"] == "complete"


def test_a_file_that_is_not_a_log_is_one_line(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file")
    assert main([str(bad)]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "not an MCAP log" in err
