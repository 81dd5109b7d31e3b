"""The baseline laws in component form (see :mod:`varipole.baselines` for the classes).

The rules of :mod:`varipole._kernels` hold here too: only arithmetic,
``np.cos``, ``np.sin``, ``np.sqrt``, ``np.arctan2``, tuple returns, calls of
kernels by their plain name (this module's, and :func:`torques` of
:mod:`varipole._kernels`); so the same code runs on numpy arrays, on floats,
compiled by numba, and on CasADi symbols (the NMPC builds its model from
:func:`tracking_errors` and the plants' kernels).

Every law has the uniform signature ``law(p, r, y, c, cs) -> (u, c', aux)``
(``cs = (cos θ, sin θ)`` of the robot's heading, see :func:`varipole._kernels.heading`). The
baselines are static feedbacks: their internal state ``c`` is empty, and they
return it as its own derivative (an empty sequence in every backend).

Reference rows ``r`` begin with the reference motion from flatness,
``(x_r, y_r, theta_r, v_r, omega_r, a_r, alpha_r)`` with ``a_r = v_r'`` and
``alpha_r = omega_r'``; the LQR laws append their gains.
"""

from __future__ import annotations

import numpy as np

from .._kernels import torques

# --- the error posture of Kanayama et al. (1990) ------------------------------------


def tracking_errors(xr, yr, thr, x, y, th, cs):
    """``(e_x, e_y, e_theta)``: the reference pose seen from the robot.

    ``(e_x, e_y) = R(theta)^T (p_r - p)``, along and across the robot's
    heading; ``e_theta = theta_r - theta`` wrapped to ``(-pi, pi]``;
    ``cs = (cos theta, sin theta)``.
    """
    c, s = cs
    dx, dy = xr - x, yr - y
    d = thr - th
    return c * dx + s * dy, c * dy - s * dx, np.arctan2(np.sin(d), np.cos(d))


def error_rates(ex, ey, eth, vr, wr, v, w):
    """Time derivatives of the error posture of a unicycle moving at ``(v, w)``.

    ``e_x' = w e_y - v + v_r cos e_theta``, ``e_y' = -w e_x + v_r sin e_theta``,
    ``e_theta' = w_r - w``.
    """
    return w * ey - v + vr * np.cos(eth), vr * np.sin(eth) - w * ex, wr - w


# --- Kanayama et al. (1990) ------------------------------------------------------------


def kanayama_command(kx, ky, kth, ex, ey, eth, vr, wr):
    """Kanayama's law: ``v = v_r cos e_theta + kx e_x``, ``w = w_r + v_r (ky e_y + kth sin e_theta)``."""
    return vr * np.cos(eth) + kx * ex, wr + vr * (ky * ey + kth * np.sin(eth))


def kanayama_command_rate(kx, ky, kth, ex, ey, eth, dex, dey, deth, vr, ar, alr):
    """Time derivative of :func:`kanayama_command` given the error rates and ``(v_r', w_r') = (ar, alr)``."""
    ce, se = np.cos(eth), np.sin(eth)
    dv = ar * ce - vr * se * deth + kx * dex
    dw = alr + ar * (ky * ey + kth * se) + vr * (ky * dey + kth * ce * deth)
    return dv, dw


def kanayama_law(p, r, y, c, cs):
    """Kanayama's kinematic tracking law on the unicycle.

    ``p = (kx, ky, ktheta)``; ``r`` the reference motion; ``y = (x, y, theta)``;
    ``c = ()``. Returns ``u = (v, omega)``, no state, no aux.
    """
    ex, ey, eth = tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], cs)
    return kanayama_command(p[0], p[1], p[2], ex, ey, eth, r[3], r[4]), c, ()


# --- Fierro & Lewis (1997) --------------------------------------------------------------


def fierro_lewis_law(p, r, y, c, cs):
    """Backstepping of Kanayama's velocities into the dynamic model, with computed torque.

    ``p = (robot (5), kx, ky, ktheta, k4)``; ``y = (x, y, theta, v, omega)``;
    ``c = ()``. The velocity command ``v_c`` is Kanayama's; the accelerations
    ``ū = v_c' + k4 (v_c - (v, omega))`` are realised by ``tau = B^{-1}(ū - A)``.
    Returns ``u = (tau_r, tau_l)``, no state, ``aux = (ū1, ū2)``.
    """
    v, w = y[3], y[4]
    vr, wr = r[3], r[4]
    ex, ey, eth = tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], cs)
    vc, wc = kanayama_command(p[5], p[6], p[7], ex, ey, eth, vr, wr)
    dex, dey, deth = error_rates(ex, ey, eth, vr, wr, v, w)
    dvc, dwc = kanayama_command_rate(p[5], p[6], p[7], ex, ey, eth, dex, dey, deth, vr, r[5], r[6])
    ub1 = dvc + p[8] * (vc - v)
    ub2 = dwc + p[8] * (wc - w)
    return torques(p, v, w, ub1, ub2), c, (ub1, ub2)


# --- LTV-LQR on the error posture (the approach of WPILib's LTVUnicycleController) ----------


def ltv_lqr_kinematic_law(p, r, y, c, cs):
    """``u = u_r + K(v_r) e`` with ``e = (e_x, e_y, e_theta)``, ``u = (v, omega)``.

    ``r = (reference motion (7), K row-major (2 x 3))``; ``y = (x, y, theta)``;
    ``c = ()``. Returns ``u = (v, omega)``, no state, no aux.
    """
    ex, ey, eth = tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], cs)
    v = r[3] + r[7] * ex + r[8] * ey + r[9] * eth
    w = r[4] + r[10] * ex + r[11] * ey + r[12] * eth
    return (v, w), c, ()


def ltv_lqr_dynamic_law(p, r, y, c, cs):
    """``ū = ū_r + K(v_r) e`` with ``e = (e_x, e_y, e_theta, v_r - v, omega_r - omega)``, then torques.

    ``p`` the robot; ``r = (reference motion (7), K row-major (2 x 5))``;
    ``y = (x, y, theta, v, omega)``; ``c = ()``. ``ū_r = (a_r, alpha_r)``.
    Returns ``u = (tau_r, tau_l)``, no state, ``aux = (ū1, ū2)``.
    """
    ex, ey, eth = tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], cs)
    ev, ew = r[3] - y[3], r[4] - y[4]
    ub1 = r[5] + r[7] * ex + r[8] * ey + r[9] * eth + r[10] * ev + r[11] * ew
    ub2 = r[6] + r[12] * ex + r[13] * ey + r[14] * eth + r[15] * ev + r[16] * ew
    return torques(p, y[3], y[4], ub1, ub2), c, (ub1, ub2)
