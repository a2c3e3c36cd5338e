"""The world model's float loop against the vectorised formulas it replaces, bit for bit."""

import numpy as np
import pytest

from world.errors import WorldError
from world.model import WorldModel, draw_frames, initial_positions


def _to_body(psi, v):
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], axis=1)


def _apply(psi, x, u):
    c, s = np.cos(psi), np.sin(psi)
    return x + np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]], axis=1)


@pytest.mark.parametrize("with_heading", [True, False])
def test_step_equals_the_vectorised_reference(with_heading):
    n = 7
    psi = draw_frames(n, seed=3)
    x = initial_positions(n)
    model = WorldModel(x, psi, with_heading=with_heading)
    rng = np.random.default_rng(5)
    previous = None
    for k in range(20):
        readings = model.observe(k)
        rel = _to_body(psi, np.roll(x, -1, axis=0) - x)
        assert np.array_equal([r.rel for r in readings], rel)
        if previous is None:
            assert all(r.rel_prev is None for r in readings)
        else:
            rel_prev = _to_body(psi, np.roll(previous, -1, axis=0) - x)
            assert np.array_equal([r.rel_prev for r in readings], rel_prev)
        heading = psi.tolist() if with_heading else [None] * n
        assert [r.heading for r in readings] == heading
        u = rng.normal(size=(n, 2))
        u[k % n] = 0.0
        model.apply(u)
        previous, x = x, _apply(psi, x, u)
        assert np.array_equal(model.positions, x)


def test_apply_needs_one_displacement_per_rover():
    model = WorldModel(initial_positions(3), np.zeros(3), with_heading=True)
    with pytest.raises(WorldError, match="2 displacements for 3 rovers"):
        model.apply([(0.0, 0.0)] * 2)
