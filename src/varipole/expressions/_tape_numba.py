"""The expression tape's interpreter compiled by numba: :mod:`._tape`'s VM where the C one was not built.

:mod:`._tape` records the program and checks the kernels; this module holds
the numba twin of ``_ctape.c``: the element kernels (numpy's complex product,
division and power; the C library's complex functions called directly, as
numpy does) and one interpreter per kind (float64, complex128), compiled once
and cached on disk. Importing it imports numba.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import math
import platform
import sys
import types
from collections.abc import Callable
from typing import Any

import llvmlite.binding
import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils
from numba.core.extending import intrinsic, register_jitable

from .. import _jit
from ._opcodes import _ADD, _COS, _DIV, _EXP, _LOG, _MUL, _MULADD, _MULADDC, _POW, _SIN, _TAN, _UNARY, BLOCK  # noqa: F401

__all__ = ["COMPLEX", "compiled"]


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
    :func:`compiled`. A complex slot is two float64 rows (real, imaginary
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


def _libm_has_complex() -> bool:
    """Whether the C library's complex functions can be called (and are registered for the JIT)."""
    if sys.platform == "win32" or platform.machine().lower() not in ("x86_64", "amd64", "arm64", "aarch64"):
        return False
    name = ctypes.util.find_library("m")
    if name is None or not all(hasattr(ctypes.CDLL(name), f"c{n}") for n in (*_UNARY, "pow")):
        return False
    llvmlite.binding.load_library_permanently(name)
    return True


#: Complex tapes can run on this VM: it can call the C library's complex functions.
COMPLEX: bool = _libm_has_complex()


def _kernels(dtype: type, fused: bool) -> dict[str, Any]:
    """The element kernels and register layout of one kind (complex products fused as numpy's, or not)."""
    if dtype is np.float64:
        return {"width": 1, "load": _load_real, "store": _store_real, "mul": _mul, "div": _div, "power": _pow,
                "sin": math.sin, "cos": math.cos, "tan": math.tan, "exp": math.exp, "log": math.log, "sqrt": math.sqrt}
    return {"width": 2, "load": _load_complex, "store": _store_complex, "mul": _cmul_fused if fused else _cmul_plain,
            "div": _cdiv, "power": _cpow, "sin": _csin, "cos": _ccos, "tan": _ctan, "exp": _cexp, "log": _clog,
            "sqrt": _csqrt}  # fmt: skip


@functools.cache
def compiled(dtype: type, fused: bool) -> Callable:
    """The VM for one kind, ``vm(code, constants, n_slots, roots, columns, t, out)``, compiled once and cached on
    disk under a source digest; ``fused``: complex products as numpy's on FMA hardware (``_tape.FUSED``)."""
    fused = bool(fused and dtype is np.complex128)
    kind = f"{np.dtype(dtype).name}{'_fused' if fused else ''}"
    ns = {**vars(sys.modules[__name__]), **_kernels(dtype, fused)}
    fn = types.FunctionType(_vm.__code__, ns, "_vm")
    fn.__qualname__ = f"tape_vm__{kind}__{_jit._tag(sys.modules[__name__], extra=kind)}"
    return _jit._njit(fn, **_jit._OPTIONS)  # without the disk cache if numba has nowhere to write it
