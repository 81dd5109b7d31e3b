"""Compiled RK4 for the built-in plants and laws (optional: needs numba).

The maths is not restated here: every function of a kernel module (such as
:mod:`varipole._kernels`) is re-bound to a namespace in which its calls to
the other kernels resolve to their jitted twins, then compiled (and cached
on disk) by numba. The loop below is the same classic RK4 as
:mod:`varipole.simulation`'s, over blocks of :data:`BLOCK` robots (one block
per iteration of a parallel outer loop), with one difference of round-off
size only: the inner stages take the heading's cosine and sine from the
step's by angle addition.

Importing this module imports numba (about 0.4 s), so only the simulator
imports it, and only when it runs a built-in pair.
"""

from __future__ import annotations

import functools
import hashlib
import math
import sys
import time
import types
import warnings
from pathlib import Path
from typing import Callable

import numba
import numba.core.event
import numpy as np
from numba.cpython.unsafe.tuple import tuple_setitem  # builds the stage tuples without heap memory

from . import _backends, _progress, _synthesis
from ._errors import ScenarioError, VaripoleWarning
from ._kernels import HEADING, heading

__all__ = ["jitted", "rk4_runner", "one_robot_law", "synthesis_runner", "compile_notices"]

_NAMESPACES: dict[str, dict[str, object]] = {}

#: Holds ``True`` once numba found no writable cache folder: later functions compile without the disk cache.
_UNCACHED: list[bool] = []

NO_CACHE_WARNING = (
    "numba finds no writable cache folder (NUMBA_CACHE_DIR, the package's __pycache__, the user cache "
    "folder), so compiled code is not kept on disk: every process compiles again (tens of seconds); "
    "set NUMBA_CACHE_DIR to a writable folder."
)

#: Options of every compiled function; part of the cache tag.
_OPTIONS = {"cache": True, "error_model": "numpy"}


#: Expected length of one of varipole's numba compilations on a 2-core machine, s (measured: 8 to 15).
COMPILE_SECONDS = 15

#: ``on``: None follows :func:`varipole._progress.showing` (a terminal, not ``--quiet``); True or False force it.
_NOTICES: dict = {"on": None, "depth": 0, "start": 0.0, "shown": False}


def compile_notices(on: bool | None) -> None:
    """Say on stderr when numba compiles (not when it loads from its cache): True, False, or None (the default:
    on a terminal, unless ``varipole --quiet``)."""
    _NOTICES["on"] = on if on is None else bool(on)


def _notices_on() -> bool:
    return _progress.showing() if _NOTICES["on"] is None else _NOTICES["on"]


#: What the compiled functions are, by the start of their qualified names (see :func:`_loop` and others).
_WHAT = {"rk4__": "the simulator's RK4 loop", "synthesis__": "the PD-spectral synthesis",
         "one__": "the law of one robot", "tape_vm__": "the expression evaluator"}  # fmt: skip


class _CompileNotice(numba.core.event.Listener):
    """One line on stderr when a compilation starts that is not nested in another, and one when it ends.

    numba fires ``numba:compile`` only for real compilations: a function
    loaded from the disk cache says nothing.
    """

    def on_start(self, event: object) -> None:
        _NOTICES["depth"] += 1
        if _NOTICES["depth"] == 1 and _notices_on():
            _NOTICES["start"], _NOTICES["shown"] = time.perf_counter(), True
            fn = getattr(event.data.get("dispatcher"), "py_func", None)  # type: ignore[attr-defined]
            name = getattr(fn, "__qualname__", "")
            what = next((v for k, v in _WHAT.items() if name.startswith(k)), f"{getattr(fn, '__name__', 'code')}")
            print(f"varipole: compiling {what} with numba, once (about {COMPILE_SECONDS} s; later runs load it "
                  "from the disk cache)...", file=sys.stderr, flush=True)  # fmt: skip

    def on_end(self, event: object) -> None:
        _NOTICES["depth"] -= 1
        if _NOTICES["depth"] == 0 and _NOTICES["shown"]:
            _NOTICES["shown"] = False
            print(f"varipole: compiled in {time.perf_counter() - _NOTICES['start']:.1f} s", file=sys.stderr, flush=True)


numba.core.event.register("numba:compile", _CompileNotice())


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


def _njit(fn: Callable, *signatures: object, **options: object) -> Callable:
    """``numba.njit(*signatures, **options)(fn)``; without the disk cache if numba has nowhere to write one.

    With ``cache=True`` numba looks for a writable cache folder when it
    decorates, and raises ``RuntimeError("cannot cache function ...: no
    locator available ...")`` if there is none. The code then compiles in
    memory only, with one :class:`~varipole.VaripoleWarning` per process.
    """
    if options.get("cache") and not _UNCACHED:
        try:
            return numba.njit(*signatures, **options)(fn)
        except RuntimeError as exc:
            if "no locator available" not in str(exc):
                raise
            _UNCACHED.append(True)
            warnings.warn(NO_CACHE_WARNING, VaripoleWarning, stacklevel=2)
    return numba.njit(*signatures, **{**options, "cache": False})(fn)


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
                ns[name] = _njit(twin, **options)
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


#: Robots one thread integrates together. Their stages run as loops over the
#: block with the robot index innermost, which the compiler vectorises and the
#: processor overlaps, instead of one robot's chain of dependent operations.
BLOCK = 64
#: Largest rotation within one stage taken by the angle-addition formulas;
#: beyond it (a very fast turn, or a huge step) the stage calls cos and sin.
SMALL_ANGLE = 0.1
#: The RK4 stages: weight of the previous slope in the stage state.
_STAGE_WEIGHTS = (0.0, 0.5, 0.5, 1.0)


#: ``1/3!, 1/5!, …, 1/11!`` and ``1/4!, 1/6!, …, 1/10!``: multiplications, not divisions, in the stages.
_S = tuple(1.0 / math.factorial(k) for k in (3, 5, 7, 9, 11))
_C = tuple(1.0 / math.factorial(k) for k in (4, 6, 8, 10))


def _rotation(d):
    """``(cos d, sin d)`` by their Taylor series, exact to round-off for ``|d| <= SMALL_ANGLE``.

    The first omitted terms, ``d^12/12!`` and ``d^13/13!``, are below 3e-21
    relative there; what remains is the round-off of the sums (within an ulp
    of libm, checked by the tests).
    """
    q = d * d
    q2 = q * q  # pairs of terms (Estrin's scheme): a shorter chain of dependent operations than Horner's
    sin = d * ((1.0 - q * _S[0]) + q2 * ((_S[1] - q * _S[2]) + q2 * (_S[3] - q * _S[4])))
    cos = (1.0 - q * 0.5) + q2 * ((_C[0] - q * _C[1]) + q2 * (_C[2] - q * _C[3]))
    return cos, sin


def _stage_state(template, s, k, stage, w, offset, b):
    """The tuple ``s[offset + j, b] + w k[stage, offset + j, b]`` for ``j < len(template)`` (no heap memory)."""
    for j in range(len(template)):
        template = tuple_setitem(template, j, s[offset + j, b] + w * k[stage, offset + j, b])
    return template


def _row(template, ref, i):
    """The tuple ``ref[i, :len(template)]``: a reference row without a view (whose reference counting costs)."""
    for j in range(len(template)):
        template = tuple_setitem(template, j, ref[i, j])
    return template


def _rk4_batch(pc, pp, r_template, y_template, c_template, ref, s0, h, n, stride, out, bad):
    """RK4 of ``n`` steps for robots ``s0[b]``; samples every ``stride`` into ``out[b]``.

    ``law`` and ``rhs`` are globals bound per pair by :func:`_loop`; the
    templates are zero tuples of the sizes of a reference row, the plant's
    state and the law's state.
    Each step takes the heading's cosine and sine once; the inner stages
    rotate them by their own heading increment (angle addition).
    """
    ny, nc = len(y_template), len(c_template)
    batch = s0.shape[0]
    h6 = h / 6.0
    for blk in prange((batch + BLOCK - 1) // BLOCK):  # noqa: F821 (bound per pair by _loop)
        lo = blk * BLOCK
        m = min(BLOCK, batch - lo)
        s = np.empty((ny + nc, m))
        for j in range(ny + nc):
            for b in range(m):
                s[j, b] = s0[lo + b, j]
        k = np.zeros((5, ny + nc, m))  # k[0] = 0: the first stage's increment; k[1 .. 4] the slopes
        cos0, sin0, cos_s, sin_s = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
        for i in range(n):
            for b in range(m):
                cos0[b] = np.cos(s[HEADING, b])
                sin0[b] = np.sin(s[HEADING, b])
            for stage in range(4):
                r = _row(r_template, ref, 2 * i + (stage + 1) // 2)
                w = _STAGE_WEIGHTS[stage] * h
                for b in range(m):
                    dc, ds = _rotation(w * k[stage, HEADING, b])
                    cos_s[b] = cos0[b] * dc - sin0[b] * ds
                    sin_s[b] = sin0[b] * dc + cos0[b] * ds
                for b in range(m):
                    if not abs(w * k[stage, HEADING, b]) <= SMALL_ANGLE:  # a fast turn or a long step
                        cos_s[b] = np.cos(s[HEADING, b] + w * k[stage, HEADING, b])
                        sin_s[b] = np.sin(s[HEADING, b] + w * k[stage, HEADING, b])
                for b in range(m):
                    y = _stage_state(y_template, s, k, stage, w, 0, b)
                    if len(c_template) == 0:  # a static law; the branch is pruned at compile time
                        c = c_template
                    else:
                        c = _stage_state(c_template, s, k, stage, w, ny, b)
                    cs = (cos_s[b], sin_s[b])
                    u, c_dot, aux = law(pc, r, y, c, cs)  # noqa: F821
                    dy = rhs(pp, y, u, cs)  # noqa: F821
                    for j in range(ny):
                        k[stage + 1, j, b] = dy[j]
                    if len(c_template) != 0:  # numba cannot index an empty tuple, even in a dead loop
                        for j in range(nc):
                            k[stage + 1, ny + j, b] = c_dot[j]
            for j in range(ny + nc):
                for b in range(m):
                    s[j, b] += h6 * (k[1, j, b] + 2.0 * (k[2, j, b] + k[3, j, b]) + k[4, j, b])
            if (i + 1) % stride == 0:
                row = (i + 1) // stride - 1
                for b in range(m):
                    finite = True
                    for j in range(ny + nc):
                        out[lo + b, row, j] = s[j, b]
                        finite = finite and np.isfinite(s[j, b])
                    if bad[lo + b] < 0 and not finite:
                        bad[lo + b] = i + 1
        for j in range(ny + nc):
            for b in range(m):
                s0[lo + b, j] = s[j, b]


_HELPERS: dict[str, Callable] = {}


def _loop_helpers() -> dict[str, Callable]:
    """The loop's own small functions, compiled once (their module's digest in the cache tag)."""
    if not _HELPERS:
        ns = {"__name__": __name__, "tuple_setitem": tuple_setitem, "_S": _S, "_C": _C}
        for fn in (_rotation, _stage_state, _row):
            twin = types.FunctionType(fn.__code__, ns, fn.__name__)
            twin.__qualname__ = f"{fn.__name__}__{_tag(sys.modules[__name__])}"
            ns[fn.__name__] = _HELPERS[fn.__name__] = _njit(twin, **_OPTIONS)
    return _HELPERS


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
              "prange": numba.prange if parallel else range, "HEADING": HEADING, "BLOCK": BLOCK,
              "SMALL_ANGLE": SMALL_ANGLE, "_STAGE_WEIGHTS": _STAGE_WEIGHTS}  # fmt: skip
        ns.update(_loop_helpers())
        fn = types.FunctionType(_rk4_batch.__code__, ns, "_rk4_batch")
        mods = _kernel_modules(sys.modules[law.__module__]) + _kernel_modules(sys.modules[rhs.__module__])
        digest = _tag(*mods, sys.modules[__name__], extra=f"{parallel}|{BLOCK}|{SMALL_ANGLE}")
        names = "__".join(k.replace(".", "_") for k in key[:2])
        fn.__qualname__ = f"rk4__{names}__{'parallel' if parallel else 'serial'}__{digest}"
        # serial loops release the GIL: the simulator computes the next chunk's reference meanwhile
        _LOOPS[key] = _njit(fn, parallel=parallel, nogil=not parallel, **_OPTIONS)
    return _LOOPS[key]


#: Robots from which the batch loop runs on all cores.
PARALLEL_FROM = 64


def rk4_runner(plant, controller, shape: tuple[int, ...]):
    """A runner with the contract of :mod:`varipole._engines` (as ``kernel_runner``), compiled by numba.

    A serial runner (fewer than :data:`PARALLEL_FROM` robots) releases the
    GIL while it integrates and says so in its ``releases_gil`` attribute.
    """
    pc, pp = controller.kernel_params, plant.kernel_params
    ny = plant.n_state
    ns = shape[-1]
    states = (0.0,) * ny, (0.0,) * (ns - ny)
    batch = int(np.prod(shape[:-1], dtype=int))
    loop = _loop(controller.kernel, plant.kernel, batch >= PARALLEL_FROM)

    def run(ref, s0, h, n, stride, out):
        s = np.ascontiguousarray(s0, dtype=float).reshape(batch, ns).copy()
        flat_out = np.empty((batch, n // stride, ns))
        bad = np.full(batch, -1, dtype=np.int64)
        loop(pc, pp, (0.0,) * ref.shape[-1], *states, np.ascontiguousarray(ref), s, h, n, stride, flat_out, bad)
        out[...] = np.moveaxis(flat_out, 0, 1).reshape(out.shape)
        failed = bad[bad >= 0]
        return s.reshape(shape), int(failed.min()) if failed.size else -1

    run.releases_gil = batch < PARALLEL_FROM  # type: ignore[attr-defined]
    return run


# --- one robot's law, called from Python ---------------------------------------------------------


def _law_with_state(p, r, y, c):
    if r.shape[0] != N_REF or y.shape[0] != N_Y or c.shape[0] != N_C:  # noqa: F821 (bound per law)
        raise ScenarioError("", SIZE_ERROR)  # noqa: F821
    u, c_dot, aux = law(p, r, y, c, heading(y))  # noqa: F821
    return u + c_dot


def _static_law(p, r, y, c):
    if r.shape[0] != N_REF or y.shape[0] != N_Y or c.shape[0] != N_C:  # noqa: F821
        raise ScenarioError("", SIZE_ERROR)  # noqa: F821
    return law(p, r, y, c, heading(y))[0]  # noqa: F821


_ONE_ROBOT: dict[tuple, Callable] = {}
_VECTOR = numba.types.Array(numba.types.float64, 1, "C")


def one_robot_law(law: Callable, params: np.ndarray, sizes: tuple[int, int, int], *, checked: bool = True):
    """``f(r, y, c) -> u + c'`` (a flat tuple of floats): ``law`` for one robot, compiled.

    ``sizes`` are those of the reference row, the plant state and the
    internal state; a call with other sizes raises
    :class:`~varipole.ScenarioError` (a ``ValueError``). With ``checked``
    the call goes through numba's dispatcher, which refuses anything but 1-D
    contiguous float64 arrays (``TypeError``); without, it enters the
    compiled code directly (about 0.3 µs less) and the caller guarantees
    those types.
    """
    n_ref, n_y, n_c = sizes
    key = (f"{law.__module__}.{law.__name__}", sizes)
    if key not in _ONE_ROBOT:
        source = _law_with_state if n_c else _static_law
        ns = {"__name__": __name__, "law": jitted(law), "heading": jitted(heading), "N_REF": n_ref, "N_Y": n_y,
              "ScenarioError": ScenarioError,
              "N_C": n_c, "SIZE_ERROR": f"the compiled {law.__name__} takes a reference row, a plant state "
              f"and an internal state of sizes {n_ref}, {n_y} and {n_c}"}  # fmt: skip
        fn = types.FunctionType(source.__code__, ns, source.__name__)
        mods = _kernel_modules(sys.modules[law.__module__])
        fn.__qualname__ = f"one__{key[0].replace('.', '_')}__{n_ref}_{n_y}_{n_c}__{_tag(*mods, sys.modules[__name__])}"
        _ONE_ROBOT[key] = _njit(fn, [(_VECTOR,) * 4], **_OPTIONS)
    dispatcher = _ONE_ROBOT[key]
    p = np.ascontiguousarray(params, dtype=float)
    entry = dispatcher if checked else dispatcher.overloads[(_VECTOR,) * 4].entry_point
    return functools.partial(entry, p)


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
        _SYNTHESIS_LOOPS[n] = _njit(fn, **_OPTIONS)
    return _SYNTHESIS_LOOPS[n]


_backends.register("numba", sys.modules[__name__])  # the synthesis and the expression tape may now run compiled
