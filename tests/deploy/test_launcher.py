"""The launcher's command line, in this process: options, run ids, logs never overwritten,
--write-config, and the end-of-run summary (no OS processes: --inproc and pure code)."""

import json
import signal
import threading

import pytest
from launcher_run import run

from agents.runconfig import RunConfig
from bus.links import LinkTable
from deploy import run_swarm
from deploy.runid import MAX_RUN_ID, RunIdError, default_run_id, reserve, reserve_default
from deploy.summary import (
    RunReport,
    Scores,
    convergence_note,
    hindrances,
    links_line,
    outcome,
    parse_drop_detail,
    rejected_line,
    tick_line,
)
from deploy.swarm import why_it_died
from recorder.logfile.log import read_log


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def written(path):
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


BIG_SHAPE = '{"points": [[0, 0], [1e308, 0], [0, 1e308], [0, 0]]}'


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--ready-timeout", "0"], "--ready-timeout"),
        (["--ready-timeout", "nan"], "--ready-timeout"),
        (["--ready-timeout", "1e9"], "--ready-timeout"),
        (["--run-id", "x" * (MAX_RUN_ID + 1)], "--run-id"),
        (["--run-id", "a/b"], "--run-id"),
        (["--run-id", "a b"], "--run-id"),
        (["--run-id", ".."], "--run-id"),
        (["--agents", "201"], "--agents"),
        (["--inproc", "--agents", "10001"], "--agents"),
        (["--latency", "1e308"], "latency"),
        (["--jitter", "1e300"], "jitter"),
        (["--seed", str(2**64)], "--seed"),
        (["--steps", "1000000001"], "--steps"),
        (["--eta", "1e-300"], "--eta"),
        (["--alpha", "5"], "--alpha"),
        (["--alpha", "inf"], "alpha"),
        (["--dt", "1e308"], "--dt"),
        (["--clock", "realtime", "--rate", "1e-300"], "--rate"),
        (["--rate", "inf"], "--rate"),
        (["--cmd-timeout", "1e308"], "--cmd-timeout"),
        (["--step-timeout", "1e308"], "--step-timeout"),
        (["--restart", "world"], "--restart"),
        (["--record", "cmd,agent_token"], "--record"),
        (["--record", ","], "--record"),
        (["--plot", "d.gif"], "--plot"),
        (["--plot", "d.png", "--no-eval"], "--plot"),
        (["--plot", "/nonexistent/d.png"], "--plot /nonexistent/d.png: no such folder"),
        (["--plot", "afile/d.png"], "no such folder"),
        (["--write-config", "afile/run.json"], "not a writable folder"),
        (["--inproc", "--record", "cmd"], "--record"),
        (["--inproc", "--restart", "agents"], "--restart"),
        (["--inproc", "--endpoint", "tcp/127.0.0.1:7447"], "--endpoint"),
        (["--inproc", "--clock", "realtime"], "lockstep only"),
        (["--shape", "big.json"], "big.json"),
        (["--out", "."], "is a folder"),
        (["--out", "afile/x.mcap"], "not a writable folder"),
        (["--out", "old.mcap"], "exists"),
        (["--out", "x.logs"], "--out"),
        (["--write-config", "old.mcap"], "exists"),
    ],
)
def test_a_bad_option_exits_2_with_one_line_and_writes_nothing(here, capsys, args, message):
    (here / "big.json").write_text(BIG_SHAPE)
    (here / "afile").write_text("")
    (here / "old.mcap").write_bytes(b"keep")
    before = written(here)
    code, out, err = run(args, capsys)
    assert code == 2, (out, err)
    assert len(err.splitlines()) == 1 and message in err, err
    assert written(here) == before
    assert (here / "old.mcap").read_bytes() == b"keep"


def test_a_seed_sweep_leaves_one_log_per_run(here, capsys):
    for seed in range(5):
        code, out, err = run(
            ["--inproc", "--seed", str(seed), "--steps", "20", "--no-progress", "--no-eval"],
            capsys,
        )
        assert code == 0, err
    logs = sorted((here / "runs").glob("*.mcap"))
    assert len(logs) == 5
    assert sorted(read_log(p).config.seed for p in logs) == list(range(5))
    for p in logs:  # each run's configuration beside its log
        assert RunConfig.from_file(p.with_suffix(".logs") / "run.json") == read_log(p).config


def test_default_run_ids_hold_the_settings_and_differ_within_a_millisecond():
    ids = {default_run_id(2, 30, "shapes/my curve.csv", 7, now=1.0e9 + 0.25) for _ in range(50)}
    assert len(ids) > 40  # a random suffix: 16 bits
    one = next(iter(ids))
    assert "-m2-n30-my_curve-s7-" in one and ".250-" in one and len(one) <= MAX_RUN_ID


def test_a_log_folder_is_reserved_by_one_launcher_only(tmp_path):
    out = tmp_path / "runs" / "same.mcap"
    wins, losses = [], []
    barrier = threading.Barrier(8)

    def attempt():
        barrier.wait()
        try:
            wins.append(reserve(out))
        except RunIdError:
            losses.append(1)

    threads = [threading.Thread(target=attempt) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wins) == 1 and len(losses) == 7
    ids = iter(["same", "same", "other"])
    run_id, log, folder = reserve_default(tmp_path / "runs", lambda: next(ids))
    assert run_id == "other" and folder.is_dir() and log.name == "other.mcap"


def test_an_existing_out_is_refused_and_force_writes_over_it(here, capsys):
    args = ["--inproc", "--steps", "20", "--no-progress", "--no-eval", "--out", "x.mcap"]
    assert run(args, capsys)[0] == 0
    first = (here / "x.mcap").read_bytes()
    code, _, err = run([*args, "--seed", "3"], capsys)
    assert code == 2 and "x.mcap exists" in err
    assert (here / "x.mcap").read_bytes() == first
    (here / "x.mcap").unlink()  # the log gone, its folder still there: still refused
    code, _, err = run([*args, "--seed", "3"], capsys)
    assert code == 2 and "x.logs" in err
    code, out, err = run([*args, "--seed", "3", "--force"], capsys)
    assert code == 0, err
    assert read_log(here / "x.mcap").config.seed == 3


def test_a_run_id_used_before_is_refused(here, capsys):
    args = ["--inproc", "--steps", "20", "--no-progress", "--no-eval", "--run-id", "r1"]
    assert run(args, capsys)[0] == 0
    code, _, err = run(args, capsys)
    assert code == 2 and "--run-id: runs/r1.mcap exists" in err


def test_write_config_writes_the_nodes_config_and_nothing_else(here, capsys):
    code, out, err = run(["--agents", "5", "--method", "2", "--write-config", "run.json"], capsys)
    assert code == 0, err
    config = RunConfig.from_file(here / "run.json")
    assert config.n_agents == 5 and config.method == 2 and config.run_id in out
    assert written(here) == ["run.json"]
    assert run(["--write-config", "run.json"], capsys)[0] == 2
    assert run(["--write-config", "run.json", "--agents", "4", "--force"], capsys)[0] == 0
    assert RunConfig.from_file(here / "run.json").n_agents == 4


def test_help_gives_every_default_from_the_run_config(capsys):
    with pytest.raises(SystemExit):
        run_swarm.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for piece in (
        "(default 0.01 laps per step)",  # eta
        "(default 0.01 per step)",  # alpha
        "(default 1000 steps)",
        "(default 20.0 Hz)",
        "(default 1.0 s)",  # step timeout
        "(default 0.5 s)",  # cmd timeout
        "(default 0.05 s)",  # dt
        "(default 30 s, or 0.25 s an agent",  # ready timeout
        "(default lockstep)",
        "(default matched)",
        "(default pi rad)",
    ):
        assert piece in text, piece


def test_inproc_summary_shows_d_of_the_first_and_last_periods(here, capsys):
    code, out, err = run(
        ["--inproc", "--alpha", "0.1", "--steps", "400", "--no-progress", "--plot", "d.png"],
        capsys,
    )
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("done: 3 agents, 400/400 steps")
    d_line = next(line for line in lines if line.startswith("d(s): period 1: "))
    assert "period 4: " in d_line
    assert (here / "d.png").stat().st_size > 1000
    assert "d(s): scoring every period for the figure" in err  # said before it scores


def report(**world):
    return RunReport(n_agents=3, planned=100, log="x.mcap", world=world, world_status=0)


def test_outcomes_and_exit_statuses():
    done = {"outcome": "complete", "steps": 100, "moved": True, "lost": []}
    assert outcome(report(**done)).status == 0
    assert outcome(report(**{**done, "moved": False})).status == 1
    assert outcome(report(**{**done, "lost": [0, 1, 2]})).status == 1
    for kind in ("all-agents-lost", "recorder-lost", "not-ready"):
        assert outcome(report(**{**done, "outcome": kind})).status == 1
    interrupted = report(**done)
    interrupted.signal = signal.SIGINT
    assert outcome(interrupted).status == 130
    interrupted.signal = signal.SIGTERM
    assert outcome(interrupted).status == 143
    died = RunReport(n_agents=3, planned=100, log="x", world=None, world_status=-9)
    assert outcome(died).status == 1 and "SIGKILL" in outcome(died).headline
    cut = report(**done)
    cut.log_complete = False
    assert outcome(cut).status == 1 and "incomplete" in outcome(cut).headline
    failed = report(**done)
    failed.failure = "the recorder died"
    assert outcome(failed).headline == "failed: the recorder died"


def scores(*ds, alpha=0.01):
    return Scores(tuple(enumerate(ds, 1)), extent=500.0, alpha=alpha, steps=1000, period_steps=100)


def test_convergence_notes():
    assert "--alpha 0.1" in convergence_note(scores(141.0, 120.0, 100.0))  # 20 % of 500
    assert "--alpha" not in convergence_note(scores(141.0, 120.0, 100.0, alpha=0.1))
    assert "still forming" in convergence_note(scores(141.0, 20.0, 15.0))
    assert convergence_note(scores(60.0, 10.8, 10.7)) is None


@pytest.mark.parametrize(
    ("links", "max_range", "cause"),
    [
        (LinkTable.from_options(3, dropout=0.5), None, "dropout"),
        (LinkTable.from_options(3, latency=0.2), None, "latency"),
        (None, 30.0, "--max-range 30"),
    ],
)
def test_no_alpha_or_steps_hint_where_links_or_range_are_the_cause(links, max_range, cause):
    config = RunConfig(run_id="t", n_agents=3, links=links and links.to_wire(), max_range=max_range)
    note = convergence_note(scores(141.0, 120.0, 100.0), hindrances(config))
    assert note.startswith("not formed") and cause in note, note
    assert "--alpha" not in note and "--steps" not in note, note
    assert hindrances(RunConfig(run_id="t", n_agents=3)) == ()


def test_the_links_line_names_the_lossy_agents():
    per = {
        str(i): {"down": {"dropped": d}, "up": {"dropped": u}}
        for i, (d, u) in enumerate([(0, 0), (3, 0), (151, 149)])
    }
    total = {"sent": 300, "dropped": 154, "delayed": 0, "merged": 0}
    line = links_line({"links": {"down": total, "up": total, "per_agent": per}})
    assert line.endswith("dropped by agent (down/up): 2: 151/149, 1: 3/0"), line
    ideal = {"sent": 30, "dropped": 0, "delayed": 0, "merged": 0}
    assert links_line({"links": {"down": ideal, "up": ideal}}).startswith("links: ideal")


def test_drop_counts_and_lines():
    assert parse_drop_detail("decode: 3, stale: 2") == {"decode": 3, "stale": 2}
    assert parse_drop_detail(json.dumps({"cmd": {"decode": 4}})) == {"cmd/decode": 4}
    world = {"rejected": {"cmd": {"non-finite": 2}}}
    line = rejected_line(world, {"agents": {"decode": 1}, "recorder": {}})
    assert line == "rejected messages: world cmd/non-finite 2; agents decode 1"
    assert rejected_line({}, {}) == "rejected messages: none"
    ticks = {"rate_hz": 19.9, "p50_ms": 50.0, "p99_ms": 51.0, "max_ms": 60.0, "overruns": 2}
    assert "19.90 Hz achieved" in tick_line({"ticks": ticks}) and "2 overruns" in tick_line(
        {"ticks": ticks}
    )


def test_a_dead_node_is_named_with_its_last_line(tmp_path):
    log = tmp_path / "world.log"
    log.write_text(
        "01:03:12 world: cannot open a zenoh session (peer, listen tcp/127.0.0.1:59607): Can "
        "not create a new TCP listener bound to tcp/127.0.0.1:59607#so_rcvbuf=4194304: "
        "[127.0.0.1:59607: Address already in use (os error 98)]\n"
    )
    assert why_it_died(log) == (
        ": cannot listen on tcp/127.0.0.1:59607: address in use (another world or program there)"
    )
    log.write_text("01:00:00 agent-2: refused: another run's configuration (alpha)\n--- x ---\n")
    assert why_it_died(log) == ": refused: another run's configuration (alpha)"
    assert why_it_died(tmp_path / "none.log") == ""
