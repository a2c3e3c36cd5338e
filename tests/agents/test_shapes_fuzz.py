"""Property-based fuzzing of shape files and shape specs.

Whatever a shape file holds (any JSON value, huge or deep, text or bytes, CSV rows of
anything), ``load_shape`` either returns a shape whose points and derivative are finite
everywhere we look, or raises ShapeError naming the file. ``shape_from_spec`` (what a
run configuration carries) likewise.
"""

from __future__ import annotations

import json
import math
import re
import tempfile
from pathlib import Path

import pytest
from fuzzing import FAST
from fuzzing import json_values as fuzz_json
from hypothesis import given
from hypothesis import strategies as st

from agents.errors import ShapeError
from agents.shapes import (
    BUILTIN_NAMES,
    MAX_EXTENT,
    FourierShape,
    PolylineShape,
    Shape,
    builtin_shape,
    check_scale,
    load_shape,
    shape_from_spec,
)

numbers = st.one_of(
    st.integers(-(10**400), 10**400),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0, 1, -1, 0.5, 1e308, -1e308, 1e-308, 1e154, 3]),
)
json_values = fuzz_json(numbers)
points = st.lists(st.lists(numbers | json_values, min_size=0, max_size=3), max_size=8)
coefficients = st.lists(numbers, max_size=9) | json_values
json_documents = st.one_of(
    json_values,
    points,
    st.fixed_dictionaries({"points": points}),
    st.fixed_dictionaries({"cx": coefficients, "cy": coefficients}),
    st.fixed_dictionaries({"cx": coefficients}),
)
cells = st.one_of(
    st.sampled_from(["0", "1", "-1", "x", "y", "nan", "inf", "1e308", "-1e308", "", " 2 "]),
    numbers.map(str),
    st.text(max_size=6),
)
csv_documents = st.lists(st.lists(cells, max_size=3), max_size=8).map(
    lambda rows: "\n".join(",".join(row) for row in rows)
)


def check_shape(shape: Shape) -> None:
    """Finite points, derivatives, bounds and sums, and a spec that rebuilds it."""
    point_bound, tangent_bound = shape.bounds()
    assert math.isfinite(point_bound) and math.isfinite(tangent_bound)
    for t in (0.0, 0.1234, 0.5, 0.999):
        values = (*shape.point(t), *shape.tangent(t), *shape.tangent_and_sum(t, 0.25, 0.01, 3))
        assert all(math.isfinite(v) for v in values), (shape, t, values)
        assert math.hypot(*shape.point(t)) <= point_bound * (1 + 1e-12)
        assert math.hypot(*shape.tangent(t)) <= tangent_bound * (1 + 1e-12)
    assert shape_from_spec(json.loads(json.dumps(shape.spec()))) == shape


def load(text: str | bytes, suffix: str) -> Shape | None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"shape{suffix}"
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding="utf-8")
        try:
            return load_shape(str(path))
        except ShapeError as exc:
            assert str(path) in str(exc)
            assert len(str(exc)) < 600
            return None


@FAST
@given(json_documents)
def test_json_shape_files_load_or_are_refused(document):
    shape = load(json.dumps(document), ".json")
    if shape is not None:
        check_shape(shape)


@FAST
@given(csv_documents)
def test_csv_shape_files_load_or_are_refused(document):
    shape = load(document, ".csv")
    if shape is not None:
        check_shape(shape)


@FAST
@given(st.binary(max_size=60), st.sampled_from([".csv", ".json"]))
def test_shape_files_of_random_bytes_are_refused_or_load(data, suffix):
    shape = load(data, suffix)
    if shape is not None:
        check_shape(shape)


@FAST
@given(
    st.one_of(
        json_values,
        st.fixed_dictionaries(
            {"kind": st.sampled_from(["builtin", "fourier", "polyline"])}
        ).flatmap(
            lambda d: st.fixed_dictionaries(
                {
                    **{k: st.just(v) for k, v in d.items()},
                    "name": st.sampled_from([*BUILTIN_NAMES, "x"]) | json_values,
                    "cx": coefficients,
                    "cy": coefficients,
                    "points": points,
                }
            )
        ),
    )
)
def test_shape_specs_build_or_are_refused(spec):
    try:
        shape = shape_from_spec(spec)
    except ShapeError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 600
        return
    check_shape(shape)


def test_deep_and_huge_files_are_refused():
    for text, suffix in (
        ("[" * 100_000, ".json"),
        ("[[0, " + "1" * 5000 + "]]", ".json"),
        ('{"points": ' + "[" * 5000 + "]" * 5000 + "}", ".json"),
        ('{"cx": [0, 1e308, 1e308], "cy": [0, 1, 0]}', ".json"),
        (json.dumps([[0, 0], [1e308, 0], [0, 1e308], [0, 0]]), ".json"),
        ("0,0\n1e308,0\n0,-1e308\n0,0\n", ".csv"),
        (b"\xff\xfe0,0\n", ".csv"),
    ):
        assert load(text, suffix) is None, text[:40]


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_the_scale_check_takes_the_paper_settings_and_refuses_overflow(name):
    shape = builtin_shape(name)
    check_scale(shape, 0.01)
    with pytest.raises(ShapeError, match="eta"):
        check_scale(shape, 1e-300)


def test_the_scale_check_refuses_huge_but_finite_shapes():
    big = FourierShape((0, 1e100, 0), (0, 0, 1e100))
    with pytest.raises(ShapeError, match="beyond"):
        check_scale(big, 0.5)
    near = PolylineShape(((0, 0), (MAX_EXTENT / 1000, 0), (0, MAX_EXTENT / 1000)))
    with pytest.raises(ShapeError):
        check_scale(near, 0.001)
    check_scale(near, 0.5)


# Valid shapes with one documented defect each (docs/shapes.md, "What makes a shape
# invalid"): the valid ones must load, and each defect must be refused for that defect.


@st.composite
def valid_polylines(draw: st.DrawFn) -> list[list[float]]:
    """A closed polygon around the origin: n >= 3 vertices at equally spaced angles and
    radii in [1, 2], so that the origin is inside and no three make a line of all."""
    n = draw(st.integers(3, 8))
    radii = draw(st.lists(st.floats(1, 2), min_size=n, max_size=n))
    scale = draw(st.sampled_from([1e-3, 1.0, 250.0]))
    points = [
        [scale * r * math.cos(2 * math.pi * j / n), scale * r * math.sin(2 * math.pi * j / n)]
        for j, r in enumerate(radii)
    ]
    return [*points, points[0]]


@st.composite
def valid_fourier(draw: st.DrawFn) -> dict[str, list[float]]:
    harmonics = draw(st.integers(1, 3))
    size = 1 + 2 * harmonics
    cx = draw(st.lists(st.floats(-2, 2), min_size=size, max_size=size))
    cy = draw(st.lists(st.floats(-2, 2), min_size=size, max_size=size))
    cx[2] = 1.0 + abs(cx[2])  # one harmonic term is not zero: not a single point
    return {"cx": cx, "cy": cy}


POLYLINE_DEFECTS = {
    "open": "not closed",
    "not-finite": "not finite",
    "not-two-numbers": "not two numbers",
    "collinear": "degenerate",
}
FOURIER_DEFECTS = {
    "even": r"need 1 \+ 2H",
    "lengths": "coefficients but",
    "single-point": "a single point",
    "not-finite": "non-finite coefficient",
}


def csv_text(points: list[list[object]]) -> str:
    return "\n".join(",".join(str(v) for v in point) for point in points) + "\n"


@FAST
@given(valid_polylines(), st.sampled_from([".csv", ".json"]))
def test_valid_polylines_load(points, suffix):
    text = csv_text(points) if suffix == ".csv" else json.dumps(points)
    shape = load(text, suffix)
    assert shape is not None, points
    check_shape(shape)


@FAST
@given(valid_fourier())
def test_valid_fourier_coefficients_load(document):
    shape = load(json.dumps(document), ".json")
    assert shape is not None, document
    check_shape(shape)


def refusal(text: str, suffix: str) -> str:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"shape{suffix}"
        path.write_text(text, encoding="utf-8")
        with pytest.raises(ShapeError) as caught:
            load_shape(str(path))
        message = str(caught.value)
        assert str(path) in message and "\n" not in message
        return message


@FAST
@given(
    valid_polylines(),
    st.sampled_from(sorted(POLYLINE_DEFECTS)),
    st.integers(0, 7),
    st.sampled_from([".csv", ".json"]),
)
def test_a_polyline_with_one_defect_is_refused_for_that_defect(points, defect, where, suffix):
    where %= len(points) - 1
    if defect == "open":
        points = points[:-1]
    elif defect == "not-finite":
        points[where] = [math.inf, points[where][1]]
    elif defect == "not-two-numbers":
        points[where] = points[where][:1]
    else:  # every point on one line through the first two
        (x0, y0), (x1, y1) = points[0], points[1]
        points = [[x0 + (x1 - x0) * j, y0 + (y1 - y0) * j] for j in range(len(points) - 1)]
        points.append(points[0])
    text = csv_text(points) if suffix == ".csv" else json.dumps(points)
    assert re.search(POLYLINE_DEFECTS[defect], refusal(text, suffix)), defect


@FAST
@given(valid_fourier(), st.sampled_from(sorted(FOURIER_DEFECTS)), st.integers(0, 6))
def test_fourier_coefficients_with_one_defect_are_refused_for_that_defect(doc, defect, where):
    cx, cy = doc["cx"], doc["cy"]
    if defect == "even":
        cx, cy = [*cx, 0.5], [*cy, 0.5]
    elif defect == "lengths":
        cy = [*cy, 0.5, 0.5]
    elif defect == "single-point":
        cx, cy = [cx[0]] + [0.0] * (len(cx) - 1), [cy[0]] + [0.0] * (len(cy) - 1)
    else:
        cx = [*cx]
        cx[where % len(cx)] = math.inf
    message = refusal(json.dumps({"cx": cx, "cy": cy}), ".json")
    assert re.search(FOURIER_DEFECTS[defect], message), (defect, message)
