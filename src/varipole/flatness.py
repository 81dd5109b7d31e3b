"""Flatness maps: flat output ``z = (x, y)`` and its derivatives ↔ states and inputs.

Both maps are pure, batch-first functions. A "flag" is the flat output with
its derivatives, ``flag[..., k, :] = z^{(k)} = (z1^{(k)}, z2^{(k)})``, shape
``(..., K, 2)`` (what :meth:`varipole.trajectories.Trajectory.flag`
returns).

State layouts (the plant's state followed by the controller's prolonged
state):

* kinematic, prolonged: ``q = (x, y, theta, v)``, inputs ``(u1, omega)``
  with ``u1 = v'``;
* dynamic, prolonged: ``q = (x, y, theta, v, omega, a)``, inputs
  ``(w1, ū2) = (a', omega')``.

The heading comes from ``atan2(z2', z1')`` (the quotient form of the paper
loses the quadrant); it is undefined where the speed is zero.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ScenarioError
from .models import dynamic_decoupling, kinematic_decoupling

__all__ = ["kinematic_from_flat", "kinematic_to_flat", "dynamic_from_flat", "dynamic_to_flat"]

Array = NDArray[np.float64]


def _flag(flag: ArrayLike, need: int) -> Array:
    flag = np.asarray(flag, dtype=float)
    if flag.ndim < 2 or flag.shape[-1] != 2 or flag.shape[-2] < need:
        raise ScenarioError("flag", f"must have shape (..., K >= {need}, 2); got {flag.shape}.")
    return flag


def _speed_heading(flag: Array) -> tuple[Array, Array]:
    d1 = flag[..., 1, :]
    return np.hypot(d1[..., 0], d1[..., 1]), np.arctan2(d1[..., 1], d1[..., 0])


def kinematic_from_flat(flag: ArrayLike) -> tuple[Array, Array]:
    """State and inputs of the prolonged kinematic model from ``z, z', z''``.

    Parameters
    ----------
    flag : array_like, shape (..., K >= 3, 2)

    Returns
    -------
    q : ndarray, shape (..., 4)
        ``(x, y, theta, v)``: ``theta = atan2(z2', z1')``, ``v = |z'|``.
    u : ndarray, shape (..., 2)
        ``(u1, omega)``: ``u1 = (z1' z1'' + z2' z2'')/v``,
        ``omega = (z1' z2'' - z1'' z2')/v^2`` (eq. (3)).
    """
    flag = _flag(flag, 3)
    v, theta = _speed_heading(flag)
    u1, omega = kinematic_decoupling(theta, v, flag[..., 2, 0], flag[..., 2, 1])
    q = np.stack([flag[..., 0, 0], flag[..., 0, 1], theta, v], axis=-1)
    return q, np.stack([u1, omega], axis=-1)


def kinematic_to_flat(q: ArrayLike) -> Array:
    """``(z, z')`` from the prolonged kinematic state.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        ``(x, y, theta, v)``.

    Returns
    -------
    ndarray, shape (..., 2, 2)
    """
    q = np.asarray(q, dtype=float)
    theta, v = q[..., 2], q[..., 3]
    z1 = np.stack([v * np.cos(theta), v * np.sin(theta)], axis=-1)
    return np.stack([q[..., :2], z1], axis=-2)


def dynamic_from_flat(flag: ArrayLike) -> tuple[Array, Array]:
    """State and inputs of the prolonged dynamic model from ``z … z'''``.

    Parameters
    ----------
    flag : array_like, shape (..., K >= 4, 2)

    Returns
    -------
    q : ndarray, shape (..., 6)
        ``(x, y, theta, v, omega, a)`` with ``a = v'``.
    w : ndarray, shape (..., 2)
        ``(w1, ū2) = (a', omega')`` from eq. (15) with ``z'''`` in place of
        ``(ūx, ūy)``.

    Notes
    -----
    Torques then follow from :meth:`varipole.models.RobotParams.torques`
    with ``ū = (a, ū2)``.
    """
    flag = _flag(flag, 4)
    v, theta = _speed_heading(flag)
    a, omega = kinematic_decoupling(theta, v, flag[..., 2, 0], flag[..., 2, 1])
    w1, u2bar = dynamic_decoupling(theta, v, omega, a, flag[..., 3, 0], flag[..., 3, 1])
    q = np.stack([flag[..., 0, 0], flag[..., 0, 1], theta, v, omega, a], axis=-1)
    return q, np.stack([w1, u2bar], axis=-1)


def dynamic_to_flat(q: ArrayLike) -> Array:
    """``(z, z', z'')`` from the prolonged dynamic state.

    Parameters
    ----------
    q : array_like, shape (..., 6)
        ``(x, y, theta, v, omega, a)``.

    Returns
    -------
    ndarray, shape (..., 3, 2)
        ``z'' = (a cos θ - v ω sin θ, a sin θ + v ω cos θ)``.
    """
    q = np.asarray(q, dtype=float)
    theta, v, omega, a = q[..., 2], q[..., 3], q[..., 4], q[..., 5]
    c, s = np.cos(theta), np.sin(theta)
    z1 = np.stack([v * c, v * s], axis=-1)
    z2 = np.stack([a * c - v * omega * s, a * s + v * omega * c], axis=-1)
    return np.stack([q[..., :2], z1, z2], axis=-2)
