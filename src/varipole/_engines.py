"""The engines of the continuous RK4 loop, and the choice between them.

Every engine is a runner with one contract, ``run(ref, s0, h, n, stride,
out) -> (s, bad)``: ``n`` RK4 steps of ``h`` from the stacked state ``s0``
(plant state then the law's, shape ``(..., ns)``), with the reference rows
``ref`` at the stage times ``t + k h / 2``; every ``stride``-th state into
``out``; ``bad`` the first step after which a sampled state was not finite
(-1 if none). The engines are

* ``"c"``: the C extension built at install (:mod:`varipole._cbackend`);
* ``"numba"``: numba's compiled loop (:mod:`varipole._jit`), parallel over
  robots;
* ``"numpy"``: :func:`varipole._rk4.rk4_step` on the kernels (Python floats
  for one robot, arrays for a batch), or on the controller's array law when
  it has no kernel.

:func:`select` picks one for a job; :mod:`varipole.simulation` runs it.
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Callable

import numpy as np

from . import _cbackend
from ._errors import MissingDependency, ScenarioError
from ._kernels import heading
from ._rk4 import rk4_step

__all__ = ["BACKENDS", "select", "kernel_runner", "array_runner", "closed_loop"]

Array = np.ndarray

if TYPE_CHECKING:
    from .controllers import Controller
    from .models import Plant


def closed_loop(plant: "Plant", controller: "Controller", ny: int) -> Callable[[Array, Array], Array]:
    def f(ref: Array, s: Array) -> Array:
        y, c = s[..., :ny], s[..., ny:]
        u, c_dot = controller.law(ref, y, c)
        return np.concatenate([plant.rhs(y, u), c_dot], axis=-1)

    return f


def select(plant, controller, s0, steps, backend, isolate=False):
    """``(name, runner)``: the engine that will integrate, ``"c"``, ``"numba"`` or ``"numpy"``, and its loop.

    ``"auto"`` picks by the whole job's time, loading included: the C
    extension (about 1 ms to load, where numba takes most of a second) for a
    built-in pair, whatever the batch (its loop runs a big batch on every
    core, :func:`varipole._cbackend.threads`, at numba's speed and to the
    same bits); numba where the extension is missing; else numpy. With
    ``isolate`` the numpy loops integrate on past a non-finite robot (the
    compiled loops always do).
    """
    if backend not in BACKENDS:
        raise ScenarioError("backend", f"must be one of {sorted(BACKENDS)}; got {backend!r}.")
    has_kernels = plant.kernel is not None and controller.kernel is not None
    if backend != "numpy" and not has_kernels:
        if backend != "auto":
            raise ScenarioError("backend", f"{backend!r} needs a plant and controller with kernels (the built-ins).")
    elif backend in ("auto", "c") and _cbackend.covers(plant, controller):
        return "c", _cbackend.rk4_runner(plant, controller, s0.shape)
    elif backend == "c":
        why = "was not built (no C compiler at install)" if _cbackend.load() is None else "does not hold this pair"
        raise ScenarioError("backend", f"'c': the C extension varipole._ckernels {why}; use 'numba' or 'numpy'.")
    if backend in ("auto", "numba") and has_kernels:
        try:
            from . import _jit
        except ImportError:
            if backend == "numba":
                raise MissingDependency("backend 'numba'", "numba", "fast") from None
        else:
            return "numba", _jit.rk4_runner(plant, controller, s0.shape)
    if has_kernels:
        return "numpy", kernel_runner(plant, controller, s0.ndim == 1, isolate)
    return "numpy", array_runner(plant, controller, isolate)


#: Values of :func:`simulate`'s ``backend``.
BACKENDS = ("auto", "c", "numba", "numpy")


def kernel_runner(plant, controller, scalar, isolate=False):
    """RK4 on component tuples: Python floats for one robot, arrays for a batch."""
    law, rhs = controller.kernel, plant.kernel
    pc, pp = controller.kernel_params, plant.kernel_params
    ny = plant.n_state

    def f(r, s):
        y, c = s[:ny], s[ny:]
        cs = heading(y)
        u, c_dot, _ = law(pc, r, y, c, cs)
        return rhs(pp, y, u, cs) + c_dot

    def run(ref, s0, h, n, stride, out):
        rows = ref.tolist() if scalar else list(ref)
        s = tuple(s0.tolist()) if scalar else tuple(np.moveaxis(s0, -1, 0))
        with np.errstate(all="ignore"):
            for i in range(n):
                s = rk4_step(f, s, h, (rows[2 * i], rows[2 * i + 1], rows[2 * i + 2]))
                if (i + 1) % stride == 0:
                    row = out[(i + 1) // stride - 1]
                    row[...] = s if scalar else np.stack(np.broadcast_arrays(*s), axis=-1)
                    if not isolate and not np.all(np.isfinite(row)):
                        return row, i + 1
        return np.array(s) if scalar else np.stack(np.broadcast_arrays(*s), axis=-1), -1

    return run


def array_runner(plant, controller, isolate=False):
    """RK4 on stacked arrays, for controllers without a kernel."""
    closed = closed_loop(plant, controller, plant.n_state)

    def f(r: Array, s: tuple[Array]) -> tuple[Array]:  # the stacked state as one component
        return (closed(r, s[0]),)

    def run(ref, s, h, n, stride, out):
        with np.errstate(all="ignore") if isolate else contextlib.nullcontext():
            for i in range(n):
                (s,) = rk4_step(f, (s,), h, (ref[2 * i], ref[2 * i + 1], ref[2 * i + 2]))
                if (i + 1) % stride == 0:
                    out[(i + 1) // stride - 1] = s
                    if not isolate and not np.all(np.isfinite(s)):
                        return s, i + 1
        return s, -1

    return run
