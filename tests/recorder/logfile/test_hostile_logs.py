"""Hostile log files cost what their content is (issue 19 item 10): the reading and the
metric on crafted files (``hostile_logs``), in process. The command lines on the same
files, as processes, are in test_hostile_logs_cli_processes.py."""

import time

import hostile_logs
import pytest
from hostile_logs import all_hostile

from recorder.errors import LogError
from recorder.evaluate.metric import ONE_POINT, evaluate_log
from recorder.logfile.log import CONFLICTING, read_log
from recorder.logfile.mcap_reader import RECORD_LIMIT, read_records, reference_records
from recorder.record.recover import recover

EFFORT = 0.2


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return all_hostile(tmp_path_factory.mktemp("hostile"))


@pytest.fixture(scope="module")
def base_messages(files):
    return [(m.topic, m.log_time, m.data) for m in read_log(files["base"]).messages]


def messages(path):
    return [(m.topic, m.log_time, m.data) for m in read_log(path).messages]


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("tib-frame", "decompresses to 1099511627776 bytes"),
        ("zeros-over-limit", f"decompresses to {RECORD_LIMIT + 9} bytes"),
        ("record-over-limit", f"length {RECORD_LIMIT + 1} that exceeds limit {RECORD_LIMIT}"),
    ],
)
def test_a_chunk_or_record_beyond_the_limit_ends_the_reading_there(files, base_messages, name, why):
    start = time.monotonic()
    log = read_log(files[name])
    assert time.monotonic() - start < 30  # (a bound, not a timing: MemoryError or hours before)
    assert log.truncated and why in log.cut, log.cut
    got = messages(files[name])
    assert 0 < len(got) < len(base_messages) and got == base_messages[: len(got)]


def test_a_record_that_claims_a_tebibyte_while_its_frame_tells_the_truth_reads_whole(
    files, base_messages
):
    log = read_log(files["tib-record"])
    assert not log.truncated and messages(files["tib-record"]) == base_messages


@pytest.mark.parametrize("name", ["zeros-18MiB", "zeros-18MiB-raw"])
def test_a_chunk_of_zeros_is_passed_over_as_the_reference_passes_over_it(
    files, base_messages, name
):
    log = read_log(files[name])
    assert not log.truncated and messages(files[name]) == base_messages
    with open(files[name], "rb") as f:
        fast = list(read_records(f))
    with open(files[name], "rb") as f:
        assert fast == list(reference_records(f))


def test_recover_bounds_a_chunk_as_the_reader_does(files, tmp_path):
    scan = recover(files["tib-frame"], tmp_path / "out.mcap")
    assert not scan.complete and "TooLarge" in scan.cut
    assert messages(tmp_path / "out.mcap") == messages(files["tib-frame"])  # up to the cut


def test_messages_nested_100000_deep_are_skipped_and_counted(files):
    log = read_log(files["deep"])
    assert log.rejected == {"event": {"decode": 1}, "state": {"decode": 1}}
    notes = evaluate_log(log, effort=EFFORT).notes
    assert "the run-summary event is not a JSON object: its outcome is unknown" in notes


def test_a_state_at_step_1e9_costs_its_states_not_its_steps(files):
    start = time.monotonic()
    evaluation = evaluate_log(read_log(files["step-1e9"]), effort=EFFORT)
    assert time.monotonic() - start < 60  # 84 s and 1 GB before, for the empty periods
    assert [s.period for s in evaluation.scores] == [1, 2, 3]  # k = 10^9 alone: no period
    gap = "gaps in the log (states missing): periods 4..10000000 (999999699 of 999999700)"
    assert any(n.startswith(gap) for n in evaluation.notes), evaluation.notes


def test_every_rover_on_one_point_is_no_score_and_says_so(files):
    evaluation = evaluate_log(read_log(files["one-point"]), effort=EFFORT)
    assert [s.d for s in evaluation.scores] == [None, None, None]  # d = 0, "perfect", before
    assert f"period 1: {ONE_POINT}: no score" in evaluation.notes


def test_states_of_one_step_that_disagree_are_noted(files):
    log = read_log(files["conflict"])
    assert log.rejected == {"state": {CONFLICTING: 2}}
    notes = evaluate_log(log, effort=EFFORT).notes
    assert "gaps in the log (states missing): periods 2 (1 of 100) not scored" in notes


def test_a_loop_of_links_is_refused_with_its_name(files):
    with pytest.raises(LogError, match="symbolic links"):
        read_log(files["loop"])


def test_a_fifo_is_refused_before_it_is_opened(tmp_path):
    import os

    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    with pytest.raises(LogError, match="not a regular file"):
        read_log(fifo)  # opening it would wait for a writer forever
    with pytest.raises(LogError, match="is a directory"):
        read_log(tmp_path)


def test_the_crafting_helpers_make_what_they_say():
    assert hostile_logs.ZEROS % 9 == 0 and hostile_logs.ZEROS < RECORD_LIMIT
