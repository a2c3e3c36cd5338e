import json
import math
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from agents.phase import initial_phase
from agents.runconfig import RunConfig
from agents.shapes import builtin_shape
from bus import keys
from bus.links import LinkTable
from bus.messages import Command, Event, Sensor, WorldState
from deploy.inproc import run_inproc
from deploy.run_swarm import main as run_swarm_main
from recorder.logfile.log import read_log
from world.model import WorldModel, draw_frames, initial_positions


def run(tmp_path, name="run.mcap", model=None, viewing=False, **kwargs):
    """The log of a run (by default without the viewing channels: the tests of the
    trajectory read the run's own messages)."""
    cfg = RunConfig(run_id="t", **kwargs)
    run_inproc(cfg, tmp_path / name, model=model, viewing=viewing)
    return read_log(tmp_path / name)


def test_method1_first_steps_match_a_hand_computation(tmp_path):
    log = run(tmp_path, n_agents=3, method=1, steps=3, seed=1)
    _, pos = log.positions()
    shape = builtin_shape("fourier1")
    x = initial_positions(3)
    for k in range(3):
        x_next = np.empty_like(x)
        for i in range(3):
            tau = (initial_phase(i, 3) + k * 0.01) % 1.0
            terms = tau + 1 / 3 - 0.01 * np.arange(1, 34)
            ideal = x[(i + 1) % 3] - shape.tangents(terms).sum(axis=0)
            x_next[i] = x[i] + shape.tangents(np.array([tau]))[0] + 0.01 * (ideal - x[i])
        assert np.allclose(pos[k + 1], x_next, rtol=0, atol=1e-10)
        x = x_next


def test_tau_of_the_predecessor_leads_by_one_over_n(tmp_path):
    log = run(tmp_path, n_agents=5, method=2, beta="achievement-decrease", steps=400)
    ks, _ = log.positions()
    tau = log.phases(ks[:-1])
    lead = (tau[:, [1, 2, 3, 4, 0]] - tau - 1 / 5) % 1.0
    assert np.all(np.minimum(lead, 1 - lead) < 1e-9)
    assert np.allclose(tau[1:, 0], (tau[:-1, 0] + 0.01) % 1.0, atol=1e-9)


def point_to_polyline(points, line):
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(
        np.einsum("pij,ij->pi", points[:, None, :] - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1
    )
    nearest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


def test_method1_forms_the_shape_on_a_periodic_orbit(tmp_path):
    log = run(
        tmp_path,
        n_agents=3,
        method=1,
        shape={"kind": "builtin", "name": "fourier1"},
        steps=1000,
        seed=1,
    )
    _, pos = log.positions()
    P = 100
    last = pos[-P - 1 : -1]
    size = np.hypot(*np.ptp(last.reshape(-1, 2), axis=0))
    assert 300 < size < 1000  # gamma enlarged about 1 / eta times
    for i in range(3):
        predecessor = pos[-P - 1 - P // 2 : -1, (i + 1) % 3]
        assert point_to_polyline(last[:, i], predecessor).max() < 0.01 * size
    assert np.abs(last - pos[-2 * P - 1 : -P - 1]).max() < 1e-4 * size


def rotate(v, a):
    c, s = math.cos(a), math.sin(a)
    return v @ np.array([[c, s], [-s, c]])


@pytest.mark.parametrize("beta", ["constant", "achievement-increase"])
def test_method2_is_rotation_equivariant(tmp_path, beta):
    cfg = dict(n_agents=4, method=2, beta=beta, steps=300, seed=3)
    psi = draw_frames(4, seed=3)
    angle = 0.8
    base = run(
        tmp_path, "a.mcap", model=WorldModel(initial_positions(4), psi, with_heading=False), **cfg
    )
    turned = run(
        tmp_path,
        "b.mcap",
        model=WorldModel(rotate(initial_positions(4), angle), psi + angle, with_heading=False),
        **cfg,
    )
    _, a = base.positions()
    _, b = turned.positions()
    size = np.ptp(a.reshape(-1, 2), axis=0).max()
    assert np.abs(rotate(a, angle) - b).max() < 1e-9 * size
    assert [t.get("rotated") for t in base.telemetry(0)] == [
        t.get("rotated") for t in turned.telemetry(0)
    ]


def test_method1_path_does_not_depend_on_the_body_frames(tmp_path):
    _, a = run(tmp_path, "a.mcap", n_agents=3, method=1, steps=300, frame_spread=0.0).positions()
    _, b = run(tmp_path, "b.mcap", n_agents=3, method=1, steps=300, seed=8).positions()
    size = np.ptp(a.reshape(-1, 2), axis=0).max()
    assert np.abs(a - b).max() < 1e-9 * size


def test_same_seed_gives_a_bit_identical_log(tmp_path):
    cfg = RunConfig(run_id="same", n_agents=4, method=2, beta="constant", steps=300, seed=11)
    run_inproc(cfg, tmp_path / "a.mcap")
    run_inproc(cfg, tmp_path / "b.mcap")
    run_inproc(cfg.replace(seed=12), tmp_path / "c.mcap")
    a, b, c = ((tmp_path / f"{n}.mcap").read_bytes() for n in "abc")
    assert a == b
    assert a != c


def test_log_layout_follows_the_spec(tmp_path):
    log = run(tmp_path, n_agents=3, method=1, steps=10, viewing=True)
    topics = {m.topic for m in log.messages}
    expected = {
        keys.world_state("t"),
        keys.world_run("t"),
        keys.event("t"),
        "/scene",  # the viewing channels (recorder.view.foxglove)
        "/events",
        "/metrics",
    }
    for i in range(3):
        expected |= {keys.sensor("t", i), keys.cmd("t", i), keys.telemetry("t", i)}
    assert topics == expected
    assert len(log.states()) == 11
    sensors = [Sensor.decode(m.data) for m in log.on(keys.sensor("t", 0))]
    assert [s.k for s in sensors] == list(range(10))
    assert sensors[0].rel_prev is None and sensors[1].rel_prev is not None
    assert sensors[0].heading is not None and sensors[0].phase0 == initial_phase(0, 3)
    assert [Command.decode(m.data).k for m in log.on(keys.cmd("t", 2))] == list(range(10))
    assert log.config.n_agents == 3 and log.config.run_id == "t"
    (published,) = log.on(keys.world_run("t"))  # the configuration as the world publishes it
    assert published.log_time == 0 and RunConfig.decode(published.data) == log.config


RUN_SWARM = Path(__file__).resolve().parents[2] / "deploy" / "run_swarm.py"


def cli(*args, cwd):
    return subprocess.run(
        [sys.executable, str(RUN_SWARM), *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=120,
    )


@pytest.mark.processes
def test_cli_writes_the_log_of_section_4(tmp_path):
    out = tmp_path / "x.mcap"
    result = cli(
        "--inproc",
        "--agents",
        "3",
        "--shape",
        "fourier1",
        "--method",
        "1",
        "--steps",
        "1000",
        "--seed",
        "1",
        "--out",
        str(out),
        "--no-progress",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    assert str(out) in result.stdout
    log = read_log(out)
    assert len(log.states()) == 1001 and log.config.seed == 1


@pytest.mark.processes
def test_cli_default_output_goes_under_runs(tmp_path):
    result = cli("--inproc", "--steps", "20", "--no-progress", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    logs = list((tmp_path / "runs").glob("*.mcap"))
    assert len(logs) == 1 and str(logs[0].relative_to(tmp_path)) in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--agents", "1"], "n_agents"),
        (["--agents", "three"], "invalid int"),
        (["--eta", "0"], "eta"),
        (["--eta", "nan"], "finite"),
        (["--alpha", "-1"], "alpha"),
        (["--shape", "hexagon"], "neither a built-in"),
        (["--method", "3"], "invalid choice"),
        (["--beta", "often"], "invalid choice"),
        (["--steps", "0"], "steps"),
        (["--frame-spread", "4"], "frame_spread"),
        (["--seed", "-2"], "seed"),
    ],
)
def test_cli_bad_values_exit_2_before_anything_starts(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        run_swarm_main(["--inproc", *args])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def events(log):
    return [Event.decode(m.data) for m in log.on(keys.event("t"))]


def test_the_log_ends_with_the_run_summary_and_its_link_counts(tmp_path):
    links = LinkTable.from_options(3, latency=0.07, jitter=0.05, dropout=0.3).to_wire()
    cfg = RunConfig(run_id="t", n_agents=3, steps=200, seed=3, links=links)
    summary = run_inproc(cfg, tmp_path / "a.mcap")
    log = read_log(tmp_path / "a.mcap")
    kinds = [e.kind for e in events(log)]
    assert kinds == ["run-start", "run-summary", "run-end"]
    logged = json.loads(events(log)[1].detail)
    assert logged["outcome"] == "complete" and logged["steps"] == 200 and logged["moved"]
    assert logged["run_seconds"] is None  # wall-clock figures stay out of the log
    assert {k: v for k, v in summary.summary.items() if k not in ("run_seconds", "step_ms")} == {
        k: v for k, v in logged.items() if k != "run_seconds"
    }
    assert not summary.interrupted and summary.summary["step_ms"]["max"] > 0
    down, up = logged["links"]["down"], logged["links"]["up"]
    assert down["sent"] == 600 and 120 < down["dropped"] < 240
    assert down["delayed"] > 0 and down["merged"] > 0
    # every reading sent is dropped, delivered, merged, or still on its way at the end
    assert down["sent"] - 3 * 4 <= down["dropped"] + down["delivered"] + down["merged"] <= 600
    assert up["sent"] == down["delivered"]  # each delivered reading was answered once
    sensors = sum(1 for i in range(3) for _ in log.on(keys.sensor("t", i)))
    assert sensors == down["delivered"]


def test_ctrl_c_ends_the_log_cleanly_and_marks_the_summary(tmp_path):
    cfg = RunConfig(run_id="t", n_agents=3, steps=10**7)
    before = signal.getsignal(signal.SIGINT)  # Python's, or SIG_IGN in a background job
    state = keys.world_state("t")
    sent: list[threading.Timer] = []

    def ctrl_c_after_step_100(topic, _log_time, data):  # from another thread, at any moment
        if topic == state and not sent and WorldState.decode(data).k == 100:
            sent.append(threading.Timer(0.0, os.kill, (os.getpid(), signal.SIGINT)))
            sent[0].start()

    summary = run_inproc(cfg, tmp_path / "a.mcap", watch=ctrl_c_after_step_100)
    sent[0].join()
    assert summary.interrupted and 100 <= summary.steps < 10**7
    assert summary.summary["outcome"] == "stopped"
    log = read_log(tmp_path / "a.mcap")
    assert len(log.states()) == summary.steps + 1
    assert log.states()[-1].k == summary.steps
    last = events(log)
    assert [e.kind for e in last[-2:]] == ["run-summary", "run-end"]
    assert last[-1].detail.endswith("(stopped)")
    assert json.loads(last[-2].detail)["outcome"] == "stopped"
    assert signal.getsignal(signal.SIGINT) is before  # given back


def test_a_latency_far_beyond_the_run_neither_crashes_nor_moves_a_rover(tmp_path):
    links = LinkTable.from_options(3, latency=1e6).to_wire()
    cfg = RunConfig(run_id="t", n_agents=3, steps=30, links=links)
    summary = run_inproc(cfg, tmp_path / "a.mcap")
    assert summary.summary["moved"] is False and summary.agent_steps == 0
    assert summary.summary["links"]["down"]["delayed"] == 90
    _, pos = read_log(tmp_path / "a.mcap").positions()
    assert np.array_equal(pos[0], pos[-1])
