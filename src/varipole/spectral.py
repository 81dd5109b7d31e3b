"""PD-spectral synthesis: from time-varying PD-eigenvalues to the gains (METHOD §3).

The designed error equation is

    y^(n) + α_n(t) y^(n-1) + … + α_2(t) y' + α_1(t) y = 0.

Given PD-eigenvalues ``ρ_1(t) … ρ_n(t)`` (real, or in complex-conjugate
pairs) the functions ``y_k = exp(∫ ρ_k dt)`` must form a fundamental set of
solutions. With the Riccati polynomials ``P_0 = 1``,
``P_{j+1}(ρ) = ρ P_j(ρ) + P_j(ρ)'`` (so that ``y^(j) = P_j(ρ) y``), this is the
linear system ``Σ_j α_j P_{j-1}(ρ_k) = -P_n(ρ_k)``, one row per eigenvalue,
whose matrix is a generalised Vandermonde matrix. It needs ``ρ_k`` and its
derivatives up to order ``n - 1``.

Arrays follow one layout: a spectrum with its derivatives is ``rho`` of shape
``(..., n, n)`` with ``rho[..., k, j] = ρ_k^{(j)}(t)``; gains are ``(..., n)``
with ``alpha[..., j - 1] = α_j``.

The arithmetic is written once, in :mod:`varipole._synthesis`; this module
runs it vectorised with numpy, or compiled one time point at a time when
numba is already loaded (see :func:`gains_from_spectrum`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _backends, _cbackend
from . import _synthesis as _s
from ._errors import ScenarioError, SingularityError
from ._numbers import real
from ._synthesis import IMAG_RTOL, SINGULAR_RTOL  # noqa: F401 (public here before _synthesis held them)

if TYPE_CHECKING:  # pragma: no cover
    from .poles import PoleSchedule

__all__ = [
    "riccati_polynomials",
    "gains_from_spectrum",
    "sd_eigenvalues",
    "gains",
    "StabilityReport",
    "check_stability",
]

#: Time points from which :func:`gains_from_spectrum` runs compiled, when
#: :mod:`varipole._jit` (so numba) is already loaded. Measured
#: (``benchmarks/bench_synthesis.py``): there is no crossover, one point
#: takes 0.02 ms compiled against 0.3 ms (n = 2) and 0.7 ms (n = 3) in
#: numpy, and the per-sample loops of limit-aware poles ask for one point.
COMPILED_FROM = 1

def _quiet() -> np.errstate:
    """numpy's warnings silenced where the vectorised path divides by zero or overflows.

    The results are checked, and the compiled path cannot warn.
    """
    return np.errstate(divide="ignore", invalid="ignore", over="ignore")


def riccati_polynomials(rho: ArrayLike, n: int | None = None) -> NDArray[np.complex128]:
    """The Riccati polynomials ``P_0 … P_n`` of each PD-eigenvalue, with derivatives.

    Parameters
    ----------
    rho : array_like, shape (..., k, m)
        ``rho[..., i, j]`` is the ``j``-th derivative of the ``i``-th
        eigenvalue; ``m >= n`` derivatives are needed (orders ``0 … n-1``).
    n : int, optional
        Highest polynomial; default ``m``.

    Returns
    -------
    ndarray, shape (..., k, n + 1, m + 1)
        ``P[..., i, j, l]`` is the ``l``-th derivative of ``P_j(ρ_i)`` where it
        is defined (``l <= m - j``); entries beyond are zero.
    """
    rho = np.asarray(rho, dtype=complex)
    m = rho.shape[-1]
    n = m if n is None else n
    if n > m:
        raise ScenarioError("rho", f"must hold derivatives up to order {n - 1}; got {m - 1}.")
    tr, ti = _riccati(rho, n)
    return np.moveaxis(tr + 1j * ti, (0, 1), (-1, -2))


def _riccati(rho: NDArray[np.complex128], n: int) -> tuple[NDArray, NDArray]:
    """:func:`varipole._synthesis.riccati` of every eigenvalue ``rho[...]`` (shape ``(..., m)``) at once.

    Returns
    -------
    tr, ti : ndarray, shape (m + 1, n + 1, ...)
        ``P_j^{(l)}`` at ``[l, j]``, zero where undefined.
    """
    m = rho.shape[-1]
    tr = np.zeros((1, m + 1, max(n, 1) + 1) + rho.shape[:-1])  # column P_1 holds the input
    ti = np.zeros_like(tr)
    d = np.moveaxis(rho, -1, 0)
    tr[0, :m, 1], ti[0, :m, 1] = d.real, d.imag
    with _quiet():
        _s.riccati(tr, ti, 0)
    return tr[0, :, : n + 1], ti[0, :, : n + 1]


def gains_from_spectrum(
    rho: ArrayLike, *, t: ArrayLike | None = None, field: str = "poles"
) -> NDArray[np.float64]:
    """Solve for the real gains ``α_1 … α_n`` of a PD-spectrum.

    Runs :mod:`varipole._synthesis` compiled: in the C extension (built at
    install, orders up to :data:`C_MAX_ORDER`), else by numba from
    :data:`COMPILED_FROM` time points on when :mod:`varipole._jit` is loaded;
    otherwise the vectorised numpy path. All give the same bits.

    Parameters
    ----------
    rho : array_like, shape (..., n, n)
        ``rho[..., k, j] = ρ_k^{(j)}``, derivatives ``0 … n-1`` of each of the
        ``n`` PD-eigenvalues.
    t : array_like, shape (...), optional
        The times the rows belong to, only used to name the time in errors.
    field : str
        Name of the scenario key, used in errors.

    Returns
    -------
    ndarray, shape (..., n)
        ``alpha[..., j - 1] = α_j``.

    Raises
    ------
    SingularityError
        Two eigenvalues coincide (the generalised Vandermonde matrix is
        singular); the message names the first such time.
    ScenarioError
        The spectrum is neither real nor closed under conjugation.
    """
    rho = np.asarray(rho, dtype=complex)
    if rho.ndim < 2 or rho.shape[-1] != rho.shape[-2]:
        raise ScenarioError("rho", f"must have shape (..., n, n); got {rho.shape}.")
    batch, n = rho.shape[:-2], rho.shape[-1]
    flat = rho.reshape((-1, n, n))
    alpha_r, alpha_i, flags = (_compiled if _compiles(len(flat)) else _vectorised)(flat)
    if flags.any():
        _raise(flags.reshape(batch), np.abs(alpha_i), t, field)
    return alpha_r.reshape(batch + (n,))


def _compiles(count: int) -> bool:
    """Whether a batch of ``count`` points runs compiled: the C extension, or numba if already loaded."""
    return count >= COMPILED_FROM and (_cbackend.load() is not None or _backends.get("numba") is not None)


def _runner(n: int) -> Callable[..., None] | None:
    """The compiled synthesis loop of order ``n``: the C extension's, else numba's if loaded; else None.

    Both take ``(rho, alpha_r, alpha_i, flags)``, see :func:`varipole._jit.synthesis_runner`.
    """
    ext = _cbackend.load()
    if ext is not None and n <= C_MAX_ORDER:
        return ext.synthesis
    jit = _backends.get("numba")
    return None if jit is None else jit.synthesis_runner(n)


def _compiled(rho: NDArray[np.complex128]) -> tuple[NDArray, NDArray, NDArray]:
    """:func:`_vectorised`'s results from the compiled loop of :func:`_runner`."""
    count, n = rho.shape[:2]
    run = _runner(n)
    if run is None:
        return _vectorised(rho)
    alpha_r, alpha_i = np.empty((count, n)), np.empty((count, n))
    flags = np.empty(count, dtype=np.uint8)
    run(np.ascontiguousarray(rho), alpha_r, alpha_i, flags)
    return alpha_r, alpha_i, flags


#: Largest order the C extension's synthesis takes (its ``MAX_ORDER``).
C_MAX_ORDER = 16


def _vectorised(rho: NDArray[np.complex128]) -> tuple[NDArray, NDArray, NDArray]:
    """The synthesis of every point at once, the kernels on arrays.

    Parameters
    ----------
    rho : ndarray, shape (N, n, n)

    Returns
    -------
    alpha_r, alpha_i : ndarray, shape (N, n)
    flags : ndarray, shape (N,)
        :data:`varipole._synthesis.SINGULAR` and ``COMPLEX`` bits.
    """
    n = rho.shape[-1]
    ar, ai = (np.ascontiguousarray(np.moveaxis(p[0], -1, 0)) for p in _riccati(rho, n))  # (n, n + 1, N)
    with _quiet():
        scale = _s.det_scale(ar, ai)
        xr, xi, (detr, deti) = _solve(ar, ai)
        singular = ~_s.regular(detr, deti, scale)
        bad = np.any(_s.complex_gain(xr, xi), axis=0)
    alpha_r, alpha_i = -xr.T, -xi.T
    flags = np.where(singular, _s.SINGULAR, 0) | np.where(bad, _s.COMPLEX, 0)
    return np.ascontiguousarray(alpha_r), np.ascontiguousarray(alpha_i), flags


def _raise(flags: NDArray, imag: NDArray, t: ArrayLike | None, field: str) -> None:
    """The error for the points flagged by the synthesis, singular ones first.

    Parameters
    ----------
    flags : ndarray, shape (...)
        :data:`varipole._synthesis.SINGULAR` and ``COMPLEX`` bits.
    imag : ndarray, shape (..., n)
        ``|Im α|``.
    """
    singular = (flags & _s.SINGULAR) != 0
    if np.any(singular):
        raise SingularityError(
            f"`{field}`: the PD-eigenvalues are repeated (singular Vandermonde matrix)",
            _first_time(singular, t),
        )
    at = _first_time((flags & _s.COMPLEX) != 0, t)
    where = "" if at is None else f" at t = {at:.6g} s"
    raise ScenarioError(
        field,
        "the PD-eigenvalues must be real or in complex-conjugate pairs; the gains "
        f"come out complex{where} (largest imaginary part {imag.max():.3g}).",
    )


def solve_small(M: NDArray, b: NDArray) -> tuple[NDArray, NDArray]:
    """Solve many small systems ``M x = b`` at once; also return ``det M``.

    Gaussian elimination with partial pivoting, vectorised over the batch
    (Cramer's rule for ``n = 2``): for the ``n <= 6`` systems of the
    synthesis this is several times faster than LAPACK's per-matrix calls.
    The arithmetic is that of :mod:`varipole._synthesis`, on real and
    imaginary parts. Singular rows give non-finite ``x``.

    Parameters
    ----------
    M : ndarray, shape (..., n, n)
    b : ndarray, shape (..., n)

    Returns
    -------
    x : ndarray, shape (..., n)
    det : ndarray, shape (...)
    """
    M, b = np.asarray(M), np.asarray(b)
    n = M.shape[-1]
    A = np.concatenate([M, b[..., None]], axis=-1).reshape((-1, n, n + 1))
    comp = np.moveaxis(A, 0, -1)  # (n, n + 1, N)
    ar, ai = np.array(comp.real, dtype=float, order="C"), np.array(comp.imag, dtype=float, order="C")
    with _quiet():
        xr, xi, (detr, deti) = _solve(ar, ai)
    x, det = xr.T.reshape(b.shape), detr.reshape(M.shape[:-2])
    if np.iscomplexobj(A):
        x, det = x + 1j * xi.T.reshape(b.shape), det + 1j * deti.reshape(M.shape[:-2])
    return x, det


def _solve(ar: NDArray, ai: NDArray) -> tuple[NDArray, NDArray, tuple[NDArray, NDArray]]:
    """:func:`varipole._synthesis.solve` on arrays: ``[M | b]`` of shape (n, n + 1, N), destroyed.

    Returns
    -------
    xr, xi : ndarray, shape (n, N)
    det : tuple of ndarray, shape (N,)
        Real and imaginary parts of ``det M``.
    """
    xr, xi = np.empty(ar.shape[:1] + ar.shape[2:]), np.empty(ar.shape[:1] + ar.shape[2:])
    if ar.shape[0] == 2:
        return xr, xi, _s.cramer(ar, ai, xr, xi)
    detr, deti = np.ones(ar.shape[2:]), np.zeros(ar.shape[2:])
    points = np.arange(ar.shape[2])
    for k in range(ar.shape[0]):
        p = k + np.argmax(_s.cabs1(ar[k:, k], ai[k:, k]), axis=0)  # as _synthesis.pivot
        swap = p != k
        if swap.any():
            for a in (ar, ai):
                a[k], a[p, :, points] = a[p, :, points].T, a[k].T.copy()
            detr, deti = np.where(swap, -detr, detr), np.where(swap, -deti, deti)
        detr, deti = _s.eliminate(ar, ai, k, detr, deti)
    _s.back_substitute(ar, ai, xr, xi)
    return xr, xi, (detr, deti)


def _first_time(mask: NDArray[np.bool_], t: ArrayLike | None) -> float | None:
    if t is None:
        return None
    t = np.broadcast_to(np.asarray(t, dtype=float), mask.shape)
    return float(t[mask].min())


def sd_eigenvalues(rho: ArrayLike) -> NDArray[np.complex128]:
    """The SD-spectrum ``λ_1 … λ_n`` of the factorisation ``(δ - λ_n)…(δ - λ_1)``.

    Uses ``λ_k = ρ_k + V_k'/V_k - V_{k-1}'/V_{k-1}`` with ``V_k`` the
    determinant of the ``k × k`` generalised Vandermonde matrix of
    ``ρ_1 … ρ_k`` (``V_1 = 1``), which gives METHOD's closed forms for
    ``n = 2`` and ``3``. ``V_k'`` follows from ``P_j' = P_{j+1} - ρ P_j``.

    Parameters
    ----------
    rho : array_like, shape (..., n, n)
        Derivatives ``0 … n-1`` of each PD-eigenvalue.

    Returns
    -------
    ndarray, shape (..., n)
    """
    rho = np.asarray(rho, dtype=complex)
    n = rho.shape[-2]
    P = riccati_polynomials(rho, n)[..., 0]  # (..., n, n + 1)
    lam = np.empty(rho.shape[:-1], dtype=complex)
    prev = np.zeros(rho.shape[:-2], dtype=complex)  # V_0'/V_0 = V_1'/V_1 = 0
    for k in range(1, n + 1):
        Mk = np.swapaxes(P[..., :k, :k], -1, -2)  # rows: P_0..P_{k-1}; columns: ρ_1..ρ_k
        dMk = np.swapaxes(P[..., :k, 1 : k + 1] - rho[..., :k, :1] * P[..., :k, :k], -1, -2)
        log_rate = np.trace(np.linalg.solve(Mk, dMk), axis1=-2, axis2=-1)  # V_k'/V_k
        lam[..., k - 1] = rho[..., k - 1, 0] + log_rate - prev
        prev = log_rate
    return lam


def gains(schedule: PoleSchedule, t: ArrayLike, *, field: str = "poles", finite: bool = False) -> NDArray[np.float64]:
    """The gains of a pole schedule at times ``t``.

    Parameters
    ----------
    schedule : PoleSchedule
        ``n`` PD-eigenvalues as functions of time.
    t : array_like, shape (...)
    finite : bool
        Raise a :class:`ScenarioError` naming the first time where the
        eigenvalues or the gains overflow (are not finite), instead of
        returning non-finite gains or calling overflowed eigenvalues
        "repeated".

    Returns
    -------
    ndarray, shape (..., n)
    """
    t = np.asarray(t, dtype=float)
    if not finite:
        return gains_from_spectrum(schedule.derivatives(t, schedule.n), t=t, field=field)
    with np.errstate(over="ignore", invalid="ignore"):
        rho = schedule.derivatives(t, schedule.n)
    try:
        alpha = gains_from_spectrum(rho, t=t, field=field)
    except SingularityError:
        _raise_overflow(rho, None, t, field)  # a "singular" matrix of overflowed numbers is an overflow
        raise
    _raise_overflow(rho, alpha, t, field)
    return alpha


def _raise_overflow(rho: NDArray, alpha: NDArray | None, t: NDArray, field: str) -> None:
    """Raise naming the first time where the eigenvalues, their Riccati polynomials or the gains left the float range.

    Parameters
    ----------
    rho : ndarray, shape (..., n, n)
    alpha : ndarray, shape (..., n), or None
    """
    rho = np.asarray(rho, dtype=complex)
    with _quiet():
        tr, ti = _riccati(rho, rho.shape[-1])  # (n + 1, n + 1, ..., n): P_j^(l) of every eigenvalue
    axes = (0, 1, tr.ndim - 1)
    over = ~(np.isfinite(tr).all(axis=axes) & np.isfinite(ti).all(axis=axes))
    if alpha is not None:
        over |= ~np.isfinite(alpha).all(axis=-1)
    if np.any(over):
        at = _first_time(over, t)
        with np.errstate(invalid="ignore"):
            size = np.abs(rho[..., 0][over]).max()
        raise ScenarioError(field, f"the gains overflow (leave the floating-point range) at t = {at:.6g} s, "
                            f"where the PD-eigenvalues reach {size:.3g} in magnitude.")  # fmt: skip


@dataclass(frozen=True)
class StabilityReport:
    """The two stability conditions of METHOD §3, checked over a finite horizon.

    Attributes
    ----------
    t0, t1 : float
        The horizon checked, s.
    growth_exponent : ndarray, shape (n,)
        Fitted ``p`` of ``|ρ_k(t)| ~ (t - t0)^p`` over the last half of the horizon
        (condition (i) holds for a finite ``p``; exponential growth shows as
        a large one).
    extended_mean : ndarray, shape (n,)
        ``(1/T) ∫ Re ρ_k dt`` over the whole horizon (condition (ii) wants it
        negative).
    worst_window_mean : ndarray, shape (n,)
        The largest mean of ``Re ρ_k`` over any window of length ``window``
        inside the horizon: a negative value means the decay is uniform.
    window : float
        Length of those windows, s.
    min_separation : float
        Smallest ``min_{k≠l} |ρ_k - ρ_l|`` over the horizon (zero means a
        singular synthesis).
    max_growth : float
        Largest growth exponent accepted for condition (i).
    """

    t0: float
    t1: float
    growth_exponent: NDArray[np.float64]
    extended_mean: NDArray[np.float64]
    worst_window_mean: NDArray[np.float64]
    window: float
    min_separation: float
    max_growth: float

    @property
    def polynomial_order(self) -> bool:
        """Condition (i): every eigenvalue grows at most polynomially."""
        return bool(np.all(np.isfinite(self.growth_exponent) & (self.growth_exponent <= self.max_growth)))

    @property
    def negative_mean(self) -> bool:
        """Condition (ii): every extended mean of ``Re ρ_k`` is negative."""
        return bool(np.all(self.extended_mean < 0) and np.all(self.worst_window_mean < 0))

    @property
    def distinct(self) -> bool:
        """The eigenvalues stay distinct, so the gains are defined."""
        return self.min_separation > 0

    @property
    def stable(self) -> bool:
        """All conditions hold over the horizon checked."""
        return self.polynomial_order and self.negative_mean and self.distinct

    def _repr_html_(self) -> str:
        """Jupyter's view: the verdict and the numbers of both conditions as a table."""
        from ._reprs import stability_html

        return stability_html(self)

    def verdict(self) -> str:
        """One line: the verdict and the numbers behind it."""
        word = "stable" if self.stable else "NOT shown stable"
        return (
            f"{word} on [{self.t0:g}, {self.t1:g}] s: (i) growth exponents "
            f"{_fmt(self.growth_exponent)} (≤ {self.max_growth:g}: {'yes' if self.polynomial_order else 'no'}); "
            f"(ii) mean Re ρ {_fmt(self.extended_mean)}, worst {self.window:g} s window "
            f"{_fmt(self.worst_window_mean)} (< 0: {'yes' if self.negative_mean else 'no'}); "
            f"min |ρ_k - ρ_l| {self.min_separation:.3g}"
        )


def _fmt(values: NDArray[np.float64]) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


def check_stability(
    schedule: PoleSchedule,
    t0: float,
    t1: float,
    *,
    window: float | None = None,
    samples: int = 4001,
    max_growth: float = 8.0,
) -> StabilityReport:
    """Check METHOD §3's conditions (i) and (ii) for a schedule over ``[t0, t1]``.

    A finite horizon can only give evidence for limits as ``t → ∞``: the
    report says what holds on the horizon the user chose.

    Parameters
    ----------
    schedule : PoleSchedule
    t0, t1 : float
        The horizon, ``t1 > t0``.
    window : float, optional
        Length of the sliding windows for the uniform mean; default a quarter
        of the horizon.
    samples : int
        Grid points (trapezoidal quadrature).
    max_growth : float
        Largest growth exponent accepted as "polynomial order".

    Returns
    -------
    StabilityReport
    """
    try:
        start, end = real(t0, "horizon"), real(t1, "horizon")
    except ScenarioError:
        start = end = math.nan
    if not (end > start and math.isfinite(end - start)):
        raise ScenarioError("horizon", f"must satisfy t0 < t1, both finite; got [{t0}, {t1}].")
    t0, t1 = start, end
    window = (t1 - t0) / 4 if window is None else float(window)
    if not 0 < window <= t1 - t0:
        raise ScenarioError("window", f"must be in (0, {t1 - t0:g}]; got {window}.")
    t = np.linspace(t0, t1, samples)
    with np.errstate(over="ignore", invalid="ignore"):
        rho = schedule(t)  # (samples, n)
    re = rho.real
    # trapezoid means in units of the grid step, so a long horizon cannot overflow the integral
    with np.errstate(over="ignore", invalid="ignore"):
        cum = np.concatenate([np.zeros((1, re.shape[1])), np.cumsum(0.5 * (re[1:] + re[:-1]), axis=0)])
    bad = ~np.isfinite(rho).all(axis=1) | ~np.isfinite(cum).all(axis=1)
    if bad.any():
        raise ScenarioError("horizon", f"the PD-eigenvalues (or their integral) overflow at t = {t[bad][0]:.6g} s; "
                            f"got a horizon of [{t0:g}, {t1:g}] s: shorten it.")  # fmt: skip
    mean = cum[-1] / (samples - 1)
    dt = (t1 - t0) / (samples - 1)
    w = max(1, int(round(window / dt)))
    worst = ((cum[w:] - cum[:-w]) / w).max(axis=0)
    half = t >= t0 + 0.5 * (t1 - t0)
    growth = _growth_exponent(t[half] - t0, np.abs(rho[half]))
    n = rho.shape[-1]
    if n > 1:
        diff = np.abs(rho[:, :, None] - rho[:, None, :]) + np.where(np.eye(n, dtype=bool), np.inf, 0.0)
        sep = float(diff.min())
    else:
        sep = float("inf")
    return StabilityReport(
        t0=float(t0),
        t1=float(t1),
        growth_exponent=growth,
        extended_mean=mean,
        worst_window_mean=worst,
        window=window,
        min_separation=sep,
        max_growth=max_growth,
    )


def _growth_exponent(tau: NDArray[np.float64], mag: NDArray[np.float64]) -> NDArray[np.float64]:
    """Least-squares slope of ``log |ρ|`` against ``log tau`` (``tau > 0``), per column."""
    s = np.log(tau)
    with np.errstate(divide="ignore"):
        lm = np.log(np.maximum(mag, np.finfo(float).tiny))
    s_c = s - s.mean()
    slope = (s_c[:, None] * (lm - lm.mean(axis=0))).sum(axis=0) / (s_c**2).sum()
    return np.maximum(slope, 0.0)
