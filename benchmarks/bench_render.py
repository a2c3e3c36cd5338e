"""Speed of ``python -m recorder.render`` (recorder/view/render.py).

    python benchmarks/bench_render.py            # the full run: about a minute
    python benchmarks/bench_render.py --quick    # 200 steps instead of 1000

1. A 30-agent, 1000-step log (made with deploy.inproc) to MP4 at 20 fps, one step a frame
   (1001 frames), end to end in a fresh interpreter: imports, reading, the evaluator's
   fits, drawing, encoding. Bar: under 60 s. The same to GIF (width 480) is reported
   beside it.
2. The cost of a frame: blitted (the background restored, the moving artists drawn)
   against a full redraw (the reference), on the same log. No bar: the figure that
   blitting rests on.

A speed bar missed is reported as a figure (this machine is shared and its speed drifts),
and the exit status stays 0 unless --strict.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from results import children_cpu

from agents.runconfig import RunConfig
from deploy.inproc import run_inproc
from recorder.view.render import Frames, frame_steps, read_scene

BAR_SECONDS = 60.0


def end_to_end(log: Path, out: Path, *extra: str) -> tuple[float, float]:
    """(wall seconds, CPU seconds of the render and its ffmpeg)."""
    before = children_cpu()
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "recorder.render", str(log), "--out", str(out), "--fps", "20",
         "--every-step", "--no-progress", "--force", *extra],
        check=True,
    )  # fmt: skip
    wall = time.perf_counter() - start
    return wall, children_cpu() - before


def frame_ms(log: Path, steps: int, frames: int = 100) -> tuple[float, float]:
    scene = read_scene(log)
    shown = frame_steps(0, steps, 20, 20)
    drawn = Frames(scene, shown, width=800, trail=30)
    drawn.freeze_layout()
    out = []
    for blit in (True, False):
        start = time.perf_counter()
        for k in np.linspace(0, steps, frames).astype(int):
            drawn.draw(int(k), blit=blit)
        out.append((time.perf_counter() - start) / frames * 1e3)
    return out[0], out[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="200 steps instead of 1000")
    parser.add_argument("--strict", action="store_true", help="exit 1 when a bar is missed")
    args = parser.parse_args()
    steps = 200 if args.quick else 1000
    missed = False
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "r30.mcap"
        run_inproc(RunConfig(run_id="bench", n_agents=30, steps=steps, seed=1, alpha=0.1), log)
        mp4, mp4_cpu = end_to_end(log, Path(tmp) / "run.mp4")
        ok = mp4 < BAR_SECONDS * steps / 1000
        missed |= not ok
        print(
            f"1. 30 agents, {steps} steps, {steps + 1} frames at 20 fps, 800x640 MP4: "
            f"{mp4:.1f} s end to end ({(steps + 1) / mp4:.0f} frames/s; {mp4_cpu:.1f} s of CPU, "
            f"ffmpeg's included) "
            f"[bar < {BAR_SECONDS * steps / 1000:.0f} s: {'ok' if ok else 'SLOW'}]"
        )
        gif, gif_cpu = end_to_end(log, Path(tmp) / "run.gif", "--width", "480")
        print(f"   the same as a 480x384 GIF: {gif:.1f} s ({gif_cpu:.1f} s of CPU) (no bar)")
        print(
            f"   load average over the last minute: {os.getloadavg()[0]:.1f} "
            f"({os.cpu_count()} CPUs)"
        )
        blit, full = frame_ms(log, steps)
        print(
            f"2. a frame (800x640, 30 agents): {blit:.1f} ms blitted, {full:.1f} ms redrawn "
            f"({full / blit:.1f}x)"
        )
    return 1 if missed and args.strict else 0


if __name__ == "__main__":
    sys.exit(main())
