"""Compiled evaluation of expression trees: a flat tape run by a numba VM.

:class:`varipole.expressions.Expression` evaluates a tree with numpy, one
numpy call per node of a post-order plan. This module records that very walk
instead: every node's ``_eval`` runs on :class:`_Value` stand-ins whose
arithmetic appends instructions to a tape (an instruction already on the tape
is not recorded twice), so the tape performs numpy's operations in numpy's
order, operand for operand. The tape is data (opcodes, operand slots and a
constant pool); nothing is compiled per expression. One numba-compiled
interpreter per kind (float64, complex128) runs any tape over blocks of
:data:`BLOCK` times that stay in cache, one tight loop per instruction.

The VM reproduces numpy's kernels, so results are bitwise identical to the
numpy path: IEEE arithmetic; the C library's real functions and ``pow``;
its C99 complex functions, called directly as numpy does; numpy's complex
division and small integer complex powers; complex products fused (FMA)
exactly when numpy's are (:data:`FUSED`); ``x ** 0.5`` as ``sqrt``, as
numpy does. Each kernel is checked against numpy on probe values when a VM
is first used (:func:`reproduced`): one that differs here (numpy's own SIMD
float64 functions, e.g. SVML on AVX-512; numba vectorising with SVML; other
complex kernels) is not taped, and a tree that needs it stays with numpy
(:meth:`Tape.record` gives None).

Importing this module imports numba; :mod:`varipole.expressions` imports it
only once the simulator has imported :mod:`varipole._jit`.
"""

from __future__ import annotations

import collections
import ctypes
import ctypes.util
import functools
import math
import platform
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import llvmlite.binding
import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.core.extending import intrinsic, register_jitable
from numpy.typing import NDArray

from .. import _jit
from ._tree import Node, _plan, _walk

__all__ = ["BLOCK", "COMPLEX", "FUSED", "Tape", "reproduced"]

#: Times per block: the VM's registers (slots x BLOCK) stay in the L1/L2 cache.
BLOCK = 256

# opcodes; an instruction is (opcode, destination slot, operand slots x, y, w)
_ADD, _MUL, _DIV, _POW, _SIN, _COS, _TAN, _EXP, _LOG, _SQRT, _MULADD, _MULADDC = range(12)
_UNARY = {"sin": _SIN, "cos": _COS, "tan": _TAN, "exp": _EXP, "log": _LOG, "sqrt": _SQRT}
_CHECKED = {"mul": _MUL, "div": _DIV, "pow": _POW, **_UNARY}  # kernels checked against numpy (sums are exact)
_NAMES = {code: name for name, code in _CHECKED.items()}


# ------------------------------------------------------------------ recording
class _Unreproducible(Exception):
    """Internal: the traced walk needs a kernel whose numpy rounding the VM cannot match here."""


class _Recorder:
    """The instructions of a traced walk, each recorded once; value 0 is ``t``.

    ``values[i]`` is ``(opcode, a, b)`` for an instruction on values ``a`` and
    ``b`` (``b == a`` for a function), or ``(None, constant)``.
    """

    def __init__(self, dtype: type) -> None:
        self.dtype = dtype
        self.values: list[tuple] = [(None, None)]
        self._index: dict[tuple, int] = {}

    def _add(self, key: tuple, value: tuple) -> _Value:
        if key not in self._index:
            self._index[key] = len(self.values)
            self.values.append(value)
        return _Value(self, self._index[key])

    def operand(self, x: Any) -> int:
        """The value index of ``x``: a traced value or a Python number."""
        if isinstance(x, _Value):
            return x.index
        c = self.dtype(x)  # numpy converts a Python scalar operand to the array's dtype
        return self._add((None, c.tobytes()), (None, c)).index  # bytes: keeps -0.0 apart

    def op(self, code: int, a: Any, b: Any = None) -> _Value:
        if code != _ADD and _NAMES[code] not in reproduced(self.dtype):
            raise _Unreproducible(_NAMES[code])
        a = self.operand(a)
        b = a if b is None else self.operand(b)
        return self._add((code, a, b), (code, a, b))


class _Value:
    """Stand-in for an array in ``Node._eval``: its operations record instructions.

    Only the operations ``_eval`` performs are defined, so a new one fails
    loudly instead of being recorded wrongly. Operands keep numpy's order
    (``2.0 * x`` records ``MUL(2.0, x)``): complex products are not
    commutative bit for bit when numpy fuses them.
    """

    __slots__ = ("index", "rec")

    def __init__(self, rec: _Recorder, index: int) -> None:
        self.rec, self.index = rec, index

    def __add__(self, other: Any) -> _Value:  # a sum's constant comes last: no __radd__
        return self.rec.op(_ADD, self, other)

    def __mul__(self, other: Any) -> _Value:
        return self.rec.op(_MUL, self, other)

    def __rmul__(self, other: Any) -> _Value:
        return self.rec.op(_MUL, other, self)

    def __rtruediv__(self, other: Any) -> _Value:  # the only quotient is 1.0 / x
        return self.rec.op(_DIV, other, self)

    def __pow__(self, other: Any) -> _Value:
        if type(other) is float and other == 0.5:  # numpy's fast path: array ** 0.5 is sqrt
            return self.rec.op(_SQRT, self)
        return self.rec.op(_POW, self, other)

    def __rpow__(self, other: Any) -> _Value:
        return self.rec.op(_POW, other, self)

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> _Value:
        if method != "__call__" or kwargs or len(inputs) != 1 or ufunc.__name__ not in _UNARY:
            return NotImplemented
        return self.rec.op(_UNARY[ufunc.__name__], inputs[0])


# ------------------------------------------------------------------ assembling
@dataclass(frozen=True)
class Tape:
    """A program for the VM: the traced evaluation of one or more trees.

    Build it with :meth:`record`; run it with :meth:`run`.

    Attributes
    ----------
    code : ndarray of int64, shape (n, 5)
        Instructions ``(opcode, destination, x, y, w)``, by slot; ``x + y``,
        ``x * y`` …, ``f(x)``, and ``w + x*y``, ``x*y + w`` for a sum's term.
    constants : ndarray, shape (k,)
        Held in slots ``1 … k`` (slot 0 holds ``t``); float64 or complex128.
    n_slots : int
    roots : ndarray of int64, shape (r,)
        Slot of each tree's value after the last instruction.
    vm : callable
        The compiled interpreter of the tape's kind.
    """

    code: NDArray[np.int64]
    constants: NDArray
    n_slots: int
    roots: NDArray[np.int64]
    vm: Callable = field(repr=False)

    @classmethod
    def record(cls, roots: tuple[Node, ...], dtype: type) -> Tape | None:
        """The program that evaluates every tree of ``roots``, shared work done once.

        Parameters
        ----------
        roots : tuple of Node
            All real (``dtype`` float64) or all complex (complex128).
        dtype : {numpy.float64, numpy.complex128}

        Returns
        -------
        Tape or None
            None when a tree needs an operation not :func:`reproduced` here.

        Linear in the plans' size: a node records at most one instruction
        per child, or ``2 log2 |n| + 1`` for ``x**n``.
        """
        rec = _Recorder(dtype)
        time = _Value(rec, 0)
        try:
            outputs = [rec.operand(_walk(_plan(root), lambda node, v: node._eval(v, time))) for root in roots]
        except _Unreproducible:
            return None
        return _assemble(rec, outputs)

    def run(self, times: NDArray, out: NDArray, columns: NDArray[np.int64]) -> None:
        """Evaluate the trees at ``times`` into columns of ``out``, as numpy would.

        Parameters
        ----------
        times : ndarray of float64 (or, for a complex tape, complex128), shape (n,)
            C-contiguous.
        out : ndarray of float64 or complex128, shape (n, c)
            C-contiguous; ``out[:, columns[j]]`` receives tree ``j``.
        columns : ndarray of int64, shape (r,)
        """
        self.vm(self.code, self.constants, self.n_slots, self.roots, columns, times, out)


def _fuse(values: list[tuple], roots: list[int]) -> list[tuple | None]:
    """Each sum's term ``w + c*y`` or ``c*y + d`` (``c``, ``d`` constants) as one instruction.

    Still two roundings, in numpy's order, so no result changes; the product,
    read by the sum alone, is no longer stored and loaded. Returns ``values``
    with the sums fused and their products replaced by None.
    """
    uses = collections.Counter(a for code, *args in values if code is not None for a in set(args))
    uses.update(roots)

    def product(v: int) -> bool:  # a constant times a value, read once
        code, *args = values[v]
        return code == _MUL and args[0] > 0 and values[args[0]][0] is None and uses[v] == 1

    fused = list(values)
    for i, (code, *args) in enumerate(values):
        if code != _ADD:
            continue
        w, p = args
        if product(p):
            fused[i], fused[p] = (_MULADD, *values[p][1:], w), None
        elif product(w) and p > 0 and values[p][0] is None:
            fused[i], fused[w] = (_MULADDC, *values[w][1:], p), None
    return fused


def _assemble(rec: _Recorder, roots: list[int]) -> Tape:
    """Give every value a slot; a slot is reused once its value's last reader has run.

    A destination is never one of its own operands, so the VM's loops do not alias.
    """
    values = _fuse(rec.values, roots)
    last = {}
    for i, value in enumerate(values):
        if value is not None and value[0] is not None:
            last.update(dict.fromkeys(value[1:], i))
    last.update(dict.fromkeys(roots, len(values)))
    constants = [i for i, value in enumerate(values) if i > 0 and value is not None and value[0] is None]
    slot = {0: 0, **{i: k + 1 for k, i in enumerate(constants)}}
    n_slots, free, code_rows = len(slot), [], []
    for i, value in enumerate(values):
        if value is None or value[0] is None:
            continue
        code, *args = value
        if free:
            slot[i] = free.pop()
        else:
            slot[i], n_slots = n_slots, n_slots + 1
        operands = [slot[a] for a in args]
        code_rows.append((code, slot[i], *operands, *operands[-1:] * (3 - len(operands))))
        free.extend(slot[a] for a in set(args) if last[a] == i and values[a][0] is not None)
    return Tape(
        code=np.array(code_rows, dtype=np.int64).reshape(-1, 5),
        constants=np.array([values[i][1] for i in constants], dtype=rec.dtype),
        n_slots=n_slots,
        roots=np.array([slot[r] for r in roots], dtype=np.int64),
        vm=_compiled(rec.dtype),
    )


# -------------------------------------------------------------- element kernels
@intrinsic
def _fma(typingctx, a, b, c):
    """``a*b + c`` rounded once (llvm.fma)."""
    sig = numba.float64(numba.float64, numba.float64, numba.float64)
    return sig, lambda context, builder, signature, args: builder.fma(*args)


def _libm_complex(name: str, arity: int) -> Callable:
    """An intrinsic calling the C library's ``double complex name(double complex, ...)``.

    A ``double complex`` argument or result travels as two doubles in the
    floating-point registers on the platforms of :data:`COMPLEX`.
    """

    def codegen(context, builder, signature, args):
        double = ir.DoubleType()
        fnty = ir.FunctionType(ir.LiteralStructType([double, double]), [double] * (2 * arity))
        fn = cgutils.get_or_insert_function(builder.module, fnty, name)
        parts = []
        for z in args:
            z = context.make_complex(builder, numba.complex128, value=z)
            parts += [z.real, z.imag]
        res = builder.call(fn, parts)
        out = context.make_complex(builder, numba.complex128)
        out.real, out.imag = builder.extract_value(res, 0), builder.extract_value(res, 1)
        return out._getvalue()

    sig = numba.complex128(*[numba.complex128] * arity)

    def unary(typingctx, z):
        return sig, codegen

    def binary(typingctx, z, w):
        return sig, codegen

    impl = unary if arity == 1 else binary
    impl.__name__ = impl.__qualname__ = f"_{name}"
    return intrinsic(impl)


_csin, _ccos, _ctan, _cexp, _clog, _csqrt = (_libm_complex(f"c{n}", 1) for n in _UNARY)
_cpow_libm = _libm_complex("cpow", 2)


@register_jitable
def _cmul_plain(a: complex, b: complex) -> complex:
    return complex(a.real * b.real - a.imag * b.imag, a.real * b.imag + a.imag * b.real)


@register_jitable
def _cmul_fused(a: complex, b: complex) -> complex:
    """numpy's SIMD complex product on FMA hardware (``a`` the first operand)."""
    return complex(_fma(a.real, b.real, -(a.imag * b.imag)), _fma(a.real, b.imag, a.imag * b.real))


@register_jitable
def _cdiv(a: complex, b: complex) -> complex:
    """numpy's complex division (Smith's method with a reciprocal)."""
    ar, ai, br, bi = a.real, a.imag, b.real, b.imag
    abs_br, abs_bi = abs(br), abs(bi)
    if abs_br >= abs_bi:
        if abs_br == 0 and abs_bi == 0:
            return complex(ar / abs_br, ai / abs_bi)
        rat = bi / br
        scl = 1.0 / (br + bi * rat)
        return complex((ar + ai * rat) * scl, (ai - ar * rat) * scl)
    rat = br / bi
    scl = 1.0 / (bi + br * rat)
    return complex((ar * rat + ai) * scl, (ai * rat - ar) * scl)


@register_jitable
def _cpow(a: complex, b: complex) -> complex:
    """numpy's ``npy_cpow``: small integer powers by unfused products, else ``cpow``."""
    if b.real == 0 and b.imag == 0:
        return complex(1.0, 0.0)
    if a.real == 0 and a.imag == 0:
        return complex(0.0, 0.0) if b.real > 0 else complex(np.nan, np.nan)
    if b.imag == 0 and -100 < b.real < 100 and int(b.real) == b.real:
        n = int(b.real)
        if n == 1:
            return a
        if n == 2:
            return _cmul_plain(a, a)
        if n == 3:
            return _cmul_plain(a, _cmul_plain(a, a))
        n, mask, acc, p = abs(n), 1, complex(1.0, 0.0), a
        while True:
            if n & mask:
                acc = _cmul_plain(acc, p)
            mask <<= 1
            if n < mask:
                break
            p = _cmul_plain(p, p)
        return _cdiv(complex(1.0, 0.0), acc) if b.real < 0 else acc
    return _cpow_libm(a, b)


@register_jitable
def _mul(a, b):
    return a * b


@register_jitable
def _div(a, b):
    return a / b


@register_jitable
def _pow(a, b):
    return a ** b


@register_jitable
def _load_real(r, s, i):
    return r[s, i]


@register_jitable
def _store_real(r, s, i, v):
    r[s, i] = v


@register_jitable
def _load_complex(r, s, i):
    return complex(r[2 * s, i], r[2 * s + 1, i])


@register_jitable
def _store_complex(r, s, i, v):
    r[2 * s, i] = v.real
    r[2 * s + 1, i] = v.imag


# ------------------------------------------------------------------------ VM
def _vm(code, constants, n_slots, roots, columns, t, out):
    """Run ``code`` over ``t`` block by block; ``out[:, columns[j]]`` gets slot ``roots[j]``.

    The element kernels (``mul`` … ``sqrt``) and the register layout
    (``width``, ``load``, ``store``) are globals bound per kind by
    :func:`_compiled`. A complex slot is two float64 rows (real, imaginary
    parts) so that the loops vectorise; rows are indexed in two dimensions,
    not through views, which would cost reference counting per instruction.
    """
    n = t.shape[0]
    block = max(1, min(BLOCK, n))  # no larger than needed for a few points
    r = np.empty((n_slots * width, block))  # noqa: F821
    nc = constants.shape[0]
    for c in range(nc):
        for i in range(block):
            store(r, 1 + c, i, constants[c])  # noqa: F821
    for start in range(0, n, block):
        m = min(block, n - start)
        for i in range(m):
            store(r, 0, i, t[start + i])  # noqa: F821
        for k in range(code.shape[0]):
            op, z, x, y, w = code[k, 0], code[k, 1], code[k, 2], code[k, 3], code[k, 4]
            if op == _MULADD:  # w + c*y
                a = load(r, x, 0)  # noqa: F821
                for i in range(m):
                    store(r, z, i, load(r, w, i) + mul(a, load(r, y, i)))  # noqa: F821
            elif op == _MULADDC:  # c*y + d
                a, b = load(r, x, 0), load(r, w, 0)  # noqa: F821
                for i in range(m):
                    store(r, z, i, mul(a, load(r, y, i)) + b)  # noqa: F821
            elif op == _ADD and 0 < y <= nc:  # x + constant (a sum's constant comes last)
                b = load(r, y, 0)  # noqa: F821
                for i in range(m):
                    store(r, z, i, load(r, x, i) + b)  # noqa: F821
            elif op == _ADD:
                for i in range(m):
                    store(r, z, i, load(r, x, i) + load(r, y, i))  # noqa: F821
            elif op == _MUL and 0 < x <= nc:  # coefficient * product
                a = load(r, x, 0)  # noqa: F821
                for i in range(m):
                    store(r, z, i, mul(a, load(r, y, i)))  # noqa: F821
            elif op == _MUL:
                for i in range(m):
                    store(r, z, i, mul(load(r, x, i), load(r, y, i)))  # noqa: F821
            elif op == _DIV:
                for i in range(m):
                    store(r, z, i, div(load(r, x, i), load(r, y, i)))  # noqa: F821
            elif op == _POW:
                for i in range(m):
                    store(r, z, i, power(load(r, x, i), load(r, y, i)))  # noqa: F821
            elif op == _SIN:
                for i in range(m):
                    store(r, z, i, sin(load(r, x, i)))  # noqa: F821
            elif op == _COS:
                for i in range(m):
                    store(r, z, i, cos(load(r, x, i)))  # noqa: F821
            elif op == _TAN:
                for i in range(m):
                    store(r, z, i, tan(load(r, x, i)))  # noqa: F821
            elif op == _EXP:
                for i in range(m):
                    store(r, z, i, exp(load(r, x, i)))  # noqa: F821
            elif op == _LOG:
                for i in range(m):
                    store(r, z, i, log(load(r, x, i)))  # noqa: F821
            else:
                for i in range(m):
                    store(r, z, i, sqrt(load(r, x, i)))  # noqa: F821
        quads = roots.shape[0] - roots.shape[0] % 4
        for j in range(0, quads, 4):  # strided stores cost most: four columns per pass
            s0, s1, s2, s3 = roots[j], roots[j + 1], roots[j + 2], roots[j + 3]
            c0, c1, c2, c3 = columns[j], columns[j + 1], columns[j + 2], columns[j + 3]
            for i in range(m):
                out[start + i, c0] = load(r, s0, i)  # noqa: F821
                out[start + i, c1] = load(r, s1, i)  # noqa: F821
                out[start + i, c2] = load(r, s2, i)  # noqa: F821
                out[start + i, c3] = load(r, s3, i)  # noqa: F821
        for j in range(quads, roots.shape[0]):
            s, c = roots[j], columns[j]
            for i in range(m):
                out[start + i, c] = load(r, s, i)  # noqa: F821


def _complex_products() -> str | None:
    """How numpy rounds a complex product's real part ``ar*br - ai*bi``.

    With ``x = 1 + 2**-30``, ``(x + xj)**2`` has real part ``x*x - x*x``: 0
    when each product is rounded ("plain"), the rounding error ``2**-60`` of
    ``x*x`` when the first product is fused with the subtraction ("fused",
    numpy's SIMD kernel on FMA hardware); None for anything else.
    """
    x = 1.0 + 2.0**-30
    z = np.full(16, complex(x, x))  # long enough for numpy's SIMD loop and its tail
    real = (z * z).real
    return "fused" if np.all(real == 2.0**-60) else "plain" if np.all(real == 0.0) else None


def _libm_has_complex() -> bool:
    """Whether the C library's complex functions can be called (and are registered for the JIT)."""
    if sys.platform == "win32" or platform.machine().lower() not in ("x86_64", "amd64", "arm64", "aarch64"):
        return False
    name = ctypes.util.find_library("m")
    if name is None or not all(hasattr(ctypes.CDLL(name), f"c{n}") for n in (*_UNARY, "pow")):
        return False
    llvmlite.binding.load_library_permanently(name)
    return True


#: numpy fuses complex products (its SIMD kernel on FMA hardware); the VM follows.
FUSED: bool = _complex_products() == "fused"
#: Complex tapes can run here: the VM can call the C library's complex functions.
COMPLEX: bool = _libm_has_complex()


def _probe_values(dtype: type) -> NDArray:
    """Arguments on which :func:`reproduced` compares the VM's kernels with numpy's, shape (n,)."""
    rng = np.random.default_rng(20261213)
    scales = 10.0 ** rng.integers(-6, 3, size=(2, 600))
    special = [0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 1e-310]
    x = np.concatenate([np.linspace(-40.0, 40.0, 801), rng.standard_normal(600) * scales[0], special])
    if dtype is np.float64:
        return x
    z = x.astype(np.complex128)
    z.imag = np.concatenate([rng.standard_normal(1401) * np.resize(scales[1], 1401), special[::-1]])
    return z


@functools.cache
def reproduced(dtype: type) -> frozenset[str]:
    """The kernels (of :data:`_CHECKED`) whose VM results equal numpy's bit for bit here.

    Checked once per kind, on first use: the VM runs each operation on probe
    values (``c * x``, ``x * x``, ``1 / x``, ``x ** c``, ``c ** x``,
    ``sin(x)`` …), with the operand forms tapes use, and its results are
    compared with numpy's; NaN payloads are free.

    Parameters
    ----------
    dtype : {numpy.float64, numpy.complex128}
    """
    x = _probe_values(dtype)
    c = dtype(1.37 if dtype is np.float64 else 0.3 - 0.7j)
    with np.errstate(all="ignore"):
        cases = {  # name: [(instruction on slots x=0, c=1, 1.0=2; numpy's result)]
            "mul": [((_MUL, 1, 0), c.item() * x), ((_MUL, 0, 0), x * x)],
            "div": [((_DIV, 2, 0), 1.0 / x)],
            "pow": [((_POW, 0, 1), x ** c.item()), ((_POW, 1, 0), c.item() ** x)],
            **{name: [((code, 0, 0), getattr(np, name)(x))] for name, code in _UNARY.items()},
        }
    flat = [(name, op, want) for name, pairs in cases.items() for op, want in pairs]
    code = np.array([(op, 3 + j, a, b, b) for j, (_, (op, a, b), _) in enumerate(flat)], dtype=np.int64)
    columns = np.arange(len(flat), dtype=np.int64)
    tape = Tape(code, np.array([c, 1.0], dtype=dtype), 3 + len(flat), 3 + columns, _compiled(dtype))
    out = np.empty((x.size, len(flat)), dtype=dtype)
    tape.run(x, out, columns)
    wrong = {name for j, (name, _, want) in enumerate(flat) if not _same_bits(out[:, j].copy(), want)}
    return frozenset(cases) - wrong


def _same_bits(a: NDArray, b: NDArray) -> bool:
    """Equal bit for bit, any NaN matching any NaN; shape (n,) each, C-contiguous."""
    a, b = a.view(np.float64), b.view(np.float64)
    nan = np.isnan(a)
    return bool(np.array_equal(nan, np.isnan(b)) and np.array_equal(a[~nan].view(np.int64), b[~nan].view(np.int64)))


_KERNELS: dict[type, dict[str, Any]] = {
    np.float64: {"width": 1, "load": _load_real, "store": _store_real, "mul": _mul, "div": _div, "power": _pow,
                 "sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "log": math.log,
                 "sqrt": math.sqrt},
    np.complex128: {"width": 2, "load": _load_complex, "store": _store_complex,
                    "mul": _cmul_fused if FUSED else _cmul_plain, "div": _cdiv, "power": _cpow,
                    "sin": _csin, "cos": _ccos, "tan": _ctan, "exp": _cexp, "log": _clog, "sqrt": _csqrt},
}  # fmt: skip


@functools.cache
def _compiled(dtype: type) -> Callable:
    """The VM for one kind, compiled once and cached on disk under a source digest."""
    kind = f"{np.dtype(dtype).name}{'_fused' if dtype is np.complex128 and FUSED else ''}"
    ns = {**vars(sys.modules[__name__]), **_KERNELS[dtype]}
    fn = types.FunctionType(_vm.__code__, ns, "_vm")
    fn.__qualname__ = f"tape_vm__{kind}__{_jit._tag(sys.modules[__name__], extra=kind)}"
    return _jit._njit(fn, **_jit._OPTIONS)  # without the disk cache if numba has nowhere to write it
