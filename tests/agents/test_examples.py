"""The example plug-ins of agents/examples/ form what they should from random starts,
measured by the formation's geometry (in process, the real world engine and log)."""

import math

import numpy as np
import pytest

from agents.examples.constant_bearing import equilibrium_radius
from agents.plugin import controller_spec, load_plugin
from agents.runconfig import RunConfig
from bus import keys
from deploy.inproc import run_inproc
from recorder.logfile.log import read_log


def run(tmp_path, ref, n, steps, seed, **params):
    spec = controller_spec(load_plugin(ref), params)
    config = RunConfig(
        run_id="ex", n_agents=n, steps=steps, seed=seed, controller=spec, initial="random"
    )
    out = tmp_path / f"{seed}.mcap"
    summary = run_inproc(config, out, viewing=False)
    assert "controller_errors" not in summary.summary
    ks, pos = read_log(out, topics=lambda c: {keys.world_state(c.run_id)}).positions()
    return ks, pos


def polygon(x):
    """(mean radius about the centroid, its relative spread, the gaps' relative spread,
    mean gap / the regular N-gon's 2 r sin(pi / N))."""
    r = np.hypot(*(x - x.mean(axis=0)).T)
    gaps = np.hypot(*(np.roll(x, -1, axis=0) - x).T)
    regular = 2 * r.mean() * math.sin(math.pi / len(x))
    return r.mean(), r.std() / r.mean(), gaps.std() / gaps.mean(), gaps.mean() / regular


@pytest.mark.parametrize("n, seed", [(4, 1), (5, 2), (7, 3)])
def test_rotated_pursuit_forms_a_regular_polygon_of_constant_radius(tmp_path, n, seed):
    # regular from step 39, 69 and 113: 600 steps hold it for 200 steps well after that
    ks, pos = run(tmp_path, "agents.examples.rotated_pursuit", n, 600, seed, gain=0.1)
    start = polygon(pos[0])
    assert start[1] > 0.05  # a random start is no polygon
    late, last = polygon(pos[-200]), polygon(pos[-1])
    for radius, spread, gap_spread, ratio in (late, last):
        assert radius > 0.1 and spread < 1e-3 and gap_spread < 1e-3
        assert ratio == pytest.approx(1.0, abs=1e-3)  # convex and in order
    assert last[0] == pytest.approx(late[0], rel=1e-3)  # the critical angle holds the radius


@pytest.mark.parametrize("n, seed", [(3, 4), (5, 5), (8, 6)])
def test_constant_bearing_settles_on_its_equilibrium_circle(tmp_path, n, seed):
    # within these bounds from step 465, 715 and 718 on
    ks, pos = run(tmp_path, "agents.examples.constant_bearing", n, 1200, seed, speed=0.5)
    assert polygon(pos[0])[1] > 0.05
    radius, spread, gap_spread, ratio = polygon(pos[-1])
    assert radius == pytest.approx(equilibrium_radius(0.5, 0.05), rel=1e-2)
    assert spread < 1e-3 and gap_spread < 1e-3 and ratio == pytest.approx(1.0, abs=1e-3)


def test_the_first_plugin_of_the_guide_runs(tmp_path):
    """docs/controllers.md's first example, as a file, through run_swarm's options."""
    import re
    from pathlib import Path

    from deploy.run_swarm import main as run_swarm_main

    guide = (Path(__file__).resolve().parents[2] / "docs" / "controllers.md").read_text()
    code = re.search(r"```python\n(.*?)```", guide, re.S).group(1)
    assert "def make_controller(context)" in code
    (tmp_path / "my_law.py").write_text(code)
    out = tmp_path / "a.mcap"
    status = run_swarm_main(
        ["--inproc", "--agents", "6", "--initial", "random", "--controller",
         str(tmp_path / "my_law.py"), "--controller-param", "gain=0.1", "--steps", "300",
         "--no-progress", "--no-eval", "--out", str(out)]
    )  # fmt: skip
    assert status == 0
    gaps = [t.get("gap") for t in read_log(out).telemetry(0)]
    assert len(gaps) == 300 and all(g > 0 for g in gaps)
