"""Live viewing (recorder.view.live): a real WebSocket client (the ``websockets`` package,
subprotocol foxglove.sdk.v1) subscribes to /scene on a run's Foxglove server and decodes
the SceneUpdate messages with the schema the server advertises."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from foxglove_client import check_increasing, free_port, scenes

from agents.runconfig import RunConfig
from deploy import run_swarm
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log
from recorder.view.foxglove import SCENE_TOPIC
from recorder.view.live import LiveView, ViewError, check_view_port

RUN_SWARM = Path(__file__).resolve().parents[3] / "deploy" / "run_swarm.py"


def served(config, out, count, **kwargs):
    """The first ``count`` scenes a client got of a run of ``config`` served live, which
    is stopped (Ctrl-C, as a user would) once the client has them or has given up (60 s):
    a run as long as the client needs, on a fast machine or a busy one."""
    with LiveView(0) as live:
        connected, result = threading.Event(), {}
        client = threading.Thread(
            target=lambda: result.setdefault("got", scenes(live.url, count, 60, connected))
        )
        client.start()
        assert connected.wait(30), "the client did not connect"
        stopping = []

        def stop_when_served(*_message):
            if not stopping and not client.is_alive():
                stopping.append(True)
                os.kill(os.getpid(), signal.SIGINT)  # this process: run_inproc's flag

        summary = run_inproc(config, out, live=live, watch=stop_when_served, **kwargs)
        client.join(60)
    assert summary.interrupted, "the run ended before the client had its scenes"
    return result["got"]


def test_an_in_process_run_serves_its_scenes_live(tmp_path):
    config = RunConfig(run_id="live", n_agents=3, steps=10**6, method=2, beta="constant")
    got = served(config, tmp_path / "live.mcap", 5)
    assert len(got) == 5
    check_increasing(got, 3)
    # what was served is what the log holds, step for step
    logged = {m.log_time: m.data for m in read_log(tmp_path / "live.mcap").on(SCENE_TOPIC)}
    for log_time, k, scene in got:
        assert log_time == round(k * config.dt * 1e9)
        assert scene.SerializeToString() == logged[log_time]


def test_a_run_without_viewing_channels_in_its_log_still_serves_them_live(tmp_path):
    config = RunConfig(run_id="live", n_agents=3, steps=10**6)
    got = served(config, tmp_path / "live.mcap", 3, viewing=False)
    check_increasing(got, 3)
    assert len(got) == 3
    topics = {m.topic for m in read_log(tmp_path / "live.mcap").messages}
    assert not topics & {SCENE_TOPIC, "/events", "/metrics"} and topics


def test_a_busy_port_is_refused_before_anything_starts(tmp_path, capsys):
    with LiveView(0) as live:
        port = live.port
        with pytest.raises(ViewError, match=f"{live.port}"):
            check_view_port(live.port)
        with pytest.raises(ViewError, match=f"{live.port}"):
            LiveView(live.port)
        with pytest.raises(SystemExit) as exit_:
            run_swarm.main(["--agents", "3", "--steps", "10", "--no-progress",
                            "--out", str(tmp_path / "busy.mcap"), "--view", str(port)])  # fmt: skip
    assert exit_.value.code == 2
    assert f"--view: cannot serve on 127.0.0.1:{port}" in capsys.readouterr().err
    assert not (tmp_path / "busy.mcap").exists()


@pytest.mark.processes
def test_a_swarm_run_serves_its_scenes_live(tmp_path):
    port = free_port()
    out = tmp_path / "swarm.mcap"
    launcher = subprocess.Popen(
        [sys.executable, str(RUN_SWARM), "--agents", "3", "--clock", "realtime", "--rate", "20",
         "--steps", "100", "--no-progress", "--no-eval", "--out", str(out),
         "--view", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        got = scenes(f"ws://127.0.0.1:{port}", 20)
    finally:
        stdout, stderr = launcher.communicate(timeout=120)
    assert launcher.returncode == 0, stdout + stderr
    assert len(got) == 20, f"{len(got)} scenes\n{stdout}{stderr}"
    check_increasing(got, 3)
    assert len(list(read_log(out).on(SCENE_TOPIC))) == 101  # and the log has one a step
