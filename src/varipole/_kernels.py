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


#: Rate (1/s) at which the dynamic laws damp the turning rate at rest: see :func:`low_speed_turning`.
LOW_SPEED_DAMPING = 20.0


def low_speed_turning(u2bar, v, omega, v_min):
    """``ū2 - LOW_SPEED_DAMPING (1 - |v|/v_min) ω`` below ``|v| < v_min``, ``ū2`` itself above (and for ``v_min = 0``).

    At rest the flat output does not see the heading: a turning rate that the
    law started while the robot slowed (its lateral correction over the
    guarded speed) would go on unseen and carry a heading error into the next
    motion. The damping fades in linearly below ``v_min``, so the law stays
    exact wherever ``|v| >= v_min``.
    """
    return u2bar - LOW_SPEED_DAMPING * np.maximum(v_min - np.abs(v), 0.0) / np.maximum(v_min, 1e-300) * omega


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
    u2bar = low_speed_turning(u2bar, v, omega, p[5])
    tau_r, tau_l = torques(p, v, omega, a, u2bar)
    return (tau_r, tau_l), (w1,), (u2bar,)


# --- disturbed plants (issue 17) ------------------------------------------------
#
# ``q`` the disturbance parameters after the robot's five (see
# :class:`varipole.disturbances.Disturbance`): ``(drag, viscous, coulomb,
# coulomb_speed, bias_r, bias_l, gx, gy)``, with ``(gx, gy)`` the in-plane
# component of gravity in the world frame, m/s^2.


def disturbance_force(p, v, cs):
    """Force along the heading and force across it (N) that the disturbances put on the robot.

    Along: ``-drag - viscous v - coulomb v / sqrt(v^2 + coulomb_speed^2) + m g·(cos, sin)``
    (the Coulomb term smoothed over ``coulomb_speed``); across: ``m g·(-sin, cos)``.
    The across force acts at the centre of mass, the others at the axle.
    """
    c, s = cs
    m = p[0]
    along = -p[5] - p[6] * v - p[7] * v / np.sqrt(v * v + p[8] * p[8]) + m * (p[11] * c + p[12] * s)
    return along, m * (p[12] * c - p[11] * s)


def disturbed_dynamic_rhs(p, y, u, cs):
    """Eq. (10) with the disturbances: ``p = (robot..., drag, viscous, coulomb, coulomb_speed, bias_r, bias_l, gx, gy)``.

    ``v' = A1 + (B (tau + bias))_1 + F_along / m``,
    ``omega' = A2 + (B (tau + bias))_2 + d F_across / (m d^2 + I)``.
    """
    v = y[3]
    dv, dw = accelerations(p, v, y[4], u[0] + p[9], u[1] + p[10])
    along, across = disturbance_force(p, v, cs)
    return v * cs[0], v * cs[1], y[4], dv + along / p[0], dw + p[2] * across / (p[0] * p[2] * p[2] + p[1])


def disturbed_unicycle_rhs(p, y, u, cs):
    """The unicycle behind proportional wheel-speed servos, in their static limit.

    ``p = (robot..., drag, viscous, coulomb, coulomb_speed, bias_r, bias_l, gx, gy, servo_gain)``.
    Each wheel's servo gives ``K (commanded - actual wheel speed)`` N m; in
    equilibrium with the disturbance forces (at the commanded speed) the speeds are
    ``v = v_cmd + r^2 F / (2 K)`` and ``omega = omega_cmd + r^2 M / (2 K b^2)``, with
    ``F = F_along + (bias_r + bias_l) / r`` and ``M = d F_across + b (bias_r - bias_l) / r``.
    """
    r, b, k = p[3], p[4], p[13]
    along, across = disturbance_force(p, u[0], cs)
    force = along + (p[9] + p[10]) / r
    moment = p[2] * across + b * (p[9] - p[10]) / r
    v = u[0] + r * r * force / (2.0 * k)
    return v * cs[0], v * cs[1], u[1] + r * r * moment / (2.0 * k * b * b)


# --- the laws with integral action (issue 17) ----------------------------------------


def kinematic_integral_law(p, r, y, c, cs):
    """Law (19) with integral action and a disturbance observer, + (7).

    ``r = (xd, yd, xd', yd', xd'', yd'', a1x, a2x, a3x, a1y, a2y, a3y)``;
    ``c = (v, ξx, ξy, x̂, ŷ, θ̂, d̂v, d̂ω, ŝv, ŝω)``: ``ξ' = e``, and the
    observer of the measured pose under slowly varying input disturbances
    ``z' = (v + dv) h``, ``θ' = ω + dω`` (``ŝ`` estimates ``d'``;
    :mod:`varipole.integral`); ``p = (v_min, λ)``, ``λ`` the observer's
    triple pole (0: no observer, the estimates stay 0). With ``V = v + d̂v``,
    the speed the robot is believed to have,
    ``ux = xd'' - a1x ξx - a2x e1 - a3x (V cos θ - xd')``; (7) at ``V`` gives
    ``(V', ω)``; ``v' = V' - d̂v'`` and the command is ``(v, ω - d̂ω)``.
    Returns ``u = (v, omega)``, ``c' = (v', e1, e2, x̂', ŷ', θ̂', d̂v', d̂ω', ŝv', ŝω')``,
    no aux.
    """
    v = c[0]
    ct, st = cs
    lam = p[1]
    speed = v + c[6]
    e1, e2 = y[0] - r[0], y[1] - r[1]
    ux = r[4] - r[6] * c[1] - r[7] * e1 - r[8] * (speed * ct - r[2])
    uy = r[5] - r[9] * c[2] - r[10] * e2 - r[11] * (speed * st - r[3])
    u1, u2 = kinematic_decoupling(cs, guarded_speed(speed, p[0]), ux, uy)
    ex, ey, eth = y[0] - c[3], y[1] - c[4], y[2] - c[5]
    along = ex * ct + ey * st
    ddv, ddw = c[8] + 3.0 * lam * lam * along, c[9] + 3.0 * lam * lam * eth
    cube = lam * lam * lam
    rates = (
        u1 - ddv, e1, e2, speed * ct + 3.0 * lam * ex, speed * st + 3.0 * lam * ey, u2 + 3.0 * lam * eth,
        ddv, ddw, cube * along, cube * eth,
    )  # fmt: skip
    return (v, u2 - c[7]), rates, ()


def dynamic_integral_law(p, r, y, c, cs):
    """Law (21) with integral action and a disturbance observer, + (15) + torque recovery.

    ``r = (xd, yd, xd', yd', xd'', yd'', xd''', yd''', a1x..a4x, a1y..a4y)``;
    ``c = (a, ξx, ξy, v̂, ω̂, d̂v, d̂ω, ŝv, ŝω)``: ``ξ' = e``, and the observer
    of the measured ``(v, ω)`` under slowly varying input disturbances
    ``v' = a + dv``, ``ω' = ū2 + dω`` (``ŝ`` estimates ``d'``;
    :mod:`varipole.integral`); ``p`` the believed robot, ``v_min`` and
    ``λ``, the observer's triple pole (0: no observer, the estimates stay
    0). With ``A = a + d̂v``, the acceleration the robot is
    believed to have, ``ūx = xd''' - a1x ξx - a2x e1 - a3x e11 - a4x e12``
    with ``e12 = A cos θ - v ω sin θ - xd''``; (15) at ``A`` gives
    ``(A', ū2)``; ``a' = A' - d̂v'`` and the torques realise ``(a, ū2 - d̂ω)``.
    Returns ``u = (tau_r, tau_l)``, ``c' = (a', e1, e2, v̂', ω̂', d̂v', d̂ω', ŝv', ŝω')``,
    ``aux = (ū2,)``.
    """
    v, omega, a = y[3], y[4], c[0]
    ct, st = cs
    lam = p[6]
    acc = a + c[5]
    e1, e2 = y[0] - r[0], y[1] - r[1]
    uxbar = (
        r[6] - r[8] * c[1] - r[9] * e1 - r[10] * (v * ct - r[2]) - r[11] * (acc * ct - v * omega * st - r[4])
    )
    uybar = (
        r[7] - r[12] * c[2] - r[13] * e2 - r[14] * (v * st - r[3]) - r[15] * (acc * st + v * omega * ct - r[5])
    )
    w1, u2bar = dynamic_decoupling(cs, v, omega, acc, uxbar, uybar, guarded_speed(v, p[5]))
    u2bar = low_speed_turning(u2bar, v, omega, p[5])
    tau_r, tau_l = torques(p, v, omega, a, u2bar - c[6])
    ev, ew = v - c[3], omega - c[4]
    ddv, ddw = c[7] + 3.0 * lam * lam * ev, c[8] + 3.0 * lam * lam * ew
    cube = lam * lam * lam
    rates = (w1 - ddv, e1, e2, acc + 3.0 * lam * ev, u2bar + 3.0 * lam * ew, ddv, ddw, cube * ev, cube * ew)
    return (tau_r, tau_l), rates, (u2bar,)
