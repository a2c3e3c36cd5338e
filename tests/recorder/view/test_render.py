"""python -m recorder.render on real logs: GIFs and stills, their frames and sizes, the
blitted frames against full redraws, and its option errors (the MP4 writer, which starts
ffmpeg, is tested in test_render_mp4_processes.py)."""

import dataclasses
import hashlib

import imageio.v3 as iio
import numpy as np
import pytest
from conftest import assert_inside_and_apart
from PIL import Image

from agents.runconfig import RunConfig
from bus import keys
from bus.messages import WorldState
from deploy.inproc import run_inproc
from recorder.evaluate.metric import PeriodScore
from recorder.evaluate.similarity import Similarity
from recorder.logfile.log import LogReader, LogWriter
from recorder.view.render import (
    DEFAULT_SECONDS,
    HEIGHT_RATIO,
    LOST_COLOUR,
    MAX_FRAMES,
    Frames,
    default_speed,
    fit_for_step,
    frame_count,
    frame_steps,
    main,
    read_scene,
)

STEPS = 250  # two complete periods of 100 steps and half of a third
SHORT = 40  # under a period


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    path = tmp_path_factory.mktemp("render") / "m2.mcap"
    config = RunConfig(
        run_id="render", n_agents=3, method=2, beta="achievement-decrease", steps=STEPS, seed=2
    )
    run_inproc(config, path, viewing=False)  # render reads the run's own messages
    return path


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A run shorter than a period (no fit, no shape): 41 states."""
    path = tmp_path_factory.mktemp("render") / "short.mcap"
    run_inproc(RunConfig(run_id="short", n_agents=3, steps=SHORT, seed=1), path, viewing=False)
    return path


@pytest.fixture(scope="module")
def scene(log):
    return read_scene(log, effort=0.3)


def sha(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_frame_steps_one_step_a_frame_skips_and_repeats():
    assert list(frame_steps(0, 5, 20, 20)) == [0, 1, 2, 3, 4, 5]
    assert list(frame_steps(10, 250, 10, 50)) == list(range(10, 251, 5))
    assert list(frame_steps(0, 2, 20, 10)) == [0, 0, 1, 1, 2]  # slow motion repeats
    assert len(frame_steps(0, 1000, 20, 20)) == 1001


def test_a_video_shows_the_whole_run_in_about_20_s_by_default():
    for steps in (2000, 20_000, 10**9):
        speed = default_speed(0, steps, 20)
        seconds = frame_count(0, steps, 20, speed) / 20
        assert DEFAULT_SECONDS <= seconds <= DEFAULT_SECONDS + 0.1, (steps, seconds)
    assert default_speed(0, 200, 20) == 20  # a short run: one step a frame (10 s), no repeats
    assert default_speed(100, 2100, 10) == 100  # the steps shown, --from to --to


def test_the_default_every_step_and_the_frame_bound(short, tmp_path, capsys):
    """40 steps at 1 fps: 20 s of video (21 frames) by default; --every-step is 41."""
    out = tmp_path / "run.gif"
    args = [str(short), "--out", str(out), "--fps", "1", "--width", "240", "--no-progress"]
    assert main([*args, "--effort", "0.3"]) == 0
    assert f"wrote {out} (21 frames, steps 0 to 40, 21.0 s)" in capsys.readouterr().out
    assert main([*args, "--effort", "0.3", "--every-step", "--force"]) == 0
    assert "(41 frames, steps 0 to 40, 41.0 s)" in capsys.readouterr().out
    assert main([*args, "--every-step", "--speed", "5", "--force"]) == 2
    assert "give one of them" in capsys.readouterr().err
    assert main([*args, "--speed", "0.001", "--fps", "50", "--force"]) == 2
    assert f"more than {MAX_FRAMES}" in capsys.readouterr().err


def _score(period, k0, e):
    return PeriodScore(period, k0, k0 + 99, 1.0, Similarity(e, 0.0, 0.0, 0.0), (0,), ())


def test_fit_for_step_current_then_last_before_then_first():
    first, third = _score(2, 100, 2.0), _score(4, 300, 4.0)
    unscored = PeriodScore(3, 200, 299, None, None, (), (0,))
    scores = (first, unscored, third)
    assert fit_for_step(scores, 0) is first  # before the first scored period
    assert fit_for_step(scores, 150) is first
    assert fit_for_step(scores, 250) is first  # period 3 is not scored: the one before
    assert fit_for_step(scores, 300) is third
    assert fit_for_step(scores, 1000) is third  # past the last complete period
    assert fit_for_step((unscored,), 10) is None


def test_gif_has_one_frame_per_shown_step_at_its_size(log, tmp_path, capsys):
    out = tmp_path / "run.gif"
    args = [str(log), "--out", str(out), "--fps", "10", "--speed", "100", "--width", "320"]
    assert main([*args, "--no-progress", "--effort", "0.3"]) == 0
    assert f"wrote {out} (26 frames" in capsys.readouterr().out
    frames = iio.imread(out, index=None)
    assert frames.shape[:3] == (26, round(320 * HEIGHT_RATIO), 320)
    with Image.open(out) as gif:
        assert gif.info["duration"] == 100  # ms, 10 fps
        assert gif.info["loop"] == 0
    # the rovers move: the frames are not all one picture
    assert len({hashlib.sha256(f.tobytes()).digest() for f in frames}) > 20


def test_from_to_and_slow_motion(log, tmp_path):
    out = tmp_path / "part.gif"
    args = [str(log), "--out", str(out), "--fps", "20", "--speed", "10", "--width", "240"]
    assert main([*args, "--from", "100", "--to", "110", "--no-progress", "--effort", "0.3"]) == 0
    # 21 frames, 10 steps at half a step a frame: Pillow merges each repeated frame into
    # the one before (one GIF frame of twice the time)
    with Image.open(out) as gif:
        durations = []
        for j in range(gif.n_frames):
            gif.seek(j)
            durations.append(gif.info["duration"])
    assert durations == [100] * 10 + [50]


def test_still_has_its_size_and_the_rovers_in_their_colours(log, scene, tmp_path):
    out = tmp_path / "k.png"
    args = ["--step", "200", "--out", str(out), "--width", "640", "--effort", "0.3"]
    assert main([str(log), *args]) == 0
    image = iio.imread(out)
    assert image.shape[:2] == (512, 640)
    # each rover's dot is drawn at its position in its agent's colour (the same layout
    # drawn again gives the pixel of each position)
    frames = Frames(scene, np.array([200]), width=640, trail=30)
    frames.freeze_layout()
    row = scene.row(200)
    for i, (x, y) in enumerate(scene.positions[row]):
        px, py = frames.ax.transData.transform((x, y))
        pixel = image[int(round(512 - py)), int(round(px)), :3].astype(int)
        assert np.abs(pixel - np.round(frames.colours[i, :3] * 255)).max() <= 8, i


def test_blitted_frames_equal_full_redraws(scene):
    steps = frame_steps(0, STEPS, 20, 20)
    blitted = Frames(scene, steps, width=240, trail=30)
    drawn = Frames(scene, steps, width=240, trail=30)
    blitted.freeze_layout()
    drawn.freeze_layout()
    for k in (0, 1, 99, 100, 180, STEPS):
        blitted.draw(k, blit=True)
        drawn.draw(k, blit=False)
        assert np.array_equal(np.asarray(blitted.rgba()), np.asarray(drawn.rgba())), k


@pytest.mark.parametrize("lost", [False, True], ids=["all alive", "one lost"])
def test_the_plot_its_bar_titles_and_legend_stay_apart_and_inside_the_figure(scene, lost):
    """The figure is laid out in inches, by no layout engine: the plot with its ticks,
    labels and the two lines above it, the colour bar with its label, the figure's title
    and the legend (two rows, or three with the lost rovers' entry) are inside the
    figure, none over another, and the bar is beside the plot."""
    if lost:
        alive = scene.alive.copy()
        alive[-1, 1] = False
        scene = dataclasses.replace(scene, alive=alive)
    frames = Frames(scene, np.array([0, STEPS]), width=400, trail=30)
    frames.freeze_layout()
    frames.update(STEPS)
    renderer = frames.canvas.get_renderer()
    plot, bar = frames.figure.axes
    (legend,) = frames.figure.legends
    assert len(legend.get_texts()) == (5 if lost else 4)
    boxes = [plot.get_tightbbox(renderer), bar.get_tightbbox(renderer)]
    boxes += [text.get_window_extent(renderer) for text in frames.figure.texts]  # the title
    boxes.append(legend.get_window_extent(renderer))
    assert len(boxes) == 4
    assert_inside_and_apart(boxes, frames.figure.bbox)
    shown, beside = plot.get_position(), bar.get_position()
    assert shown.x1 < beside.x0 < shown.x1 + 0.05 and shown.y0 < beside.y0 < beside.y1 < shown.y1


def test_corner_says_step_period_and_whose_fit(scene):
    frames = Frames(scene, np.array([0, STEPS]), width=400, trail=30)
    frames.update(50)
    text = frames.corner.get_text() + frames.period_line.get_text()
    d1 = scene.scores[0].d
    assert f"k = 50 / {STEPS}" in text and "t = 2.5 s" in text
    assert f"period 1: d(1) = {d1:.4g}" in text
    frames.update(STEPS)
    text = frames.corner.get_text() + frames.period_line.get_text()
    assert "period 3: not scored; shape: fit of period 2" in text
    # the desired curve drawn is the fitted transform of the shape
    frames.update(150)
    curve = np.column_stack(frames.shape_line.get_data())
    assert np.allclose(curve, scene.scores[1].transform.apply(scene.gamma))


def test_a_log_shorter_than_a_period_is_drawn_without_a_shape(short, tmp_path, capsys):
    out = tmp_path / "short.gif"
    assert main([str(short), "--out", str(out), "--width", "240", "--no-progress"]) == 0
    assert "no desired shape drawn" in capsys.readouterr().err
    assert iio.imread(out, index=None).shape[0] == SHORT + 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "{dir}/x.avi"], "a video is a .mp4 or .gif file"),
        (["--out", "{dir}/x.mp4", "--step", "3"], "a still (--step) is a .png"),
        (["--out", "{dir}/x.png", "--step", "3", "--speed", "5"], "--speed is for videos"),
        (["--out", "{dir}/x.png", "--step", "251"], "--step 251: the run has steps 0 to 250"),
        (["--out", "{dir}/x.gif", "--from", "50", "--to", "50"], "--from 50 must be before"),
        (["--out", "{dir}/x.gif", "--to", "9999"], "--to 9999: the run has steps 0 to 250"),
        (["--out", "{dir}/x.gif", "--fps", "60"], "a GIF plays at most 50 frames"),
        (["--out", "{dir}/x.gif", "--fps", "0"], "--fps: must be from 1 to 60"),
        (["--out", "{dir}/x.gif", "--speed", "0"], "--speed: must be from"),
        (["--out", "{dir}/x.gif", "--speed", "nan"], "--speed: must be from"),
        (["--out", "{dir}/x.gif", "--width", "100"], "--width: must be from 240"),
        (["--out", "{dir}/old.gif"], "exists; --force writes over it"),
        (["--out", "{dir}/nowhere/x.gif"], "no such directory"),
        (["--out", "{dir}"], "a video is a .mp4 or .gif"),
        (["--out", "{log}", "--force"], "a video is a .mp4 or .gif"),
    ],
)
def test_bad_options_exit_2_with_one_line_and_write_nothing(log, tmp_path, capsys, args, message):
    old = tmp_path / "old.gif"
    old.write_bytes(b"not a gif, but the user's file")
    before = sha(log), sha(old)
    argv = [str(log), *(a.format(dir=tmp_path, log=log) for a in args), "--no-progress"]
    assert status(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert (sha(log), sha(old)) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.gif"]


def status(argv):
    """main's exit status, also where argparse exits."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_the_input_log_is_never_written_over(log, tmp_path, capsys):
    copy = tmp_path / "copy.png"
    copy.write_bytes(log.read_bytes())
    before = sha(copy)
    assert main([str(copy), "--step", "1", "--out", str(copy), "--force"]) == 2
    assert "is the input log" in capsys.readouterr().err
    assert sha(copy) == before


def test_force_writes_over_an_existing_output(log, tmp_path):
    out = tmp_path / "k.png"
    out.write_bytes(b"old")
    args = ["--step", "0", "--out", str(out), "--width", "240", "--force", "--effort", "0.3"]
    assert main([str(log), *args]) == 0
    assert iio.imread(out).shape[:2] == (192, 240)


def test_not_a_log_exits_2(tmp_path, capsys):
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"hello")
    assert main([str(bogus), "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP log" in err and err.count("\n") == 1
    assert main([str(tmp_path / "missing.mcap"), "--out", str(tmp_path / "x.gif")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bogus.mcap"]


def test_a_lost_rover_is_grey_and_counted(log, tmp_path):
    """The log of a real run with rover 1 marked lost from step 120 on (its states
    rewritten, every other message as recorded): grey from then on, counted in the corner."""
    lost = tmp_path / "lost.mcap"
    source = LogReader(log)
    state_topic = keys.world_state(source.config.run_id)
    with LogWriter(lost, source.config) as writer:
        for m in source.messages():
            data = m.data
            if m.topic == state_topic:
                state = WorldState.decode(data)
                if state.k >= 120:
                    alive = tuple(i != 1 and a for i, a in enumerate(state.alive))
                    data = dataclasses.replace(state, alive=alive).encode()
            if not m.topic.endswith("/json"):  # the writer makes its own JSON copy
                writer.write(m.topic, m.log_time, data)
    scene = read_scene(lost, effort=0.3)
    frames = Frames(scene, np.array([0, STEPS]), width=640, trail=30)
    frames.freeze_layout()
    frames.draw(100)
    assert "lost" not in frames.corner.get_text()
    frames.draw(200)
    assert "1 lost" in frames.corner.get_text()
    image = np.asarray(frames.rgba())
    for i, (x, y) in enumerate(scene.positions[scene.row(200)]):
        px, py = frames.ax.transData.transform((x, y))
        pixel = image[int(round(512 - py)), int(round(px)), :3].astype(int)
        colour = LOST_COLOUR if i == 1 else frames.colours[i]
        assert np.abs(pixel - np.round(np.array(colour[:3]) * 255)).max() <= 8, i
    assert "lost" in [t.get_text() for t in frames.figure.legends[0].get_texts()]
