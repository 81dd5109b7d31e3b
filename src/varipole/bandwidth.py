"""Bounded pole growth: ``[poles] max_bandwidth`` trades late accuracy for less noise amplification.

The growing PD-eigenvalues of the paper grow the gains, and with them the
sensor noise in the command. :class:`BoundedPoles` scales every eigenvalue of
a schedule by one smooth factor::

    ρ_b(t) = σ(t) ρ(t),   σ = B / sqrt(B² + u),   u(t) = (1/n) Σ_k |ρ_k(t)|²,

so the RMS magnitude of the eigenvalues, ``sqrt(u) σ``, stays below the
bound ``B`` (rad/s) and approaches it as the nominal poles grow, while
eigenvalues much slower than ``B`` are almost unchanged (``σ ≈ 1 - u/2B²``).
``σ > 0``, so real parts keep their sign; ``σ`` is smooth, so the exact
derivatives the synthesis needs follow from Faà di Bruno's formula (up to
order 3: four eigenvalues per axis, the dynamic law with integral action).
"""

from __future__ import annotations

from math import comb

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, real
from .poles import PoleSchedule

__all__ = ["BoundedPoles", "MAX_ORDER"]

#: Highest derivative order :class:`BoundedPoles` provides.
MAX_ORDER = 3


class BoundedPoles(PoleSchedule):
    """``nominal`` scaled by ``σ = B/sqrt(B² + mean |ρ|²)`` (see the module docstring).

    Parameters
    ----------
    nominal : PoleSchedule
    max_bandwidth : float
        ``B``, rad/s, ``> 0``.
    """

    def __init__(self, nominal: PoleSchedule, max_bandwidth: float) -> None:
        self.nominal = nominal
        self.bound = real(max_bandwidth, "poles.max_bandwidth", positive=True, high=MAX_MAGNITUDE)
        self.n = nominal.n

    def factor(self, t: ArrayLike, count: int) -> list[NDArray[np.float64]]:  # not `scale`: that names a PoleScale
        """``σ, σ', …`` (``count`` of them, at most ``MAX_ORDER + 1``), each of shape ``t.shape``."""
        if count > MAX_ORDER + 1:
            raise ScenarioError("poles.max_bandwidth", f"provides derivatives up to order {MAX_ORDER}; {count - 1} asked.")
        rho = [np.asarray(self.nominal(t, order=j)) for j in range(count)]
        u = [np.sum([comb(j, i) * (rho[i] * np.conj(rho[j - i])).real for i in range(j + 1)], axis=0).mean(axis=-1)
             for j in range(count)]  # fmt: skip
        base = self.bound**2 + u[0]
        # f(u) = B (B² + u)^(-1/2) and its derivatives in u
        f = [self.bound * base**-0.5, -0.5 * self.bound * base**-1.5, 0.75 * self.bound * base**-2.5,
             -1.875 * self.bound * base**-3.5]  # fmt: skip
        out = [f[0]]
        if count > 1:
            out.append(f[1] * u[1])
        if count > 2:
            out.append(f[2] * u[1] ** 2 + f[1] * u[2])
        if count > 3:
            out.append(f[3] * u[1] ** 3 + 3 * f[2] * u[1] * u[2] + f[1] * u[3])
        return out

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.complex128]:
        sigma = self.factor(t, order + 1)
        return np.sum([comb(order, i) * sigma[i][..., None] * self.nominal(t, order - i) for i in range(order + 1)], axis=0)

    def __repr__(self) -> str:
        return f"BoundedPoles({self.nominal!r}, max_bandwidth={self.bound!r})"
