"""Pole schedules: PD-eigenvalues as functions of time, with exact derivatives.

A schedule is called as ``schedule(t, order=k)`` and returns the ``k``-th
derivatives ``ρ^{(k)}(t)`` of its ``n`` eigenvalues, shape ``(..., n)``,
complex. New schedules subclass :class:`PoleSchedule` and implement
``__call__``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from math import comb
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ScenarioError
from ._numbers import real
from ._series import ExpressionStacks, check_order, polyval

__all__ = ["PoleSchedule", "ConstantPoles", "PolynomialPoles", "ExpressionPoles", "PoleScale", "LimitAwarePoles",
           "paper_poles"]


class PoleSchedule(ABC):
    """``n`` PD-eigenvalues ``ρ_k(t)``, real or in complex-conjugate pairs."""

    #: Number of eigenvalues (the order of the error equation).
    n: int

    @abstractmethod
    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.complex128]:
        """The ``order``-th derivatives of the eigenvalues.

        Parameters
        ----------
        t : array_like, shape (...)
        order : int

        Returns
        -------
        ndarray, shape (..., n), complex
        """

    def derivatives(self, t: ArrayLike, count: int) -> NDArray[np.complex128]:
        """Derivatives ``0 … count-1`` of every eigenvalue.

        Returns
        -------
        ndarray, shape (..., n, count)
            ``out[..., k, j] = ρ_k^{(j)}(t)``, the layout of
            :func:`varipole.spectral.gains_from_spectrum`.
        """
        return np.stack([self(t, order=j) for j in range(count)], axis=-1)

    def _derivative_tapes(self, count: int) -> tuple[tuple, ...] | None:
        """The C tapes of :meth:`derivatives` (column ``k * count + j``: ``ρ_k^{(j)}``), or None."""
        return None


class PolynomialPoles(PoleSchedule):
    """Eigenvalues polynomial in ``t``.

    Parameters
    ----------
    coeffs : array_like, shape (n, deg + 1), complex
        ``coeffs[k, p]`` multiplies ``t**p`` in ``ρ_k``.
    """

    def __init__(self, coeffs: ArrayLike) -> None:
        c = np.array(coeffs, dtype=complex, ndmin=2)
        if c.ndim != 2 or c.shape[1] == 0 or not np.all(np.isfinite(c)):
            raise ScenarioError("poles", f"coefficients must be a finite (n, deg+1) array; got shape {c.shape}.")
        self.coeffs = c
        self.n = c.shape[0]

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.complex128]:
        return polyval(self.coeffs, t, order)

    def __repr__(self) -> str:
        return f"PolynomialPoles({self.coeffs.tolist()!r})"


class ConstantPoles(PolynomialPoles):
    """Constant eigenvalues: the classic time-invariant pole placement.

    Parameters
    ----------
    values : array_like, shape (n,), complex
    """

    def __init__(self, values: ArrayLike) -> None:
        super().__init__(np.asarray(values, dtype=complex).reshape(-1, 1))

    def __repr__(self) -> str:
        return f"ConstantPoles({self.coeffs[:, 0].tolist()!r})"


class ExpressionPoles(PoleSchedule):
    """Eigenvalues written as text in ``t`` (``I`` the imaginary unit).

    Parameters
    ----------
    texts : sequence of str
        One expression per eigenvalue, e.g.
        ``["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]``.
    field : str
        Scenario key, used in error messages (``poles.x``).
    """

    def __init__(self, texts: Sequence[str], *, field: str = "poles") -> None:
        from .expressions import Expression

        self.texts = tuple(texts)
        self.exprs = tuple(Expression(s, field=f"{field}[{i}]") for i, s in enumerate(self.texts))
        self.n = len(self.exprs)
        self._stacks = ExpressionStacks(self.exprs, complex)

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.complex128]:
        return self._stacks(t, (check_order(order),))[..., 0, :]

    def derivatives(self, t: ArrayLike, count: int) -> NDArray[np.complex128]:
        """Derivatives ``0 … count-1``, shape ``(..., n, count)``, in one evaluation."""
        return self._stacks(t, tuple(range(count)), by_expression=True)

    def _derivative_tapes(self, count: int) -> tuple[tuple, ...] | None:
        return self._stacks.tapes(tuple(range(count)), by_expression=True)

    def __repr__(self) -> str:
        return f"ExpressionPoles({list(self.texts)!r})"


def paper_poles(order: int) -> PolynomialPoles:
    """The paper's PD-eigenvalues (METHOD §5).

    ``ρ_{1,2} = -(1 + t/4) ± (1 + t/4) i`` and, for ``order = 3``,
    ``ρ_3 = -2 - t/4``.
    """
    pair = [[-1 + 1j, -0.25 + 0.25j], [-1 - 1j, -0.25 - 0.25j]]
    if order == 2:
        return PolynomialPoles(pair)
    if order == 3:
        return PolynomialPoles(pair + [[-2.0, -0.25]])
    raise ScenarioError("order", f"the paper has poles of order 2 and 3; got {order!r}.")


class PoleScale:
    """A common factor ``σ(t)`` (about ``[min_scale, 1]``) for PD-eigenvalues, driven by actuator effort.

    After each control sample the loop reports how far the command went
    beyond the limits (:meth:`observe`); the target factor drops when it
    exceeded ``margin`` and returns to 1 when it did not. ``σ`` follows the
    target through a critically damped third-order filter (triple pole at
    ``-bandwidth``) whose jerk is held over each period, so ``σ``, ``σ'``,
    ``σ''`` are continuous and known exactly at every time: the poles
    ``σ ρ`` keep the derivatives the synthesis needs (up to order 2), and
    their real parts stay negative. ``σ`` is not clipped (a clip would break
    that smoothness); the filter keeps it within a few per cent of the
    targets' range.

    Parameters
    ----------
    min_scale : float
        Lowest factor, in ``(0, 1]``.
    bandwidth : float
        Rate of the filter, rad/s (capped at half the control rate).
    margin : float
        Target command-over-limit ratio, in ``(0, 1]``.
    """

    def __init__(self, *, min_scale: float = 0.2, bandwidth: float = 4.0, margin: float = 0.9) -> None:
        for key, value in (("min_scale", min_scale), ("margin", margin)):
            if not 0.0 < real(value, f"poles.adaptive.{key}") <= 1.0:
                raise ScenarioError(f"poles.adaptive.{key}", f"must be in (0, 1]; got {value!r}.")
        bandwidth = real(bandwidth, "poles.adaptive.bandwidth", positive=True)
        self.min_scale, self.bandwidth, self.margin = float(min_scale), bandwidth, float(margin)
        self.reset(())

    def reset(self, batch: tuple[int, ...], t0: float = 0.0) -> None:
        """Start a run: ``σ = 1`` at rest, one factor per robot of ``batch``."""
        self.state = np.zeros(batch + (4,))  # σ, σ', σ'', held σ'''
        self.state[..., 0] = 1.0
        self.time = float(t0)

    def derivative(self, t: ArrayLike, order: int) -> NDArray[np.float64]:
        """``σ^{(order)}(t)`` for ``t`` in the current period, shape ``batch + t.shape``."""
        tau = np.asarray(t, dtype=float) - self.time
        s0, s1, s2, s3 = (self.state[..., j].reshape(self.state.shape[:-1] + (1,) * tau.ndim) for j in range(4))
        taylor = [s0 + s1 * tau + s2 * tau**2 / 2 + s3 * tau**3 / 6,
                  s1 + s2 * tau + s3 * tau**2 / 2,
                  s2 + s3 * tau,
                  s3 + 0 * tau]  # fmt: skip
        return taylor[order] if order < 4 else 0.0 * taylor[0]

    def observe(self, ratio: ArrayLike, period: float) -> None:
        """Take the command-over-limit ratio of the sample just sent; advance one period."""
        self.follow(self.target(ratio), period)

    def target(self, ratio: ArrayLike) -> NDArray[np.float64]:
        """The factor to head for after a sample whose command-over-limit ratio was ``ratio``, shape ``batch``."""
        ratio = np.asarray(ratio, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            shrink = np.where(ratio > self.margin, np.sqrt(self.margin / ratio), np.inf)
        return np.clip(self.state[..., 0] * shrink, self.min_scale, 1.0)

    def follow(self, target: ArrayLike, period: float) -> None:
        """Advance the filter one period towards ``target`` (shape ``batch``): ``σ``, ``σ'``, ``σ''`` stay continuous."""
        sigma, d1, d2 = self.state[..., 0], self.state[..., 1], self.state[..., 2]
        target = np.asarray(target, dtype=float)
        k = min(self.bandwidth, 0.5 / period)
        jerk = k**3 * (target - sigma) - 3 * k**2 * d1 - 3 * k * d2  # (s + k)^3 = s^3 + 3k s^2 + 3k^2 s + k^3
        T = period
        self.state = np.stack(
            [sigma + d1 * T + d2 * T**2 / 2 + jerk * T**3 / 6, d1 + d2 * T + jerk * T**2 / 2, d2 + jerk * T,
             np.broadcast_to(jerk, sigma.shape)], axis=-1,
        )  # fmt: skip
        self.time += T
        # the jerk held over the next period is decided at the next observation; until then none
        self.state[..., 3] = 0.0


class LimitAwarePoles(PoleSchedule):
    """Nominal PD-eigenvalues slowed by a shared :class:`PoleScale`: ``ρ(t) = σ(t) ρ_nom(t)``.

    Derivatives follow from Leibniz's rule with the exact derivatives of
    ``σ``. Stateful: meant for sampled-data runs with actuator limits, where
    the loop reports the effort to :attr:`scale` after every sample.

    Parameters
    ----------
    nominal : PoleSchedule
    scale : PoleScale
        Shared by both axes of a controller.
    """

    stateful = True

    def __init__(self, nominal: PoleSchedule, scale: PoleScale) -> None:
        self.nominal = nominal
        self.scale = scale
        self.n = nominal.n

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.complex128]:
        terms = [comb(order, i) * np.asarray(self.scale.derivative(t, i))[..., None] * self.nominal(t, order - i)
                 for i in range(order + 1)]  # fmt: skip
        return np.sum(terms, axis=0)

    def __repr__(self) -> str:
        return f"LimitAwarePoles({self.nominal!r})"
