"""The tuning rules of the baselines: reference motion, constant spectra, bandwidths, gains, LQR weights.

See :mod:`varipole.baselines` for the rules and their sources.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._numbers import real
from ..controllers import DynamicFlatnessController, KinematicFlatnessController
from ..flatness import dynamic_from_flat
from ..poles import ConstantPoles, PoleSchedule
from ..spectral import gains
from ..trajectories import Trajectory

Array = NDArray[np.float64]
FlatnessController = KinematicFlatnessController | DynamicFlatnessController

#: How :func:`constant_pole_controller` makes variable poles constant.
POLE_RULES = ("initial", "mean")
#: Gauss-Legendre nodes of the time averages (exact for polynomials of degree < 128).
QUADRATURE_NODES = 64
#: Columns of :func:`reference_motion`.
MOTION = ("x_r", "y_r", "theta_r", "v_r", "omega_r", "a_r", "alpha_r")


def _positive(key: str, value: Any) -> float:
    return real(value, key, positive=True)


def _check_positive_fields(obj: Any, prefix: str) -> None:
    for f in fields(obj):
        object.__setattr__(obj, f.name, _positive(f"{prefix}.{f.name}", getattr(obj, f.name)))


def _average(f: Callable[[Array], NDArray[Any]], t0: float, t1: float) -> NDArray[Any]:
    """``(1/(t1-t0)) ∫ f dt`` by Gauss-Legendre; ``f`` maps times ``(k,)`` to ``(k, ...)``."""
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ScenarioError("horizon", f"must be finite times t0 < t1; got ({t0!r}, {t1!r}).")
    x, w = np.polynomial.legendre.leggauss(QUADRATURE_NODES)
    values = f(0.5 * (t1 - t0) * x + 0.5 * (t0 + t1))
    return np.tensordot(0.5 * w, values, axes=(0, 0))


# --- reference motion and tuning rules -------------------------------------------------------


def reference_motion(trajectory: Trajectory, t: ArrayLike) -> Array:
    """The reference robot that follows ``trajectory`` exactly (flatness, METHOD §1-2).

    Parameters
    ----------
    trajectory : Trajectory
    t : array_like, shape (...)

    Returns
    -------
    ndarray, shape (..., 7)
        ``(x_r, y_r, theta_r, v_r, omega_r, a_r, alpha_r)`` with
        ``theta_r = atan2(y_d', x_d')``, ``v_r = |z_d'|``, ``a_r = v_r'``,
        ``alpha_r = omega_r'``. Where the trajectory is at rest (``v_r = 0``,
        e.g. the ends of a waypoint path) the reference does not turn:
        ``omega_r = alpha_r = 0`` there (flatness leaves them 0/0).
    """
    t = np.asarray(t, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        q, w = dynamic_from_flat(trajectory.flag(t, 4))
    motion = np.concatenate([q, w[..., 1:]], axis=-1)
    rest = ~np.isfinite(motion[..., 4]) | ~np.isfinite(motion[..., 6])
    motion[..., 4] = np.where(rest, 0.0, motion[..., 4])
    motion[..., 6] = np.where(rest, 0.0, motion[..., 6])
    return motion


def nominal_speed(trajectory: Trajectory, t0: float, t1: float) -> float:
    """The mean reference speed ``(1/(t1-t0)) ∫ |z_d'| dt``, m/s: where baselines are matched."""
    speed = float(_average(lambda t: np.hypot(*np.moveaxis(trajectory(t, order=1), -1, 0)), t0, t1))
    return _positive("nominal_speed", speed)


def frozen_poles(schedule: PoleSchedule, t: float = 0.0) -> ConstantPoles:
    """The PD-eigenvalues ``ρ_k(t)`` held constant."""
    return ConstantPoles(schedule(np.float64(t)))


def mean_poles(schedule: PoleSchedule, t0: float, t1: float) -> ConstantPoles:
    """The PD-eigenvalues averaged over ``[t0, t1]``, ``(1/(t1-t0)) ∫ ρ_k dt``, held constant.

    Conjugate pairs stay conjugate; real eigenvalues stay real.
    """
    return ConstantPoles(_average(schedule, t0, t1))


def constant_pole_controller(
    controller: FlatnessController, *, rule: str = "initial", horizon: tuple[float, float] | None = None
) -> FlatnessController:
    """The same flatness law with constant poles: the classic approach the paper improves on.

    The law, its decoupling and its kernel are those of ``controller``; only
    the pole schedules are replaced, so on the exact model the error solves
    the constant-coefficient equation of the chosen poles.

    Parameters
    ----------
    controller : KinematicFlatnessController or DynamicFlatnessController
        The variable-pole law to compare with.
    rule : {"initial", "mean"}
        ``"initial"``: the poles at ``horizon[0]`` (``t = 0`` by default),
        :func:`frozen_poles`; ``"mean"``: their average over ``horizon``,
        :func:`mean_poles`.
    horizon : (float, float), optional
        The run ``(t0, t1)``; required for ``"mean"``.

    Returns
    -------
    KinematicFlatnessController or DynamicFlatnessController
        Of the same class, with :class:`~varipole.poles.ConstantPoles`.

    Raises
    ------
    ScenarioError
        Unknown ``rule``, or ``"mean"`` without a ``horizon``.
    SingularityError
        The constant poles of an axis coincide.
    """
    if rule not in POLE_RULES:
        raise ScenarioError("rule", f"must be one of {', '.join(map(repr, POLE_RULES))}; got {rule!r}.")
    if rule == "mean" and horizon is None:
        raise ScenarioError("horizon", "is required by rule 'mean' (the run (t0, t1) to average over).")
    t0 = 0.0 if horizon is None else float(horizon[0])

    def const(schedule: PoleSchedule, key: str) -> ConstantPoles:
        poles = frozen_poles(schedule, t0) if rule == "initial" else mean_poles(schedule, *horizon)  # type: ignore[misc]
        gains(poles, np.zeros(1), field=key)  # raises SingularityError if they coincide
        return poles

    px = const(controller.poles_x, "poles.x")
    py = px if controller.poles_y is controller.poles_x else const(controller.poles_y, "poles.y")
    if isinstance(controller, DynamicFlatnessController):
        return DynamicFlatnessController(controller.trajectory, px, py, params=controller.params, v_min=controller.v_min)
    return KinematicFlatnessController(controller.trajectory, px, py, v_min=controller.v_min)


@dataclass(frozen=True)
class Bandwidth:
    """The closed-loop speed every baseline is tuned to.

    Parameters
    ----------
    frequency : float
        ``ω_n`` in rad/s: the natural frequency ``√|ρ1 ρ2|`` of the pair of a
        constant spectrum.
    speed : float
        ``v_n`` in m/s: the reference speed at which the baselines'
        linearisations are matched (the Kanayama and LQR error dynamics scale
        with the speed; :func:`nominal_speed` by default).
    inner : float or None
        ``k_in`` in 1/s: the magnitude of the dynamic law's third, real pole
        (the speed of its velocity loop); ``None`` for the kinematic law.
    """

    frequency: float
    speed: float
    inner: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "frequency", _positive("bandwidth.frequency", self.frequency))
        object.__setattr__(self, "speed", _positive("bandwidth.speed", self.speed))
        if self.inner is not None:
            object.__setattr__(self, "inner", _positive("bandwidth.inner", self.inner))

    @classmethod
    def of(cls, poles: ConstantPoles, speed: float) -> Bandwidth:
        """From a constant spectrum of 2 (kinematic) or 3 (dynamic) eigenvalues.

        With 3, the real eigenvalue (of largest magnitude, if all are real)
        gives ``inner`` and the other two the pair.
        """
        if not isinstance(poles, ConstantPoles):
            raise ScenarioError("poles", f"must be ConstantPoles (see frozen_poles, mean_poles); got {type(poles).__name__}.")
        rho = poles.coeffs[:, 0]
        if poles.n == 2:
            return cls(math.sqrt(abs(rho[0] * rho[1])), speed)
        if poles.n != 3:
            raise ScenarioError("poles", f"must hold 2 or 3 eigenvalues to define a bandwidth; got {poles.n}.")
        real = np.flatnonzero(np.abs(rho.imag) <= 1e-12 * np.abs(rho))
        third = real[np.argmax(np.abs(rho[real]))]
        pair = np.delete(rho, third)
        return cls(math.sqrt(abs(pair[0] * pair[1])), speed, inner=abs(rho[third]))


@dataclass(frozen=True)
class KanayamaGains:
    """Gains of Kanayama's law: ``kx`` (1/s), ``ky`` (1/m²), ``ktheta`` (1/m), all positive."""

    kx: float
    ky: float
    ktheta: float

    def __post_init__(self) -> None:
        _check_positive_fields(self, "kanayama")

    @classmethod
    def matched(cls, bandwidth: Bandwidth) -> KanayamaGains:
        """Critical damping ``kθ = 2√ky`` (Kanayama et al.) with every linearised pole at ``-ω_n``.

        Linearised about a straight reference at speed ``v_n``, the law gives
        ``e_x' = -kx e_x`` and ``e_y'' + v_n kθ e_y' + v_n² ky e_y = 0``; so
        ``kx = ω_n``, ``ky = (ω_n/v_n)²``, ``kθ = 2 ω_n/v_n``.
        """
        w, v = bandwidth.frequency, bandwidth.speed
        return cls(w, (w / v) ** 2, 2.0 * w / v)

    def as_array(self) -> Array:
        """``(kx, ky, ktheta)``."""
        return np.array([self.kx, self.ky, self.ktheta])


@dataclass(frozen=True)
class FierroLewisGains:
    """Gains of the Fierro-Lewis backstepping law.

    Parameters
    ----------
    kinematic : KanayamaGains
        The velocity command (Fierro and Lewis's ``k1, k2, k3``).
    k4 : float
        Rate of the velocity loop ``e_c' = -k4 e_c``, ``e_c = v_c - (v, ω)``, 1/s.
    """

    kinematic: KanayamaGains
    k4: float

    def __post_init__(self) -> None:
        if not isinstance(self.kinematic, KanayamaGains):
            raise ScenarioError("fierro_lewis.kinematic", f"must be KanayamaGains; got {type(self.kinematic).__name__}.")
        object.__setattr__(self, "k4", _positive("fierro_lewis.k4", self.k4))

    @classmethod
    def matched(cls, bandwidth: Bandwidth) -> FierroLewisGains:
        """:meth:`KanayamaGains.matched`, and ``k4 = k_in``: the velocity loop as fast as the flatness law's third pole."""
        if bandwidth.inner is None:
            raise ScenarioError("bandwidth.inner", "is required to tune Fierro-Lewis (a 3-pole, dynamic spectrum).")
        return cls(KanayamaGains.matched(bandwidth), bandwidth.inner)

    def as_array(self) -> Array:
        """``(kx, ky, ktheta, k4)``."""
        return np.append(self.kinematic.as_array(), self.k4)


#: Error states of the LQR and NMPC, per model.
ERROR_STATES = {"kinematic": ("e_x", "e_y", "e_theta"), "dynamic": ("e_x", "e_y", "e_theta", "e_v", "e_omega")}
#: Inputs of the linearised error systems, per model: ``(v, ω)`` and ``ū = (v', ω')``.
EFFORTS = {"kinematic": ("v", "omega"), "dynamic": ("a", "alpha")}


@dataclass(frozen=True)
class LQRWeights:
    """Bryson's rule: ``Q = diag(1/errors²)``, ``R = diag(1/efforts²)``.

    Parameters
    ----------
    errors : tuple of float
        Tolerated error per state of :data:`ERROR_STATES` (3 kinematic: m, m,
        rad; 5 dynamic: add m/s, rad/s), positive; ``inf`` leaves a state
        unweighted.
    efforts : tuple of float
        Tolerated deviation from the reference input, positive and finite:
        ``(v, ω)`` in m/s, rad/s (kinematic) or ``(v', ω')`` in m/s², rad/s²
        (dynamic).
    """

    errors: tuple[float, ...]
    efforts: tuple[float, ...]

    def __post_init__(self) -> None:
        errors, efforts = tuple(self.errors), tuple(self.efforts)
        if len(errors) not in (3, 5):
            raise ScenarioError("lqr.errors", f"must list 3 (kinematic) or 5 (dynamic) tolerances; got {len(errors)}.")
        if len(efforts) != 2:
            raise ScenarioError("lqr.efforts", f"must list 2 tolerances; got {len(efforts)}.")
        for i, e in enumerate(errors):
            real(e, f"lqr.errors[{i}]", positive=True, finite=False)  # inf: unweighted
        object.__setattr__(self, "errors", tuple(float(e) for e in errors))
        object.__setattr__(self, "efforts", tuple(_positive(f"lqr.efforts[{i}]", e) for i, e in enumerate(efforts)))

    @property
    def model(self) -> str:
        """``"kinematic"`` (3 error states) or ``"dynamic"`` (5)."""
        return "kinematic" if len(self.errors) == 3 else "dynamic"

    @property
    def Q(self) -> Array:
        """State weight, shape (n, n)."""
        return np.diag([1.0 / e**2 for e in self.errors])

    @property
    def R(self) -> Array:
        """Input weight, shape (2, 2)."""
        return np.diag([1.0 / u**2 for u in self.efforts])

    @classmethod
    def matched(cls, model: str, bandwidth: Bandwidth, *, position_tolerance: float = 0.1) -> LQRWeights:
        """Weights whose LQR, at speed ``v_n``, has Butterworth poles of radius ``ω_n``.

        Only the position errors are weighted (tolerance ``e``; the heading
        and speed errors are corrected through them), so each channel of the
        linearised error system is a chain of integrators, whose LQR poles
        lie on the Butterworth pattern of radius ``(q/r)^(1/2n)``. The
        efforts that put it at ``ω_n``:

        * kinematic: ``v_max = ω_n e`` (``e_x' = -δv``), ``ω_max = ω_n² e / v_n``
          (``e_y'' = -v_n δω``);
        * dynamic: ``a_max = ω_n² e`` (``e_x'' = -δa``),
          ``α_max = ω_n³ e / v_n`` (``e_y''' = -v_n δα``).

        The gain depends on the ratios only, so ``position_tolerance`` (m)
        only sets the units of the printed tolerances.
        """
        w, v = bandwidth.frequency, bandwidth.speed
        e = _positive("position_tolerance", position_tolerance)
        if model == "kinematic":
            return cls((e, e, math.inf), (w * e, w**2 * e / v))
        if model == "dynamic":
            return cls((e, e, math.inf, math.inf, math.inf), (w**2 * e, w**3 * e / v))
        raise ScenarioError("model", f"must be 'kinematic' or 'dynamic'; got {model!r}.")


def error_system(model: str, speed: ArrayLike) -> tuple[Array, Array]:
    """The error posture linearised about a straight reference at ``speed``.

    As in WPILib's ``LTVUnicycleController``, the reference turning rate is
    neglected, so the model depends on the speed only. With
    ``e = (e_x, e_y, e_theta)`` (``+ (v_r - v, ω_r - ω)`` for the dynamic
    model) and the input deviation ``δu = u - u_r``: ``e' = A e - B δu``,
    and the law is ``δu = K e``.

    Parameters
    ----------
    model : {"kinematic", "dynamic"}
    speed : array_like, shape (...)

    Returns
    -------
    A : ndarray, shape (..., n, n)
    B : ndarray, shape (n, 2)
    """
    v = np.asarray(speed, dtype=float)
    if model == "kinematic":
        A = np.zeros(v.shape + (3, 3))
        A[..., 1, 2] = v
        return A, np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    if model == "dynamic":
        A = np.zeros(v.shape + (5, 5))
        A[..., 0, 3] = 1.0
        A[..., 1, 2] = v
        A[..., 2, 4] = 1.0
        B = np.zeros((5, 2))
        B[3, 0] = B[4, 1] = 1.0
        return A, B
    raise ScenarioError("model", f"must be 'kinematic' or 'dynamic'; got {model!r}.")


class RiccatiTable:
    """The continuous-time Riccati solution ``P(v)`` of :func:`error_system`, tabulated in the speed.

    ``P`` is solved (``scipy.linalg.solve_continuous_are``) at the nodes
    ``v = k h`` that are needed, once each, and interpolated linearly in
    between; so is the gain ``K = R⁻¹ Bᵀ P``, which is linear in ``P``. At
    ``v = 0`` the lateral error is uncontrollable; the node ``k = 0`` uses
    ``v = floor`` instead (as WPILib does).

    Parameters
    ----------
    weights : LQRWeights
    step : float
        Node spacing ``h``, m/s.
    floor : float
        Speed used at the zero node, m/s.
    """

    def __init__(self, weights: LQRWeights, *, step: float = 0.01, floor: float = 1e-4) -> None:
        self.weights = weights
        self.model = weights.model
        self.step = _positive("speed_step", step)
        self.floor = _positive("speed_floor", floor)
        self.B = error_system(self.model, 0.0)[1]
        self._nodes: dict[int, Array] = {}

    def _node(self, k: int) -> Array:
        if k not in self._nodes:
            from scipy.linalg import solve_continuous_are

            A, _ = error_system(self.model, k * self.step if k else self.floor)
            self._nodes[k] = solve_continuous_are(A, self.B, self.weights.Q, self.weights.R)
        return self._nodes[k]

    def _bracket(self, speed: ArrayLike) -> tuple[Array, Array, Array]:
        s = np.asarray(speed, dtype=float) / self.step
        if not np.all(np.isfinite(s)):
            raise ScenarioError("trajectory", "its speed must be finite where the LQR gains are scheduled; got "
                                f"{np.asarray(speed)[~np.isfinite(s)].ravel()[0]}.")  # fmt: skip
        k0 = np.floor(s).astype(np.int64)
        keys = np.unique(np.concatenate([k0.ravel(), k0.ravel() + 1]))
        table = np.stack([self._node(int(k)) for k in keys])
        i0 = np.searchsorted(keys, k0)
        return table[i0], table[i0 + 1], (s - k0)[..., None, None]

    def riccati(self, speed: ArrayLike) -> Array:
        """``P(v)``, shape ``(..., n, n)``."""
        p0, p1, w = self._bracket(speed)
        return (1.0 - w) * p0 + w * p1

    def gain(self, speed: ArrayLike) -> Array:
        """``K(v) = R⁻¹ Bᵀ P(v)``, shape ``(..., 2, n)``: the law ``u = u_r + K e``."""
        return self._gain(self.riccati(speed))

    def gain_slope(self, speed: ArrayLike) -> Array:
        """``dK/dv`` of the interpolated table, shape ``(..., 2, n)``."""
        p0, p1, _ = self._bracket(speed)
        return self._gain(p1 - p0) / self.step

    def _gain(self, P: Array) -> Array:
        return np.linalg.solve(self.weights.R, self.B.T) @ P
