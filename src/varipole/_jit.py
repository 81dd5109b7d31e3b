"""Compiled RK4 for the built-in plants and laws (optional: needs numba).

The maths is not restated here: every function of a kernel module (such as
:mod:`varipole._kernels`) is re-bound to a namespace in which its calls to
the other kernels resolve to their jitted twins, then compiled (and cached
on disk) by numba. The
loop below is the same classic RK4 as :mod:`varipole.simulation`'s, one
robot per iteration of a (parallel) outer loop.

Importing this module imports numba (about 0.4 s), so only the simulator
imports it, and only when it runs a built-in pair.
"""

from __future__ import annotations

import hashlib
import sys
import types
from pathlib import Path
from typing import Callable

import numba
import numpy as np

from . import _synthesis


__all__ = ["jitted", "rk4_runner", "synthesis_runner"]

_NAMESPACES: dict[str, dict[str, object]] = {}

#: Options of every compiled function; part of the cache tag.
_OPTIONS = {"cache": True, "error_model": "numpy"}


def _tag(*modules: types.ModuleType, extra: str = "") -> str:
    """A digest of the modules' source, the options and numba's version.

    numba keys its disk cache by a function's qualified name and checks only
    that function's own source file, not the kernels compiled into it nor the
    options. Every compiled function therefore carries this digest in its
    qualified name: an edit of any kernel module, or other options, gives new
    cache entries instead of stale machine code.
    """
    h = hashlib.sha1(f"{numba.__version__}|{sorted(_OPTIONS.items())}|{extra}".encode())
    for m in modules:
        h.update(Path(m.__file__).read_bytes() if getattr(m, "__file__", None) else m.__name__.encode())
    return h.hexdigest()[:12]


def _namespace(module: types.ModuleType) -> dict[str, object]:
    """``module``'s globals with each of its plain functions replaced by a jitted twin."""
    if module.__name__ not in _NAMESPACES:
        ns: dict[str, object] = dict(vars(module))
        _NAMESPACES[module.__name__] = ns
        options = {**_OPTIONS, **getattr(module, "JIT_OPTIONS", {})}  # the module's own are in its source
        for name, fn in vars(module).items():
            if not isinstance(fn, types.FunctionType):
                continue
            if fn.__module__ == module.__name__:
                twin = types.FunctionType(fn.__code__, ns, name)
                twin.__qualname__ = f"{name}__{_tag(*_kernel_modules(module))}"
                ns[name] = numba.njit(**options)(twin)
            elif fn.__module__.startswith("varipole."):  # a kernel imported from another kernel module
                ns[name] = jitted(fn)
    return _NAMESPACES[module.__name__]


def _kernel_modules(module: types.ModuleType) -> list[types.ModuleType]:
    """``module`` and the varipole modules whose functions it imports."""
    deps = {module.__name__: module}
    for fn in vars(module).values():
        if isinstance(fn, types.FunctionType) and fn.__module__.startswith("varipole."):
            deps.setdefault(fn.__module__, sys.modules[fn.__module__])
    return [deps[k] for k in sorted(deps)]


def jitted(fn: Callable) -> Callable:
    """The compiled twin of a component-form kernel.

    ``fn`` must follow the rules of :mod:`varipole._kernels`; it may call
    functions of its own module and kernels imported from other varipole
    modules, so any module may hold kernels. A module's ``JIT_OPTIONS``
    (a dict) add to or override the options of its functions.
    """
    return _namespace(sys.modules[fn.__module__])[fn.__name__]  # type: ignore[return-value]


def _rk4_batch(pc, pp, ny, ref, s0, h, n, stride, out, bad):
    """RK4 of ``n`` steps for robots ``s0[b]``; samples every ``stride`` into ``out[b]``.

    ``law`` and ``rhs`` are globals bound per pair by :func:`_loop`.
    """
    ns = s0.shape[1]
    h2 = 0.5 * h
    h6 = h / 6.0
    for b in prange(s0.shape[0]):  # noqa: F821 (bound per pair by _loop)
        s = s0[b].copy()
        k = np.empty((4, ns))
        tmp = np.empty(ns)
        for i in range(n):
            for stage in range(4):
                if stage == 0:
                    r = ref[2 * i]
                    for j in range(ns):
                        tmp[j] = s[j]
                else:
                    r = ref[2 * i + 2] if stage == 3 else ref[2 * i + 1]
                    w = h if stage == 3 else h2
                    for j in range(ns):
                        tmp[j] = s[j] + w * k[stage - 1, j]
                y = tmp[:ny]
                u, c_dot, aux = law(pc, r, y, tmp[ny:])  # noqa: F821
                dy = rhs(pp, y, u)  # noqa: F821
                for j in range(ny):
                    k[stage, j] = dy[j]
                for j in range(ns - ny):
                    k[stage, ny + j] = c_dot[j]
            for j in range(ns):
                s[j] += h6 * (k[0, j] + 2.0 * (k[1, j] + k[2, j]) + k[3, j])
            if (i + 1) % stride == 0:
                row = (i + 1) // stride - 1
                finite = True
                for j in range(ns):
                    out[b, row, j] = s[j]
                    finite = finite and np.isfinite(s[j])
                if bad[b] < 0 and not finite:
                    bad[b] = i + 1
        for j in range(ns):
            s0[b, j] = s[j]


_LOOPS: dict[tuple[str, str, bool], Callable] = {}


def _loop(law: Callable, rhs: Callable, parallel: bool) -> Callable:
    """The RK4 loop compiled for one (law, plant) pair, cached on disk.

    The loop's code is re-bound with ``law`` and ``rhs`` as globals under a
    qualified name of its own per pair, so numba's disk cache keeps one entry
    per pair (the cache is keyed by qualified name, not by globals).
    """
    key = (f"{law.__module__}.{law.__name__}", f"{rhs.__module__}.{rhs.__name__}", parallel)
    if key not in _LOOPS:
        ns = {"__name__": __name__, "np": np, "law": jitted(law), "rhs": jitted(rhs),
              "prange": numba.prange if parallel else range}  # fmt: skip
        fn = types.FunctionType(_rk4_batch.__code__, ns, "_rk4_batch")
        mods = _kernel_modules(sys.modules[law.__module__]) + _kernel_modules(sys.modules[rhs.__module__])
        digest = _tag(*mods, sys.modules[__name__], extra=str(parallel))
        names = "__".join(k.replace(".", "_") for k in key[:2])
        fn.__qualname__ = f"rk4__{names}__{'parallel' if parallel else 'serial'}__{digest}"
        _LOOPS[key] = numba.njit(parallel=parallel, **_OPTIONS)(fn)
    return _LOOPS[key]


#: Robots from which the batch loop runs on all cores.
PARALLEL_FROM = 64


def rk4_runner(plant, controller, shape: tuple[int, ...]):
    """A runner with the contract of ``simulation._kernel_runner``, compiled."""
    pc, pp = controller.kernel_params, plant.kernel_params
    ny = plant.n_state
    ns = shape[-1]
    batch = int(np.prod(shape[:-1], dtype=int))
    loop = _loop(controller.kernel, plant.kernel, batch >= PARALLEL_FROM)

    def run(ref, s0, h, n, stride, out):
        s = np.ascontiguousarray(s0, dtype=float).reshape(batch, ns).copy()
        flat_out = np.empty((batch, n // stride, ns))
        bad = np.full(batch, -1, dtype=np.int64)
        loop(pc, pp, ny, np.ascontiguousarray(ref), s, h, n, stride, flat_out, bad)
        out[...] = np.moveaxis(flat_out, 0, 1).reshape(out.shape)
        failed = bad[bad >= 0]
        return s.reshape(shape), int(failed.min()) if failed.size else -1

    return run


def _synthesis_loop(rho, alpha_r, alpha_i, flags):
    """:func:`varipole._synthesis.synthesise` at every time point.

    ``n`` and ``synthesise`` are globals bound per order by
    :func:`synthesis_runner`: with ``n`` a constant the kernels' loops
    unroll (three times faster). Points are copied in and out entry by
    entry: a view per point costs reference counting. Serial: on a shared
    2-core machine, waiting for the second core costs more than it saves.
    """
    tr, ti = np.zeros((n, n + 1, n + 1)), np.zeros((n, n + 1, n + 1))  # noqa: F821 (bound per order)
    ar, ai = tr[:, 0], ti[:, 0]
    xr, xi = np.empty(n), np.empty(n)  # noqa: F821
    for p in range(rho.shape[0]):
        for k in range(n):  # noqa: F821
            for i in range(n):  # noqa: F821
                z = rho[p, k, i]
                tr[k, i, 1], ti[k, i, 1] = z.real, z.imag
        ok, bad = synthesise(tr, ti, ar, ai, xr, xi)  # noqa: F821
        for j in range(n):  # noqa: F821
            alpha_r[p, j], alpha_i[p, j] = -xr[j], -xi[j]
        flags[p] = (0 if ok else _synthesis.SINGULAR) | (_synthesis.COMPLEX if bad else 0)


_SYNTHESIS_LOOPS: dict[int, Callable] = {}


def synthesis_runner(n: int) -> Callable:
    """The compiled synthesis of order ``n``, cached on disk.

    Returns
    -------
    callable
        ``run(rho, alpha_r, alpha_i, flags)``: spectra of shape
        ``(N, n, n)`` (complex, C-contiguous) in; gains ``(N, n)`` (real and
        imaginary parts) and the flag bits of :mod:`varipole._synthesis`
        per point ``(N,)`` out.
    """
    if n not in _SYNTHESIS_LOOPS:
        ns = {"__name__": __name__, "np": np, "n": n, "synthesise": jitted(_synthesis.synthesise),
              "_synthesis": _synthesis}  # fmt: skip
        fn = types.FunctionType(_synthesis_loop.__code__, ns, "_synthesis_loop")
        digest = _tag(*_kernel_modules(_synthesis), sys.modules[__name__], extra=str(n))
        fn.__qualname__ = f"synthesis__n{n}__{digest}"
        _SYNTHESIS_LOOPS[n] = numba.njit(**_OPTIONS)(fn)
    return _SYNTHESIS_LOOPS[n]
