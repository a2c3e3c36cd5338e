"""The evaluator on logs with faults in them, and on bad command lines: what it skips,
what it notes, and that a refusal writes nothing.

The logs are real in-process runs, copied message by message into a new log with the
fault added (a malformed message, a forged state, a gap, a missing event).
"""

import json
import os
import types

import pytest

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import Event, Telemetry, WorldState, pack
from deploy.inproc import run_inproc
from recorder.evaluate.cli import build_parser, main
from recorder.evaluate.metric import evaluate_log, gap_periods, gap_ranges
from recorder.logfile.log import (
    BEYOND_RUN,
    CONFLICTING,
    FAR_AWAY,
    WRONG_AGENTS,
    LogReader,
    LogWriter,
    quarantine_topic,
    read_log,
)

RUN = "faults"
EFFORT = 0.2  # a short search: the tests compare scores, not their quality
STATE = keys.world_state(RUN)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A real 300-step run of 3 agents (three periods), its own messages (no viewing
    channels: each fault's log is a copy of it)."""
    path = tmp_path_factory.mktemp("base") / "base.mcap"
    run_inproc(RunConfig(run_id=RUN, n_agents=3, steps=300, seed=3), path, viewing=False)
    return path


@pytest.fixture(scope="module")
def clean(base):
    return [s.to_dict() for s in evaluate_log(read_log(base), effort=EFFORT).scores]


def rewrite(src, dst, keep=lambda m: True, extra=(), before=()):
    """Copy the log ``src`` to ``dst``: ``before`` first, the messages that ``keep``
    accepts, then ``extra`` (each (topic, log_time, payload))."""
    log = read_log(src)
    with LogWriter(dst, log.config) as out:
        for topic, t, data in before:
            out.write(topic, t, data)
        for m in log.messages:
            if not m.topic.endswith("/json") and keep(m):
                out.write(m.topic, m.log_time, m.data)
        for topic, t, data in extra:
            out.write(topic, t, data)
    return dst


def state_at(src, k):
    return next(s for s in read_log(src).states() if s.k == k)


def moved(state, dx=50.0):
    """The same state with every rover moved by dx."""
    return WorldState(
        k=state.k,
        t=state.t,
        pos=tuple((x + dx, y) for x, y in state.pos),
        psi=state.psi,
        alive=state.alive,
        last_cmd=state.last_cmd,
    )


def scores(path):
    evaluation = evaluate_log(read_log(path), effort=EFFORT)
    return [s.to_dict() for s in evaluation.scores], evaluation.notes


# --- bad messages are skipped and counted -------------------------------------------------


def test_malformed_messages_are_skipped_counted_and_noted(base, clean, tmp_path):
    garbage = [
        (STATE, 10, b"\xc1 not msgpack"),
        (STATE, 11, pack({"k": 3, "pos": "x"})),
        (keys.telemetry(RUN, 1), 12, pack({"k": -4, "tau": 0.1})),
        (keys.telemetry(RUN, 2), 13, b"\x93\x01\x02"),  # msgpack, not a map
        (keys.event(RUN), 14, pack({"kind": 5})),
    ]
    path = rewrite(base, tmp_path / "bad.mcap", extra=garbage)
    log = read_log(path)
    assert sum(n for r in log.rejected.values() for n in r.values()) == 5
    assert set(log.rejected) == {"state", "telemetry", "event"}
    got, notes = scores(path)
    assert got == clean  # nothing else changed
    assert any(n.startswith("5 bad messages skipped (event:") for n in notes), notes


def test_a_step_repeated_with_the_same_state_keeps_it(base, clean, tmp_path):
    again = state_at(base, 150)
    path = rewrite(base, tmp_path / "repeat.mcap", extra=[(STATE, 10**12, again.encode())])
    assert state_at(path, 150) == again
    assert read_log(path).rejected == {}
    assert scores(path)[0] == clean


def test_states_that_disagree_for_a_step_keep_none_and_say_so(base, clean, tmp_path):
    """The first one won, silently, before: now neither is trusted, the step is a gap."""
    late = moved(state_at(base, 150))
    path = rewrite(base, tmp_path / "conflict.mcap", extra=[(STATE, 10**12, late.encode())])
    log = read_log(path)
    assert 150 not in [s.k for s in log.states()]
    assert log.rejected == {"state": {CONFLICTING: 2}}
    got, notes = scores(path)
    assert [s["period"] for s in got] == [1, 3]  # period 2 holds step 150
    assert got == [clean[0], clean[2]]
    assert "2 bad messages skipped (state: conflicting 2)" in notes
    assert "gaps in the log (states missing): periods 2 (1 of 100) not scored" in notes


def test_the_quarantine_channel_is_never_read(base, clean, tmp_path):
    """A well-formed state that the recorder quarantined (a forger's) stays out."""
    forged = moved(state_at(base, 40), dx=500.0)
    record = {"key": STATE, "reason": "unsigned", "size": 0, "payload": forged.encode()}
    quarantine = quarantine_topic(RUN)
    path = rewrite(base, tmp_path / "q.mcap", before=[(quarantine, 0, pack(record))])
    got, notes = scores(path)
    assert got == clean
    assert "1 messages on the recorder's quarantine channel: not read" in notes


def test_states_that_cannot_be_the_runs_are_skipped(base, clean, tmp_path):
    two = WorldState(
        k=7, t=0.0, pos=((0.0, 0.0), (1.0, 1.0)), psi=(0.0, 0.0), alive=(True, True),
        last_cmd=(6, 6),
    )  # fmt: skip
    far = moved(state_at(base, 5))
    far = WorldState(far.k + 10**9, far.t, far.pos, far.psi, far.alive, far.last_cmd)
    away = moved(state_at(base, 150), dx=1e300)  # before the real one, which it would hide
    future = Telemetry(k=10**9, tau=0.5)
    extra = [(STATE, 1, two.encode()), (STATE, 2, far.encode()), (STATE, 3, away.encode())]
    extra.append((keys.telemetry(RUN, 0), 3, future.encode()))
    path = rewrite(base, tmp_path / "odd.mcap", before=extra)
    log = read_log(path)
    assert log.rejected["state"] == {BEYOND_RUN: 1, FAR_AWAY: 1, WRONG_AGENTS: 1}
    assert log.rejected["telemetry"] == {BEYOND_RUN: 1}
    assert scores(path)[0] == clean


def test_every_state_of_another_rover_count_exits_2_and_writes_nothing(base, tmp_path, capsys):
    def shrink(m):
        return m.topic != STATE

    states = []
    for s in read_log(base).states():
        two = WorldState(s.k, s.t, s.pos[:2], s.psi[:2], s.alive[:2], s.last_cmd[:2])
        states.append((STATE, s.k, two.encode()))
    path = rewrite(base, tmp_path / "two.mcap", keep=shrink, extra=states)
    out = tmp_path / "d.json"
    assert main([str(path), "--json", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "another number of rovers than the run's 3" in err, err
    assert not out.exists()


# --- how the run ended ---------------------------------------------------------------------


def events_of(path):
    return [e.kind for e in read_log(path).events()]


def test_a_run_without_run_end_is_noted(base, tmp_path):
    path = rewrite(
        base,
        tmp_path / "noend.mcap",
        keep=lambda m: m.topic != keys.event(RUN) or Event.decode(m.data).kind == "run-start",
    )
    assert "run-end" not in events_of(path)
    notes = evaluate_log(read_log(path), effort=EFFORT).notes
    assert any(n.startswith("no run-end event: the run did not finish") for n in notes), notes
    assert not any("no run-end" in n for n in evaluate_log(read_log(base), effort=EFFORT).notes)


@pytest.mark.parametrize("outcome", ["stopped", "recorder-lost", "all-agents-lost"])
def test_a_summary_that_says_stopped_or_failed_is_noted(base, tmp_path, outcome):
    summary = {"outcome": outcome, "steps": 300, "planned": 1000}
    event = Event(kind="run-summary", k=300, detail=json.dumps(summary))
    path = rewrite(base, tmp_path / "s.mcap", extra=[(keys.event(RUN), 10**12, event.encode())])
    notes = evaluate_log(read_log(path), effort=EFFORT).notes
    assert f"the run's summary says it ended {outcome!r}: 300 of 1000 steps" in notes, notes


def test_a_complete_summary_adds_no_note(base, tmp_path):
    event = Event(kind="run-summary", k=300, detail=json.dumps({"outcome": "complete"}))
    path = rewrite(base, tmp_path / "s.mcap", extra=[(keys.event(RUN), 10**12, event.encode())])
    assert evaluate_log(read_log(path), effort=EFFORT).notes == ()


def test_a_stopped_run_end_without_summary_is_noted(base, tmp_path):
    def no_end(m):  # nor the summary, which says more than run-end
        return m.topic != keys.event(RUN) or Event.decode(m.data).kind == "run-start"

    end = Event(kind="run-end", k=300, detail="lost [] (stopped)")
    path = rewrite(
        base, tmp_path / "st.mcap", keep=no_end, extra=[(keys.event(RUN), 10**12, end.encode())]
    )
    notes = evaluate_log(read_log(path), effort=EFFORT).notes
    assert "run-end says the run was stopped: 300 of 300 steps" in notes, notes


def test_a_restarted_recorder_is_noted(base, clean, tmp_path):
    segment = Event(kind="recorder-segment", k=150, detail="resumed")
    path = rewrite(base, tmp_path / "seg.mcap", extra=[(keys.event(RUN), 10**12, segment.encode())])
    got, notes = scores(path)
    assert got == clean
    assert "the recorder restarted 1 time(s): the log holds 2 segments" in notes, notes


# --- gaps ---------------------------------------------------------------------------------------


def test_a_period_with_a_gap_is_not_scored_and_noted(base, clean, tmp_path):
    """A restarted recorder lost steps 150..179: period 2 is left out, the rest as before."""

    def gap(m):
        return m.topic != STATE or not 150 <= WorldState.decode(m.data).k < 180

    path = rewrite(base, tmp_path / "gap.mcap", keep=gap)
    got, notes = scores(path)
    assert [s["period"] for s in got] == [1, 3]
    assert got == [clean[0], clean[2]]
    assert "gaps in the log (states missing): periods 2 (30 of 100) not scored" in notes, notes


def test_a_long_gap_is_one_range_of_periods(base, tmp_path):
    def gap(m):  # periods 1 and 2 lose steps 50..199, period 3 keeps all
        return m.topic != STATE or not 50 <= WorldState.decode(m.data).k < 200

    notes = scores(rewrite(base, tmp_path / "gap.mcap", keep=gap))[1]
    assert "gaps in the log (states missing): periods 1..2 (150 of 200) not scored" in notes


def test_gap_periods_tell_a_gap_from_the_logs_end():
    ks = [k for k in range(1001) if not 150 <= k < 180 and k != 420]
    assert gap_periods(ks, 100) == [(2, 30), (5, 1)]
    assert gap_periods(list(range(1001)), 100) == []  # period 11 holds one state: the end
    assert gap_periods(list(range(50, 120)), 100) == [(1, 50)]  # the recorder began late


@pytest.mark.parametrize("seed", range(30))
def test_gap_ranges_merge_gap_periods(seed):
    """The fast ranges against the slow per-period list (its reference), merged."""
    import numpy as np

    rng = np.random.default_rng(seed)
    period = int(rng.integers(1, 20))
    ks = np.flatnonzero(rng.random(int(rng.integers(1, 400))) < rng.random())
    merged: list[list[int]] = []
    for s, n in gap_periods(ks, period):
        if merged and merged[-1][1] == s - 1:
            merged[-1][1], merged[-1][2] = s, merged[-1][2] + n
        else:
            merged.append([s, s, n])
    assert gap_ranges(ks, period) == [tuple(r) for r in merged]


def test_gap_ranges_of_a_state_far_beyond_the_others_are_one_range():
    ks = [*range(300), 10**9]
    assert gap_ranges(ks, 100) == [(4, 10**7, 10**9 - 300)]


# --- the lazy reader ---------------------------------------------------------------------------


def test_the_log_can_be_streamed(base):
    reader = LogReader(base)
    assert reader.config.run_id == RUN
    stream = reader.messages()
    assert isinstance(stream, types.GeneratorType)
    first = next(stream)
    assert first == read_log(base).messages[0]
    states = list(LogReader(base).messages(topics={STATE}))
    assert [WorldState.decode(m.data).k for m in states] == list(range(301))
    assert not reader.truncated


# --- bad command lines and outputs: exit 2, one line, nothing written ------------------------


def check_refused(argv, capsys, *words):
    assert main([*map(str, argv), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("evaluate: error:") and err.count("\n") == 1, err
    for word in words:
        assert word in err, err


@pytest.mark.parametrize(
    "option,value,word",
    [
        ("--seed", "-1", ">= 0"),
        ("--seed", "x", "not an integer"),
        ("--resample", "33", "at most 32"),
        ("--effort", "nan", "finite"),
        ("--workers", "0", ">= 1"),
    ],
)
def test_bad_values_exit_2_with_one_line(base, capsys, option, value, word):
    with pytest.raises(SystemExit) as exit_info:
        main([str(base), option, value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and option in err and word in err, err


@pytest.mark.parametrize("name", ["d.txt", "d", "d.PNG.bak"])
def test_a_figure_must_be_png_pdf_or_svg(base, tmp_path, capsys, name):
    js = tmp_path / "d.json"
    check_refused([base, "--json", js, "--plot", tmp_path / name], capsys, ".png, .pdf, .svg")
    assert not js.exists()


def test_pdf_and_svg_figures(base, tmp_path):
    pdf, svg = tmp_path / "d.pdf", tmp_path / "t.svg"
    argv = [str(base), "--plot", str(pdf), "--trajectories", str(svg), "--effort", "0.1"]
    assert main([*argv, "--no-progress"]) == 0
    assert pdf.read_bytes()[:5] == b"%PDF-" and b"<svg" in svg.read_bytes()[:500]


def test_outputs_that_cannot_be_written_are_refused_before_scoring(base, tmp_path, capsys):
    before = base.read_bytes()
    check_refused([base, "--json", base], capsys, "input log", "never writes over")
    check_refused([base, "--csv", tmp_path], capsys, "is a directory")
    check_refused([base, "--json", tmp_path / "no" / "d.json"], capsys, "no such directory")
    check_refused([base, "--json", tmp_path / "a", "--csv", tmp_path / "a"], capsys, "same file")
    link = tmp_path / "link.mcap"
    os.link(base, link)
    check_refused([base, "--json", link], capsys, "input log")
    assert base.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.mcap"]


def test_a_later_output_failing_leaves_no_output(base, tmp_path, capsys):
    """The CSV's temporary cannot be made (its name is too long): the JSON, written
    first, is removed with it, and no temporary is left."""
    js = tmp_path / "d.json"
    long = tmp_path / ("x" * 250 + ".csv")
    check_refused([base, "--json", js, "--csv", long, "--effort", "0.1"], capsys, "cannot write")
    assert list(tmp_path.iterdir()) == []


def test_outputs_replace_old_ones_whole(base, tmp_path):
    js = tmp_path / "d.json"
    js.write_text("old")
    assert main([str(base), "--json", str(js), "--effort", "0.1", "--no-progress"]) == 0
    assert [r["period"] for r in json.loads(js.read_text())] == [1, 2, 3]
    assert oct(js.stat().st_mode & 0o777) != oct(0o600)  # the umask's mode, not mkstemp's
    assert [p.name for p in tmp_path.iterdir()] == ["d.json"]


# --- help and progress -------------------------------------------------------------------------


def test_every_option_gives_its_default():
    for action in build_parser()._actions:
        if action.option_strings and action.dest != "help":
            assert "default" in action.help, action.option_strings
    text = build_parser().format_help()
    for words in ("cells per period", "integer >= 0", "one per CPU", "shape units", "from 1 to"):
        assert words in " ".join(text.split()), words


def test_the_progress_bar_shows_the_number_of_periods(base, capsys):
    assert main([str(base), "--effort", "0.1"]) == 0
    err = capsys.readouterr().err
    assert "/3 [" in err, err
