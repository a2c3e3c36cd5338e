import json
import math

import numpy as np
import pytest

from agents.errors import ShapeError
from agents.shapes import (
    BUILTIN_NAMES,
    FourierShape,
    PolylineShape,
    Shape,
    builtin_shape,
    load_shape,
    shape_from_spec,
)

T = np.linspace(0.0, 1.0, 397, endpoint=False) + 0.0013


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_scalar_and_vectorised_paths_agree(name):
    shape = builtin_shape(name)
    pts, tans = shape.points(T), shape.tangents(T)
    assert pts.shape == tans.shape == (len(T), 2)
    for j in range(0, len(T), 7):
        assert np.allclose(shape.point(T[j]), pts[j], atol=1e-12)
        assert np.allclose(shape.tangent(T[j]), tans[j], atol=1e-11)


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_derivative_matches_finite_differences(name):
    shape = builtin_shape(name)
    h = 1e-6
    if isinstance(shape, PolylineShape):
        # away from the corners the polyline is a straight segment
        starts = np.array(shape._starts)
        t = T[np.min(np.abs(T[:, None] - starts[None, :]), axis=1) > 2 * h]
    else:
        t = T
    fd = (shape.points(t + h) - shape.points(t - h)) / (2 * h)
    scale = np.abs(shape.tangents(t)).max()
    assert np.abs(fd - shape.tangents(t)).max() < 1e-6 * scale


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_curves_are_closed_and_periodic(name):
    shape = builtin_shape(name)
    assert np.allclose(shape.points(T), shape.points(T + 1.0), atol=1e-9)
    assert np.allclose(
        shape.points(np.array([0.0])), shape.points(np.array([1.0 - 1e-12])), atol=1e-9
    )


def test_fourier1_matches_spec_formula():
    shape = builtin_shape("fourier1")
    cx = [0, 1, 0.76, 0.42, 0.26, 0.51, 0.40]
    cy = [0, 0.30, 1, 0.58, 0.45, 0.50, 0.91]
    t = 0.37

    def axis(c):
        return c[0] + sum(
            c[2 * m - 1] * math.sin(2 * math.pi * m * t) + c[2 * m] * math.cos(2 * math.pi * m * t)
            for m in (1, 2, 3)
        )

    assert shape.point(t) == pytest.approx((axis(cx), axis(cy)), abs=1e-14)


def test_builtin_polylines_follow_spec():
    square = builtin_shape("square")
    assert square.point(0.0) == (0.0, 0.0)
    assert square.point(0.25) == pytest.approx((1.0, 0.0))
    assert square.point(0.5) == pytest.approx((1.0, 1.0))
    # one-sided derivative at a corner: the segment that starts there, speed = perimeter 4
    assert square.tangent(0.25) == pytest.approx((0.0, 4.0))
    star = builtin_shape("star")
    assert star.point(0.0) == pytest.approx((math.cos(0.9 * math.pi), math.sin(0.9 * math.pi)))
    heart = builtin_shape("heart")
    assert heart.point(0.25) == pytest.approx((1.0, (0 - -1) / (3 - 0 / 6)))
    circle = builtin_shape("circle")
    assert circle.point(0.125) == pytest.approx((math.sqrt(0.5), math.sqrt(0.5)))


@pytest.mark.parametrize("name", ["fourier1", "fourier5", "circle"])
@pytest.mark.parametrize("count", [1, 3, 33, 100])
def test_fourier_closed_form_sum_matches_term_by_term(name, count):
    shape = builtin_shape(name)
    for t in (0.0, 0.123, 0.9):
        fast = shape.tangent_sum(t, 1 / 3, 0.01, count)
        slow = Shape.tangent_sum(shape, t, 1 / 3, 0.01, count)
        assert np.allclose(fast, slow, rtol=1e-12, atol=1e-10)


def test_specs_round_trip():
    for name in BUILTIN_NAMES:
        shape = builtin_shape(name)
        assert shape_from_spec(json.loads(json.dumps(shape.spec()))) == shape
    custom = FourierShape((0, 1, 0, 0.2, 0.1), (0, 0, 1, 0.3, 0), name="mine")
    assert shape_from_spec(custom.spec()) == custom
    poly = PolylineShape(((0, 0), (2, 0), (1, 1)), name="tri")
    assert shape_from_spec(poly.spec()) == poly


def test_user_fourier_of_any_order(tmp_path):
    path = tmp_path / "five.json"
    cx = [0.5] + [1.0 / m if j == 0 else 0.0 for m in range(1, 6) for j in range(2)]
    cy = [0.0] + [0.0 if j == 0 else 1.0 / m for m in range(1, 6) for j in range(2)]
    path.write_text(json.dumps({"cx": cx, "cy": cy}))
    shape = load_shape(str(path))
    assert shape.harmonics == 5
    assert shape.point(0.0) == pytest.approx((0.5, sum(1.0 / m for m in range(1, 6))))


def test_polyline_files(tmp_path):
    csv_file = tmp_path / "tri.csv"
    csv_file.write_text("x,y\n0,0\n3,0\n0,4\n0,0\n")
    tri = load_shape(str(csv_file))
    assert tri.vertices == ((0.0, 0.0), (3.0, 0.0), (0.0, 4.0))
    assert tri.point(0.25) == pytest.approx((3.0, 0.0))  # perimeter 12, first side 3
    json_file = tmp_path / "tri.json"
    json_file.write_text(json.dumps({"points": [[0, 0], [3, 0], [0, 4], [0, 0]]}))
    assert load_shape(str(json_file)).vertices == tri.vertices


@pytest.mark.parametrize(
    ("content", "suffix", "message"),
    [
        ("0,0\n1,0\n1,1\n", ".csv", "not closed"),
        ("", ".csv", "no points"),
        ("x,y\n0,0\n1,nan\n1,1\n0,0\n", ".csv", "not finite"),
        ("0,0\n1,1\n2,2\n0,0\n", ".csv", "collinear"),
        ("0,0\n1,0\n0,0\n", ".csv", "degenerate"),
        ("0,0\n1,a\n0,0\n", ".csv", "not two numbers"),
        ("[]", ".json", "no points"),
        ("{not json", ".json", "not valid JSON"),
        ('{"cx": [0, 1], "cy": [0, 1]}', ".json", "coefficients"),
        ('{"cx": [0, 1, 0], "cy": [0, 0, 1, 0, 0]}', ".json", "y coefficients"),
        ('{"cx": [0, 0, 0], "cy": [1, 0, 0]}', ".json", "single point"),
        ('{"cx": [0, 1, Infinity], "cy": [0, 0, 1]}', ".json", "non-finite"),
        ("0 0", ".txt", "unknown shape file type"),
    ],
)
def test_bad_shapes_are_named(tmp_path, content, suffix, message):
    path = tmp_path / f"bad{suffix}"
    path.write_text(content)
    with pytest.raises(ShapeError, match=message):
        load_shape(str(path))


def test_unknown_names_and_specs():
    with pytest.raises(ShapeError, match="neither a built-in"):
        load_shape("hexagon")
    with pytest.raises(ShapeError, match="unknown shape kind"):
        shape_from_spec({"kind": "spline"})
    with pytest.raises(ShapeError, match="unknown shape"):
        builtin_shape("hexagon")


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_tangent_and_sum_is_tangent_and_tangent_sum(name):
    shape = builtin_shape(name)
    scale = max(1.0, shape.size) * 10
    for t in (0.0, 0.013, 0.25, 0.5, 0.731, 0.999):
        fused = shape.tangent_and_sum(t, 1 / 30, 0.01, 3)
        apart = (*shape.tangent(t), *shape.tangent_sum(t, 1 / 30, 0.01, 3))
        assert fused == pytest.approx(apart, abs=1e-12 * scale)
