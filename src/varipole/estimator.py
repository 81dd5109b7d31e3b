"""Flat-output state estimation: a linear Kalman filter per axis over the flat output's derivatives.

The flat output ``z = (x, y)`` is the measured position, and in flat
coordinates each axis is a chain of integrators: the filter's state per axis
is ``(z, z', …, z^(m-1))``, ``m = order`` (default 3, ``z, z', z''``, on
both models; the dynamic model also takes 4, up to ``z'''``), the last
derivative driven by white noise of spectral density ``process_noise``
(``q``, m² s^(1-2m); default :data:`PROCESS_NOISE`). It measures the position,
``z + noise`` of standard deviation ``measurement_noise`` (``σ``, m; default
the larger of ``[sensors] x`` and ``y``), and on the dynamic model also
``z' = v (cos θ, sin θ)`` from the measured speed and heading, of standard
deviation ``speed_noise`` (m/s; default ``[sensors] v``; the heading's noise
is neglected there). The model is linear and time-invariant, so the
discretisation over the control period ``T`` is exact::

    F = exp(A T),   F[i, j] = T^(j-i) / (j-i)!               (j >= i)
    Q[i, j] = q T^(2m-1-i-j) / ((m-1-i)! (m-1-j)! (2m-1-i-j))

and the covariance and gains are the same for both axes and every robot
(they do not depend on the data). At each control sample the filter
predicts and updates, and the law reads the measurement with the position
replaced by the estimate ``ẑ`` and, on the dynamic model, the speed by
``ẑ' · (cos θ, sin θ)``; heading and turning rate stay the measured ones
(differentiating a noisy position for them is worse than measuring them).

The filter is deterministic; the noise it filters comes from the run's
recorded seed. It starts at the first measurement: ``z`` measured, ``z'``
and ``z''`` from the measured state and the law's prolonged state, higher
derivatives 0, with covariance ``diag(σ², initial_std²)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import factorial
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, describe, quoted, real

__all__ = ["EstimatorSettings", "FlatKalman", "discretised", "KINDS", "estimator_from_table"]

Array = NDArray[np.float64]

#: Values of ``[estimator] kind``.
KINDS = ("flat-kalman",)
#: Default process noise ``q`` per (model, order), m² s^(1-2m): the density of the white noise driving the
#: top derivative (``z'''`` at order 3, ``z''''`` at order 4). The dynamic model's order 3 is told less: its
#: top derivative ``z''`` is measured each sample through the applied torques, which hold it over the period
#: (:meth:`FlatKalman.command`); tuned on the comparison suite's ``noise`` condition (``bench_integral.py``).
PROCESS_NOISE = {("kinematic", 3): 0.1, ("dynamic", 3): 0.01, ("dynamic", 4): 0.1}
#: The filter's orders per model, the default first.
ORDERS = {"kinematic": (3,), "dynamic": (3, 4)}
#: Values of ``[estimator] heading`` (dynamic model): the default first.
HEADINGS = ("estimated", "measured")
#: Speed below which the estimated heading gives way to the measured one, m/s (:meth:`FlatKalman.plant_state`).
HEADING_SPEED = 0.02
#: Default ``input_noise``: standard deviation of the commanded flat input as a measurement of ``z^(n)``
#: (m/s^2 kinematic, m/s^3 dynamic).
INPUT_NOISE = 1e-3
#: Default standard deviations of the initial estimate's derivatives ``z', z'', z'''`` (SI).
INITIAL_STD = (0.05, 0.05, 0.05)


@dataclass(frozen=True)
class EstimatorSettings:
    """``[estimator]``: the flat-output Kalman filter's noise model.

    Parameters
    ----------
    kind : {"flat-kalman"}
    process_noise : float or None
        ``q``, spectral density of the white noise on the highest derivative
        (m² s^(1-2m)); ``None``: :data:`PROCESS_NOISE` of the model.
    measurement_noise : float or None
        ``σ`` of the measured position, m; ``None``: the larger of
        ``[sensors] x`` and ``y`` (which must then be positive).
    speed_noise : float or None
        ``σ_v`` of the measured speed, m/s (dynamic model; ``None``: ``[sensors] v``,
        and without it the speed is not used).
    input_noise : float or None
        Standard deviation of the applied command taken as a measurement of
        the top derivative ``z^(m-1)`` (m/s² at order 3, m/s³ at order 4);
        ``None``: :data:`INPUT_NOISE`.
    order : int or None
        ``m``, the derivatives per axis in the filter's state: 3 (the
        default, :data:`ORDERS`) or, dynamic model, 4.
    heading : {"estimated", "measured"} or None
        Dynamic model: the heading the law reads, from the estimate's ``ẑ'``
        (default; :meth:`FlatKalman.plant_state`) or as measured. The
        kinematic law reads the measured heading.
    """

    kind: str = "flat-kalman"
    process_noise: float | None = None
    measurement_noise: float | None = None
    speed_noise: float | None = None
    input_noise: float | None = None
    order: int | None = None
    heading: str | None = None

    def __post_init__(self) -> None:
        if self.heading is not None and self.heading not in HEADINGS:
            raise ScenarioError("estimator.heading", f"must be one of {', '.join(map(repr, HEADINGS))}; "
                                f"got {describe(self.heading)}.")  # fmt: skip
        if self.kind not in KINDS:
            raise ScenarioError("estimator.kind", f"must be one of {', '.join(map(repr, KINDS))}; got {quoted(str(self.kind))}.")
        for name in ("process_noise", "measurement_noise", "speed_noise", "input_noise"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, real(value, f"estimator.{name}", positive=True, high=MAX_MAGNITUDE))
        if self.order is not None and (isinstance(self.order, bool) or self.order not in (3, 4)):
            raise ScenarioError("estimator.order", "must be 3 (z, z', z'') or 4 (up to z''', dynamic model); "
                                f"got {describe(self.order)}.")  # fmt: skip
        if self.order is not None:
            object.__setattr__(self, "order", int(self.order))


def discretised(m: int, q: float, period: float) -> tuple[Array, Array]:
    """``(F, Q)`` of an ``m``-fold integrator chain driven by white noise of density ``q``, exact over ``period``."""
    T = float(period)
    F = np.zeros((m, m))
    Q = np.zeros((m, m))
    for i in range(m):
        for j in range(m):
            if j >= i:
                F[i, j] = T ** (j - i) / factorial(j - i)
            p = 2 * m - 1 - i - j
            Q[i, j] = q * T**p / (factorial(m - 1 - i) * factorial(m - 1 - j) * p)
    return F, Q


class FlatKalman:
    """The flat-output Kalman filter of one controller (see the module docstring).

    Parameters
    ----------
    model : {"kinematic", "dynamic"}
    settings : EstimatorSettings
    sigma : float
        Measurement standard deviation, m (resolved from the settings and ``[sensors]``).
    speed_sigma : float or None
        Standard deviation of the measured speed (dynamic model), m/s: with
        it, ``v (cos θ, sin θ)`` measured is a second measurement of ``z'``.
    initial_std : tuple of float
        Standard deviations of the first estimate's ``z', z'', (z''')``.
    """

    def __init__(self, model: str, settings: EstimatorSettings, *, sigma: float, speed_sigma: float | None = None,
                 initial_std: tuple[float, ...] = INITIAL_STD) -> None:  # fmt: skip
        self.model, self.settings = model, settings
        self.m = ORDERS[model][0] if settings.order is None else settings.order
        if self.m not in ORDERS[model]:
            raise ScenarioError("estimator.order", f"must be {' or '.join(map(str, ORDERS[model]))} for the {model} "
                                f"model; got {self.m}.")  # fmt: skip
        self.q = settings.process_noise if settings.process_noise is not None else PROCESS_NOISE[(model, self.m)]
        if model == "kinematic" and settings.heading is not None:
            raise ScenarioError("estimator.heading", "applies to the dynamic model only (the kinematic law reads the "
                                "measured heading).")  # fmt: skip
        self.heading = settings.heading or HEADINGS[0]
        self.sigma = real(sigma, "estimator.measurement_noise", positive=True)
        self.speed_sigma = None if not speed_sigma else real(speed_sigma, "estimator.speed_noise", positive=True)
        self.input_sigma = settings.input_noise if settings.input_noise is not None else INPUT_NOISE
        self.initial_std = tuple(float(s) for s in initial_std[: self.m - 1])
        self.x: Array | None = None
        self.history: list[Array] = []

    def reset(self, period: float) -> None:
        """Start a run whose samples are ``period`` s apart: no estimate until the first measurement."""
        self.F, self.Q = discretised(self.m, self.q, period)
        self.P = np.diag([self.sigma**2, *(s**2 for s in self.initial_std)])
        self.x = None
        self.history = []

    def initial_estimate(self, meas: Array, c: Array) -> Array:
        """``(..., 2, m)``: the first measurement's position and the derivatives its state means."""
        th = meas[..., 2]
        h = np.stack([np.cos(th), np.sin(th)], axis=-1)
        hp = np.stack([-np.sin(th), np.cos(th)], axis=-1)
        x = np.zeros(meas.shape[:-1] + (2, self.m))
        x[..., 0] = meas[..., :2]
        if self.model == "kinematic":
            x[..., 1] = c[..., :1] * h
        else:
            v, omega, a = meas[..., 3:4], meas[..., 4:5], c[..., :1]
            x[..., 1] = v * h
            x[..., 2] = a * h + v * omega * hp
        return x

    def update(self, meas: Array, c: Array) -> Array:
        """Filter one sample; return the plant state the estimate means (the law's input), shape of ``meas``."""
        if self.x is None:
            x, P = self.initial_estimate(meas, c), self.P
        else:
            x, P = self.x @ self.F.T, self.F @ self.P @ self.F.T + self.Q
        x, P = self._correct(x, P, 0, meas[..., :2], self.sigma)
        if self.speed_sigma is not None:  # the measured speed along the measured heading: a measurement of z'
            th = meas[..., 2:3]
            x, P = self._correct(x, P, 1, meas[..., 3:4] * np.concatenate([np.cos(th), np.sin(th)], axis=-1),
                                 self.speed_sigma)  # fmt: skip
        self.x, self.P = x, P
        self.history.append(x)
        return self.plant_state(x, meas)

    @staticmethod
    def _correct(x: Array, P: Array, j: int, z: Array, sigma: float) -> tuple[Array, Array]:
        """The Kalman update with the scalar measurement of derivative ``j`` per axis (``z`` shape ``(..., 2)``)."""
        gain = P[:, j] / (P[j, j] + sigma**2)
        return x + (z - x[..., j])[..., None] * gain, P - np.outer(gain, P[j, :])

    def command(self, state: Array, c: Array, u: Array, c_dot: Array, controller: Any) -> None:
        """Take the command just applied as a measurement of the top derivative ``z^(m-1)`` at this sample.

        What the command means for the flat output (METHOD sections 1-2), of
        standard deviation ``input_noise``: kinematic ``z'' = u1 h + v ω h⊥``;
        dynamic at order 3 ``z'' = a h + v ω h⊥``, ``a`` the acceleration the
        applied torques give (the law's prolonged state, synced to them),
        which they hold over the period (``z''`` then turns only with the
        heading); dynamic at order 4 ``z''' = C + D (w1, ū2)``, ``ū2`` from the
        applied torques through the believed robot (held torques do not
        realise ``w1`` within the period: the worse model, measured).
        ``state`` is what the law read (:meth:`update`'s return value).
        """
        if self.x is None:
            return
        th = state[..., 2]
        cth, sth = np.cos(th), np.sin(th)
        if self.model == "kinematic":
            v, omega, u1 = c[..., 0], u[..., 1], c_dot[..., 0]
            top = np.stack([u1 * cth - v * omega * sth, u1 * sth + v * omega * cth], axis=-1)
        elif self.m == 3:
            v, omega, a = state[..., 3], state[..., 4], c[..., 0]
            top = np.stack([a * cth - v * omega * sth, a * sth + v * omega * cth], axis=-1)
        else:
            v, omega, a, w1 = state[..., 3], state[..., 4], c[..., 0], c_dot[..., 0]
            u2 = controller.params.accelerations(v, omega, u)[..., 1]
            top = np.stack([-2 * a * omega * sth - v * omega**2 * cth + w1 * cth - v * u2 * sth,
                            2 * a * omega * cth - v * omega**2 * sth + w1 * sth + v * u2 * cth], axis=-1)  # fmt: skip
        self.x, self.P = self._correct(self.x, self.P, self.m - 1, top, self.input_sigma)
        self.history[-1] = self.x

    def plant_state(self, x: Array, meas: Array) -> Array:
        """The plant state the estimate means, shape of ``meas``: what the law reads.

        The measurement with the position replaced by ``ẑ``; on the dynamic
        model also the heading and the speed from ``ẑ'`` (``heading =
        "estimated"``, the flatness map ``θ = atan2(ẑ')``, of the two
        directions ``±ẑ'`` the one nearer the measured heading, so that a robot
        driving backwards keeps its heading) blended into the measured heading
        by the weight ``|ẑ'|²/(|ẑ'|² + v_h²)`` (``v_h`` =
        :data:`HEADING_SPEED`: near standstill the measured heading wins), and
        the speed ``ẑ' · (cos θ, sin θ)`` along the heading used;
        ``heading = "measured"`` keeps the measured heading.
        """
        out = np.array(meas, dtype=float, copy=True)
        out[..., 0], out[..., 1] = x[..., 0, 0], x[..., 1, 0]
        if self.model == "dynamic":
            th, dx, dy = meas[..., 2], x[..., 0, 1], x[..., 1, 1]
            if self.heading == "estimated":
                d = np.arctan2(dy, dx) - th
                d = np.arctan2(np.sin(d), np.cos(d))
                d = np.where(np.abs(d) > np.pi / 2, d - np.copysign(np.pi, d), d)  # the direction ±ẑ' nearer θ
                s2 = dx * dx + dy * dy
                th = th + d * s2 / (s2 + HEADING_SPEED**2)
                out[..., 2] = th
            out[..., 3] = dx * np.cos(th) + dy * np.sin(th)
        return out

    def estimates(self) -> Array:
        """The estimates of the run, shape ``(K, ..., 2, m)``: ``[k, ..., axis, j]`` is ``z_axis^(j)`` at sample ``k``."""
        return np.stack(self.history) if self.history else np.zeros((0, 2, self.m))


def estimator_from_table(table: Mapping[str, Any] | None) -> EstimatorSettings | None:
    """The settings of an ``[estimator]`` table (``None`` when absent)."""
    if table is None:
        return None
    if not isinstance(table, Mapping):
        raise ScenarioError("estimator", f"must be a table; got {describe(table)}.")
    keys = ("kind", "process_noise", "measurement_noise", "speed_noise", "input_noise", "order", "heading")
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ScenarioError(f"estimator.{unknown[0]}", f"is not a key of [estimator] ({', '.join(keys)}).")
    if "kind" not in table:
        raise ScenarioError("estimator.kind", f"is missing (one of {', '.join(map(repr, KINDS))}).")
    if not isinstance(table["kind"], str):
        raise ScenarioError("estimator.kind", f"must be a string; got {describe(table['kind'])}.")
    return EstimatorSettings(**dict(table))
