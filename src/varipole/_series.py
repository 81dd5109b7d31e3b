"""Small shared helpers for functions of time given by coefficients or text."""

from __future__ import annotations

from math import factorial
from typing import TYPE_CHECKING, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._numbers import whole

if TYPE_CHECKING:  # pragma: no cover
    from .expressions import Expression, Stack


def check_order(order: int) -> int:
    """Validate a derivative order: a whole number >= 0 (else a :class:`~varipole.ScenarioError`)."""
    return whole(order, "order", minimum=0)


def polyval(coeffs: NDArray, t: ArrayLike, order: int) -> NDArray:
    """The ``order``-th derivative of polynomials in ``t``, batch-first.

    Parameters
    ----------
    coeffs : ndarray, shape (k, deg + 1)
        ``coeffs[i, p]`` multiplies ``t**p`` in the ``i``-th polynomial.
    t : array_like, shape (...)
    order : int

    Returns
    -------
    ndarray, shape (..., k)
    """
    order = check_order(order)
    t = np.asarray(t, dtype=float)
    k, n = coeffs.shape
    out = np.zeros(t.shape + (k,), dtype=coeffs.dtype)
    if order >= n:
        return out
    # falling-factorial weights p!/(p-order)! for the surviving powers
    powers = np.arange(order, n)
    weights = np.array([factorial(p) // factorial(p - order) for p in powers], dtype=float)
    c = coeffs[:, order:] * weights  # (k, n - order), coefficient of t**(p - order)
    for j in range(c.shape[1] - 1, -1, -1):  # Horner
        out = out * t[..., None] + c[:, j]
    return out


class ExpressionStacks:
    """Derivatives of fixed expressions, stacked: one prepared Stack per layout.

    Parameters
    ----------
    exprs : sequence of Expression
    dtype : type
        ``float`` or ``complex``: the dtype of the results.
    """

    def __init__(self, exprs: Sequence[Expression], dtype: type) -> None:
        self.exprs, self.dtype = tuple(exprs), dtype
        self._stacks: dict[tuple[tuple[int, ...], bool], tuple[Stack, tuple[int, int]]] = {}

    def __call__(self, t: ArrayLike, orders: tuple[int, ...], by_expression: bool = False) -> NDArray:
        """The derivatives ``orders`` of every expression at ``t``.

        Parameters
        ----------
        t : array_like, shape (...)
        orders : tuple of int
            Valid derivative orders (see :func:`check_order`).
        by_expression : bool
            Layout of the result.

        Returns
        -------
        ndarray, shape (..., len(orders), n), or (..., n, len(orders)) by expression
            ``out[..., a, i]`` (``out[..., i, a]``) is ``exprs[i](t, orders[a])``.
        """
        stack, inner = self._prepared(orders, by_expression)
        out = stack(t)
        return out.reshape(out.shape[:-1] + inner)

    def _prepared(self, orders: tuple[int, ...], by_expression: bool) -> tuple[Stack, tuple[int, int]]:
        """The Stack of one layout (prepared on first use) and the shape of a result's last two axes."""
        key = (orders, by_expression)
        if key not in self._stacks:
            from .expressions import Stack

            pairs = [(e, k) for e in self.exprs for k in orders] if by_expression else \
                [(e, k) for k in orders for e in self.exprs]
            inner = (len(self.exprs), len(orders)) if by_expression else (len(orders), len(self.exprs))
            self._stacks[key] = Stack(pairs, self.dtype), inner
        return self._stacks[key]

    def into(self, t: NDArray, orders: tuple[int, ...], out: NDArray) -> None:
        """``self(t, orders)`` (time-major layout) into the leading columns of ``out`` (shape ``(t.size, c)``,
        C-contiguous, of the dtype), without a copy."""
        self._prepared(orders, False)[0](t, out=out)

    def tapes(self, orders: tuple[int, ...], by_expression: bool = False) -> tuple[tuple, ...] | None:
        """The C tapes of one layout (see :meth:`Stack.tapes <varipole.expressions.Stack.tapes>`), or None."""
        return self._prepared(orders, by_expression)[0].tapes()

    def __reduce__(self) -> tuple:  # the prepared stacks hold interned nodes: rebuild them
        return ExpressionStacks, (self.exprs, self.dtype)
