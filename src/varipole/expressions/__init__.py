"""Safe text expressions in ``t`` with exact symbolic derivatives.

Scenario files describe time-varying quantities (trajectories, PD-eigenvalues)
as text such as ``"0.5*sin(2*pi*t/20) + exp(-t)*sqrt(1 + t**2)"``.  The text
is never executed: it is parsed with :func:`ast.parse` and the syntax tree is
checked against a strict whitelist while an immutable expression tree of our
own is built.  Derivatives are computed symbolically on that tree and every
tree is evaluated with numpy, vectorised over ``t``; from :data:`TAPE_FROM`
times on, the same numpy operations run instead as a flat tape in a compiled
interpreter (:mod:`varipole.expressions._tape`: the C extension built at
install, else numba's once the simulator has loaded it), with the same
results bit for bit.

Whitelist: int/float literals, the name ``t``, the constants ``pi`` and ``I``
(imaginary unit), binary ``+ - * / **``, unary ``+ -``, parentheses and calls
of ``sin cos tan exp log sqrt`` with one positional argument. The text is
printable ASCII without ``#`` (a comment) or ``\\`` (a line continuation),
and numbers are written in decimal, finite and, unless zero, not rounding to 0.

Limits, so that a hostile file can neither hang nor harm the process:

- :data:`MAX_LENGTH` characters of text, checked before anything else;
- :data:`MAX_DEPTH` levels of bracket nesting (checked on the raw text before
  :func:`ast.parse`) and of syntax-tree nesting;
- :data:`MAX_NODES` syntax-tree nodes;
- a constant exponent must satisfy ``|b| <= MAX_EXPONENT``, checked before any
  folding computes the power;
- a derivative tree may hold at most :data:`MAX_DERIVATIVE_NODES` nodes.
"""


from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._errors import ExpressionError, ScenarioError
from .._numbers import whole
from ._parse import MAX_DEPTH, MAX_EXPONENT, MAX_LENGTH, MAX_NODES, _check_text, _convert, _snippet
from ._tree import MAX_DERIVATIVE_NODES, Node, _differentiate, _Invalid, _is_zero, _plan, _TooLarge, _walk

__all__ = ["MAX_LENGTH", "MAX_NODES", "MAX_DEPTH", "MAX_EXPONENT", "MAX_DERIVATIVE_NODES", "Expression", "Stack", "parse"]

TAPE_FROM: int = 1
"""Times from which evaluation runs on the compiled tape (:mod:`varipole.expressions._tape`).

When the C interpreter was built, or once ``varipole._jit`` is imported (the
simulator imports it to run numba's backend, so numba is loaded). Measured crossover: a VM
call costs about as much as numpy spends on two nodes of a tree, so the tape
wins from one point on (8 vs 47 µs for a cubic at one point, 84 vs 450 µs
for a trajectory's flag at 4097); empty arrays stay with numpy.
"""


# ------------------------------------------------------------------ public API
class Expression:
    """A parsed, validated expression in ``t`` with exact derivatives (immutable).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"``.
    field : str, optional
        Name of the scenario key the text came from; used in error messages.

    Raises
    ------
    ExpressionError
        When the text breaks the whitelist or a limit (see the module docstring).
    """

    __slots__ = ("_text", "_field", "_is_complex", "_trees", "_plans", "_tapes")

    def __init__(self, text: str, *, field: str = "expression") -> None:
        try:
            tree = _convert(_check_text(text).body, text.strip())
        except _Invalid as exc:
            raise ExpressionError(field, str(exc)) from None
        self._text, self._field = text, field
        self._trees: list[Node] = [tree]  # derivatives of order 0, 1, ... (cached)
        self._plans: dict[int, list[tuple[Node, list[int]]]] = {}  # evaluation order
        self._tapes: dict[int, Any] = {}  # compiled programs (varipole.expressions._tape.Tape) per order
        self._is_complex = any(isinstance(node.payload, complex) for node, _ in self._plan(0))

    @property
    def text(self) -> str:
        """The original text."""
        return self._text

    @property
    def field(self) -> str:
        """The scenario key named in error messages."""
        return self._field

    @property
    def is_complex(self) -> bool:
        """True when the folded tree contains a complex constant (uses ``I``)."""
        return self._is_complex

    def _check_order(self, order: int) -> int:
        try:
            return whole(order, "order")
        except ScenarioError as exc:
            raise ExpressionError(self._field, f"derivative order {exc.message}") from None

    def derivative(self, order: int) -> Node:
        """The symbolic ``order``-th derivative with respect to ``t`` (cached).

        Parameters
        ----------
        order : int
            Derivative order, ``>= 0``; 0 gives the expression itself.

        Returns
        -------
        Node
            Immutable tree; ``str()`` of it is a readable, re-parsable form.

        Raises
        ------
        ExpressionError
            Bad ``order``, or the derivative exceeds :data:`MAX_DERIVATIVE_NODES`.
        """
        order = self._check_order(order)
        while len(self._trees) <= order:
            last = self._trees[-1]
            if _is_zero(last):
                return last
            try:
                self._trees.append(_differentiate(last))
            except _TooLarge:
                raise ExpressionError(self._field, (
                    f"derivative of order {len(self._trees)} is too large (more than "
                    f"{MAX_DERIVATIVE_NODES} nodes) for {_snippet(self._text)}")) from None
            except _Invalid as exc:
                raise ExpressionError(self._field, (
                    f"derivative of order {len(self._trees)} of {_snippet(self._text)}: {exc}"
                    )) from None
        return self._trees[order]

    def _plan(self, order: int) -> list[tuple[Node, list[int]]]:
        if order not in self._plans:
            self._plans[order] = _plan(self.derivative(order))
        return self._plans[order]

    def __call__(self, t: ArrayLike, order: int = 0) -> np.ndarray:
        """Evaluate the ``order``-th derivative at ``t``.

        Parameters
        ----------
        t : array_like of float, shape (...)
            Times (s).
        order : int, optional
            Derivative order, ``>= 0``.

        Returns
        -------
        numpy.ndarray, shape (...)
            Same shape as ``np.asarray(t)``; float64, or complex128 when
            :attr:`is_complex`.  Real ``log``/``sqrt`` of negative numbers give
            nan (no warning); callers check finiteness.

        Raises
        ------
        ExpressionError
            As :meth:`derivative`.
        """
        dtype = np.complex128 if self._is_complex else np.float64
        times = np.asarray(t, dtype=dtype)
        order = self._check_order(order)
        plan = self._plan(order)
        flat = times.reshape(-1)
        tapes = _tape_module(flat.size, self._is_complex)
        if tapes is not None and order not in self._tapes:
            self._tapes[order] = tapes.Tape.record((plan[-1][0],), dtype)  # None: not reproducible
        if tapes is not None and self._tapes[order] is not None:
            out = np.empty((flat.size, 1), dtype=dtype)
            self._tapes[order].run(np.ascontiguousarray(flat), out, np.zeros(1, dtype=np.int64))
            return out.reshape(times.shape)
        with np.errstate(all="ignore"):
            value = _walk(plan, lambda node, v: node._eval(v, flat))
        out = np.empty(flat.shape, dtype=dtype)
        out[...] = value
        return out.reshape(times.shape)

    def __reduce__(self) -> tuple:  # pickle as text: nodes are interned per process
        return functools.partial(Expression, field=self._field), (self._text,)

    def __str__(self) -> str:
        return str(self._trees[0])

    def __repr__(self) -> str:
        return f"Expression({self._text!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Expression) and other._text == self._text

    def __hash__(self) -> int:
        return hash(self._text)


def parse(text: str, *, field: str = "expression") -> Expression:
    """Parse ``text`` into an :class:`Expression` (see there); raises ExpressionError."""
    return Expression(text, field=field)


class Stack:
    """Derivatives of several expressions, evaluated together at the same times.

    Column ``j`` of a result is ``e(t, k)`` for ``(e, k) = pairs[j]``, cast to
    ``dtype``. Prepared once: on the compiled tape the real columns run as one
    program and the complex ones as another, so work that columns share
    (``t**2`` in ``x`` and in ``y'``) is done once.

    Parameters
    ----------
    pairs : sequence of (Expression, int)
        Expressions and derivative orders.
    dtype : type
        ``float`` or ``complex``: the dtype of the results.

    Raises
    ------
    ExpressionError
        As :meth:`Expression.derivative`, for the first pair that fails.
    """

    __slots__ = ("_pairs", "_dtype", "_groups", "_tapes")

    def __init__(self, pairs: Sequence[tuple[Expression, int]], dtype: type) -> None:
        self._pairs = tuple(pairs)
        self._dtype = np.dtype(dtype)
        roots = [e.derivative(k) for e, k in self._pairs]
        self._groups = []  # (complex?, columns, their trees) of each kind present
        for is_complex in (False, True):
            columns = [j for j, (e, _) in enumerate(self._pairs) if e.is_complex == is_complex]
            if columns:
                self._groups.append((is_complex, np.array(columns, dtype=np.int64), tuple(roots[j] for j in columns)))
        self._tapes: dict[bool, Any] = {}  # varipole.expressions._tape.Tape per kind, on first use

    def __call__(self, t: ArrayLike, out: np.ndarray | None = None, first: int = 0) -> np.ndarray:
        """Evaluate at ``t``.

        Parameters
        ----------
        t : array_like of float, shape (...)
            Times (s).
        out : numpy.ndarray, shape (t.size, c), optional
            C-contiguous, of the stack's dtype: the results go into its
            columns ``first … first + len(pairs) - 1`` (a wider table, such
            as a controller's reference rows, filled in place).
        first : int

        Returns
        -------
        numpy.ndarray, shape (..., len(pairs)), or ``out``
        """
        times = np.asarray(t, dtype=float)
        flat = np.ascontiguousarray(times.reshape(-1))
        table = np.empty((flat.size, len(self._pairs)), dtype=self._dtype) if out is None else out
        for is_complex, columns, roots in self._groups:
            tape = self._tape(flat.size, is_complex, roots)
            if tape is not None:
                tape.run(flat, table, columns + first if first else columns)  # a complex tape reads real t as t + 0j
                continue
            for j in columns:
                e, k = self._pairs[j]
                table[:, first + j] = e(flat, k)
        return table.reshape(times.shape + (len(self._pairs),)) if out is None else out

    def tapes(self) -> tuple[tuple, ...] | None:
        """The C interpreter's programs of every column, for an extension that runs them itself.

        Returns
        -------
        tuple of (code, constants, n_slots, roots, columns), or None
            One per kind of column (real, complex), as :meth:`Tape.run
            <varipole.expressions._tape.Tape.run>` takes them; None where a
            column would run on numpy, or tapes do not run on the C
            interpreter here (:func:`varipole.expressions._tape.vm_kind`).
        """
        tapes = _import_tape()
        if tapes.vm_kind() != "c":
            return None
        out = []
        for is_complex, columns, roots in self._groups:
            tape = self._tape(TAPE_FROM, is_complex, roots)
            if tape is None:
                return None
            out.append((tape.code, tape.constants, tape.n_slots, tape.roots, columns))
        return tuple(out)

    def _tape(self, size: int, is_complex: bool, roots: tuple[Node, ...]) -> Any:
        """The compiled tape of one kind's columns, or None for numpy."""
        # complex columns of a real result stay with numpy: its cast (and warning)
        tapes = _tape_module(size, is_complex) if self._dtype.kind == "c" or not is_complex else None
        if tapes is None:
            return None
        if is_complex not in self._tapes:  # None if not reproducible
            self._tapes[is_complex] = tapes.Tape.record(roots, np.complex128 if is_complex else np.float64)
        return self._tapes[is_complex]


def _tape_module(size: int, is_complex: bool) -> Any:
    """:mod:`varipole.expressions._tape` if ``size`` points of a (complex) tree should run on it, else None.

    Never imports numba itself: without the C interpreter the tape is used
    only once ``varipole._jit`` has been imported (see :data:`TAPE_FROM`).
    """
    if size < TAPE_FROM:
        return None
    tapes = _import_tape()
    return tapes if tapes.runs(is_complex) else None


@functools.cache
def _import_tape() -> Any:
    from . import _tape

    return _tape
