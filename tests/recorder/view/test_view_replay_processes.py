"""recorder.replay --view: the replayed record's viewing channels on a Foxglove server.

The replay waits for a subscriber: a Foxglove client subscribed to /scene is one. What it
serves is made anew from the record channels, so it is what the recorder logged."""

from __future__ import annotations

import subprocess
import sys

import pytest
from foxglove_client import check_increasing, free_port, scenes

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log
from recorder.view.foxglove import SCENE_TOPIC

pytestmark = pytest.mark.processes


def test_a_replay_serves_the_scenes_the_log_holds(tmp_path):
    config = RunConfig(run_id="rv", n_agents=3, steps=150, method=2, beta="constant")
    path = tmp_path / "run.mcap"
    run_inproc(config, path)
    port = free_port()
    replay = subprocess.Popen(
        [sys.executable, "-m", "recorder.replay", str(path), "--speed", "0", "--quiet",
         "--listen", f"tcp/127.0.0.1:{free_port()}", "--view", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        got = scenes(f"ws://127.0.0.1:{port}", config.steps + 1, timeout=60)
    except BaseException:  # a replay that waits for a subscriber would wait for ever
        replay.kill()
        replay.communicate()
        raise
    _, stderr = replay.communicate(timeout=60)
    assert replay.returncode == 0, stderr
    assert f"serving /scene, /events and /metrics on ws://127.0.0.1:{port}" in stderr
    check_increasing(got, 3)
    logged = [(m.log_time, m.data) for m in read_log(path).on(SCENE_TOPIC)]
    served = [(t, scene.SerializeToString()) for t, _, scene in got]
    assert set(served) <= set(logged)  # at --speed 0, at most LIVE_SCENE_HZ a second
    assert served[0] == logged[0] and served[-1] == logged[-1]  # the first and the last
