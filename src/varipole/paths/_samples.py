"""Timed plans made elsewhere: ``[trajectory] type = "samples"``, rows ``t, x, y``.

The plan is interpolated (or, with ``smoothing``, approximated) by a quintic
spline in time, continuous up to the fourth derivative, with the plan's own
velocity at both ends: no rest is imposed where the plan does not rest.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._numbers import real
from .._series import check_order
from ..trajectories import Trajectory

__all__ = ["SampledTrajectory"]


class SampledTrajectory(Trajectory):
    """A timed plan ``(t_i, x_i, y_i)`` as a trajectory with continuous third derivative.

    Times are taken relative to the first sample. Between the first and the
    last sample a quintic B-spline (scipy's ``make_interp_spline``, or
    ``make_splprep`` with ``smoothing``) runs through the samples. Its end
    velocities are the plan's (``velocities`` if given, else those of the
    not-a-knot interpolant), and so are its end accelerations. After the
    last sample the reference goes on at the final velocity (zero
    acceleration); a plan ending at rest therefore holds its last point.

    Parameters
    ----------
    times : array_like, shape (N,)
        Strictly increasing, s; at least 2.
    points : array_like, shape (N, 2)
        m.
    velocities : array_like, shape (N, 2), optional
        The plan's velocities (m/s); only the first and the last are used, as end conditions.
    smoothing : float, optional
        For noisy recordings: the standard deviation of the position noise per coordinate, m (the
        smoothing spline's sum of squared distances is at most ``2 N smoothing²``); the end
        conditions are then those of the smoothing spline.
    field : str
        Scenario key used in messages.
    lines : ndarray of int, optional
        File lines of the samples, ``origin`` the file, for messages.
    """

    def __init__(
        self,
        times: ArrayLike,
        points: ArrayLike,
        *,
        velocities: ArrayLike | None = None,
        smoothing: float | None = None,
        field: str = "trajectory",
        lines: NDArray | None = None,
        origin: str = "",
    ) -> None:
        from scipy.interpolate import make_interp_spline, make_splprep

        t = np.asarray(times, dtype=float)
        p = np.asarray(points, dtype=float)
        if t.ndim != 1 or p.shape != (t.size, 2):
            raise ScenarioError(field, f"needs times (N,) and points (N, 2); got shapes {t.shape}, {p.shape}.")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ScenarioError(field, "the samples must be finite.")
        if t.size < 2:
            raise ScenarioError(field, f"{origin + ': ' if origin else ''}needs at least 2 samples; got {t.size}.")
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if bad.size:
            i = int(bad[0]) + 1
            place = f"{origin}, line {int(lines[i])}" if lines is not None else f"sample {i}"
            raise ScenarioError(field, f"{place}: times must increase strictly; got t = {t[i]:g} after {t[i - 1]:g}.")
        t = t - t[0]
        k = min(5, t.size - 1)
        if smoothing is not None:
            smoothing = real(smoothing, f"{field}.smoothing", nonnegative=True)
        if smoothing and t.size > 6:
            spline, _ = make_splprep(p.T, u=t, k=5, s=2 * t.size * smoothing**2)
            from scipy.interpolate import BSpline

            c = np.asarray(spline.c)
            spline = BSpline(spline.t, c if c.shape[-1] == 2 else c.T, spline.k)
        else:
            spline = make_interp_spline(t, p, k=k)
            if velocities is not None and k == 5:
                v = np.asarray(velocities, dtype=float)
                acc = spline(t[[0, -1]], nu=2)
                ends = ([(1, v[0]), (2, acc[0])], [(1, v[-1]), (2, acc[1])])
                spline = make_interp_spline(t, p, k=5, bc_type=ends)
        self._spline = spline
        self._k = spline.k
        self.end_time = float(t[-1])
        self._end = spline(self.end_time, nu=0), spline(self.end_time, nu=1)
        self.info: Mapping[str, Any] = {"type": "samples", "samples": int(t.size), "end_time": self.end_time}

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        order = check_order(order)
        t = np.asarray(t, dtype=float)
        tc = np.clip(t, 0.0, self.end_time)
        out = self._spline(tc, nu=order) if order <= self._k else np.zeros(t.shape + (2,))
        late = t > self.end_time
        if late.any():  # straight on at the final velocity
            dt = (t[late] - self.end_time)[..., None]
            out[late] = {0: self._end[0] + dt * self._end[1], 1: np.broadcast_to(self._end[1], dt.shape[:-1] + (2,))}.get(
                order, 0.0)  # fmt: skip
        return out

    def __repr__(self) -> str:
        return f"SampledTrajectory({self.info['samples']} samples, end_time={self.end_time:g})"
