"""Tests of varipole._rk4: the one RK4 step of every Python path.

Oracles: a reference solution of a linear time-varying ODE by scipy's DOP853
(fitted order 4), and the same step on floats, on arrays and on one stacked
array (same bits). The compiled loop of varipole._jit is held to the numpy
backend, which runs this step, in tests/test_simulation.py.
"""

from __future__ import annotations

import math

import numpy as np

from varipole._rk4 import rk4_step


def _f(t: float, s: tuple) -> tuple:
    """x' = -t x + y, y' = -x: a linear time-varying system, componentwise."""
    x, y = s
    return (-t * x + y, -x)


def _integrate(h: float, T: float = 2.0) -> tuple:
    s = (1.0, 0.5)
    n = round(T / h)
    for i in range(n):
        t = i * h
        s = rk4_step(_f, s, h, (t, t + 0.5 * h, t + h))
    return s


def test_rk4_step_converges_with_order_four():
    from scipy.integrate import solve_ivp

    exact = solve_ivp(lambda t, s: _f(t, s), (0.0, 2.0), [1.0, 0.5], method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
    hs = [0.2, 0.1, 0.05, 0.025]
    errors = [math.hypot(*(np.array(_integrate(h)) - exact)) for h in hs]
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert 3.8 < slope < 4.2, (errors, slope)


def test_rk4_step_is_the_same_on_floats_arrays_and_one_stacked_array():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=7), rng.normal(size=7)
    args = (0.3, 0.35, 0.4)
    components = rk4_step(_f, (x, y), 0.1, args)
    floats = [rk4_step(_f, (a, b), 0.1, args) for a, b in zip(x.tolist(), y.tolist())]

    def stacked(t, s):
        return (np.stack(_f(t, tuple(np.moveaxis(s[0], -1, 0))), axis=-1),)

    (one,) = rk4_step(stacked, (np.stack([x, y], axis=-1),), 0.1, args)
    for k in range(2):
        np.testing.assert_array_equal(components[k], [f[k] for f in floats])
        np.testing.assert_array_equal(components[k], one[:, k])
