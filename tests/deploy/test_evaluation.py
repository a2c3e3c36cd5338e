"""The summary's d(s) (deploy.evaluation): the periods it shows, scored from the messages
of those periods only (handed over by an in-process run, or picked from the log's bytes),
equal the whole log's scores of those periods (recorder.evaluate.metric.evaluate_log), bit for
bit."""

from __future__ import annotations

import os
import struct
import sys

import numpy as np
import pytest
from summary_runs import summary_config, whole_log_scores, written_in_turn

from bus import keys
from bus.messages import Telemetry, WorldState
from deploy.evaluation import (
    FollowedLog,
    LocalScoring,
    SummaryTap,
    indexed_summary_messages,
    peek_step,
    peek_steps,
    quick_scores,
    score_early,
    shown_periods,
    summary_messages,
)
from deploy.inproc import run_inproc
from deploy.scorer import ScorerProcess
from recorder.logfile.log import LogWriter, read_log


def test_peek_step_reads_k_of_the_bus_messages_and_nothing_else():
    for k in (0, 5, 127, 128, 255, 256, 65535, 65536, 2**32, 10**12):
        tel = Telemetry(k=k, tau=0.25, fields={"c": 0.0, "c_est": 0.0}).encode()
        assert peek_step(tel) == k
    state = WorldState(300, 3.0, ((0.0, 1.0),), (0.0,), (True,), (-1,)).encode()
    assert peek_step(state) == 300
    for other in (b"", b"\x81\xa1x\x01", b"\x81\xa1k\xa1a", b"\x92\x01\x02", b"\x81\xa1k\xcd\x01"):
        assert peek_step(other) is None


def test_peek_steps_reads_what_peek_step_reads():
    rng = np.random.default_rng(7)
    payloads = [Telemetry(k=k, tau=0.5, fields={}).encode() for k in (0, 127, 128, 2**16, 2**40)]
    payloads += [b"", b"\x81\xa1k", b"\x81\xa1k\x05", b"\x92\xa1k\x05", b"\x81\xa1j\x05"]
    for code in (0xCC, 0xCD, 0xCE, 0xCF, 0xD0, 0x7F, 0xFF):  # each length, cut anywhere
        for length in range(4, 14):
            tail = rng.integers(0, 256, length - 4, dtype=np.uint8).tobytes()
            payloads.append(bytes([0x80 + int(rng.integers(16)), 0xA1, ord("k"), code]) + tail)
    payloads.append(b"\x81\xa1k\xcf" + struct.pack(">Q", 2**64 - 1))  # beyond int64
    heads = np.array([list(p[:12].ljust(12, b"\0")) for p in payloads], np.uint8)
    read, step = peek_steps(heads, np.array([len(p) for p in payloads]))
    peeked = [int(k) if ok else None for ok, k in zip(read, step, strict=True)]
    assert peeked == [peek_step(p) for p in payloads]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A run of ``summary_config()`` without viewing channels, for the tests that only
    read it or copy it."""
    path = tmp_path_factory.mktemp("base") / "run.mcap"
    run_inproc(summary_config(), path, viewing=False)
    return path


def test_the_summary_s_messages_through_the_indexes_are_picked_from_the_whole_log(base, tmp_path):
    log, shown = indexed_summary_messages(base)
    whole = read_log(base)
    assert (log.messages, shown) == summary_messages(whole.messages, whole.config)
    assert shown == [1, 3, 4] and log.config == summary_config()
    data = base.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) - 100])  # no footer: read as a whole
    assert indexed_summary_messages(tmp_path / "cut.mcap") is None
    scores = quick_scores(tmp_path / "cut.mcap", note=lambda _t: None)
    assert list(scores.periods) == whole_log_scores(tmp_path / "cut.mcap")


def test_shown_periods_are_the_first_and_last_two_complete_ones():
    assert shown_periods(range(451), 100, 450) == [1, 3, 4]
    assert shown_periods(range(100), 100, 450) == [1]
    assert shown_periods(range(99), 100, 450) == []
    gap = [k for k in range(451) if k != 350]  # period 4 incomplete
    assert shown_periods(gap, 100, 450) == [1, 2, 3]
    assert shown_periods([*range(300), 10_000], 100, 450) == [1, 2, 3]  # beyond the run


def test_the_tap_of_an_in_process_run_gives_the_whole_logs_scores(tmp_path):
    config = summary_config()
    tap = SummaryTap(config)
    run_inproc(config, tmp_path / "run.mcap", watch=tap, viewing=False)
    assert tap.kept() is not None
    notes: list[str] = []
    scores = quick_scores(tmp_path / "run.mcap", tap=tap, note=notes.append)
    assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")
    assert tap.scoring.used_early == (1, 3, 4)  # each scored while the run went on
    assert notes == [
        "d(s): scoring the first and the last two complete periods (--no-eval skips this)"
    ]
    file_only = quick_scores(tmp_path / "run.mcap", note=notes.append)
    assert file_only.periods == scores.periods


def test_a_period_missing_a_report_is_scored_from_the_whole_log(base, tmp_path):
    config = summary_config()
    dropped = keys.telemetry(config.run_id, 2)
    tap = SummaryTap(config)
    cut = tmp_path / "cut.mcap"
    with LogWriter(cut, config) as out:
        for m in read_log(base).messages:
            if not (m.topic == dropped and peek_step(m.data) == 40):  # in period 1
                out.write(m.topic, m.log_time, m.data)
                tap(m.topic, m.log_time, m.data)
    kept = tap.kept()
    assert kept is not None and kept.periods == [1, 3, 4]
    first = [m for m in kept.messages if peek_step(m.data) < 100]
    assert len(first) == 100 * 5 - 1
    # agent 2's phase at step 40 is taken from a report of another step: not early
    assert score_early(config, first, 1) is None
    states = [m for m in first if m.topic == keys.world_state(config.run_id)]
    assert score_early(config, states, 1) is None  # no phase at all: not early, no error
    scores = quick_scores(cut, tap=tap, note=lambda _t: None)
    assert tap.scoring.used_early == (3, 4)
    assert list(scores.periods) == whole_log_scores(cut)


def test_a_log_with_a_missing_telemetry_message_is_scored_as_a_whole(base, tmp_path):
    config = summary_config()
    log = read_log(base)
    dropped = keys.telemetry(config.run_id, 2)
    cut = tmp_path / "cut.mcap"
    with LogWriter(cut, config) as out:
        for m in log.messages:
            if not (m.topic == dropped and peek_step(m.data) in (150, 320)):  # periods 2, 4
                out.write(m.topic, m.log_time, m.data)
    kept = summary_messages(read_log(cut).messages, config)
    assert kept is not None and kept[1] == [1, 3, 4]  # 4 lacks a report: the whole log
    assert list(quick_scores(cut, note=lambda _t: None).periods) == whole_log_scores(cut)


def test_the_tap_knows_the_periods_before_the_run():
    for steps in (98, 99, 150, 199, 450, 10**9):
        config = summary_config(steps=steps)
        expected = shown_periods(range(min(steps, 10**4) + 1), 100, steps)
        assert SummaryTap(config).periods == (expected if steps < 10**4 else [1, 10**7 - 1, 10**7])
    assert SummaryTap(summary_config(n_agents=1001)).periods == []  # not scored: nothing kept


@pytest.mark.parametrize("steps", [99, 150])
def test_short_runs(tmp_path, steps):
    config = summary_config(steps=steps, n_agents=3)
    tap = SummaryTap(config)
    run_inproc(config, tmp_path / "run.mcap", watch=tap, viewing=False)
    scores = quick_scores(tmp_path / "run.mcap", tap=tap, note=lambda _t: None)
    assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")


def test_a_scoring_process_that_cannot_start_leaves_the_scoring_here(tmp_path, monkeypatch):
    config = summary_config(n_agents=3, steps=250)
    run_inproc(config, tmp_path / "run.mcap", viewing=False)
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-such-python"))
    notes: list[str] = []
    with ScorerProcess(note=notes.append) as scorer:
        scores = quick_scores(tmp_path / "run.mcap", scoring=scorer, note=lambda _t: None)
    assert list(scores.periods) == whole_log_scores(tmp_path / "run.mcap")
    assert len(notes) == 1 and "it could not start: No such file" in notes[0], notes


def test_a_followed_log_is_scored_as_it_is_written(base, tmp_path):
    config = summary_config()
    scoring = LocalScoring()
    followed = FollowedLog(config, tmp_path / "swarm.mcap", scoring, poll=0.01)
    written_in_turn(base, tmp_path / "swarm.mcap", config, lambda: 1 in scoring._early)
    kept = followed.kept()
    assert kept is not None and kept.periods == [1, 3, 4]
    scores = scoring.scores(tmp_path / "swarm.mcap", kept)
    assert scoring.used_early == (1, 3, 4)
    assert list(scores.periods) == whole_log_scores(tmp_path / "swarm.mcap")


def test_a_followed_log_cut_short_or_replaced_is_read_again(base, tmp_path):
    config = summary_config()
    data = base.read_bytes()
    (tmp_path / "run.mcap").write_bytes(data)
    followed = FollowedLog(config, tmp_path / "cut.mcap", LocalScoring(), poll=0.01)
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) - 100])  # a killed recorder's
    assert followed.kept() is None
    followed = FollowedLog(config, tmp_path / "old.mcap", LocalScoring(), poll=0.01)

    def opened() -> bool:  # the follower has the first file open
        return bool(followed.tap.messages)

    written_in_turn(tmp_path / "run.mcap", tmp_path / "old.mcap", config, opened, 100)
    os.replace(tmp_path / "run.mcap", tmp_path / "old.mcap")  # a new file at its path
    assert followed.kept() is None
    other = summary_config(seed=5)  # not the run's log
    followed = FollowedLog(other, tmp_path / "old.mcap", LocalScoring(), poll=0.01)
    assert followed.kept() is None
