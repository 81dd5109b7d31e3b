"""Desired trajectories of the flat output, the axle centre ``(x, y)``.

A trajectory is called as ``traj(t, order=k)`` and returns the ``k``-th
derivative of the position, shape ``(..., 2)`` in metres and seconds. New
trajectories subclass :class:`Trajectory` and implement ``__call__``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, real
from ._series import ExpressionStacks, check_order, polyval

__all__ = ["Trajectory", "PolynomialTrajectory", "ExpressionTrajectory", "WaypointTrajectory", "paper_trajectory"]

#: Largest time stretch ``λ`` that ``max_speed`` / ``max_acceleration`` may ask of waypoints.
MAX_TIME_SCALE = 1e6


class Trajectory(ABC):
    """A planar curve ``(x_d(t), y_d(t))`` with exact derivatives."""

    @abstractmethod
    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        """The ``order``-th derivative of the desired position.

        Parameters
        ----------
        t : array_like, shape (...)
        order : int

        Returns
        -------
        ndarray, shape (..., 2)
        """

    def flag(self, t: ArrayLike, count: int) -> NDArray[np.float64]:
        """Derivatives ``0 … count-1`` stacked: shape ``(..., count, 2)``.

        This is the flat-output "flag" that :mod:`varipole.flatness` maps to
        states and inputs.
        """
        return np.stack([self(t, order=k) for k in range(count)], axis=-2)

    def flag_into(self, t: NDArray[np.float64], count: int, out: NDArray[np.float64]) -> None:
        """:meth:`flag` written into ``out[..., :2 count]``, flattened (``z, z', …``, each ``(x, y)``).

        ``out`` has shape ``t.shape + (c,)``, ``c >= 2 count``: the leading
        columns of a controller's reference rows. Subclasses that can write
        there directly (the expression tapes) skip the copy.
        """
        out[..., : 2 * count] = self.flag(t, count).reshape(t.shape + (2 * count,))

    def _flag_tapes(self, count: int) -> tuple[tuple, ...] | None:
        """The C tapes that compute :meth:`flag_into`'s columns (:meth:`varipole.expressions.Stack.tapes`), or None."""
        return None


class PolynomialTrajectory(Trajectory):
    """Polynomials in ``t`` for each axis.

    Parameters
    ----------
    x, y : array_like, shape (deg + 1,)
        Coefficients in increasing powers: ``x[p]`` multiplies ``t**p``.
    """

    def __init__(self, x: ArrayLike, y: ArrayLike) -> None:
        cx, cy = (np.atleast_1d(np.asarray(c, dtype=float)) for c in (x, y))
        if cx.ndim != 1 or cy.ndim != 1:
            raise ScenarioError("trajectory", f"polynomial coefficients must be 1-D; got shapes {cx.shape}, {cy.shape}.")
        n = max(cx.size, cy.size)
        coeffs = np.zeros((2, n))
        coeffs[0, : cx.size] = cx
        coeffs[1, : cy.size] = cy
        if not np.all(np.isfinite(coeffs)):
            raise ScenarioError("trajectory", "polynomial coefficients must be finite.")
        self.coeffs = coeffs

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        return polyval(self.coeffs, t, order)

    def __repr__(self) -> str:
        return f"PolynomialTrajectory({self.coeffs[0].tolist()!r}, {self.coeffs[1].tolist()!r})"


class ExpressionTrajectory(Trajectory):
    """Each axis written as text in ``t``, differentiated symbolically.

    Parameters
    ----------
    x, y : str
        E.g. ``"3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"``.
    field : str
        Scenario key used in error messages.
    """

    def __init__(self, x: str, y: str, *, field: str = "trajectory") -> None:
        from .expressions import Expression

        self.texts = (x, y)
        self.exprs = (Expression(x, field=f"{field}.x"), Expression(y, field=f"{field}.y"))
        for e in self.exprs:
            if e.is_complex:
                raise ScenarioError(e.field, f"a trajectory must be real; got {e.text!r} (uses I).")
        self._stacks = ExpressionStacks(self.exprs, float)

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        return self._stacks(t, (check_order(order),))[..., 0, :]

    def flag(self, t: ArrayLike, count: int) -> NDArray[np.float64]:
        """Derivatives ``0 … count-1`` stacked: shape ``(..., count, 2)``, in one evaluation."""
        return self._stacks(t, tuple(range(count)))

    def flag_into(self, t: NDArray[np.float64], count: int, out: NDArray[np.float64]) -> None:
        if t.ndim == 1 and out.ndim == 2 and out.flags.c_contiguous and out.dtype == np.float64:
            self._stacks.into(t, tuple(range(count)), out)  # the tapes write the rows' columns themselves
        else:
            super().flag_into(t, count, out)

    def _flag_tapes(self, count: int) -> tuple[tuple, ...] | None:
        return self._stacks.tapes(tuple(range(count)))

    def __repr__(self) -> str:
        return f"ExpressionTrajectory({self.texts[0]!r}, {self.texts[1]!r})"


def paper_trajectory() -> PolynomialTrajectory:
    """The paper's S-curve (METHOD §5), ``t ∈ [0, 20]`` s."""
    return PolynomialTrajectory([0.0, 0.15, -1.125e-2, 3.75e-4], [0.0, 0.0, 9e-3, -3e-4])


class WaypointTrajectory(Trajectory):
    """A smooth curve through timed waypoints: quintic splines, C^4 between stops.

    The robot rests at the first and last waypoint and at every stop (zero
    velocity and acceleration there), so a stop may be a cusp where the
    motion reverses. Between stops one quintic B-spline interpolates the
    waypoints; it is continuous up to the fourth derivative, more than the
    dynamic law's third. Before the first and after the last time the
    position is held.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing waypoint times, s.
    points : array_like, shape (N, 2)
        Waypoint positions, m.
    stops : sequence of float
        Interior waypoint times at which the robot stops.
    max_speed, max_acceleration : float, optional
        If given, all times are stretched by the smallest factor
        ``λ >= 1`` that keeps ``|z'| <= max_speed`` and ``|z''| <= max_acceleration``
        (speed scales as ``1/λ``, acceleration as ``1/λ²``); see :attr:`time_scale`.
        ``λ`` may be at most :data:`MAX_TIME_SCALE`.
    field : str
        Scenario key used in error messages.
    """

    def __init__(
        self,
        times: ArrayLike,
        points: ArrayLike,
        *,
        stops: tuple[float, ...] | list[float] = (),
        max_speed: float | None = None,
        max_acceleration: float | None = None,
        field: str = "trajectory",
    ) -> None:
        times = np.asarray(times, dtype=float)
        points = np.asarray(points, dtype=float)
        if times.ndim != 1 or times.size < 2 or points.shape != (times.size, 2):
            raise ScenarioError(f"{field}.points", f"needs at least 2 waypoints [t, x, y]; got {times.size}.")
        if not (np.all(np.isfinite(times)) and np.all(np.isfinite(points))):
            raise ScenarioError(f"{field}.points", "waypoints must be finite.")
        big = np.nonzero(np.abs(np.column_stack([times, points])).max(axis=1) > MAX_MAGNITUDE)[0]
        if big.size:
            raise ScenarioError(f"{field}.points[{big[0]}]", f"must be [t, x, y] of magnitude <= {MAX_MAGNITUDE:g} "
                                f"(s, m); got [{times[big[0]]:g}, {points[big[0], 0]:g}, {points[big[0], 1]:g}].")  # fmt: skip
        bad = np.nonzero(np.diff(times) <= 0)[0]
        if bad.size:
            i = int(bad[0]) + 1
            raise ScenarioError(
                f"{field}.points[{i}]",
                f"waypoint times must increase strictly; got t = {times[i]:g} after {times[i - 1]:g}.",
            )
        cuts = [0]
        for s in stops:
            hit = np.nonzero(np.isclose(times, s, rtol=0, atol=1e-9))[0]
            if hit.size == 0 or hit[0] in (0, times.size - 1):
                raise ScenarioError(f"{field}.stops", f"must be times of interior waypoints; got {s:g}.")
            cuts.append(int(hit[0]))
        cuts = sorted(set(cuts)) + [times.size - 1]
        self.segments = tuple((times[a : b + 1], points[a : b + 1]) for a, b in zip(cuts[:-1], cuts[1:]))
        self.field = field
        self.time_scale = 1.0
        self._fit(1.0)
        for key, limit in (("max_speed", max_speed), ("max_acceleration", max_acceleration)):
            if limit is not None:
                real(limit, f"{field}.{key}", positive=True)
        if max_speed is not None or max_acceleration is not None:
            t = np.linspace(times[0], times[-1], 4001)
            stretch = {
                "max_speed": np.hypot(*self(t, 1).T).max() / max_speed if max_speed else 1.0,
                "max_acceleration": np.sqrt(np.hypot(*self(t, 2).T).max() / max_acceleration) if max_acceleration else 1.0,
            }  # fmt: skip
            key = max(stretch, key=lambda name: stretch[name])
            if not stretch[key] <= MAX_TIME_SCALE:
                raise ScenarioError(f"{field}.{key}", f"would slow the waypoint times down {stretch[key]:.3g} times; "
                                    f"at most {MAX_TIME_SCALE:g}: raise `{key}`.")  # fmt: skip
            self._fit(max(1.0, *stretch.values()))

    def _fit(self, lam: float) -> None:
        from scipy.interpolate import make_interp_spline

        self.time_scale = float(lam)
        rest = ([(1, np.zeros(2)), (2, np.zeros(2))], [(1, np.zeros(2)), (2, np.zeros(2))])
        splines = []
        for t, p in self.segments:
            ts = t * lam
            if t.size == 2:  # two points: the quintic rest-to-rest blend
                splines.append(_quintic_blend(ts[0], ts[-1], p[0], p[-1]))
            else:
                splines.append(make_interp_spline(ts, p, k=5, bc_type=rest))
        self._splines = splines
        self._bounds = np.array([t[0] * lam for t, _ in self.segments] + [self.segments[-1][0][-1] * lam])

    @property
    def end_time(self) -> float:
        """Time of the last waypoint (after time scaling), s."""
        return float(self._bounds[-1])

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        from ._series import check_order

        order = check_order(order)
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (2,))
        tc = np.clip(t, self._bounds[0], self._bounds[-1])
        seg = np.clip(np.searchsorted(self._bounds, tc, side="right") - 1, 0, len(self._splines) - 1)
        for i, spl in enumerate(self._splines):
            mask = seg == i
            if mask.any():
                out[mask] = spl(tc[mask], nu=order) if order <= 5 else 0.0
        if order > 0:
            out[(t < self._bounds[0]) | (t > self._bounds[-1])] = 0.0
        return out

    def __repr__(self) -> str:
        return f"WaypointTrajectory({len(self.segments)} segment(s), time_scale={self.time_scale:g})"


def _quintic_blend(t0: float, t1: float, p0: NDArray, p1: NDArray):
    """Rest-to-rest quintic from ``p0`` at ``t0`` to ``p1`` at ``t1``, as a callable ``f(t, nu)``."""
    from numpy.polynomial import polynomial as P

    T = t1 - t0
    base = np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])  # s(τ) = 10τ³ - 15τ⁴ + 6τ⁵

    def f(t: NDArray, nu: int = 0) -> NDArray:
        tau = (t - t0) / T
        s = P.polyval(tau, P.polyder(base, nu) if nu else base) / T**nu
        return p0 + np.multiply.outer(s, p1 - p0) if nu == 0 else np.multiply.outer(s, p1 - p0)

    return f
