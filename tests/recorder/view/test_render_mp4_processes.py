"""python -m recorder.render to MP4: imageio-ffmpeg's ffmpeg writes it, imageio reads it
back (frame count, size, the frames' content)."""

import signal
import subprocess
import sys
from pathlib import Path

import imageio.v2 as iio2
import numpy as np
import pytest
from conftest import DEADLINE, wait_for, with_sigint_ignored

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.view.render import HEIGHT_RATIO, Frames, frame_steps, main, read_scene

pytestmark = pytest.mark.processes  # ffmpeg runs as a child process


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("render-mp4") / "m1.mcap"
    run_inproc(RunConfig(run_id="mp4", n_agents=5, steps=200, seed=4), path)
    return path


def test_mp4_has_one_frame_per_shown_step_at_its_size(log, tmp_path, capsys):
    out = tmp_path / "run.mp4"
    args = [str(log), "--out", str(out), "--fps", "20", "--speed", "40", "--width", "480"]
    assert main([*args, "--no-progress", "--effort", "0.3"]) == 0
    assert f"wrote {out} (101 frames" in capsys.readouterr().out
    height = round(480 * HEIGHT_RATIO)
    with iio2.get_reader(out, format="FFMPEG") as reader:
        assert reader.get_meta_data()["fps"] == 20
        frames = np.stack([frame for frame in reader])  # list() asks len(): inf
    assert frames.shape == (101, height, 480, 3)
    # the video shows what the frames drew (H.264 is lossy: close, not equal)
    scene = read_scene(log, effort=0.3)
    steps = frame_steps(0, 200, 20, 40)
    drawn = Frames(scene, steps, width=480, trail=30)
    drawn.freeze_layout()
    for j in (0, 50, 100):
        drawn.draw(int(steps[j]))
        expected = np.asarray(drawn.rgba())[..., :3].astype(float)
        assert np.mean(np.abs(frames[j] - expected)) < 3.0, j
    assert np.mean(np.abs(frames[0].astype(float) - frames[100])) > 0.5  # the rovers moved


def test_mp4_odd_widths_become_even(log, tmp_path):
    out = tmp_path / "odd.mp4"
    assert main([str(log), "--out", str(out), "--width", "301", "--to", "10", "--no-progress"]) == 0
    with iio2.get_reader(out, format="FFMPEG") as reader:
        assert reader.get_meta_data()["size"] == (300, 240)  # 301 px rounded to even
        assert sum(1 for _frame in reader) == 11


def test_ctrl_c_leaves_nothing_and_exits_130(log, tmp_path):
    """SIGINT mid-video (ffmpeg running): exit 130, no output, no temporary, no ffmpeg left."""
    out = tmp_path / "stopped.mp4"
    render = subprocess.Popen(
        with_sigint_ignored([sys.executable, "-m", "recorder.render", str(log), "--out",
                             str(out), "--speed", "2", "--width", "240"]),
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        # the progress bar on stderr: frames are being written
        wait_for(lambda: render.stderr.read(1) == "%" or render.poll() is not None, "progress")
        assert render.poll() is None, "the render ended before it could be stopped"
        children = Path(f"/proc/{render.pid}/task/{render.pid}/children").read_text().split()
        render.send_signal(signal.SIGINT)
        assert render.wait(timeout=DEADLINE) == 130
    finally:
        if render.poll() is None:
            render.kill()
            render.wait()
    assert "interrupted; nothing written" in render.stderr.read()
    assert list(tmp_path.iterdir()) == []
    assert children and not any(Path(f"/proc/{pid}").exists() for pid in children)
