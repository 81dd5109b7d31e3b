"""The regression behind :func:`varipole.identify.identify`: the filter, the rows, the noise's covariance.

See :mod:`varipole.identify._fit` for the method these pieces implement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._data import Drive

__all__ = ["noise_level", "savgol_derivative", "lateral_speed", "CANDIDATE_WINDOWS", "POLYORDER", "MIN_WINDOW"]

Array = NDArray[np.float64]

#: Candidate window lengths of the differentiator, s.
CANDIDATE_WINDOWS = (0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.25, 1.5, 2.0)
#: Polynomial order of the Savitzky-Golay fit.
POLYORDER = 3
#: Fewest samples in a window.
MIN_WINDOW = 7


def noise_level(x: Array) -> float:
    """Robust standard deviation of white noise on a smooth signal, from its second differences.

    ``1.4826 MAD(Δ²x) / √6``: the second difference of white noise of
    standard deviation ``σ`` has variance ``6 σ²``; that of a smooth signal
    sampled fast is negligible.
    """
    d2 = np.diff(np.asarray(x, float), 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def _windows(drive: Drive) -> list[int]:
    n_max = drive.n // 5
    out = sorted({2 * int(round(s * drive.rate / 2)) + 1 for s in CANDIDATE_WINDOWS})
    out = [w for w in out if MIN_WINDOW <= w <= n_max]
    return out or [max(MIN_WINDOW, min(n_max, 2 * (n_max // 2) - 1))]


def _step_integrals(phi: Array, dt: float, hold: str) -> Array:
    """``∫ φ dt`` over each step ``[t_i, t_{i+1}]``: held (ZOH) or trapezoid, shape (n - 1,)."""
    if hold == "zoh":
        return phi[:-1] * dt
    return 0.5 * (phi[:-1] + phi[1:]) * dt


def savgol_derivative(window: int, polyorder: int, dt: float) -> Array:
    """Savitzky-Golay coefficients of the first derivative at the window's centre, shape (window,).

    The slope at 0 of the least-squares polynomial of degree ``polyorder``
    through the samples at ``j dt``, ``j = -window//2 .. window//2``: the
    coefficients ``scipy.signal.savgol_coeffs(window, polyorder, deriv=1,
    delta=dt, use="dot")`` gives, computed here by the same fit (importing
    ``scipy.signal`` takes seconds); ``h @ x[k - half : k + half + 1]`` is
    the derivative at sample ``k``.
    """
    half = window // 2
    x = np.arange(-half, half + 1, dtype=float)
    vander = x[:, None] ** np.arange(polyorder + 1)
    return np.linalg.pinv(vander)[1] / dt


class _Filter:
    """The Savitzky-Golay derivative of ``window`` samples and its step-weights ``G``."""

    def __init__(self, window: int, dt: float) -> None:
        self.window, self.half = window, window // 2
        self.h = savgol_derivative(window, POLYORDER, dt)  # h[j] multiplies x[k - half + j]
        self.G = np.cumsum(self.h[::-1])[::-1][1:]  # G[i] = sum_{j > i} h[j], i = 0 .. window - 2

    def derivative(self, x: Array) -> Array:
        return np.correlate(x, self.h, "valid")

    def regressor(self, step_integrals: Array) -> Array:
        return np.correlate(step_integrals, self.G, "valid")

    def noise_map(self, X: Array) -> Array:
        """``W``: ``Xᵀ y_noise = Wᵀ n`` for white noise ``n`` on the samples, shape (n, p)."""
        return np.stack([np.convolve(X[:, c], self.h) for c in range(X.shape[1])], axis=-1)


@dataclass
class _Equation:
    """One equation's regression on one window: rows X (k, p), left side y (k,), rows kept."""

    X: Array
    y: Array
    W: Array
    sigma: float
    Xk: Array  # all rows, zeros where left out (aligned with the samples for the noise maps)

    def solve(self) -> tuple[Array, Array, Array, float]:
        scale = np.linalg.norm(self.X, axis=0)
        scale[scale == 0] = 1.0
        Xs = self.X / scale
        coef, *_ = np.linalg.lstsq(Xs, self.y, rcond=None)
        theta = coef / scale
        resid = self.y - self.X @ theta
        sv = np.linalg.svd(Xs, compute_uv=False)
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        return theta, resid, self.covariance(1.0), cond

    def covariance(self, sigma: float) -> Array:
        B = np.linalg.pinv(self.X.T @ self.X)
        return sigma**2 * B @ (self.W.T @ self.W) @ B


def lateral_speed(drive: Drive) -> Array | None:
    """The axle centre's sideways speed ``u = -sin θ x' + cos θ y'`` from the recorded pose (central differences), m/s."""
    if drive.pose is None:
        return None
    x, y, theta = drive.pose.T
    return -np.sin(theta) * np.gradient(x, drive.dt) + np.cos(theta) * np.gradient(y, drive.dt)


def _equations(drive: Drive, filt: _Filter, keep: Array, sig: tuple[float, float], friction: float | None,
               slip: Array | None = None) -> tuple[_Equation, _Equation, Array]:  # fmt: skip
    dt, hold = drive.dt, drive.torque_hold
    v, w = drive.v, drive.omega
    s, d = drive.tau_r + drive.tau_l, drive.tau_r - drive.tau_l
    cols_v = [_step_integrals(w**2 - sig[1] ** 2, dt, "linear"), _step_integrals(s, dt, hold)]
    turn = _step_integrals(-w * v, dt, "linear")
    known_v = None
    if slip is not None:  # sideways slip u: v' gains u ω (body-frame kinematics), the centre of mass u' (ω's θ3 term)
        known_v = filt.regressor(_step_integrals(slip * w, dt, "linear"))
        turn = turn - np.diff(slip)
    cols_w = [turn, _step_integrals(d, dt, hold)]
    if friction is not None:  # a dragging contact `friction` m ahead of the axle: force against its velocity (v, L ω)
        speed = np.hypot(v, friction * w)
        speed[speed == 0] = 1.0
        cols_v.append(_step_integrals(-v / speed, dt, "linear"))
        cols_w.append(_step_integrals(-friction * w / speed, dt, "linear"))
    out = []
    for cols, x, sigma in ((cols_v, v, sig[0]), (cols_w, w, sig[1])):
        X = np.stack([filt.regressor(c) for c in cols], axis=-1)
        y = filt.derivative(x)
        if known_v is not None and x is v:
            y = y - known_v
        Xk = np.where(keep[:, None], X, 0.0)
        out.append(_Equation(X[keep], y[keep], filt.noise_map(Xk), sigma, Xk))
    known = np.zeros((y.size, 2))
    if known_v is not None:
        known[:, 0] = known_v
    return out[0], out[1], np.stack([filt.derivative(v), filt.derivative(w)], axis=-1), known[keep]


def _regressor_noise(filt: _Filter, Xk: Array, weight: Array, dt: float) -> Array:
    """``Xᵀ δ`` per unit white noise ``n_s`` when a trapezoid regressor ``φ`` gets ``δφ_s = weight_s n_s``, shape (n, p).

    ``δ`` is ``G``-filtered ``∫ δφ``: ``Σ_m X_m Σ_j G_j (dt/2)(δφ_{m+j} + δφ_{m+j+1})``
    ``= Σ_s n_s weight_s (dt/2)(C_s + C_{s-1})`` with ``C = X * G`` (a convolution).
    """
    C = np.stack([np.convolve(Xk[:, c], filt.G) for c in range(Xk.shape[1])], axis=-1)  # (n - 1, p)
    pad = np.zeros((1, Xk.shape[1]))
    both = np.concatenate([C, pad]) + np.concatenate([pad, C])  # C_s + C_{s-1}, (n, p)
    return (0.5 * dt * weight)[:, None] * both


def _covariance(drive: Drive, filt: _Filter, eqs: tuple[_Equation, _Equation], thetas: list[Array],
                sig: tuple[float, float]) -> tuple[Array, tuple[float, float]]:  # fmt: skip
    """Covariance of the stacked ``(θ_v, θ_ω)`` under white noise on the measured ``v`` and ``ω``.

    The noise enters through the measured accelerations (the derivative
    filter) and, to first order, through the regressors built from the
    speeds (``ω²`` and ``ω v``); both, and the correlation they bring between
    the two equations, are propagated exactly. Returns the covariance and,
    per equation, the ratio of the residuals' mean square to the one this
    noise predicts (the covariance is scaled up by it where it exceeds 1).
    """
    dt, v, w = drive.dt, drive.v, drive.omega
    eq_v, eq_w = eqs
    t1, t3 = thetas[0][0], thetas[1][0]
    # rows: the score X_v' e_v (p_v) then X_w' e_w (p_w); per noise source n_v, n_w
    by_v = np.concatenate([eq_v.W, _regressor_noise(filt, eq_w.Xk, t3 * w, dt)], axis=-1)
    by_w = np.concatenate([_regressor_noise(filt, eq_v.Xk, -t1 * 2 * w, dt),
                           eq_w.W + _regressor_noise(filt, eq_w.Xk, t3 * v, dt)], axis=-1)  # fmt: skip
    score = sig[0] ** 2 * by_v.T @ by_v + sig[1] ** 2 * by_w.T @ by_w
    pv = eq_v.X.shape[1]
    B = np.zeros_like(score)
    B[:pv, :pv] = np.linalg.pinv(eq_v.X.T @ eq_v.X)
    B[pv:, pv:] = np.linalg.pinv(eq_w.X.T @ eq_w.X)
    cov = B @ score @ B
    # the noise's predicted mean square per row, against the residuals'
    g2 = float(np.sum(((filt.G[1:] + filt.G[:-1]) / 2) ** 2)) * dt**2
    h2 = float(np.sum(filt.h**2))
    pred_v = sig[0] ** 2 * h2 + sig[1] ** 2 * t1**2 * g2 * float(np.mean(4 * w**2))
    pred_w = sig[1] ** 2 * h2 + t3**2 * g2 * (sig[1] ** 2 * float(np.mean(v**2)) + sig[0] ** 2 * float(np.mean(w**2)))
    ratios = []
    for eq, theta, pred in ((eq_v, thetas[0], pred_v), (eq_w, thetas[1], pred_w)):
        ms = float(np.mean((eq.y - eq.X @ theta) ** 2))
        ratios.append(ms / pred if pred > 0 else math.inf)
    scale = np.sqrt(np.concatenate([np.full(pv, max(1.0, ratios[0])), np.full(eq_w.X.shape[1], max(1.0, ratios[1]))]))
    scale[~np.isfinite(scale)] = 1.0
    return cov * np.outer(scale, scale), (ratios[0], ratios[1])
