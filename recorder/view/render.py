"""Video and stills of a run log.

    python -m recorder.render LOG.mcap --out run.mp4 [--fps F] [--speed S] [--from K] [--to K]
    python -m recorder.render LOG.mcap --out run.gif ...
    python -m recorder.render LOG.mcap --step K --out K.png

Each frame shows the desired shape under the evaluator's fit (``recorder.evaluate.metric``: the
similarity e, theta, x_t, y_t of the period holding the frame's step where that period is
scored; before the first scored period the first one's, after the last the last one's),
each rover's desired point on it (ring), each rover with its last ``--trail`` positions
and a line to its predecessor i + 1 mod N, one colour per agent (the colour map of
``recorder.evaluate.plots``), lost rovers in grey, and in a corner the step, the emulated time and
the current period's d(s).

Timing: ``--speed S`` is in run steps per second of video, so a frame advances S / fps
steps; S < fps repeats steps (slow motion). By default the whole run (the steps shown)
plays in about DEFAULT_SECONDS (20 s): S = steps / 20, but never under one step a frame
(a run of at most 20 s at one step a frame plays at that pace). ``--every-step`` is
S = fps: one frame a step, which at the default dt = 0.05 s and 20 fps is the emulated
time's own pace. A video of more than MAX_FRAMES frames is refused before anything is
drawn.

Frames are drawn by blitting: the axes, labels, colour bar and legend are drawn once (the
period's line over them once a period), and each frame restores that background and draws
only the moving artists (updated in place).
``render_video(..., blit=False)`` redraws the whole figure every frame: the slow, obvious
reference. The encoders are matplotlib animation writers (``AbstractMovieWriter``) over
imageio-ffmpeg (its own ffmpeg binary, H.264) for MP4 and Pillow for GIF.

Exit status 0; 2 with one line on stderr for a bad option (checked before any log is
scored or anything written: an existing --out needs --force, the input log is never
written over), a file that is not a run log, or a log without positions; 130 on Ctrl-C.
The output is written to a temporary beside it and renamed at the end: a failure leaves
nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import animation
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from tqdm import tqdm

from agents.errors import ShapeError
from agents.runconfig import RunConfig
from agents.shapes import shape_from_spec
from bus.cli import OneLineErrors
from bus.stopflag import interrupt_on
from recorder.errors import EvaluationError, RecorderError
from recorder.evaluate.metric import PeriodScore, evaluate_log, metric_topics, run_data
from recorder.evaluate.plots import SHAPE_SAMPLES, agent_colours, agent_ticks
from recorder.logfile.log import LogReader, check_input, read_log, real_path, run_label

EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
VIDEO_FORMATS = ("mp4", "gif")
STILL_FORMATS = ("png", "pdf", "svg")  # what matplotlib's Agg canvas writes by itself
DEFAULT_FPS = 20
MAX_FPS = 60
MAX_GIF_FPS = 50  # GIF frame times are in 1/100 s; viewers slow shorter frames down
DEFAULT_SECONDS = 20.0  # a video's length by default, whatever the run's
MAX_FRAMES = 100_000  # a video's most frames (83 min at 20 fps; about 40 min of drawing)
DEFAULT_TRAIL = 30  # steps
DEFAULT_WIDTH = 800  # pixels; the height is HEIGHT_RATIO of it
MIN_WIDTH, MAX_WIDTH = 240, 3840
HEIGHT_RATIO = 0.8  # a square plot, the colour bar beside it, the legend below
INCHES = 6.4  # the figure's width for its layout; the dpi scales it to --width pixels
MARGIN = 0.06  # of the larger extent, around everything any frame draws
# inches around the plot: its left (y label), right (the colour bar and its labels),
# top (the figure's title and the two lines above the plot) and bottom (x label); then
# each row of the legend below
LAYOUT = (0.9, 0.95, 0.78, 0.52, 0.21)
BAR = (0.12, 0.15)  # inches: the colour bar's gap from the plot, and its width
LOST_COLOUR = (0.62, 0.62, 0.62, 1.0)


class RenderError(RecorderError):
    """A bad option or an output that cannot be written."""


# ---------------------------------------------------------------- the pure core


def frame_count(first: int, last: int, fps: float, speed: float) -> int:
    """The number of frames of ``frame_steps``."""
    return int(math.floor((last - first) / (speed / fps) + 1e-9)) + 1


def frame_steps(first: int, last: int, fps: float, speed: float) -> np.ndarray:
    """The step each frame shows: ``first`` then every ``speed / fps`` steps, up to ``last``."""
    count = frame_count(first, last, fps, speed)
    return first + np.floor(np.arange(count) * (speed / fps) + 1e-9).astype(np.int64)


def default_speed(first: int, last: int, fps: float) -> float:
    """Steps a second of video that show steps ``first``..``last`` in about
    DEFAULT_SECONDS, never under one step a frame (fps)."""
    return max(float(fps), (last - first) / DEFAULT_SECONDS)


def fit_for_step(scores: Sequence[PeriodScore], k: int) -> PeriodScore | None:
    """The scored period holding step k; else the last scored one before k; else the first
    scored one (before the first complete period); None if no period is scored."""
    scored = [s for s in scores if s.transform is not None]
    if not scored:
        return None
    before = [s for s in scored if s.k0 <= k]
    return before[-1] if before else scored[0]


@dataclass(frozen=True)
class Scene:
    """What the frames draw, read from a log and its scores."""

    config: RunConfig
    ks: np.ndarray  # (T,) state steps, increasing
    positions: np.ndarray  # (T, N, 2)
    tau: np.ndarray  # (T, N), NaN where an agent has no phase
    alive: np.ndarray  # (T, N) bool
    scores: tuple[PeriodScore, ...]
    gamma: np.ndarray  # (SHAPE_SAMPLES + 1, 2), the shape in its own frame
    shape_points: Callable[[np.ndarray], np.ndarray]  # gamma(t) for an array of t

    @property
    def label(self) -> str:
        return run_label(self.config)

    def row(self, k: int) -> int:
        """The state of step k, or the last one before it (a gap in the log)."""
        return max(int(np.searchsorted(self.ks, k, side="right")) - 1, 0)

    def desired(self, row: int, score: PeriodScore | None) -> np.ndarray:
        """(N, 2) each rover's desired point e R gamma(tau_i) + t, NaN without a phase."""
        n = self.config.n_agents
        if score is None:
            return np.full((n, 2), np.nan)
        tau = self.tau[row]
        points = np.full((n, 2), np.nan)
        ok = np.isfinite(tau)
        if ok.any():
            points[ok] = score.transform.apply(self.shape_points(tau[ok]))
        return points


def read_scene(path: Path, *, effort: float = 1.0) -> Scene:
    """Read and score a log; RecorderError if it has no positions to draw. A log with
    no complete period is drawn without a desired shape."""
    log = read_log(path, topics=metric_topics)
    if log.truncated:
        print(
            f"render: note: {path} is truncated ({log.cut}): drawn up to its last complete chunk",
            file=sys.stderr,
        )
    data = run_data(log)  # EvaluationError: no state channel, no telemetry at all
    try:
        shape = shape_from_spec(data.config.shape)
    except ShapeError as exc:
        raise EvaluationError(f"{path}: the run's shape cannot be built: {exc}") from exc
    try:
        scores = evaluate_log(log, effort=effort).scores
    except EvaluationError as exc:
        print(f"render: note: no desired shape drawn: {exc}", file=sys.stderr)
        scores = ()
    alive_of = {s.k: s.alive for s in log.states()}
    n = data.config.n_agents
    alive = np.array([alive_of.get(int(k), (True,) * n) for k in data.ks], dtype=bool)
    return Scene(
        config=data.config,
        ks=data.ks,
        positions=data.positions,
        tau=data.tau,
        alive=alive.reshape(-1, n),
        scores=tuple(scores),
        gamma=shape.points(np.linspace(0.0, 1.0, SHAPE_SAMPLES + 1)),
        shape_points=shape.points,
    )


def limits(scene: Scene, steps: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """Fixed, square axis limits holding every position that ``steps`` draw and the desired
    curve of the last one (the fits of early periods, before the swarm forms, may lie
    anywhere: they are not held, and may be cut at the edges)."""
    lo_row, hi_row = scene.row(int(steps.min())), scene.row(int(steps.max()))
    points = [scene.positions[lo_row : hi_row + 1].reshape(-1, 2)]
    last = fit_for_step(scene.scores, int(scene.ks[hi_row]))
    if last is not None:
        points.append(last.transform.apply(scene.gamma))
    xy = np.concatenate(points)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    centre, half = (lo + hi) / 2, max(float(np.max(hi - lo)) / 2, 1e-6) * (1 + 2 * MARGIN)
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


# ---------------------------------------------------------------- drawing


class Frames:
    """A figure of the run whose moving artists are updated in place for each step."""

    def __init__(self, scene: Scene, steps: np.ndarray, *, width: int, trail: int) -> None:
        self.scene, self.trail = scene, trail
        n = scene.config.n_agents
        width, height = _even(width), _even(width * HEIGHT_RATIO)
        self.size = (width, height)
        dpi = width / INCHES
        # a hair over the pixels: the canvas and the writers truncate inches x dpi
        size = ((width + 0.01) / dpi, (height + 0.01) / dpi)
        self.figure = Figure(figsize=size, dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        ax = self.figure.add_axes((0, 0, 1, 1))  # placed by _lay_out
        self.ax = ax
        cmap, norm = agent_colours(n)
        self.colours = cmap(norm(np.arange(n)))
        links = self.colours.copy()
        links[:, 3] = 0.45
        (xlim, ylim) = limits(scene, steps)
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x (shape units)")
        ax.set_ylabel("y (shape units)")
        ax.grid(True, alpha=0.25)
        ax.set_axisbelow(True)  # under every moving artist, as the blitted background is
        self.figure.suptitle(scene.label, fontsize="medium")
        # the moving artists, in drawing order
        self.shape_line = Line2D([], [], color="k", ls="--", lw=1.0, alpha=0.7, zorder=1)
        self.link_lines = LineCollection([], colors=links, lw=0.8, zorder=1.5)
        self.trail_lines = LineCollection([], colors=self.colours, lw=1.4, zorder=2)
        self.targets = ax.scatter(
            np.full(n, np.nan), np.full(n, np.nan), s=22, facecolors="none",
            edgecolors=self.colours, linewidths=0.9, zorder=2.5,
        )  # fmt: skip
        self.rovers = ax.scatter(
            np.full(n, np.nan), np.full(n, np.nan), s=30, c=self.colours, edgecolors="k",
            linewidths=0.4, zorder=3,
        )  # fmt: skip
        # the step and d(s): two lines above the plot's top-left corner, where they never
        # hide a rover. The period's line changes once a period: it is drawn into the
        # background then (over the figure drawn once without it), the step's line every
        # frame (text is the dearest artist: 0.05 ms a glyph; a whole figure, about 0.1 s).
        # The title holds both lines' room in the layout.
        self.period_line = ax.set_title("k\nd", loc="left", family="monospace", fontsize="small")
        self.corner = ax.text(0, 1, "", ha="left", family="monospace", fontsize="small")
        ax.add_line(self.shape_line)
        ax.add_collection(self.link_lines)
        ax.add_collection(self.trail_lines)
        self.moving = (
            self.shape_line, self.link_lines, self.trail_lines, self.targets, self.rovers,
            self.corner,
        )  # fmt: skip
        bar = self.figure.colorbar(
            ScalarMappable(norm=norm, cmap=cmap), cax=self.figure.add_axes((0, 0, 1, 1))
        )
        bar.set_label("agent i")
        bar.set_ticks(agent_ticks(n))
        handles = [
            Line2D([], [], color="k", ls="--", lw=1.0, label="desired shape (fit of the period)"),
            Line2D([], [], color="none", marker="o", mfc="none", mec="0.3",
                   label="desired point gamma(tau_i)"),
            Line2D([], [], color="0.3", marker="o", mec="k", lw=1.4,
                   label=f"rover, last {trail} steps"),
            Line2D([], [], color="0.3", alpha=0.45, lw=0.8, label="link to predecessor i+1"),
        ]  # fmt: skip
        if not scene.alive.all():
            handles.append(
                Line2D([], [], color="none", marker="o", mfc=LOST_COLOUR, mec="k", label="lost")
            )
        self.figure.legend(
            handles=handles, loc="lower center", ncols=2, fontsize="small", frameon=False
        )
        _lay_out(self.figure, ax, bar.ax, legend_rows=math.ceil(len(handles) / 2))
        self._static = None  # the figure without its moving artists and period line
        self._background = None  # (the period line, _static with it drawn)
        self._frozen = False

    def update(self, k: int) -> None:
        """Set the moving artists to step k."""
        scene = self.scene
        n = scene.config.n_agents
        row = scene.row(k)
        shown = int(scene.ks[row])
        score = fit_for_step(scene.scores, shown)
        if score is None:
            self.shape_line.set_data([], [])
        else:
            curve = score.transform.apply(scene.gamma)
            self.shape_line.set_data(curve[:, 0], curve[:, 1])
        now = scene.positions[row]
        first = max(int(np.searchsorted(scene.ks, shown - self.trail, side="right")), 0)
        self.trail_lines.set_segments(list(scene.positions[first : row + 1].transpose(1, 0, 2)))
        self.link_lines.set_segments(list(np.stack([now, now[(np.arange(n) + 1) % n]], axis=1)))
        self.rovers.set_offsets(now)
        alive = scene.alive[row]
        faces = self.colours.copy()
        faces[~alive] = LOST_COLOUR
        self.rovers.set_facecolors(faces)
        self.targets.set_offsets(scene.desired(row, score))
        first, second = self.corner_text(shown, score, alive)
        self.corner.set_text(first + "\n")
        self.period_line.set_text("\n" + second)

    def corner_text(self, k: int, score: PeriodScore | None, alive: np.ndarray) -> tuple[str, str]:
        """The step's line (the emulated time, rovers lost) and the period's line (d(s),
        which period's fit the shape is)."""
        scene = self.scene
        period = scene.config.period
        s = k // period + 1
        first = f"k = {k} / {scene.config.steps}   t = {k * scene.config.dt:.1f} s"
        lost = int((~alive).sum())
        if lost:
            first += f"   {lost} lost"
        current = next((x for x in scene.scores if x.period == s), None)
        if current is not None and current.d is not None:
            second = f"period {s}: d({s}) = {current.d:.4g}"
        else:
            second = f"period {s}: not scored"
        if score is None:
            second += "; no fit (no complete period)"
        elif score.period != s:
            second += f"; shape: fit of period {score.period}"
        return first, second

    def draw(self, k: int, *, blit: bool = True) -> None:
        """Render step k into the canvas: the background and the moving artists (blit), or
        the whole figure (the reference)."""
        self.update(k)
        if not blit:
            for artist in (*self.moving, self.period_line):
                artist.set_animated(False)
            self.canvas.draw()
            return
        if self._static is None:  # all that never moves, drawn once
            self.freeze_layout()  # if render_video has not
            for artist in (*self.moving, self.period_line):
                artist.set_animated(True)
            self.canvas.draw()
            self._static = self.canvas.copy_from_bbox(self.figure.bbox)
        text = self.period_line.get_text()
        if self._background is None or self._background[0] != text:  # a new period
            self.canvas.restore_region(self._static)
            self.ax.draw_artist(self.period_line)
            self._background = (text, self.canvas.copy_from_bbox(self.figure.bbox))
        self.canvas.restore_region(self._background[1])
        for artist in self.moving:
            self.ax.draw_artist(artist)

    def freeze_layout(self) -> None:
        """Draw the figure once without pixels, which places the title (for blitted and
        full frames alike), and put the step's line where the title's first line is. A
        second call does nothing."""
        if self._frozen:
            return
        self._frozen = True
        self.figure.draw_without_rendering()  # the title's place, no pixels
        self.corner.set_transform(self.period_line.get_transform())
        self.corner.set_position(self.period_line.get_position())
        self.corner.set_verticalalignment(self.period_line.get_verticalalignment())

    def rgba(self) -> memoryview:
        """The canvas's pixels, (height, width, 4) bytes."""
        return self.canvas.buffer_rgba()


def _lay_out(figure: Figure, ax: Axes, bar: Axes, *, legend_rows: int) -> None:
    """Place the plot and its colour bar on the figure, in inches (``LAYOUT``): the plot in
    the room the titles above, the labels and the legend below and the colour bar beside
    it leave, shrunk to its equal aspect and centred; the bar beside the plot as shown.

    A fixed layout, not a layout engine: matplotlib's constrained layout measured every
    label twice over, 0.08 s of each video's or still's set-up, for much the same picture
    (its plot a few pixels smaller)."""
    width, height = figure.get_size_inches()
    left, right, top, bottom, legend_row = LAYOUT
    below = bottom + legend_rows * legend_row
    ax.set_position(
        (left / width, below / height, 1 - (left + right) / width, 1 - (top + below) / height)
    )
    ax.apply_aspect()  # the box the equal aspect leaves of it (its limits are set)
    shown = ax.get_position()
    gap, bar_width = BAR
    bar.set_position(
        (
            shown.x1 + gap / width,
            shown.y0 + 0.05 * shown.height,
            bar_width / width,
            0.9 * shown.height,
        )
    )


def _even(x: float) -> int:
    """An even number of pixels (H.264's 4:2:0 needs even sides)."""
    return max(2, int(round(x / 2)) * 2)


# ---------------------------------------------------------------- the writers


class CanvasWriter(animation.AbstractMovieWriter):
    """A matplotlib movie writer whose ``grab_frame`` takes the canvas as it stands (the
    frame was blitted or drawn by ``Frames.draw``) instead of redrawing it with savefig."""

    def grab_frame(self, **savefig_kwargs: object) -> None:
        if savefig_kwargs:
            raise TypeError("CanvasWriter takes the canvas as drawn: no savefig arguments")
        self.add(self.fig.canvas.buffer_rgba())

    def add(self, rgba: memoryview) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        """Stop without finishing the file (the caller removes it)."""
        self.finish()


class Mp4Writer(CanvasWriter):
    """H.264 MP4 through imageio-ffmpeg (the ffmpeg binary its wheel ships)."""

    def setup(self, fig: Figure, outfile: str | Path, dpi: float | None = None) -> None:
        super().setup(fig, outfile, dpi)
        import imageio_ffmpeg

        self._frames = imageio_ffmpeg.write_frames(
            str(outfile),
            self.frame_size,
            pix_fmt_in="rgba",
            fps=self.fps,
            codec="libx264",
            quality=7,
            macro_block_size=2,
            ffmpeg_log_level="error",
            output_params=["-preset", "veryfast"],  # half the CPU of the default, same size
        )
        self._frames.send(None)

    def add(self, rgba: memoryview) -> None:
        self._frames.send(rgba)

    def finish(self) -> None:
        self._frames.close()


class GifWriter(CanvasWriter):
    """An animated GIF with Pillow; each frame is reduced to a palette as it comes."""

    def setup(self, fig: Figure, outfile: str | Path, dpi: float | None = None) -> None:
        super().setup(fig, outfile, dpi)
        self._images: list = []

    def add(self, rgba: memoryview) -> None:
        from PIL import Image

        image = Image.frombuffer("RGBA", self.frame_size, rgba, "raw", "RGBA", 0, 1)
        self._images.append(image.convert("RGB").quantize(method=Image.Quantize.FASTOCTREE))

    def finish(self) -> None:
        if self._images:
            self._images[0].save(
                self.outfile,
                format="GIF",
                save_all=True,
                append_images=self._images[1:],
                duration=round(1000 / self.fps),
                loop=0,
                optimize=False,
            )
        self._images = []

    def abort(self) -> None:
        self._images = []  # not encoded: a Ctrl-C would wait for every frame's encoding


def writer_for(path: Path, fps: float) -> CanvasWriter:
    return (Mp4Writer if path.suffix.lower() == ".mp4" else GifWriter)(fps=fps)


def render_video(
    scene: Scene,
    out: str | Path,
    steps: np.ndarray,
    *,
    fps: float = DEFAULT_FPS,
    width: int = DEFAULT_WIDTH,
    trail: int = DEFAULT_TRAIL,
    blit: bool = True,
    progress: bool = False,
) -> int:
    """Write one frame per entry of ``steps`` to ``out`` (.mp4 or .gif); the frame count."""
    out = Path(out)
    frames = Frames(scene, steps, width=width, trail=trail)
    frames.freeze_layout()
    writer = writer_for(out, fps)
    writer.setup(frames.figure, out, frames.figure.dpi)
    try:
        for k in tqdm(
            steps, disable=not progress, unit="frame", file=sys.stderr, leave=False, mininterval=0.5
        ):
            frames.draw(int(k), blit=blit)
            writer.grab_frame()
    except BaseException:  # Ctrl-C too: the file is dropped, not finished
        writer.abort()
        raise
    writer.finish()
    return len(steps)


def render_still(
    scene: Scene, out: str | Path, k: int, *, width: int = DEFAULT_WIDTH, trail: int = DEFAULT_TRAIL
) -> None:
    """A picture of step k (png, pdf or svg by the suffix)."""
    out = Path(out)
    frames = Frames(scene, np.array([k]), width=width, trail=trail)
    frames.freeze_layout()
    frames.update(k)
    frames.figure.savefig(out, dpi=frames.figure.dpi, format=out.suffix.lower().lstrip("."))


# ---------------------------------------------------------------- the command line


def _number(minimum: float, maximum: float, integer: bool = False) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            kind = "an integer" if integer else "a number"
            raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None
        if not (math.isfinite(value) and minimum <= value <= maximum):
            raise argparse.ArgumentTypeError(f"must be from {minimum:g} to {maximum:g}, got {text}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineErrors(
        prog="python -m recorder.render",
        name="render",
        description="Animate a run log (MP4 or GIF), or draw one step of it (PNG, PDF, SVG): "
        "the desired shape under the evaluator's fit, each rover with its trail and its link "
        "to its predecessor, the step and the period's d(s).",
        epilog="Exit status: 0; 2 for a bad option or input (one line on stderr, nothing "
        "written); 130 on Ctrl-C (nothing written).",
    )
    parser.add_argument("log", type=Path, metavar="LOG.mcap", help="a run log")
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="FILE",
        help="the video (.mp4, .gif), or with --step the picture (.png, .pdf, .svg)",
    )
    parser.add_argument(
        "--step", type=_number(0, 10**9, True), metavar="K", help="draw step K only (a still)"
    )
    parser.add_argument(
        "--fps",
        type=_number(1, MAX_FPS, True),
        default=DEFAULT_FPS,
        help=f"video frames per second, 1 to {MAX_FPS} (GIF: at most {MAX_GIF_FPS}) "
        "(default %(default)s)",
    )
    parser.add_argument(
        "--speed",
        type=_number(1e-3, 1e6),
        metavar="S",
        help="run steps per second of video: each frame advances S / fps steps (S < fps "
        "repeats steps); S * dt is the speed-up over the emulated time (default: the steps "
        f"shown / {DEFAULT_SECONDS:g}, a video of about {DEFAULT_SECONDS:g} s, and at least "
        "the fps: one step a frame)",
    )
    parser.add_argument(
        "--every-step",
        action="store_true",
        help="one frame a step (--speed equal to the fps): at the default dt and fps, the "
        "emulated time's own pace (default: the whole run in about "
        f"{DEFAULT_SECONDS:g} s)",
    )
    parser.add_argument(
        "--from", dest="first", type=_number(0, 10**9, True), metavar="K",
        help="first step of the video (default 0)",
    )  # fmt: skip
    parser.add_argument(
        "--to", dest="last", type=_number(0, 10**9, True), metavar="K",
        help="last step of the video (default: the log's last state)",
    )  # fmt: skip
    parser.add_argument(
        "--trail",
        type=_number(1, 10**6, True),
        default=DEFAULT_TRAIL,
        metavar="STEPS",
        help="steps of trail behind each rover (default %(default)s)",
    )
    parser.add_argument(
        "--width",
        type=_number(MIN_WIDTH, MAX_WIDTH, True),
        default=DEFAULT_WIDTH,
        metavar="PX",
        help=f"frame width in pixels, {MIN_WIDTH} to {MAX_WIDTH}; the height is "
        f"{HEIGHT_RATIO:g} of it (default %(default)s)",
    )
    parser.add_argument(
        "--effort",
        type=_number(1e-3, 1e3),
        default=1.0,
        metavar="X",
        help="the evaluator's search effort for the fits (python -m recorder.evaluate "
        "--help) (default %(default)s)",
    )
    parser.add_argument("--force", action="store_true", help="write over an existing --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    return parser


def check_output(args: argparse.Namespace) -> None:
    """RenderError if --out cannot or must not be written, or the options do not fit it."""
    out, log = args.out, args.log
    suffix = out.suffix.lower().lstrip(".")
    if args.step is not None:
        if suffix not in STILL_FORMATS:
            raise RenderError(f"--out {out}: a still (--step) is a .png, .pdf or .svg file")
        for name in ("first", "last", "speed"):
            if getattr(args, name) is not None:
                option = {"first": "--from", "last": "--to", "speed": "--speed"}[name]
                raise RenderError(f"{option} is for videos; --step draws one step")
        if args.every_step:
            raise RenderError("--every-step is for videos; --step draws one step")
    elif args.every_step and args.speed is not None:
        raise RenderError("--every-step is --speed equal to the fps: give one of them")
    elif suffix not in VIDEO_FORMATS:
        raise RenderError(f"--out {out}: a video is a .mp4 or .gif file (or give --step K)")
    if suffix == "gif" and args.fps > MAX_GIF_FPS:
        raise RenderError(f"--fps {args.fps}: a GIF plays at most {MAX_GIF_FPS} frames a second")
    check_input(log)
    if out.exists() and os.path.samefile(out, log) or real_path(out) == real_path(log):
        raise RenderError(f"--out {out}: is the input log; render never writes over it")
    if out.is_dir():
        raise RenderError(f"--out {out}: is a directory, not a file")
    if out.exists() and not args.force:
        raise RenderError(f"--out {out}: exists; --force writes over it")
    parent = real_path(out).parent
    if not parent.is_dir():
        raise RenderError(f"--out {out}: no such directory {parent}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RenderError(f"--out {out}: directory {parent} is not writable")


def check_steps(args: argparse.Namespace, config: RunConfig) -> None:
    """RenderError if --step, --from or --to lie beyond the run's steps."""
    for option, value in (("--step", args.step), ("--from", args.first), ("--to", args.last)):
        if value is not None and value > config.steps:
            raise RenderError(f"{option} {value}: the run has steps 0 to {config.steps}")
    if args.first is not None and args.last is not None and args.first >= args.last:
        raise RenderError(f"--from {args.first} must be before --to {args.last}")


def video_steps(args: argparse.Namespace, scene: Scene) -> np.ndarray:
    first = int(scene.ks[0]) if args.first is None else args.first
    last = int(scene.ks[-1]) if args.last is None else min(args.last, int(scene.ks[-1]))
    if last <= first:
        raise RenderError(
            f"the log's states end at step {int(scene.ks[-1])}: nothing to show from {first}"
        )
    if args.speed is not None:
        speed = args.speed
    else:
        speed = args.fps if args.every_step else default_speed(first, last, args.fps)
    count = frame_count(first, last, args.fps, speed)
    if count > MAX_FRAMES:
        raise RenderError(
            f"steps {first} to {last} at {speed:g} steps a second make {count} frames "
            f"({count / args.fps / 3600:.1f} h of video), more than {MAX_FRAMES}: give a "
            "larger --speed, or --from and --to"
        )
    return frame_steps(first, last, args.fps, speed)


def main(argv: Sequence[str] | None = None) -> int:
    """The command line; returns the exit status."""
    interrupt_on(signal.SIGINT)
    args = build_parser().parse_args(argv)
    temp: Path | None = None
    try:
        check_output(args)
        check_steps(args, LogReader(args.log).config)
        scene = read_scene(args.log, effort=args.effort)
        fd, name = tempfile.mkstemp(
            prefix=f".{args.out.name}.", suffix=args.out.suffix, dir=real_path(args.out).parent
        )
        os.close(fd)
        temp = Path(name)
        umask = os.umask(0)
        os.umask(umask)
        temp.chmod(0o666 & ~umask)  # as open() would have made it
        if args.step is not None:
            render_still(scene, temp, args.step, width=args.width, trail=args.trail)
            what = f"step {args.step}"
        else:
            steps = video_steps(args, scene)
            count = render_video(
                scene, temp, steps, fps=args.fps, width=args.width, trail=args.trail,
                progress=not args.no_progress,
            )  # fmt: skip
            what = f"{count} frames, steps {steps[0]} to {steps[-1]}, {count / args.fps:.1f} s"
        os.replace(temp, args.out)
        temp = None
    except RecorderError as exc:
        print(f"render: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except OSError as exc:
        print(f"render: error: cannot write {args.out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("render: interrupted; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        if temp is not None:
            with contextlib.suppress(FileNotFoundError):
                temp.unlink()
    print(f"render: wrote {args.out} ({what})")
    return 0
