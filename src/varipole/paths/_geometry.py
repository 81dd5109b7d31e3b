"""Geometric paths: a planar curve ``z(s)`` with no clock, split at its cusps.

A path is a tuple of :class:`PathSegment`; the robot stops between two
segments (a cusp, where the motion reverses). Each segment is a curve
``z(s)``, ``0 <= s <= length``, with exact derivatives to the fifth order
(a quintic spline through or near the points, or an expression pair in
``s``), so the curvature and its derivative are continuous: the dynamic law
needs ``z'''``. The parameter is the chord length of the points (close to
the arc length); the timing does not assume it is the arc length.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._numbers import real
from ._csv import check_points

__all__ = ["PathSegment", "GeometricPath", "path_from_points", "path_from_expressions", "cusp_indices"]

#: Degree of the path splines: quintic, continuous up to the fourth derivative.
DEGREE = 5
#: With ``smoothing``, cusps are looked for between directions over this many times ``smoothing`` (m).
CUSP_REACH = 20.0


@dataclass(frozen=True)
class PathSegment:
    """One piece of a path between stops.

    Attributes
    ----------
    curve : callable
        ``curve(s, order)`` -> ndarray, shape ``(..., 2)``: the ``order``-th derivative of ``z`` at ``s``, m.
    length : float
        The parameter runs over ``[0, length]`` (m of chord length for points).
    direction : {1, -1}
        1 where the robot drives forwards along the segment, -1 backwards.
    """

    curve: Callable[[NDArray, int], NDArray]
    length: float
    direction: int = 1

    def flag(self, s: ArrayLike, count: int) -> NDArray[np.float64]:
        """``z, z', ...`` (``count`` of them) at ``s``: shape ``(..., count, 2)``."""
        s = np.asarray(s, dtype=float)
        return np.stack([self.curve(s, k) for k in range(count)], axis=-2)


@dataclass(frozen=True)
class GeometricPath:
    """A path without a clock: segments joined at stops (cusps).

    Build one with :func:`path_from_points` or :func:`path_from_expressions`;
    time it with :func:`varipole.paths.time_path`.
    """

    segments: tuple[PathSegment, ...]

    def __post_init__(self) -> None:
        if not self.segments:
            raise ScenarioError("path", "needs at least one segment.")

    @property
    def length(self) -> float:
        """Sum of the segments' parameter lengths, m."""
        return float(sum(seg.length for seg in self.segments))


def _bspline_curve(spline: Any) -> Callable[[NDArray, int], NDArray]:
    def curve(s: NDArray, order: int = 0) -> NDArray:
        if order > spline.k:
            return np.zeros(np.shape(s) + (2,))
        return spline(s, nu=order)

    return curve


def _fit(u: NDArray, points: NDArray, smoothing: float | None) -> Any:
    from scipy.interpolate import make_interp_spline, make_splprep

    k = min(DEGREE, points.shape[0] - 1)
    if smoothing and points.shape[0] > DEGREE + 1:
        spline, _ = make_splprep(points.T, u=u, k=DEGREE, s=2 * points.shape[0] * smoothing**2)
        from scipy.interpolate import BSpline

        c = np.asarray(spline.c)  # rebuilt with the coefficients as (n, 2): values batch-first, (..., 2)
        return BSpline(spline.t, c if c.shape[-1] == 2 else c.T, spline.k)
    return make_interp_spline(u, points, k=k)


def cusp_indices(points: NDArray, *, reach: float = 0.0) -> list[int]:
    """Interior points where the motion reverses: incoming and outgoing directions more than 90° apart.

    Parameters
    ----------
    points : ndarray, shape (N, 2)
    reach : float
        With noisy points, the directions are taken over neighbours at least this far (m) away;
        of consecutive reversing points, the sharpest one is kept.

    Returns
    -------
    list of int
    """
    n = points.shape[0]
    if n < 3:
        return []
    if reach <= 0:
        d = np.diff(points, axis=0)
        cos = np.einsum("ij,ij->i", d[:-1], d[1:]) / (np.hypot(*d[:-1].T) * np.hypot(*d[1:].T))
        return [int(i) + 1 for i in np.nonzero(cos < 0)[0]]
    chord = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(points, axis=0).T))])
    back = np.searchsorted(chord, chord - reach, side="right") - 1
    ahead = np.searchsorted(chord, chord + reach, side="left")
    inner = np.nonzero((back >= 0) & (ahead < n))[0]
    d_in = points[inner] - points[back[inner]]
    d_out = points[ahead[inner]] - points[inner]
    cos = np.einsum("ij,ij->i", d_in, d_out) / (np.hypot(*d_in.T) * np.hypot(*d_out.T))
    flagged = inner[cos < 0]
    cos_of = dict(zip(inner.tolist(), cos.tolist()))
    found: list[int] = []
    for group in np.split(flagged, np.nonzero(np.diff(flagged) > 1)[0] + 1) if flagged.size else []:
        found.append(int(min(group, key=lambda i: cos_of[int(i)])))
    return found


def path_from_points(
    points: ArrayLike,
    *,
    smoothing: float | None = None,
    direction: int = 1,
    field: str = "trajectory.points",
    lines: NDArray | None = None,
    origin: str = "",
) -> GeometricPath:
    """A path through (or, with ``smoothing``, near) planar points, split at its cusps.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        At least two points, m; consecutive points must differ.
    smoothing : float, optional
        For recorded, noisy points: the standard deviation of their noise per coordinate, m. A
        smoothing quintic spline (scipy's ``make_splprep``) then keeps the sum of squared
        distances to the points within ``2 N smoothing²``. ``None`` or 0 interpolates.
    direction : {1, -1}
        Driving direction along the first segment; it alternates at every cusp.
    field, lines, origin
        For messages: the scenario key, and the file lines and name the points came from.

    Returns
    -------
    GeometricPath
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ScenarioError(field, f"must be a list of [x, y] points; got an array of shape {pts.shape}.")
    if not np.all(np.isfinite(pts)):
        i = int(np.nonzero(~np.all(np.isfinite(pts), axis=1))[0][0])
        raise ScenarioError(field, f"point {i} is not finite: ({pts[i, 0]}, {pts[i, 1]}).")
    check_points(pts, field=field, lines=lines, origin=origin)
    if smoothing is not None:
        smoothing = real(smoothing, field.rsplit(".", 1)[0] + ".smoothing", nonnegative=True)
    if direction not in (1, -1):
        raise ScenarioError("direction", f"must be 1 (forwards) or -1 (backwards); got {direction!r}.")
    cuts = [0, *cusp_indices(pts, reach=CUSP_REACH * smoothing if smoothing else 0.0), pts.shape[0] - 1]
    pieces = [pts[a : b + 1] for a, b in zip(cuts[:-1], cuts[1:])]
    params = [np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(seg, axis=0).T))]) for seg in pieces]
    fits = [_fit(u, seg, smoothing) for u, seg in zip(params, pieces)]
    if len(fits) > 1:
        fits = _joined_at_cusps(fits, params, pieces, smoothing)
    segments = [PathSegment(_bspline_curve(f), float(u[-1]), direction * (-1) ** n)
                for n, (f, u) in enumerate(zip(fits, params))]  # fmt: skip
    return GeometricPath(tuple(segments))


def _joined_at_cusps(fits: list[Any], params: list[NDArray], pieces: list[NDArray], smoothing: float | None) -> list[Any]:
    """The segments' fits with one point and one tangent line at every cusp, so the heading is continuous there.

    A differential-drive robot that stops and reverses keeps its heading, and the flatness laws cannot turn it
    at rest: the segments meeting at a cusp must share the tangent line there, or the reference's heading jumps
    (and the law, dividing by a vanishing speed, cuts its commands to turn the robot at the stop). The shared
    line bisects the incoming direction and the reversed outgoing one of the first fits. An interpolating fit is
    made again with that tangent (unit: the parameter is the chord length) and no curvature at the cusp (at an
    end that is not a cusp, the natural conditions: third and fourth derivatives zero); a smoothing fit gets its
    three end coefficients moved onto the shared point (the mean of the two fits' ends) and line, straight
    there too. Without curvature at the stop the turning rate the reference asks for near it vanishes, and so
    does what the low-speed guard (which scales the turning command down by ``|v| / v_min``) leaves undone:
    at rest the flat output does not see the turning rate, so a rate left at the stop would turn the robot.
    """
    from scipy.interpolate import BSpline, make_interp_spline

    def unit(d: NDArray) -> NDArray:
        return d / np.hypot(*d)

    tangents, joints = [], []
    for i in range(len(fits) - 1):
        t_in, t_out = unit(fits[i](params[i][-1], nu=1)), unit(fits[i + 1](0.0, nu=1))
        tangents.append(unit(t_in - t_out))
        joints.append(pieces[i][-1] if not smoothing else (fits[i](params[i][-1]) + fits[i + 1](0.0)) / 2)
    out = []
    for i, (fit, u, seg) in enumerate(zip(fits, params, pieces)):
        start = -tangents[i - 1] if i > 0 else None  # leaving a cusp: along the reversed line
        end = tangents[i] if i < len(tangents) else None
        if not smoothing:
            zero = np.zeros(2)
            left = [(1, start), (2, zero)] if start is not None else [(3, zero), (4, zero)]
            right = [(1, end), (2, zero)] if end is not None else [(3, zero), (4, zero)]
            out.append(make_interp_spline(u, seg, k=DEGREE, bc_type=(left, right)))
            continue
        knots, c = fit.t, np.array(fit.c, dtype=float)
        if start is not None:
            c = _clamped_start(knots, c, joints[i - 1], start)
        if end is not None:  # the same on the reversed curve s -> length - s
            c = _clamped_start(knots[-1] - knots[::-1], c[::-1], joints[i], -end)[::-1]
        out.append(BSpline(knots, c, fit.k))
    return out


def _clamped_start(knots: NDArray, c: NDArray, point: NDArray, tangent: NDArray) -> NDArray:
    """Coefficients of a clamped B-spline of degree 5 moved so that it starts at ``point`` along ``tangent``, straight.

    ``z(0) = c0``; ``z'(0)`` is along ``c1 - c0``; ``z''(0) = 0`` when ``c2 - c1`` continues ``c1 - c0`` in the
    ratio of their knot spans. ``c1`` keeps its distance from ``c0``; only the first three coefficients move,
    so the curve changes over its first six knot spans only.
    """
    k = DEGREE
    c = c.copy()
    reach = np.hypot(*(c[1] - c[0]))
    c[0] = point
    c[1] = point + reach * tangent
    c[2] = c[1] + (c[1] - c[0]) * (knots[k + 2] - knots[2]) / (knots[k + 1] - knots[1])
    return c


_S_NAME = re.compile(r"(?<![A-Za-z0-9_.])s(?![A-Za-z0-9_])")
_T_NAME = re.compile(r"(?<![A-Za-z0-9_.])t(?![A-Za-z0-9_])")


def path_from_expressions(
    x: str, y: str, s_range: tuple[float, float], *, direction: int = 1, field: str = "trajectory"
) -> GeometricPath:
    """A one-segment path written as text in ``s``, e.g. ``x = "2*cos(s)"``, ``y = "sin(2*s)"``.

    Parameters
    ----------
    x, y : str
        Expressions in ``s`` (the syntax of every varipole expression, with ``s`` in place of ``t``).
    s_range : (float, float)
        ``s`` runs from ``s_range[0]`` to ``s_range[1] > s_range[0]``.
    """
    from ..trajectories import ExpressionTrajectory

    texts = []
    for axis, text in (("x", x), ("y", y)):
        if _T_NAME.search(text):
            raise ScenarioError(f"{field}.{axis}", f"a path is written in s, not t; got {text!r}.")
        texts.append(_S_NAME.sub("t", text))
    s0, s1 = (real(v, f"{field}.s") for v in s_range)
    if not s1 > s0:
        raise ScenarioError(f"{field}.s", f"must be [start, end] with end > start; got [{s0:g}, {s1:g}].")
    expr = ExpressionTrajectory(*texts, field=field)

    def curve(s: NDArray, order: int = 0) -> NDArray:
        return expr(np.asarray(s) + s0, order)

    return GeometricPath((PathSegment(curve, s1 - s0, direction),))
