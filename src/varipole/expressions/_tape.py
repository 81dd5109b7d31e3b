"""Compiled evaluation of expression trees: a flat tape run by a compiled VM.

:class:`varipole.expressions.Expression` evaluates a tree with numpy, one
numpy call per node of a post-order plan. This module records that very walk
instead: every node's ``_eval`` runs on :class:`_Value` stand-ins whose
arithmetic appends instructions to a tape (an instruction already on the tape
is not recorded twice), so the tape performs numpy's operations in numpy's
order, operand for operand. The tape is data (opcodes, operand slots and a
constant pool); nothing is compiled per expression. One interpreter per kind
(float64, complex128) runs any tape over blocks of :data:`BLOCK` times that
stay in cache, one tight loop per instruction: the C extension
``varipole.expressions._ctape`` built at install, or where it was not built
the numba twin of :mod:`._tape_numba` (once the simulator has loaded numba).
:data:`VMS` names them, :func:`vm_kind` says which runs.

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

Importing this module imports neither numba nor the extension.
"""

from __future__ import annotations

import collections
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import _backends
from ._opcodes import _ADD, _DIV, _MUL, _MULADD, _MULADDC, _POW, _SQRT, _UNARY, BLOCK
from ._tree import Node, _plan, _walk

__all__ = ["BLOCK", "FUSED", "VMS", "Tape", "reproduced", "runs", "vm_kind"]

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


#: numpy fuses complex products (its SIMD kernel on FMA hardware); the VM follows.
FUSED: bool = _complex_products() == "fused"

#: The interpreters, in order of preference: the C extension, numba's.
VMS = ("c", "numba")
#: The interpreter to use, or None to pick (tests set it to check each).
VM: str | None = None


@functools.cache
def _c_extension() -> Any:
    try:
        from . import _ctape
    except ImportError:
        return None
    return _ctape


def vm_kind() -> str | None:
    """The interpreter tapes run on here: ``"c"`` when the extension was built, else ``"numba"`` once the
    simulator has loaded numba (``varipole._jit``), else None (numpy evaluates)."""
    if VM is not None:
        return VM
    if _c_extension() is not None:
        return "c"
    return "numba" if _backends.get("numba") is not None else None


def runs(is_complex: bool) -> bool:
    """Whether a (complex) tape can run here now."""
    kind = vm_kind()
    if kind is None or not is_complex or kind == "c":
        return kind is not None
    from ._tape_numba import COMPLEX

    return COMPLEX


@functools.cache
def _vm(dtype: type, kind: str) -> Callable:
    """``vm(code, constants, n_slots, roots, columns, t, out)`` of one kind on one interpreter."""
    if kind == "numba":
        from ._tape_numba import compiled

        return compiled(dtype, FUSED)
    run, fused = _c_extension().run, bool(dtype is np.complex128 and FUSED)
    return lambda code, constants, n_slots, roots, columns, t, out: run(code, constants, n_slots, roots, columns, t,
                                                                        out, fused)  # fmt: skip


def _compiled(dtype: type) -> Callable:
    """The VM of one kind on the interpreter :func:`vm_kind` names."""
    kind = vm_kind()
    if kind is None:
        raise RuntimeError("no tape interpreter here: neither varipole.expressions._ctape nor numba is loaded")
    return _vm(dtype, kind)


def _probe_values(dtype: type) -> NDArray:
    """Arguments on which :func:`reproduced` compares the VM's kernels with numpy's, shape (n,).

    A grid on [-40, 40], values in [-3, 3) times powers of ten from 1e-6 to 1e2, and the special values;
    complex: imaginary parts alike. Spread by Weyl sequences (``k a mod 1`` for irrational ``a``), fixed
    and evenly covering, without importing numpy's random generator (about 9 ms of every command).
    """
    k = np.arange(1.0, 1402.0)

    def spread(a: float, b: float) -> NDArray:  # values in [-3, 3) times 10^-6 .. 10^2
        return (6.0 * ((k * a) % 1.0) - 3.0) * 10.0 ** np.floor(9.0 * ((k * b) % 1.0) - 6.0)

    special = [0.0, -0.0, np.inf, -np.inf, np.nan, 1.0, -1.0, 1e-310]
    x = np.concatenate([np.linspace(-40.0, 40.0, 801), spread(0.6180339887498949, 0.41421356237309515)[:600],
                        special])  # fmt: skip
    if dtype is np.float64:
        return x
    z = x.astype(np.complex128)
    z.imag = np.concatenate([spread(0.7320508075688772, 0.2360679774997898), special[::-1]])
    return z


def reproduced(dtype: type) -> frozenset[str]:
    """The kernels (of :data:`_CHECKED`) whose VM results (on :func:`vm_kind`'s interpreter) equal numpy's bit
    for bit here.

    Checked once per kind, on first use: the VM runs each operation on probe
    values (``c * x``, ``x * x``, ``1 / x``, ``x ** c``, ``c ** x``,
    ``sin(x)`` …), with the operand forms tapes use, and its results are
    compared with numpy's; NaN payloads are free.

    Parameters
    ----------
    dtype : {numpy.float64, numpy.complex128}
    """
    return _reproduced(dtype, vm_kind())


@functools.cache
def _reproduced(dtype: type, kind: str) -> frozenset[str]:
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
    tape = Tape(code, np.array([c, 1.0], dtype=dtype), 3 + len(flat), 3 + columns, _vm(dtype, kind))
    out = np.empty((x.size, len(flat)), dtype=dtype)
    tape.run(x, out, columns)
    wrong = {name for j, (name, _, want) in enumerate(flat) if not _same_bits(out[:, j].copy(), want)}
    return frozenset(cases) - wrong


def _same_bits(a: NDArray, b: NDArray) -> bool:
    """Equal bit for bit, any NaN matching any NaN; shape (n,) each, C-contiguous."""
    a, b = a.view(np.float64), b.view(np.float64)
    nan = np.isnan(a)
    return bool(np.array_equal(nan, np.isnan(b)) and np.array_equal(a[~nan].view(np.int64), b[~nan].view(np.int64)))


