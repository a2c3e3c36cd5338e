"""Desired closed curves gamma: [0, 1) -> R^2 and their derivatives (docs/shapes.md).

Every shape gives a scalar path (``point``, ``tangent``, ``tangent_sum``, and the last
two at once, ``tangent_and_sum``) in plain Python, which is what a controller calls
once a step, and a vectorised path (``points``, ``tangents``) over numpy arrays for
evaluators and plots. numpy is imported only by the vectorised path, so an agent
process on a small robot does not pay for it at start-up.

A shape is rebuilt from ``spec()``, a JSON- and msgpack-serialisable dict, with
``shape_from_spec``; a user's file is read by ``load_shape``.
"""

from __future__ import annotations

import bisect
import cmath
import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.errors import ShapeError
from bus.jsonfile import JsonFileError, read_json

if TYPE_CHECKING:
    import numpy as np

TWO_PI = 2.0 * math.pi

FOURIER_COEFFICIENTS: dict[str, tuple[tuple[float, ...], tuple[float, ...]]] = {
    "fourier1": ((0, 1, 0.76, 0.42, 0.26, 0.51, 0.40), (0, 0.30, 1, 0.58, 0.45, 0.50, 0.91)),
    "fourier2": ((0, 1, 0.85, 0.76, 0.26, 0.50, 0.45), (0, 0.79, 1, 0.03, 0.94, 0.43, 0.84)),
    "fourier3": ((0, 1, 0.95, 0.06, 0.08, 0.84, 0.74), (0, 0.31, 1, 0.61, 0.61, 0.16, 0.58)),
    "fourier4": ((0, 1, 0.54, 0.37, 0.60, 0.63, 0.07), (0, 0.84, 1, 0.23, 0.26, 0.47, 0.99)),
    "fourier5": ((0, 1, 0.10, 0.40, 0.15, 0.07, 0.40), (0, 0.80, 1, 0.22, 0.77, 0.28, 0.54)),
    # the unit circle (cos 2 pi t, sin 2 pi t)
    "circle": ((0, 0, 1), (0, 1, 0)),
}

SQUARE_POINTS = ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
STAR_POINTS = tuple(
    (math.cos(a), math.sin(a))
    for a in (9 * math.pi / 10, math.pi / 10, 13 * math.pi / 10, math.pi / 2, 17 * math.pi / 10)
)

BUILTIN_NAMES = (*FOURIER_COEFFICIENTS, "square", "star", "heart")

# The largest coordinate a run may reach, in the paper's units: a rover traces the shape
# scaled by 1 / eta (one lap takes 1 / eta steps at |gamma'| per step), so the shape's
# points and derivative, divided by eta, must stay below this. Far from float overflow,
# and far above any formation a rover can drive.
MAX_EXTENT = 1e9


def _is_finite(value: float) -> bool:
    """A finite number as a float: False for inf, nan and ints beyond the float range."""
    try:
        return math.isfinite(value)
    except OverflowError:
        return False


def _numpy():
    import numpy

    return numpy


def _wrap_t(t: float) -> float:
    t = t % 1.0
    return 0.0 if t >= 1.0 else t  # -1e-17 % 1.0 == 1.0


class Shape:
    """A closed curve. Subclasses implement the scalar and vectorised evaluations."""

    name: str

    def point(self, t: float) -> tuple[float, float]:
        raise NotImplementedError

    def tangent(self, t: float) -> tuple[float, float]:
        """gamma'(t), the derivative with respect to t."""
        raise NotImplementedError

    def points(self, t: Any) -> np.ndarray:
        """gamma(t) for an array of t, shape t.shape + (2,)."""
        raise NotImplementedError

    def tangents(self, t: Any) -> np.ndarray:
        raise NotImplementedError

    def spec(self) -> dict[str, Any]:
        raise NotImplementedError

    def tangent_sum(self, t: float, lead: float, step: float, count: int) -> tuple[float, float]:
        """sum over l = 1..count of gamma'(t + lead - l * step).

        This is the sum in the ideal position of docs/methods.md. The
        base version adds the terms one by one; subclasses may do better.
        """
        sx = sy = 0.0
        for ell in range(1, count + 1):
            dx, dy = self.tangent(t + lead - ell * step)
            sx += dx
            sy += dy
        return sx, sy

    def tangent_and_sum(
        self, t: float, lead: float, step: float, count: int
    ) -> tuple[float, float, float, float]:
        """``tangent(t)`` and ``tangent_sum(t, lead, step, count)`` in one call: what a
        controller needs each step. Subclasses may share the work between the two."""
        gx, gy = self.tangent(t)
        sx, sy = self.tangent_sum(t, lead, step, count)
        return gx, gy, sx, sy

    def bounds(self) -> tuple[float, float]:
        """Upper bounds of |gamma(t)| and |gamma'(t)| over every t, from the definition
        (no sampling): what the scale checks of a run configuration use."""
        raise NotImplementedError

    @property
    def size(self) -> float:
        """The diagonal of the curve's bounding box: the scale for tolerances."""
        np = _numpy()
        pts = self.points(np.linspace(0.0, 1.0, 2001))
        return float(np.hypot(*(pts.max(axis=0) - pts.min(axis=0))))


@dataclass(frozen=True)
class FourierShape(Shape):
    """gamma_x(t) = cx[0] + sum_m cx[2m-1] sin(2 pi m t) + cx[2m] cos(2 pi m t), y alike.

    Coefficients of any order: 1 + 2H numbers per axis for H harmonics.
    """

    cx: tuple[float, ...]
    cy: tuple[float, ...]
    name: str = "fourier"

    def __post_init__(self) -> None:
        for axis, c in (("x", self.cx), ("y", self.cy)):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in c):
                raise ShapeError(
                    f"Fourier shape {self.name!r}: a coefficient for {axis} is no number"
                )
            if len(c) < 3 or len(c) % 2 == 0:
                raise ShapeError(
                    f"Fourier shape {self.name!r}: {len(c)} coefficients for {axis}; "
                    "need 1 + 2H (a constant, then a sin and a cos term per harmonic), H >= 1"
                )
            if not all(_is_finite(v) for v in c):
                raise ShapeError(f"Fourier shape {self.name!r}: non-finite coefficient for {axis}")
        if len(self.cx) != len(self.cy):
            raise ShapeError(
                f"Fourier shape {self.name!r}: {len(self.cx)} x coefficients but "
                f"{len(self.cy)} y coefficients"
            )
        if all(v == 0 for v in self.cx[1:] + self.cy[1:]):
            raise ShapeError(f"Fourier shape {self.name!r} is degenerate: a single point")
        object.__setattr__(self, "cx", tuple(float(v) for v in self.cx))
        object.__setattr__(self, "cy", tuple(float(v) for v in self.cy))
        # gamma'(t) = Re sum_m z_m exp(i 2 pi m t) per axis, z_m = 2 pi m (sin + i cos coeff)
        harmonics = (len(self.cx) - 1) // 2
        zx = tuple(
            TWO_PI * m * complex(self.cx[2 * m - 1], self.cx[2 * m])
            for m in range(1, harmonics + 1)
        )
        zy = tuple(
            TWO_PI * m * complex(self.cy[2 * m - 1], self.cy[2 * m])
            for m in range(1, harmonics + 1)
        )
        object.__setattr__(self, "_zx", zx)
        object.__setattr__(self, "_zy", zy)
        object.__setattr__(self, "_sum_weights", {})
        object.__setattr__(self, "_fused", {})
        point_bound, tangent_bound = self.bounds()
        if not (math.isfinite(point_bound) and math.isfinite(tangent_bound)):
            raise ShapeError(
                f"Fourier shape {self.name!r}: coefficients too large, the curve or its "
                "derivative overflows"
            )

    def bounds(self) -> tuple[float, float]:
        # |a sin + b cos| <= hypot(a, b) per harmonic; |Re(z e^(i w t))| <= |z|
        def axis(c: tuple[float, ...]) -> float:
            return abs(c[0]) + sum(math.hypot(c[j], c[j + 1]) for j in range(1, len(c), 2))

        gx, gy = sum(map(abs, self._zx)), sum(map(abs, self._zy))
        return math.hypot(axis(self.cx), axis(self.cy)), math.hypot(gx, gy)

    @property
    def harmonics(self) -> int:
        return (len(self.cx) - 1) // 2

    def point(self, t: float) -> tuple[float, float]:
        x, y = self.cx[0], self.cy[0]
        for m in range(1, self.harmonics + 1):
            s, c = math.sin(TWO_PI * m * t), math.cos(TWO_PI * m * t)
            x += self.cx[2 * m - 1] * s + self.cx[2 * m] * c
            y += self.cy[2 * m - 1] * s + self.cy[2 * m] * c
        return x, y

    def tangent(self, t: float) -> tuple[float, float]:
        dx = dy = 0.0
        for m, (zx, zy) in enumerate(zip(self._zx, self._zy), start=1):
            e = cmath.exp(1j * (TWO_PI * m * t))
            dx += (zx * e).real
            dy += (zy * e).real
        return dx, dy

    def tangent_sum(self, t: float, lead: float, step: float, count: int) -> tuple[float, float]:
        """Closed form: per harmonic the terms form a geometric series in exp(-i 2 pi m step)."""
        weights = self._sum_weights.get((lead, step, count))
        if weights is None:
            weights = self._sum_weights[(lead, step, count)] = self._series(lead, step, count)
        sx = sy = 0.0
        for w, wx, wy in weights:
            e = cmath.exp(1j * (w * t))
            sx += (wx * e).real
            sy += (wy * e).real
        return sx, sy

    def tangent_and_sum(
        self, t: float, lead: float, step: float, count: int
    ) -> tuple[float, float, float, float]:
        """Both from one cos and one sin per harmonic, in real arithmetic.

        Equal to ``tangent`` and ``tangent_sum`` to rounding (tested to 1e-12 of the
        size); an agent calls this once a step, where every operation counts.
        """
        key = (lead, step, count)
        terms = self._fused.get(key)
        if terms is None:
            terms = self._fused[key] = self._fused_terms(lead, step, count)
        cos, sin = math.cos, math.sin
        gx = gy = sx = sy = 0.0
        for w, zxr, zxi, zyr, zyi, wxr, wxi, wyr, wyi in terms:
            c, s = cos(w * t), sin(w * t)
            gx += zxr * c - zxi * s
            gy += zyr * c - zyi * s
            sx += wxr * c - wxi * s
            sy += wyr * c - wyi * s
        return gx, gy, sx, sy

    def _fused_terms(self, lead: float, step: float, count: int) -> tuple:
        """Per harmonic: 2 pi m, then z_m and the series weight of x and y as (re, im)."""
        return tuple(
            (w, zx.real, zx.imag, zy.real, zy.imag, wx.real, wx.imag, wy.real, wy.imag)
            for (zx, zy), (w, wx, wy) in zip(
                zip(self._zx, self._zy), self._series(lead, step, count)
            )
        )

    def _series(self, lead: float, step: float, count: int) -> tuple:
        """Per harmonic m: 2 pi m, and z_m exp(i 2 pi m lead) sum_l exp(-i 2 pi m l step)."""
        out = []
        for m, (zx, zy) in enumerate(zip(self._zx, self._zy), start=1):
            q = cmath.exp(-1j * (TWO_PI * m * step))
            series = complex(count) if abs(1.0 - q) < 1e-12 else q * (1.0 - q**count) / (1.0 - q)
            shift = cmath.exp(1j * (TWO_PI * m * lead)) * series
            out.append((TWO_PI * m, zx * shift, zy * shift))
        return tuple(out)

    def _terms(self, t: Any):
        np = _numpy()
        t = np.asarray(t, dtype=float)
        m = np.arange(1, self.harmonics + 1, dtype=float)
        angle = TWO_PI * t[..., None] * m
        return np, m, np.sin(angle), np.cos(angle)

    def points(self, t: Any) -> np.ndarray:
        np, _, s, c = self._terms(t)
        cx, cy = np.asarray(self.cx), np.asarray(self.cy)
        x = cx[0] + s @ cx[1::2] + c @ cx[2::2]
        y = cy[0] + s @ cy[1::2] + c @ cy[2::2]
        return np.stack([x, y], axis=-1)

    def tangents(self, t: Any) -> np.ndarray:
        np, m, s, c = self._terms(t)
        cx, cy = np.asarray(self.cx), np.asarray(self.cy)
        w = TWO_PI * m
        dx = c @ (w * cx[1::2]) - s @ (w * cx[2::2])
        dy = c @ (w * cy[1::2]) - s @ (w * cy[2::2])
        return np.stack([dx, dy], axis=-1)

    def spec(self) -> dict[str, Any]:
        if self.name in FOURIER_COEFFICIENTS and FOURIER_COEFFICIENTS[self.name] == (
            self.cx,
            self.cy,
        ):
            return {"kind": "builtin", "name": self.name}
        return {"kind": "fourier", "name": self.name, "cx": list(self.cx), "cy": list(self.cy)}


@dataclass(frozen=True)
class PolylineShape(Shape):
    """A closed polyline through ``vertices`` (and back to the first), by arc length.

    At a corner gamma' is the one-sided derivative of the segment that starts there.
    """

    vertices: tuple[tuple[float, float], ...]
    name: str = "polyline"

    def __post_init__(self) -> None:
        verts = []
        for j, p in enumerate(self.vertices):
            if not isinstance(p, (list, tuple)) or len(p) != 2:
                raise ShapeError(f"polyline {self.name!r}: point {j} is not a pair (x, y)")
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p):
                raise ShapeError(f"polyline {self.name!r}: point {j} is not two numbers")
            if not (_is_finite(p[0]) and _is_finite(p[1])):
                raise ShapeError(f"polyline {self.name!r}: point {j} is not finite: {str(p)[:60]}")
            x, y = float(p[0]), float(p[1])
            if not verts or (x, y) != verts[-1]:  # repeated points add no segment
                verts.append((x, y))
        if len(verts) > 1 and verts[-1] == verts[0]:
            verts.pop()
        if len(verts) < 3:
            raise ShapeError(
                f"polyline {self.name!r} is degenerate: {len(verts)} distinct points, need 3"
            )
        x0, y0 = verts[0]
        # collinear up to rounding, relative to the polyline's size (a cross product
        # scales with the square of the coordinates)
        span = max(abs(x - x0) + abs(y - y0) for x, y in verts)
        if all(
            abs((x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)) <= 1e-12 * span * span
            for (x1, y1), (x2, y2) in zip(verts[1:], verts[2:])
        ):
            raise ShapeError(f"polyline {self.name!r} is degenerate: all points are collinear")
        lengths = [math.dist(verts[j], verts[(j + 1) % len(verts)]) for j in range(len(verts))]
        starts = [0.0]
        for ell in lengths[:-1]:
            starts.append(starts[-1] + ell)
        total = starts[-1] + lengths[-1]
        if not math.isfinite(total):
            raise ShapeError(f"polyline {self.name!r}: points too far apart, its length overflows")
        object.__setattr__(self, "vertices", tuple(verts))
        # segment j covers t in [starts[j], starts[j+1]) / total
        object.__setattr__(self, "_starts", tuple(s / total for s in starts))
        object.__setattr__(self, "_total", total)
        object.__setattr__(
            self,
            "_velocity",
            tuple(
                (
                    total * (verts[(j + 1) % len(verts)][0] - verts[j][0]) / lengths[j],
                    total * (verts[(j + 1) % len(verts)][1] - verts[j][1]) / lengths[j],
                )
                for j in range(len(verts))
            ),
        )

    def bounds(self) -> tuple[float, float]:
        """The farthest vertex, and the speed: the perimeter (arc length over t in [0, 1))."""
        return max(math.hypot(x, y) for x, y in self.vertices), self._total

    def _segment(self, t: float) -> tuple[int, float]:
        t = _wrap_t(t)
        j = bisect.bisect_right(self._starts, t) - 1
        return j, t - self._starts[j]

    def point(self, t: float) -> tuple[float, float]:
        j, local = self._segment(t)
        vx, vy = self._velocity[j]
        x, y = self.vertices[j]
        return x + local * vx, y + local * vy

    def tangent(self, t: float) -> tuple[float, float]:
        return self._velocity[self._segment(t)[0]]

    def _segments(self, t: Any):
        np = _numpy()
        t = np.mod(np.asarray(t, dtype=float), 1.0)
        t = np.where(t >= 1.0, 0.0, t)
        starts = np.asarray(self._starts)
        j = np.searchsorted(starts, t, side="right") - 1
        return np, j, t - starts[j]

    def points(self, t: Any) -> np.ndarray:
        np, j, local = self._segments(t)
        return np.asarray(self.vertices)[j] + local[..., None] * np.asarray(self._velocity)[j]

    def tangents(self, t: Any) -> np.ndarray:
        np, j, _ = self._segments(t)
        return np.asarray(self._velocity)[j]

    def spec(self) -> dict[str, Any]:
        builtin = {"square": SQUARE_POINTS, "star": STAR_POINTS}.get(self.name)
        if builtin is not None and self.vertices == builtin:
            return {"kind": "builtin", "name": self.name}
        return {"kind": "polyline", "name": self.name, "points": [list(p) for p in self.vertices]}


def _heart_point(a: Any, m: Any) -> tuple[Any, Any]:
    """The heart at angle a = 2 pi t; ``m`` is ``math`` (floats) or numpy (arrays)."""
    return m.sin(a) ** 3, (m.cos(a) - m.cos(2 * a)) / (3.0 - m.cos(3 * a) / 6.0)


def _heart_tangent(a: Any, m: Any) -> tuple[Any, Any]:
    """d/dt of ``_heart_point`` (quotient rule for y), with ``m`` as there."""
    s = m.sin(a)
    dx = 3.0 * s * s * m.cos(a) * TWO_PI
    num = m.cos(a) - m.cos(2 * a)
    den = 3.0 - m.cos(3 * a) / 6.0
    dnum = (-s + 2.0 * m.sin(2 * a)) * TWO_PI
    dden = 0.5 * m.sin(3 * a) * TWO_PI
    return dx, (dnum * den - num * dden) / (den * den)


@dataclass(frozen=True)
class HeartShape(Shape):
    """gamma(t) = (sin^3(2 pi t), (cos 2 pi t - cos 4 pi t) / (3 - cos(6 pi t) / 6))."""

    name: str = "heart"

    def point(self, t: float) -> tuple[float, float]:
        return _heart_point(TWO_PI * t, math)

    def tangent(self, t: float) -> tuple[float, float]:
        return _heart_tangent(TWO_PI * t, math)

    def points(self, t: Any) -> np.ndarray:
        np = _numpy()
        return np.stack(_heart_point(TWO_PI * np.asarray(t, dtype=float), np), axis=-1)

    def tangents(self, t: Any) -> np.ndarray:
        np = _numpy()
        return np.stack(_heart_tangent(TWO_PI * np.asarray(t, dtype=float), np), axis=-1)

    def bounds(self) -> tuple[float, float]:
        # |x| <= 1, |y| <= 2 / (17/6), |x'| <= 3 (2 pi),
        # |y'| <= (3 (19/6) + 2 (1/2)) 2 pi / (17/6)^2 (quotient rule, term by term)
        den = 17.0 / 6.0
        return math.hypot(1.0, 2.0 / den), math.hypot(
            3.0 * TWO_PI, (3.0 * 19.0 / 6.0 + 1.0) * TWO_PI / (den * den)
        )

    def spec(self) -> dict[str, Any]:
        return {"kind": "builtin", "name": "heart"}


def builtin_shape(name: str) -> Shape:
    if name in FOURIER_COEFFICIENTS:
        cx, cy = FOURIER_COEFFICIENTS[name]
        return FourierShape(cx, cy, name=name)
    if name == "square":
        return PolylineShape(SQUARE_POINTS, name="square")
    if name == "star":
        return PolylineShape(STAR_POINTS, name="star")
    if name == "heart":
        return HeartShape()
    raise ShapeError(f"unknown shape {name!r}; built-in shapes are {', '.join(BUILTIN_NAMES)}")


def _sequence(value: Any, what: str) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise ShapeError(f"{what} must be a list, got {type(value).__name__}")
    return tuple(value)


def shape_from_spec(spec: dict[str, Any]) -> Shape:
    """Rebuild a shape from ``Shape.spec()`` (as stored in a run configuration)."""
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ShapeError(f"a shape spec is a dict with a 'kind'; got {type(spec).__name__}")
    kind = spec["kind"]
    name = spec.get("name", kind)
    if not isinstance(name, str) or not isinstance(kind, str):
        raise ShapeError("a shape spec's 'kind' and 'name' must be strings")
    if kind == "builtin":
        return builtin_shape(name)
    if kind == "fourier":
        cx = _sequence(spec.get("cx", ()), f"Fourier shape {name!r}: cx")
        cy = _sequence(spec.get("cy", ()), f"Fourier shape {name!r}: cy")
        return FourierShape(cx, cy, name=name)
    if kind == "polyline":
        points = _sequence(spec.get("points", ()), f"polyline {name!r}: points")
        return PolylineShape(
            tuple(_sequence(p, f"polyline {name!r}: point {j}") for j, p in enumerate(points)),
            name=name,
        )
    raise ShapeError(f"unknown shape kind {kind[:40]!r}; expected builtin, fourier or polyline")


def check_scale(shape: Shape, eta: float) -> tuple[float, float]:
    """(point, tangent) bounds of the curve a run traces, the shape scaled by 1 / eta;
    ShapeError if either exceeds MAX_EXTENT (or overflows)."""
    point_bound, tangent_bound = shape.bounds()
    scaled = (point_bound / eta, tangent_bound / eta)
    if not all(bound <= MAX_EXTENT for bound in scaled):  # False for inf and nan
        raise ShapeError(
            f"shape {shape.name!r} scaled by 1/eta = {1.0 / eta:.3g} reaches "
            f"{max(scaled):.3g}, beyond {MAX_EXTENT:g}: make the shape smaller or eta larger"
        )
    return scaled


def _closed_points(
    points: Sequence[Sequence[float]], source: str
) -> tuple[tuple[float, float], ...]:
    """Check that a user's point list is closed (last point repeats the first)."""
    if len(points) == 0:
        raise ShapeError(f"{source}: no points")
    pts = []
    for j, p in enumerate(points):
        try:
            if not isinstance(p, (list, tuple)) or isinstance(p, bool):
                raise TypeError
            x, y = (_coordinate(v) for v in p)
        except (TypeError, ValueError, OverflowError):
            raise ShapeError(f"{source}: point {j} is not two numbers: {str(p)[:60]}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ShapeError(f"{source}: point {j} is not finite: {str(p)[:60]}")
        pts.append((x, y))
    span = max(max(abs(x), abs(y)) for x, y in pts) or 1.0
    if math.dist(pts[0], pts[-1]) > 1e-9 * span:
        raise ShapeError(
            f"{source}: the polyline is not closed: it ends at {pts[-1]} but starts at {pts[0]}; "
            "repeat the first point at the end to close it"
        )
    return tuple(pts)


def load_shape(name_or_path: str) -> Shape:
    """A built-in name, or a file: CSV of x,y rows (a header row is allowed), or JSON.

    A JSON file holds a list of [x, y] points, {"points": [...]}, or Fourier
    coefficients {"cx": [...], "cy": [...]} of any order. A polyline file must
    be closed: its last point repeats its first.
    """
    if name_or_path in BUILTIN_NAMES:
        return builtin_shape(name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise ShapeError(
            f"shape {name_or_path!r} is neither a built-in ({', '.join(BUILTIN_NAMES)}) "
            "nor an existing file"
        )
    try:
        return _load_file(path)
    except ShapeError as exc:
        if str(path) in str(exc):
            raise
        raise ShapeError(f"{path}: {exc}") from None


def _load_file(path: Path) -> Shape:
    name = path.stem
    if path.suffix.lower() == ".json":
        try:
            data = read_json(path, "shape file")
        except JsonFileError as exc:
            raise ShapeError(str(exc)) from None
        if isinstance(data, dict) and ("cx" in data or "cy" in data):
            cx = _sequence(data.get("cx", ()), f"{path}: cx")
            return FourierShape(cx, _sequence(data.get("cy", ()), f"{path}: cy"), name=name)
        if isinstance(data, dict):
            data = data.get("points", [])
        if not isinstance(data, list):
            raise ShapeError(
                f"{path}: expected a list of points, {{'points': ...}} or {{'cx', 'cy'}}"
            )
        return PolylineShape(_closed_points(data, str(path)), name=name)
    if path.suffix.lower() == ".csv":
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise ShapeError(f"shape file {str(path)!r} cannot be read: {exc}") from None
        rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
        if rows and not _is_number(rows[0][0]):
            rows = rows[1:]  # header
        return PolylineShape(_closed_points(rows, str(path)), name=name)
    raise ShapeError(f"{path}: unknown shape file type {path.suffix!r}; use .csv or .json")


def _coordinate(value: Any) -> float:
    """A number of a shape file: a JSON number or a CSV cell (text), never a bool."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise TypeError(value)
    return float(value)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
