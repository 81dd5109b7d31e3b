"""The classical Runge-Kutta step, written once for every Python path.

:func:`rk4_step` advances a state given as a tuple of components: Python
floats for one robot, arrays ``(...)`` for a batch, or a single stacked array
``(..., n)`` as a 1-tuple; symbolic CasADi scalars work alike. The
simulator's numpy backends, the sampled-data loop's plant step and the NMPC's
prediction model all call it, as every method of scipy's ``solve_ivp`` calls
one ``rk_step``. The numba-compiled loop (:mod:`varipole._jit`) keeps its
own copy for speed (it rotates the heading's cosine and sine to the inner
stages instead of calling them, within an ulp); the tests hold it to the
numpy backend, which runs this step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["rk4_step"]


def rk4_step(f: Callable[[Any, tuple], tuple], s: tuple, h: float, args: tuple[Any, Any, Any]) -> tuple:
    """One step of ``s' = f(arg, s)`` by the classical fourth-order Runge-Kutta scheme.

    Parameters
    ----------
    f : callable
        ``f(arg, s) -> s'``, componentwise: a tuple as long as ``s``.
    s : tuple
        The state's components at the step's start.
    h : float
        Step, s.
    args : tuple of three
        The argument of ``f`` at the step's start, middle and end (the
        reference rows at ``t``, ``t + h/2``, ``t + h``; or a held input
        three times).

    Returns
    -------
    tuple
        The components at ``t + h``: ``s + h/6 (k1 + 2 (k2 + k3) + k4)``.
    """
    a0, ah, a1 = args
    h2, h6 = 0.5 * h, h / 6.0
    k1 = f(a0, s)
    k2 = f(ah, tuple(a + h2 * b for a, b in zip(s, k1)))
    k3 = f(ah, tuple(a + h2 * b for a, b in zip(s, k2)))
    k4 = f(a1, tuple(a + h * b for a, b in zip(s, k3)))
    return tuple(a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(s, k1, k2, k3, k4))
