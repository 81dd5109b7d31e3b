"""The time-optimal duration of a path under varipole's limits, computed by toppra (the test oracle).

The constraint coefficients are derived here from the flatness maps
(:func:`varipole.flatness.dynamic_from_flat`, ``RobotParams.torques``), not
from :mod:`varipole.paths._timing`: every demand is linear in
``(u, x) = (s̈, ṡ²)``, so it is ``a u + b x`` with ``b`` its value at
``(ṡ, s̈) = (1, 0)`` and ``a`` the change from there to ``(1, 1)``. toppra's
reachability analysis (its own LP solver) then gives the optimum.
"""

from __future__ import annotations

import numpy as np


def _signed_demands(seg, s, sd, sdd, robot):
    """``(v, omega, v', omega', tau_r, tau_l)`` along ``seg`` at ``s`` for ``ṡ = sd``, ``s̈ = sdd`` (s⃛ = 0)."""
    from varipole.flatness import dynamic_from_flat

    z = seg.flag(s, 4)
    flag = np.stack([z[:, 0], z[:, 1] * sd, z[:, 2] * sd**2 + z[:, 1] * sdd,
                     z[:, 3] * sd**3 + 3 * z[:, 2] * sd * sdd], axis=1)  # fmt: skip
    q, w = dynamic_from_flat(flag)
    sign = seg.direction
    v, omega, a, w2 = sign * q[:, 3], q[:, 4], sign * q[:, 5], w[:, 1]
    tau = robot.torques(v, omega, np.stack([a, w2], axis=-1))
    return v, omega, np.stack([a, w2, tau[:, 0], tau[:, 1]], axis=1)


def toppra_duration(seg, limits, robot, margin, *, max_speed=None, grid=1000):
    """toppra's time-optimal rest-to-rest duration of one path segment, s."""
    import toppra
    from toppra.constraint import DiscretizationType, LinearConstraint

    bounds = np.array([limits.linear_acceleration or np.inf, limits.angular_acceleration or np.inf,
                       limits.wheel_torque or np.inf, limits.wheel_torque or np.inf]) * margin  # fmt: skip
    keep = np.isfinite(bounds)

    class Demands(LinearConstraint):
        def __init__(self):
            super().__init__()
            self.discretization_type = DiscretizationType.Collocation

        def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
            v, omega, b = _signed_demands(seg, gridpoints, 1.0, 0.0, robot)
            a = _signed_demands(seg, gridpoints, 1.0, 1.0, robot)[2] - b
            a, b = a[:, keep], b[:, keep]
            m, n = a.shape[1], gridpoints.size
            F = np.vstack([np.eye(m), -np.eye(m)])
            g = np.concatenate([bounds[keep], bounds[keep]])
            xmax = np.full(n, np.inf)
            if limits.wheel_speed is not None:
                wheel = (np.abs(v) + robot.half_track * np.abs(omega)) / robot.wheel_radius
                xmax = np.minimum(xmax, (margin * limits.wheel_speed / wheel) ** 2)
            if max_speed is not None:
                xmax = np.minimum(xmax, (margin * max_speed / np.abs(v)) ** 2)
            xbound = np.stack([np.zeros(n), np.minimum(xmax, 1e8)], axis=1)
            self.identical = True
            return a, b, np.zeros_like(a), F, g, None, xbound

    s = np.linspace(0.0, seg.length, 201)
    path = toppra.SplineInterpolator(s, seg.curve(s, 0))
    gridpoints = np.linspace(0.0, seg.length, grid + 1)
    instance = toppra.algorithm.TOPPRA([Demands()], path, gridpoints=gridpoints, solver_wrapper="seidel")
    sdd, sd, _ = instance.compute_parameterization(0, 0)[:3]
    return float(np.sum(2 * np.diff(gridpoints) / (sd[:-1] + sd[1:])))
