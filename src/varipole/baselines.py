"""Baseline controllers, on the same footing as the variable-pole flatness laws.

Each baseline is an ordinary :class:`~varipole.controllers.Controller`: it
drives the same plants (:class:`~varipole.models.KinematicPlant`,
:class:`~varipole.models.DynamicPlant`), runs in the same simulator and logs
the same signals, so the question "is variable-pole flatness control better
than what I use now, and where?" is answered by running both.

==========================================  =========  =================================================
controller                                  plant      source
==========================================  =========  =================================================
:func:`constant_pole_controller`            both       the paper's laws (19), (21) with constant poles
:class:`KanayamaController`                 kinematic  Kanayama, Kimura, Miyazaki, Noguchi, ICRA 1990
:class:`FierroLewisController`              dynamic    Fierro, Lewis, J. Robotic Systems 14(3), 1997
:class:`KinematicLTVLQRController`          kinematic  WPILib ``LTVUnicycleController`` (continuous ARE)
:class:`DynamicLTVLQRController`            dynamic    the same idea on the dynamic model's error
:class:`NMPCController`                     both       nonlinear MPC with CasADi (Andersson et al. 2019)
==========================================  =========  =================================================

**Fair tuning.** Each baseline is tuned by a documented rule to the speed of
the flatness law it is compared with. A constant spectrum (the variable poles
frozen at ``t = 0``, :func:`frozen_poles`, or averaged over the run,
:func:`mean_poles`) defines a :class:`Bandwidth`: the natural frequency
``ω_n`` of its pair, the magnitude ``k_in`` of the dynamic law's third pole,
and the nominal reference speed ``v_n`` (:func:`nominal_speed`) at which the
baselines' linearisations are matched:

* Kanayama: Kanayama et al.'s critical damping of the lateral loop,
  ``kθ = 2 √ky``, scaled so that the linearisation at ``v_n`` has every pole
  at ``-ω_n``: ``kx = ω_n``, ``ky = (ω_n / v_n)²``, ``kθ = 2 ω_n / v_n``;
* Fierro-Lewis: the same kinematic gains, and the inner velocity loop as fast
  as the flatness law's third pole, ``k4 = k_in``;
* LTV-LQR: Bryson's rule ``Q = diag(1/e_max²)``, ``R = diag(1/u_max²)``,
  weighting the position errors only, with the efforts chosen so that at
  ``v_n`` the LQR's closed-loop poles form the Butterworth pattern of radius
  ``ω_n`` (:meth:`LQRWeights.matched`);
* NMPC: the LQR's weights as stage cost and the LQR's Riccati matrix as
  terminal cost, at 20 Hz over a 1.5 s horizon (:class:`MPCSettings`).

:func:`baseline_suite` builds the whole set for a scenario.
"""

from __future__ import annotations

import math
import warnings
from abc import abstractmethod
from dataclasses import dataclass, field, fields
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _baseline_kernels as _bk
from . import _kernels as _k
from ._errors import MissingDependency, ScenarioError, SimulationError
from ._rk4 import rk4_step
from .controllers import Controller, DynamicFlatnessController, KinematicFlatnessController
from .flatness import dynamic_from_flat
from .models import RobotParams, components, stack
from .poles import ConstantPoles, PoleSchedule
from .spectral import gains
from .trajectories import Trajectory

if TYPE_CHECKING:  # pragma: no cover
    from .scenarios import Scenario

__all__ = [
    "reference_motion",
    "nominal_speed",
    "frozen_poles",
    "mean_poles",
    "constant_pole_controller",
    "Bandwidth",
    "KanayamaGains",
    "FierroLewisGains",
    "LQRWeights",
    "MPCSettings",
    "error_system",
    "RiccatiTable",
    "KanayamaController",
    "FierroLewisController",
    "KinematicLTVLQRController",
    "DynamicLTVLQRController",
    "NMPCController",
    "baseline_suite",
    "POLE_RULES",
]

Array = NDArray[np.float64]
FlatnessController = KinematicFlatnessController | DynamicFlatnessController

#: How :func:`constant_pole_controller` makes variable poles constant.
POLE_RULES = ("initial", "mean")
#: Gauss-Legendre nodes of the time averages (exact for polynomials of degree < 128).
QUADRATURE_NODES = 64
#: Columns of :func:`reference_motion`.
MOTION = ("x_r", "y_r", "theta_r", "v_r", "omega_r", "a_r", "alpha_r")


def _positive(key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(key, f"must be a number; got {type(value).__name__} {value!r}.")
    if not math.isfinite(value) or value <= 0:
        raise ScenarioError(key, f"must be positive and finite; got {value!r}.")
    return float(value)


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
            if isinstance(e, bool) or not isinstance(e, (int, float)) or math.isnan(e) or e <= 0:
                raise ScenarioError(f"lqr.errors[{i}]", f"must be positive (inf: unweighted); got {e!r}.")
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


# --- the kernel baselines ---------------------------------------------------------------------


class _KernelBaseline(Controller):
    """A static feedback written as a component-form kernel: no internal state."""

    model: str
    kernel: Callable[..., tuple[Any, Any, Any]]

    def __init__(self, trajectory: Trajectory) -> None:
        self.trajectory = trajectory

    def reference(self, t: ArrayLike) -> Array:
        """:func:`reference_motion`, shape ``(..., 7)`` (the LQR appends its gains)."""
        return reference_motion(self.trajectory, t)

    def _kernel(self, ref: Array, y: Array, c: Array) -> tuple[tuple, tuple, tuple]:
        with np.errstate(divide="ignore", invalid="ignore"):
            yc = components(y)
            return self.kernel(self.kernel_params, components(ref), yc, components(c), _k.heading(yc))

    def law(self, ref: Array, y: Array, c: Array) -> tuple[Array, Array]:
        u = stack(self._kernel(ref, y, c)[0])
        return u, np.zeros(u.shape[:-1] + (0,))

    def signals_at(self, ref: ArrayLike, y: ArrayLike, c: ArrayLike) -> dict[str, Array]:
        ref = np.asarray(ref, dtype=float)
        y, c = np.asarray(y, dtype=float), np.asarray(c, dtype=float)
        u, _, aux = self._kernel(ref, y, c)
        out = {"x": y[..., 0], "y": y[..., 1], "theta": y[..., 2], "x_d": ref[..., 0], "y_d": ref[..., 1]}
        out.update(e1=out["x"] - out["x_d"], e2=out["y"] - out["y_d"])
        out.update(self._named(components(ref), components(y), u, aux))
        shape = np.broadcast_shapes(*(np.shape(v) for v in out.values()))
        return {k: np.broadcast_to(v, shape) for k, v in out.items()}

    @abstractmethod
    def _named(self, r: tuple, y: tuple, u: tuple, aux: tuple) -> dict[str, Array]:
        """The model's signals by name."""


class _KinematicBaseline(_KernelBaseline):
    """A baseline on the unicycle: commands ``(v, omega)``, logs ``v, omega, u1, u2``."""

    model = "kinematic"
    input_names = ("v", "omega")

    def _named(self, r: tuple, y: tuple, u: tuple, aux: tuple) -> dict[str, Array]:
        return {"v": u[0], "omega": u[1], "u1": self._speed_rate(r, y, u), "u2": u[1]}

    @abstractmethod
    def _speed_rate(self, r: tuple, y: tuple, u: tuple) -> Array:
        """``u1 = v'``: the rate of the commanded speed along the closed loop."""


class _DynamicBaseline(_KernelBaseline):
    """A baseline on the dynamic model: commands torques, logs ``v, omega, a, w1, u2bar, tau_r, tau_l``.

    Its kernel's ``aux`` is the commanded ``ū = (v', omega')``; no baseline forms a jerk, so ``w1`` is NaN.
    """

    model = "dynamic"
    input_names = ("tau_r", "tau_l")

    def __init__(self, trajectory: Trajectory, *, params: RobotParams) -> None:
        super().__init__(trajectory)
        self.params = params

    @property
    def kernel_params(self) -> Array:
        return self.params.as_array()

    def _named(self, r: tuple, y: tuple, u: tuple, aux: tuple) -> dict[str, Array]:
        nan = np.full(np.shape(u[0]), np.nan)
        return {"v": y[3], "omega": y[4], "a": aux[0], "w1": nan, "u2bar": aux[1], "tau_r": u[0], "tau_l": u[1]}


class KanayamaController(_KinematicBaseline):
    """Kanayama's kinematic tracking law, on the unicycle.

    With the reference seen from the robot,
    ``(e_x, e_y) = R(θ)ᵀ (p_r - p)``, ``e_θ = θ_r - θ``, the command is

        v = v_r cos e_θ + kx e_x,    ω = ω_r + v_r (ky e_y + kθ sin e_θ).

    For ``v_r > 0`` the function ``V = (e_x² + e_y²)/2 + (1 - cos e_θ)/ky``
    does not increase, ``V' = -kx e_x² - v_r kθ sin² e_θ / ky``.

    Source: Y. Kanayama, Y. Kimura, F. Miyazaki, T. Noguchi, "A stable
    tracking control method for an autonomous mobile robot", ICRA 1990.
    Tuning: :meth:`KanayamaGains.matched`.

    Plant state ``y = (x, y, theta)``; no internal state (``c0 = []``);
    command ``u = (v, omega)``. Logged ``u1`` is the rate ``v'`` of the
    commanded speed along the closed loop (the flatness law's ``u1``), ``u2 = ω``.

    Parameters
    ----------
    trajectory : Trajectory
    gains : KanayamaGains
    """

    kernel = staticmethod(_bk.kanayama_law)

    def __init__(self, trajectory: Trajectory, gains: KanayamaGains) -> None:
        super().__init__(trajectory)
        self.gains = gains

    @property
    def kernel_params(self) -> Array:
        return self.gains.as_array()

    def _speed_rate(self, r: tuple, y: tuple, u: tuple) -> Array:
        kx, ky, kth = self.kernel_params
        ex, ey, eth = _bk.tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], _k.heading(y))
        dex, dey, deth = _bk.error_rates(ex, ey, eth, r[3], r[4], u[0], u[1])
        return _bk.kanayama_command_rate(kx, ky, kth, ex, ey, eth, dex, dey, deth, r[3], r[5], r[6])[0]


class FierroLewisController(_DynamicBaseline):
    """Fierro and Lewis's backstepping of Kanayama's law into the dynamic model, with torques.

    Kanayama's law gives a velocity command ``v_c = (v_c, ω_c)``; the torques
    make the measured velocities follow it, ``e_c' = -k4 e_c`` with
    ``e_c = v_c - (v, ω)``, by computed torque on the model the controller
    believes in: ``ū = v_c' + k4 e_c`` (``v_c'`` exact, from the error rates
    and the reference accelerations) and ``τ = B⁻¹ (ū - A)``. When the robot
    starts on ``v_c`` and the model is exact, ``e_c ≡ 0`` and the pose moves
    exactly as under Kanayama's law on the unicycle.

    Source: R. Fierro, F. L. Lewis, "Control of a nonholonomic mobile robot:
    backstepping kinematics into dynamics", J. Robotic Systems 14(3), 1997.
    Tuning: :meth:`FierroLewisGains.matched`.

    Plant state ``y = (x, y, theta, v, omega)``; no internal state
    (``c0 = []``); command ``(tau_r, tau_l)``. Logged ``a = ū1`` and
    ``u2bar = ū2`` are the commanded accelerations; ``w1`` (a jerk, which
    this law never forms) is NaN.

    Parameters
    ----------
    trajectory : Trajectory
    gains : FierroLewisGains
    params : RobotParams
        The robot the controller believes it drives.
    """

    kernel = staticmethod(_bk.fierro_lewis_law)

    def __init__(self, trajectory: Trajectory, gains: FierroLewisGains, *, params: RobotParams = RobotParams()) -> None:
        super().__init__(trajectory, params=params)
        self.gains = gains

    @property
    def kernel_params(self) -> Array:
        return np.concatenate([self.params.as_array(), self.gains.as_array()])


class _LTVLQR(_KernelBaseline):
    """Shared machinery of the two LTV-LQR laws: the gain table in :meth:`reference`."""

    def __init__(self, trajectory: Trajectory, weights: LQRWeights, *, speed_step: float = 0.01, **kw: Any) -> None:
        if weights.model != self.model:
            raise ScenarioError(
                "lqr.errors", f"must list {len(ERROR_STATES[self.model])} tolerances for the {self.model} model; "
                f"got {len(weights.errors)}."
            )  # fmt: skip
        super().__init__(trajectory, **kw)
        self.weights = weights
        self.table = RiccatiTable(weights, step=speed_step)

    def reference(self, t: ArrayLike) -> Array:
        """``[reference motion (7), K(v_r) row-major]``, shape ``(..., 7 + 2n)``."""
        motion = reference_motion(self.trajectory, t)
        K = self.table.gain(motion[..., 3])
        return np.concatenate([motion, K.reshape(K.shape[:-2] + (-1,))], axis=-1)


class KinematicLTVLQRController(_LTVLQR, _KinematicBaseline):
    """A linear time-varying LQR on the error posture, gains scheduled on the reference speed.

    ``u = u_r + K(v_r) e`` with ``u = (v, ω)``, ``e = (e_x, e_y, e_θ)`` the
    reference seen from the robot and ``K(v) = R⁻¹ Bᵀ P(v)``, ``P`` the
    continuous-time Riccati solution of :func:`error_system` at ``v``
    (:class:`RiccatiTable`). Linearised about a straight reference, the
    closed loop is ``e' = (A - B K) e``, stable for ``v_r ≠ 0``.

    Source: the approach of WPILib's ``LTVUnicycleController``
    (``edu.wpi.first.math.controller``), which solves the discrete Riccati
    equation at its loop period; here the continuous one, for the
    continuous loop. Tuning: :meth:`LQRWeights.matched` (Bryson's rule).

    Plant state ``y = (x, y, theta)``; no internal state (``c0 = []``);
    command ``(v, omega)``. Logged ``u1`` is the rate ``v'`` of the commanded
    speed along the closed loop (with ``dK/dv`` of the table), ``u2 = ω``.

    Parameters
    ----------
    trajectory : Trajectory
    weights : LQRWeights
        Three error tolerances.
    speed_step : float
        Node spacing of the gain table, m/s.
    """

    kernel = staticmethod(_bk.ltv_lqr_kinematic_law)

    def _speed_rate(self, r: tuple, y: tuple, u: tuple) -> Array:
        ex, ey, eth = _bk.tracking_errors(r[0], r[1], r[2], y[0], y[1], y[2], _k.heading(y))
        de = _bk.error_rates(ex, ey, eth, r[3], r[4], u[0], u[1])
        dk = self.table.gain_slope(r[3])[..., 0, :] * r[5][..., None]  # K' = (dK/dv) v_r' of the speed row
        return r[5] + sum(dk[..., j] * e + r[7 + j] * d for j, (e, d) in enumerate(zip((ex, ey, eth), de)))


class DynamicLTVLQRController(_LTVLQR, _DynamicBaseline):
    """The LTV-LQR on the dynamic model: accelerations from the error, then torques.

    ``ū = ū_r + K(v_r) e`` with ``ū = (v', ω')``, ``ū_r = (a_r, α_r)`` and
    ``e = (e_x, e_y, e_θ, v_r - v, ω_r - ω)``; ``K`` from the Riccati
    solution of :func:`error_system` (dynamic) at ``v_r``; then
    ``τ = B⁻¹ (ū - A)`` on the model the controller believes in.

    Source: WPILib's ``LTVUnicycleController`` idea, extended by the two
    velocity errors (the approach of its ``LTVDiffDriveController``, which
    also carries the wheel velocities). Tuning: :meth:`LQRWeights.matched`.

    Plant state ``y = (x, y, theta, v, omega)``; no internal state
    (``c0 = []``); command ``(tau_r, tau_l)``. Logged ``a = ū1``,
    ``u2bar = ū2``; ``w1`` is NaN (no jerk in this law).

    Parameters
    ----------
    trajectory : Trajectory
    weights : LQRWeights
        Five error tolerances.
    params : RobotParams
        The robot the controller believes it drives.
    speed_step : float
        Node spacing of the gain table, m/s.
    """

    kernel = staticmethod(_bk.ltv_lqr_dynamic_law)

    def __init__(
        self, trajectory: Trajectory, weights: LQRWeights, *, params: RobotParams = RobotParams(), speed_step: float = 0.01
    ) -> None:
        super().__init__(trajectory, weights, speed_step=speed_step, params=params)


# --- nonlinear MPC ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MPCSettings:
    """Tuning of :class:`NMPCController`.

    Parameters
    ----------
    weights : LQRWeights
        Stage cost ``eᵀ Q e + δuᵀ R δu`` (the LQR's; its model decides the
        controller's); the terminal cost is the LQR's ``eᵀ P e`` at the
        reference speed at the end of the horizon.
    rate : float
        Control rate, Hz; the horizon's step is ``1/rate``.
    horizon : float
        Prediction horizon, s, a whole multiple of ``1/rate``.
    substeps : int
        RK4 steps of the prediction model per control step.
    max_input : (float, float) or None
        ``|u_i| <=`` these (``(v, ω)`` or ``(tau_r, tau_l)``); ``None`` unbounded.
    tolerance : float
        IPOPT's convergence tolerance.
    max_iter : int
        IPOPT's iteration limit per solve.
    """

    weights: LQRWeights
    rate: float = 20.0
    horizon: float = 1.5
    substeps: int = 2
    max_input: tuple[float, float] | None = None
    tolerance: float = 1e-8
    max_iter: int = 200
    steps: int = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.weights, LQRWeights):
            raise ScenarioError("mpc.weights", f"must be LQRWeights; got {type(self.weights).__name__}.")
        for key in ("rate", "horizon", "tolerance"):
            object.__setattr__(self, key, _positive(f"mpc.{key}", getattr(self, key)))
        for key in ("substeps", "max_iter"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ScenarioError(f"mpc.{key}", f"must be a whole number >= 1; got {value!r}.")
        steps = round(self.horizon * self.rate)
        if steps < 1 or abs(steps - self.horizon * self.rate) > 1e-9 * steps:
            raise ScenarioError(
                "mpc.horizon",
                f"must be a whole multiple of the control period 1/rate = {1 / self.rate:g} s; got {self.horizon:g}.",
            )
        object.__setattr__(self, "steps", steps)
        if self.max_input is not None:
            if len(self.max_input) != 2:
                raise ScenarioError("mpc.max_input", f"must list 2 bounds; got {len(self.max_input)}.")
            bounds = tuple(_positive(f"mpc.max_input[{i}]", b) for i, b in enumerate(self.max_input))
            object.__setattr__(self, "max_input", bounds)

    @property
    def period(self) -> float:
        """Control period ``1/rate``, s."""
        return 1.0 / self.rate


class NMPCController(Controller):
    """Nonlinear model-predictive control with CasADi and IPOPT, the controller many would pick instead.

    At each call it solves, by multiple shooting over ``N = horizon·rate``
    steps of ``h = 1/rate`` (RK4 with ``substeps``, on the plant's own
    component-form model, held inputs),

        min  h Σ_k (e_kᵀ Q e_k + δu_kᵀ R δu_k) + e_Nᵀ P e_N

    with ``e`` the error posture of the LQR (the reference seen from the
    robot; and the velocity errors, dynamic model), ``δu`` the deviation
    from the reference input (``(v, ω)``, or the accelerations ``ū`` that
    the torques produce), ``Q, R`` the LQR's and ``P`` its Riccati solution
    at the final reference speed, and applies the first input.

    **Meant for sampled-data control**: one nonlinear program per call and
    per robot (tens of milliseconds), so call it at the control rate (a
    :class:`~varipole.controllers.ControlLoop`, or the simulator's
    sampled-data mode) and hold the command; :meth:`law` is a function of
    ``(t, y)`` to the solver tolerance, so calling it at every RK4 stage is
    correct, only slow. The previous solution, shifted by one step, is the
    initial guess of the next solve for one robot (a batch, or the samples
    given to :meth:`signals`, start each solve from the reference). Needs
    CasADi: ``pip install "varipole[mpc]"``.

    Source: J. A. E. Andersson, J. Gillis, G. Horn, J. B. Rawlings,
    M. Diehl, "CasADi: a software framework for nonlinear optimization and
    optimal control", Math. Prog. Comp. 11, 2019; IPOPT (Wächter, Biegler
    2006). Tuning: :class:`MPCSettings` with :meth:`LQRWeights.matched`.

    No internal state (``c0 = []``); commands and logged signals as
    :class:`KinematicLTVLQRController` (``u1`` NaN: the optimiser's
    command has no closed-form rate) or :class:`DynamicLTVLQRController`.

    Parameters
    ----------
    trajectory : Trajectory
    settings : MPCSettings
    params : RobotParams
        The robot the controller believes in (dynamic model).

    Raises
    ------
    SimulationError
        IPOPT fails to solve (the time is named).
    """

    def __init__(self, trajectory: Trajectory, settings: MPCSettings, *, params: RobotParams = RobotParams()) -> None:
        self.trajectory = trajectory
        self.settings = settings
        self.params = params
        self.model = settings.weights.model
        self.input_names = ("v", "omega") if self.model == "kinematic" else ("tau_r", "tau_l")
        self.nx = 3 if self.model == "kinematic" else 5
        self.table = RiccatiTable(settings.weights)
        self._solver: Any = None
        self._guess: Array | None = None

    def reference(self, t: ArrayLike) -> Array:
        """``[t, states x_r (N+1, n), inputs u_r (N, 2), P (n, n)]`` flattened, shape ``(..., n_ref)``."""
        t = np.asarray(t, dtype=float)
        N, h, n = self.settings.steps, self.settings.period, self.nx
        motion = reference_motion(self.trajectory, t[..., None] + h * np.arange(N + 1))  # (..., N+1, 7)
        states = motion[..., :n]
        inputs = motion[..., :N, 3:5] if self.model == "kinematic" else motion[..., :N, 5:7]
        P = self.table.riccati(motion[..., N, 3])
        batch = t.shape
        return np.concatenate(
            [t[..., None], states.reshape(batch + (-1,)), inputs.reshape(batch + (-1,)), P.reshape(batch + (-1,))],
            axis=-1,
        )

    def _build(self) -> Any:
        try:
            import casadi as ca
        except ImportError:
            raise MissingDependency("NMPCController", "casadi", "mpc") from None
        s, n = self.settings, self.nx
        N, h = s.steps, s.period
        p = self.params.as_array()
        rhs = _k.unicycle_rhs if self.model == "kinematic" else _k.dynamic_rhs
        Q, R = s.weights.Q, s.weights.R
        X = ca.SX.sym("X", n, N + 1)
        U = ca.SX.sym("U", 2, N)
        par = ca.SX.sym("par", n + n * (N + 1) + 2 * N + n * n)
        y0 = par[:n]
        xr = ca.reshape(par[n : n + n * (N + 1)], n, N + 1)  # column k: reference state k (numpy row-major rows)
        ur = ca.reshape(par[n + n * (N + 1) : n + n * (N + 1) + 2 * N], 2, N)
        Pn = ca.reshape(par[n + n * (N + 1) + 2 * N :], n, n)

        def f(u: Any, xs: tuple) -> tuple:  # on the components, symbolic
            return tuple(rhs(p, xs, u, _k.heading(xs)))

        def step(x: Any, u: Any) -> Any:
            dt = h / s.substeps
            xs, us = tuple(x[i] for i in range(n)), (u[0], u[1])
            for _ in range(s.substeps):
                xs = rk4_step(f, xs, dt, (us, us, us))
            return ca.vertcat(*xs)

        def error(x: Any, r: Any) -> Any:
            e = _bk.tracking_errors(r[0], r[1], r[2], x[0], x[1], x[2], _k.heading(x))
            return ca.vertcat(*e, *[r[i] - x[i] for i in range(3, n)])

        def effort(x: Any, u: Any) -> Any:
            if self.model == "kinematic":
                return u
            return ca.vertcat(*_k.accelerations(p, x[3], x[4], u[0], u[1]))

        cost: Any = 0
        g = [X[:, 0] - y0]
        for k in range(N):
            e, du = error(X[:, k], xr[:, k]), effort(X[:, k], U[:, k]) - ur[:, k]
            cost += h * (ca.mtimes([e.T, Q, e]) + ca.mtimes([du.T, R, du]))
            g.append(X[:, k + 1] - step(X[:, k], U[:, k]))
        eN = error(X[:, N], xr[:, N])
        cost += ca.mtimes([eN.T, Pn, eN])
        opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": s.tolerance,
                "ipopt.max_iter": s.max_iter}  # fmt: skip
        nlp: dict[str, Any] = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": cost, "g": ca.vertcat(*g), "p": par}
        solver = ca.nlpsol("varipole_nmpc", "ipopt", nlp, opts)
        bound = np.inf * np.ones(2) if s.max_input is None else np.asarray(s.max_input)
        lbx = np.concatenate([np.full(n * (N + 1), -np.inf), np.tile(-bound, N)])
        return solver, lbx, -lbx

    def _solve(self, row: Array, y: Array, guess: Array | None) -> tuple[Array, Array]:
        """The first input of the plan from state ``y`` at reference row ``row``, and the shifted plan."""
        if self._solver is None:
            with warnings.catch_warnings():  # CasADi's notice on numpy functions of symbols (the kernels')
                warnings.simplefilter("ignore", FutureWarning)
                self._solver = self._build()
        solver, lbx, ubx = self._solver
        n, N = self.nx, self.settings.steps
        states = row[1 : 1 + n * (N + 1)].reshape(N + 1, n)
        inputs = row[1 + n * (N + 1) : 1 + n * (N + 1) + 2 * N].reshape(N, 2)
        P = row[1 + n * (N + 1) + 2 * N :].reshape(n, n)
        if guess is None:
            u_guess = inputs if self.model == "kinematic" else self._feedforward_torques(states[:N], inputs)
            guess = np.concatenate([states.ravel(), u_guess.ravel()])
        par = np.concatenate([y, states.ravel(), inputs.ravel(), P.T.ravel()])
        sol = solver(x0=guess, p=par, lbx=lbx, ubx=ubx, lbg=0.0, ubg=0.0)
        stats = solver.stats()
        if not stats["success"]:
            raise SimulationError(f"NMPC: IPOPT failed ({stats['return_status']}) at t = {row[0]:.6g} s")
        z = np.asarray(sol["x"]).ravel()
        X, U = z[: n * (N + 1)].reshape(N + 1, n), z[n * (N + 1) :].reshape(N, 2)
        return U[0], np.concatenate([np.vstack([X[1:], X[-1:]]).ravel(), np.vstack([U[1:], U[-1:]]).ravel()])

    def _feedforward_torques(self, states: Array, accelerations: Array) -> Array:
        """Torques that give the reference accelerations on the reference states, shape (N, 2)."""
        return stack(_k.torques(self.params.as_array(), states[:, 3], states[:, 4], accelerations[:, 0], accelerations[:, 1]))

    def law(self, ref: Array, y: Array, c: Array) -> tuple[Array, Array]:
        """The first input of the optimal plan for each robot, shape ``(..., 2)``; ``c' = ()``."""
        shape = np.broadcast_shapes(ref.shape[:-1], y.shape[:-1])
        refs = np.broadcast_to(ref, shape + ref.shape[-1:]).reshape(-1, ref.shape[-1])
        ys = np.broadcast_to(y, shape + y.shape[-1:]).reshape(-1, y.shape[-1])
        if len(ys) == 1:  # one robot: warm start from the previous plan
            u, self._guess = self._solve(refs[0], ys[0], self._guess)
        else:  # a batch, or many samples of one run: each from the reference
            u = np.array([self._solve(r, yb, None)[0] for r, yb in zip(refs, ys)])
        return u.reshape(shape + (2,)), np.zeros(shape + (0,))

    def signals(self, t: ArrayLike, y: ArrayLike, c: ArrayLike) -> dict[str, Array]:
        """As the LTV-LQR's; one solve per sample (``u1`` and ``w1`` NaN)."""
        t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
        motion = reference_motion(self.trajectory, t)
        shape = np.broadcast_shapes(t.shape, y.shape[:-1])
        u, _ = self.law(self.reference(np.broadcast_to(t, shape)), y, np.zeros(shape + (0,)))
        out = {"x": y[..., 0], "y": y[..., 1], "theta": y[..., 2], "x_d": motion[..., 0], "y_d": motion[..., 1]}
        out.update(e1=out["x"] - out["x_d"], e2=out["y"] - out["y_d"])
        nan = np.full(shape, np.nan)
        if self.model == "kinematic":
            out.update(v=u[..., 0], omega=u[..., 1], u1=nan, u2=u[..., 1])
        else:
            ub = self.params.accelerations(y[..., 3], y[..., 4], u)
            out.update(v=y[..., 3], omega=y[..., 4], a=ub[..., 0], w1=nan, u2bar=ub[..., 1], tau_r=u[..., 0], tau_l=u[..., 1])
        return {k: np.broadcast_to(v, shape) for k, v in out.items()}


# --- the suite --------------------------------------------------------------------------------


def baseline_suite(scenario: Scenario, *, rule: str = "initial") -> dict[str, tuple[Controller, Array]]:
    """Every kernel baseline for a scenario, tuned by the documented rules, with its ``c0``.

    The constant poles follow ``rule`` over ``[0, duration]``
    (:func:`constant_pole_controller`); their :class:`Bandwidth` (of the
    x axis) at the :func:`nominal_speed` tunes the others. The NMPC is not
    included: it is meant for sampled-data control (build it with
    ``MPCSettings(LQRWeights.matched(model, bandwidth))``).

    Parameters
    ----------
    scenario : Scenario
    rule : {"initial", "mean"}

    Returns
    -------
    dict of str to (Controller, ndarray)
        ``"variable-poles"`` (the scenario's law), ``"constant-poles"``, and
        ``"kanayama"``, ``"ltv-lqr"`` (kinematic) or ``"fierro-lewis"``,
        ``"ltv-lqr"`` (dynamic), each with its initial internal state.
    """
    horizon = (0.0, scenario.duration)
    flat = cast(FlatnessController, scenario.controller())
    _, c0 = scenario.initial_state()
    const = constant_pole_controller(flat, rule=rule, horizon=horizon)
    band = Bandwidth.of(const.poles_x, nominal_speed(scenario.trajectory, *horizon))  # type: ignore[arg-type]
    none = np.zeros(0)
    suite: dict[str, tuple[Controller, Array]] = {"variable-poles": (flat, c0), "constant-poles": (const, c0)}
    traj = scenario.trajectory
    if scenario.model == "kinematic":
        suite["kanayama"] = (KanayamaController(traj, KanayamaGains.matched(band)), none)
        suite["ltv-lqr"] = (KinematicLTVLQRController(traj, LQRWeights.matched("kinematic", band)), none)
    else:
        params = scenario.robot
        suite["fierro-lewis"] = (FierroLewisController(traj, FierroLewisGains.matched(band), params=params), none)
        suite["ltv-lqr"] = (DynamicLTVLQRController(traj, LQRWeights.matched("dynamic", band), params=params), none)
    return suite
