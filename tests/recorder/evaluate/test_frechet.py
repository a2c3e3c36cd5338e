"""The discrete Fréchet distance: the reference by hand, the fast ones against the reference."""

import math

import numpy as np
import pytest

from recorder.errors import CurveError
from recorder.evaluate.frechet import (
    checked_batches,
    frechet,
    frechet_many,
    frechet_pruned,
    frechet_reference,
    frechet_similar,
    mean_similar,
    nelder_mead,
)

TOL = 1e-12


def close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(b))


# --- the reference, on cases worked out by hand ----------------------------------------


def test_reference_on_hand_worked_cases():
    assert frechet_reference([[0, 0]], [[3, 4]]) == 5.0
    # two parallel segments one apart
    assert frechet_reference([[0, 0], [1, 0]], [[0, 1], [1, 1]]) == 1.0
    # the dog must wait: q lingers at its start, the coupling pairs every p with q0 or q1
    assert frechet_reference([[0, 0], [1, 0], [2, 0]], [[0, 0], [2, 0]]) == 1.0
    # a curve walked backwards: the endpoints are paired, each 2 apart
    assert frechet_reference([[0, 0], [2, 0]], [[2, 0], [0, 0]]) == 2.0
    # one point against a sequence: the farthest point
    assert frechet_reference([[0, 0]], [[1, 0], [0, 3], [-2, 0]]) == 3.0


def test_reference_is_not_the_hausdorff_distance():
    # same point sets, opposite order: Hausdorff 0, Fréchet the endpoints' distance
    p = [[0, 0], [1, 0], [2, 0]]
    assert frechet_reference(p, p[::-1]) == 2.0


# --- the fast ones against the reference ----------------------------------------------


def random_pairs():
    rng = np.random.default_rng(42)
    for n, m in [(1, 1), (1, 7), (9, 1), (2, 2), (5, 8), (17, 3), (40, 40), (33, 61), (100, 97)]:
        yield f"random {n}x{m}", rng.normal(size=(n, 2)), rng.normal(size=(m, 2))
    for _ in range(60):
        n, m = rng.integers(1, 50, size=2)
        yield f"random {n}x{m}", rng.random((n, 2)) * 10, rng.random((m, 2)) * 10


def adversarial_pairs():
    rng = np.random.default_rng(7)
    same = np.tile([[1.5, -2.0]], (12, 1))
    yield "all points equal, both", same, same[:5]
    yield "all equal vs random", same, rng.normal(size=(9, 2))
    yield "single vs single", np.array([[0.0, 0.0]]), np.array([[1e-9, 0.0]])
    yield "single vs long", np.array([[0.0, 0.0]]), rng.normal(size=(300, 2))
    yield "long vs single", rng.normal(size=(250, 2)), np.array([[5.0, 5.0]])
    yield "very different lengths", rng.normal(size=(3, 2)), rng.normal(size=(400, 2))
    line = np.linspace(0, 1, 50)[:, None] * np.array([[3.0, 1.0]])
    yield "collinear, same line", line, line[::3]
    yield "collinear, reversed", line, line[::-1]
    yield "collinear, shuffled", line, line[rng.permutation(50)]
    yield "collinear, repeats", np.repeat(line, 3, axis=0), line
    grid = np.round(rng.random((40, 2)) * 3) / 3  # many exactly equal distances (ties)
    yield "ties on a grid", grid, np.round(rng.random((35, 2)) * 3) / 3
    offset = rng.normal(size=(30, 2)) + 1e6  # large coordinates, small distances
    yield "far from the origin", offset, offset + rng.normal(size=(30, 2)) * 1e-3
    t = np.linspace(0, 2 * np.pi, 80)
    circle = np.c_[np.cos(t), np.sin(t)]
    yield "same curve, shifted sampling", circle, np.c_[np.cos(t + 0.04), np.sin(t + 0.04)]


PAIRS = list(random_pairs()) + list(adversarial_pairs())


@pytest.mark.parametrize("fast", [frechet, frechet_pruned])
@pytest.mark.parametrize("name,p,q", PAIRS, ids=[c[0] for c in PAIRS])
def test_fast_equals_reference(fast, name, p, q):
    expected = frechet_reference(p, q)
    assert close(fast(p, q), expected), (name, fast(p, q), expected)
    assert close(fast(q, p), expected)  # symmetric


def test_higher_dimensions():
    rng = np.random.default_rng(3)
    for dim in (1, 3, 5):
        p, q = rng.normal(size=(20, dim)), rng.normal(size=(31, dim))
        assert close(frechet(p, q), frechet_reference(p, q))


def test_many_and_similar_equal_one_by_one():
    rng = np.random.default_rng(5)
    ps, gs = rng.normal(size=(4, 30, 2)), rng.normal(size=(4, 25, 2))
    many = frechet_many(ps, gs)
    assert all(close(many[k], frechet_reference(ps[k], gs[k])) for k in range(4))
    a, b, tx, ty = 1.7, -0.4, 3.0, -1.0
    images = np.stack(
        [gs[..., 0] * a - gs[..., 1] * b + tx, gs[..., 0] * b + gs[..., 1] * a + ty], -1
    )
    similar = frechet_similar(*checked_batches(ps, gs), (a, b, tx, ty))
    assert all(close(similar[k], frechet_reference(ps[k], images[k])) for k in range(4))
    assert close(mean_similar(*checked_batches(ps, gs), (a, b, tx, ty)), float(np.mean(similar)))


def test_fast_agrees_with_reference_on_a_long_pair():
    rng = np.random.default_rng(11)
    walk = np.cumsum(rng.normal(size=(600, 2)), axis=0)
    other = walk[::2] + rng.normal(size=(300, 2))
    expected = frechet_reference(walk, other)
    assert close(frechet(walk, other), expected)
    assert close(frechet_pruned(walk, other), expected)


# --- input checks ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "p,q,what",
    [
        (np.zeros((0, 2)), np.zeros((3, 2)), "n >= 1"),
        (np.zeros(4), np.zeros((3, 2)), "of shape"),
        ([[0, 0], [1, np.nan]], [[0, 0]], "non-finite"),
        ([[0, 0, 0]], [[0, 0]], "3-dimensional"),
        ("abc", [[0, 0]], "not an array"),
    ],
)
def test_bad_curves_are_named(p, q, what):
    for function in (frechet, frechet_reference):
        with pytest.raises(CurveError, match=what):
            function(p, q)
    assert issubclass(CurveError, ValueError)


def test_pruned_is_planar_only():
    with pytest.raises(CurveError, match="need 2"):
        frechet_pruned(np.zeros((3, 3)), np.zeros((3, 3)))


# --- the compiled Nelder-Mead ---------------------------------------------------------


@pytest.mark.parametrize("noise", [0.05, 1.5], ids=["narrow band", "wide band"])
def test_compiled_nelder_mead_takes_scipys_path(noise):
    """Same algorithm, same steps: the early-stopped candidates change no decision.

    Small noise keeps the pruned band narrow; large noise makes it most of the table,
    where the full sweep takes over.
    """
    from scipy.optimize import minimize  # here: nothing else of the tests needs scipy

    rng = np.random.default_rng(2)
    t = np.linspace(0, 1, 60, endpoint=False)
    g = np.stack(
        [np.c_[np.cos(2 * np.pi * (t + s)), np.sin(4 * np.pi * (t + s))] for s in (0, 0.3, 0.6)]
    )
    x = 1.3 * g[..., ::-1] + 0.2 + rng.normal(scale=noise, size=g.shape)
    x, g = checked_batches(x, g)
    z0, step = np.array([1.0, 0.1, 0.0, 0.0]), 0.05
    ours, f, nfev, cells = nelder_mead(x, g, z0, step, xatol=1e-9, fatol=1e-11, maxfev=100_000)
    theirs = minimize(
        lambda z: mean_similar(x, g, z),
        z0,
        method="Nelder-Mead",
        options={
            "initial_simplex": np.vstack([z0, z0 + step * np.eye(4)]),
            "xatol": 1e-9,
            "fatol": 1e-11,
            "maxfev": 100_000,
            "maxiter": 100_000,
        },
    )
    assert np.allclose(ours, theirs.x, rtol=0, atol=1e-12), (ours, theirs.x)
    assert close(f, theirs.fun)
    assert abs(nfev - theirs.nfev) <= 1
    assert 0 < cells <= nfev * g.shape[0] * g.shape[1] * x.shape[1]
    assert close(f, mean_similar(x, g, ours))


def test_nelder_mead_finds_an_exact_similarity():
    rng = np.random.default_rng(9)
    g = rng.normal(size=(3, 40, 2))
    a, b, tx, ty = 0.8, 0.6, 1.0, -2.0
    x = np.stack([g[..., 0] * a - g[..., 1] * b + tx, g[..., 0] * b + g[..., 1] * a + ty], -1)
    x, g = checked_batches(x, g)
    z, f, _, cells = nelder_mead(x, g, np.array([0.82, 0.57, 0.95, -2.05]), 0.02, 1e-12, 1e-14)
    assert f < 1e-9
    assert np.allclose(z, [a, b, tx, ty], atol=1e-8)
    assert math.isfinite(f) and cells > 0
