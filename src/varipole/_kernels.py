"""The model and control equations in component form: the single source of truth.

Every function here takes and returns *components*: ``y[2]`` is the heading,
whatever ``y`` is. The same code therefore runs

* on tuples of numpy arrays of shape ``(...)`` (the batch-first public API in
  :mod:`varipole.models` and :mod:`varipole.controllers` unpacks the last
  axis and calls these),
* on Python floats (the single-robot simulation loop), and
* compiled by numba (:mod:`varipole._jit` re-binds this module's functions
  to jitted twins).

Rules, so that the last holds: only arithmetic, ``np.cos``, ``np.sin``,
``np.sqrt``, tuple returns, calls of other functions of this module by
their plain name; no ``np.errstate``, no keyword arguments, no numpy array
construction. Parameters ``p`` are a 1-D float array (``RobotParams`` as
``(mass, inertia, com_offset, wheel_radius, half_track)``).

Uniform signatures, so simulation code can compose any pair:

* a plant: ``rhs(p, y, u, cs) -> y'`` (tuple);
* a law: ``law(p, r, y, c, cs) -> (u, c', aux)`` (three tuples), ``r`` the
  reference row (time-only quantities), ``aux`` extra signals for logging.
  A law without internal state returns its (empty) ``c`` as ``c'``: numba
  cannot index an empty tuple.

Every built-in plant has its heading at ``y[HEADING]``, and ``cs`` is
:func:`heading` of ``y``: ``(cos θ, sin θ)``, computed once by the caller
for the law and the plant of one evaluation. The compiled RK4 loop calls
cos and sin once per step and gets the inner stages' values from the step's
by the angle-addition formulas (:mod:`varipole._jit`).
"""

from __future__ import annotations

import numpy as np

#: Index of the heading ``theta`` in every built-in plant's state.
HEADING = 2


def heading(y):
    """``(cos θ, sin θ)`` of the heading ``θ = y[HEADING]``: the ``cs`` argument of plants and laws."""
    return np.cos(y[HEADING]), np.sin(y[HEADING])


# --- dynamic model, METHOD §2 -------------------------------------------------


def drift(p, v, omega):
    """``A(v, omega) = (d omega^2, -d m omega v / (m d^2 + I))``."""
    m, d = p[0], p[2]
    return d * omega * omega, -d * m * omega * v / (m * d * d + p[1])


def accelerations(p, v, omega, tau_r, tau_l):
    """``ū = A + B tau``: ``(v', omega')`` from the wheel torques."""
    m, d, r, b = p[0], p[2], p[3], p[4]
    a1, a2 = drift(p, v, omega)
    return a1 + (tau_r + tau_l) / (m * r), a2 + b * (tau_r - tau_l) / (r * (m * d * d + p[1]))


def torques(p, v, omega, ub1, ub2):
    """``tau = B^{-1}(ū - A)``: ``(tau_r, tau_l)`` giving accelerations ``(ub1, ub2)``."""
    m, d, r, b = p[0], p[2], p[3], p[4]
    a1, a2 = drift(p, v, omega)
    total = 0.5 * m * r * (ub1 - a1)
    diff = 0.5 * r * (m * d * d + p[1]) / b * (ub2 - a2)
    return total + diff, total - diff


# --- decoupling, eqs. (7) and (15) ---------------------------------------------


def kinematic_decoupling(cs, v, ux, uy):
    """Eq. (7): ``(u1, u2) = (ux cos + uy sin, (uy cos - ux sin)/v)``; ``cs = (cos θ, sin θ)``."""
    c, s = cs
    return ux * c + uy * s, (uy * c - ux * s) / v


def third_derivative_drift(cs, v, omega, a):
    """Eq. (14): the drift ``C`` of the third derivative of the flat output.

    ``z^(3) = C + D (w1, ū2)`` with ``D = [[cos, -v sin], [sin, v cos]]``;
    ``cs = (cos θ, sin θ)``.
    """
    c, s = cs
    return -2.0 * a * omega * s - v * omega * omega * c, 2.0 * a * omega * c - v * omega * omega * s


def dynamic_decoupling(cs, v, omega, a, uxbar, uybar, v_div):
    """Eq. (15): ``(w1, ū2) = D^{-1}((ūx, ūy) - C)``; ``v_div`` stands for ``det D = v``."""
    c, s = cs
    c1, c2 = third_derivative_drift(cs, v, omega, a)
    r1, r2 = uxbar - c1, uybar - c2
    return c * r1 + s * r2, (c * r2 - s * r1) / v_div


def guarded_speed(v, v_min):
    """``sign(v) max(|v|, v_min)``: the speed the laws divide by (``v_min = 0``: ``v`` itself).

    At ``v = 0`` the sign is that of the zero (``+0.0`` gives ``+v_min``).
    """
    return np.copysign(np.maximum(np.abs(v), v_min), v)


# --- plants ---------------------------------------------------------------------


def unicycle_rhs(p, y, u, cs):
    """Eq. (1): ``y = (x, y, theta)``, ``u = (v, omega)``."""
    return u[0] * cs[0], u[0] * cs[1], u[1]


def dynamic_rhs(p, y, u, cs):
    """Eq. (10): ``y = (x, y, theta, v, omega)``, ``u = (tau_r, tau_l)``."""
    dv, dw = accelerations(p, y[3], y[4], u[0], u[1])
    return y[3] * cs[0], y[3] * cs[1], y[4], dv, dw


# --- the paper's laws -------------------------------------------------------------


def kinematic_flatness_law(p, r, y, c, cs):
    """Law (19) + (7).

    ``r = (xd, yd, xd', yd', xd'', yd'', a1x, a2x, a1y, a2y)``;
    ``y = (x, y, theta)``; ``c = (v,)``; ``p = (v_min,)``, the low-speed
    guard of the division (0 for the paper's law). Returns
    ``u = (v, omega)``, ``c' = (u1,)``, no aux.
    """
    v = c[0]
    ct, st = cs
    ux = r[4] - r[6] * (y[0] - r[0]) - r[7] * (v * ct - r[2])
    uy = r[5] - r[8] * (y[1] - r[1]) - r[9] * (v * st - r[3])
    u1, u2 = kinematic_decoupling(cs, guarded_speed(v, p[0]), ux, uy)
    return (v, u2), (u1,), ()


def dynamic_flatness_law(p, r, y, c, cs):
    """Law (21) + (15) + torque recovery.

    ``r = (xd, yd, xd', yd', xd'', yd'', xd''', yd''', a1x, a2x, a3x, a1y, a2y, a3y)``;
    ``y = (x, y, theta, v, omega)``; ``c = (a,)``; ``p`` the robot the
    controller believes in followed by ``v_min``, the low-speed guard of the
    division (0 for the paper's law). Returns ``u = (tau_r, tau_l)``,
    ``c' = (w1,)``, ``aux = (u2bar,)``.
    """
    v, omega, a = y[3], y[4], c[0]
    ct, st = cs
    uxbar = (
        r[6] - r[8] * (y[0] - r[0]) - r[9] * (v * ct - r[2]) - r[10] * (a * ct - v * omega * st - r[4])
    )
    uybar = (
        r[7] - r[11] * (y[1] - r[1]) - r[12] * (v * st - r[3]) - r[13] * (a * st + v * omega * ct - r[5])
    )
    w1, u2bar = dynamic_decoupling(cs, v, omega, a, uxbar, uybar, guarded_speed(v, p[5]))
    tau_r, tau_l = torques(p, v, omega, a, u2bar)
    return (tau_r, tau_l), (w1,), (u2bar,)
