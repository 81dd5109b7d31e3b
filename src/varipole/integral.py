"""Integral action in the PD-spectral design: the paper's laws with one more state per axis.

Each axis's error ``e = z - z_d`` is augmented with its integral
``ξ = ∫_{t0}^t e``, a state of the controller (``ξ' = e``, ``ξ(t0) = 0``).
The designed error equation is that of order ``n + 1`` in ``ξ``
(kinematic ``n = 2``, dynamic ``n = 3``)::

    ξ^(n+1) + α_{n+1} ξ^(n) + … + α_2 ξ' + α_1 ξ = 0,

with the gains ``α_j(t)`` synthesised from ``n + 1`` PD-eigenvalues by the
any-order synthesis of :mod:`varipole.spectral`. Since ``ξ^(j) = e^(j-1)``
the laws are (19) and (21) with one more term::

    ux = z1d''  - α1 ξ - α2 e - α3 e'                 (kinematic)
    ūx = z1d''' - α1 ξ - α2 e - α3 e' - α4 e''        (dynamic)

On the exact model ``ξ = Σ_k c_k exp(∫ρ_k)`` (METHOD §3 with ``n + 1``
eigenvalues), with ``c`` from ``ξ(t0) = 0``, ``ξ^(j)(t0) = e^(j-1)(t0)``,
and the error is ``e = ξ' = Σ_k c_k ρ_k exp(∫ρ_k)``. A constant disturbance
``δ`` entering ``z^(n)`` gives ``ξ^(n+1) + … + α_1 ξ = δ``: the offset is
absorbed by ``ξ → δ/α_1`` while ``e = ξ' → 0`` (when ``α_1`` grows, the
integral left to hold is smaller still).

Both laws also estimate the disturbance. A constant unmodelled force
biases not only the error but the law's own reconstruction of the flat
output's derivatives. Dynamic law: its ``a`` is the acceleration the torques
give *on the model*, the robot's is ``a + dv``, so ``z''`` is off by
``dv h`` (``h = (cos θ, sin θ)``), and ``α4(t)`` multiplies that bias: the
position integral alone leaves about ``dv |(α4/α1)'|`` (4.4e-4 m at 10 s
under a 0.5 N drag on the paper's dynamic run). Kinematic law: the robot
moves at ``v + dv`` (the wheel servos' speed error), so ``z'`` is off by
``dv h`` and ``α3`` multiplies it. An observer per input channel, for a
disturbance that changes slowly (``d'' ≈ 0``), estimates ``d`` and its
rate ``s`` from what is measured. Dynamic model, ``v' = a + dv``,
``ω' = ū2 + dω`` with ``(v, ω)`` measured::

    v̂' = a + d̂v + 3λ (v - v̂),     d̂v' = ŝv + 3λ² (v - v̂),     ŝv' = λ³ (v - v̂)
    ω̂' = ū2 + d̂ω + 3λ (ω - ω̂),    d̂ω' = ŝω + 3λ² (ω - ω̂),    ŝω' = λ³ (ω - ω̂)

kinematic model, ``z' = (v + dv) h``, ``θ' = ω + dω`` with the pose
measured (the speed channel's innovation is the position error along the
heading, ``ε∥ = h · (z - ẑ)``)::

    ẑ' = (v + d̂v) h + 3λ (z - ẑ),   d̂v' = ŝv + 3λ² ε∥,            ŝv' = λ³ ε∥
    θ̂' = ω + d̂ω + 3λ (θ - θ̂),      d̂ω' = ŝω + 3λ² (θ - θ̂),    ŝω' = λ³ (θ - θ̂)

Each channel's error obeys ``ε''' + 3λ ε'' + 3λ² ε' + λ³ ε = 0`` (a triple
pole at ``-λ``, ``[poles] disturbance_observer``, default
:data:`OBSERVER_BANDWIDTH`; on the kinematic speed channel while the heading
turns slowly against ``λ``: in the robot's frame the turning only rotates
the position error, which the isotropic ``3λ`` damps). The laws use the
believed ``A = a + d̂v`` (dynamic) in ``z''`` and the drift of (15), resp.
``V = v + d̂v`` (kinematic) in ``z'`` and the division of (7); the
decoupling at that value gives ``(A', ū2)`` resp. ``(V', ω)``; the
prolonged state follows ``a' = A' - d̂v'`` resp. ``v' = V' - d̂v'``, and the
turning command is ``ū2 - d̂ω`` resp. ``ω - d̂ω``. Once ``d̂ = d`` the robot
moves as the law believes, so ``z^(n) = u`` exactly and the error obeys the
augmented equation above, the integral taking up what the observer does not
see. On the undisturbed model ``d̂`` stays 0 (the observer starts on the
measurement, :func:`integral_state`), so the error is the analytic
solution; ``λ = 0`` is the integral law without the observer. A
disturbance that turns with the heading (a slope) is followed with a lag of
order ``d''/λ²``.

Anti-windup: while the actuator limits cut the command, the integrators and
the disturbance estimates are held (``ξ' = 0``, ``d̂' = 0`` over that
control period), see :meth:`held_rate`.

A scenario opts in with ``[poles] integral = true`` and ``n + 1``
eigenvalues per axis, or ``n`` and the documented default for the extra
one, :func:`default_integral_pole`: the mean of the listed eigenvalues
(a real pole, the average of their real parts).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _kernels as _k
from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, real
from .controllers import DynamicFlatnessController, KinematicFlatnessController
from .models import RobotParams

__all__ = ["IntegralKinematicController", "IntegralDynamicController", "default_integral_pole",
           "integral_controller", "integral_state", "INTEGRAL_STATE", "OBSERVER_STATE", "KINEMATIC_OBSERVER_STATE",
           "OBSERVER_BANDWIDTH"]

Array = NDArray[np.float64]

#: Names of the integral states, after the law's own (``v`` or ``a``).
INTEGRAL_STATE = ("xi_x", "xi_y")
#: Names of the dynamic law's disturbance-observer states, after the integral states.
OBSERVER_STATE = ("v_hat", "omega_hat", "dv_hat", "domega_hat", "dv_rate", "domega_rate")
#: The kinematic law's: the observed pose, then the estimates as on the dynamic model.
KINEMATIC_OBSERVER_STATE = ("x_hat", "y_hat", "theta_hat", "dv_hat", "domega_hat", "dv_rate", "domega_rate")
#: Default double pole ``λ`` of the dynamic law's disturbance observer, rad/s.
OBSERVER_BANDWIDTH = 10.0


def default_integral_pole(texts: Sequence[str]) -> str:
    """The extra PD-eigenvalue when a scenario lists ``n``: their mean, ``(ρ_1 + … + ρ_n)/n``, as text.

    Real, since the listed ones are real or in conjugate pairs; for the
    paper's dynamic poles ``-(4/3 + t/4)``, for its kinematic ones
    ``-(1 + t/4)``. A mean that meets one of the listed eigenvalues (e.g.
    ``-1, -2, -3``) is refused by the synthesis as repeated eigenvalues: give
    the extra one then.
    """
    return "(" + " + ".join(f"({s})" for s in texts) + f")/{len(texts)}"


class _Integral:
    """What both integral laws add to the paper's: the integrators and the disturbance observer.

    Both start at the measurement (:func:`integral_state`) and are held while
    the limits cut the command.
    """

    integral = True
    #: Where the integrators and the disturbance estimates are in ``c``: held on saturation.
    held_states: tuple[int, ...] = ()

    def __init__(self, *args, observer: float = OBSERVER_BANDWIDTH, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.observer = real(observer, "poles.disturbance_observer", nonnegative=True, high=MAX_MAGNITUDE)

    @property
    def kernel_params(self) -> Array:
        return np.append(super().kernel_params, self.observer)  # type: ignore[misc]

    def initial_state(self, y0: ArrayLike, t0: float = 0.0) -> Array:
        """The paper's law's prolonged state, then ``ξ = (0, 0)`` and the observer's (:func:`integral_state`)."""
        c = super().initial_state(y0, t0)  # type: ignore[misc]
        return integral_state(self.model, y0, c)  # type: ignore[attr-defined]

    def sync(self, y: Array, c: Array, u_applied: Array) -> Array:
        """The prolonged state follows what was applied; the integrators and the observer are kept."""
        c = np.asarray(c, dtype=float)
        head = super().sync(y, c[..., :1], u_applied)  # type: ignore[misc]
        return np.concatenate([np.broadcast_to(head, c.shape[:-1] + (1,)), c[..., 1:]], axis=-1)

    def held_rate(self, c: Array, c_dot: Array, saturated: NDArray[np.bool_]) -> Array:
        """``ξ' = 0`` and ``d̂' = 0`` where the command was cut (anti-windup); the other rates are kept."""
        c_dot = np.array(c_dot, dtype=float)
        held = list(self.held_states)
        c_dot[..., held] = np.where(np.asarray(saturated)[..., None], 0.0, c_dot[..., held])
        return c_dot

    def _named(self, y: tuple, c: tuple, u: tuple, c_dot: tuple, aux: tuple) -> dict[str, Array]:
        out = super()._named(y, c, u, c_dot, aux)  # type: ignore[misc]
        names = self.state_names  # type: ignore[attr-defined]
        out.update({n: c[names.index(n)] for n in ("xi_x", "xi_y", "dv_hat", "domega_hat")})
        return out


class IntegralKinematicController(_Integral, KinematicFlatnessController):
    """The kinematic law (19) + (7) with integral action and a disturbance observer: three PD-eigenvalues per axis.

    Internal state ``c = (v, ξx, ξy, x̂, ŷ, θ̂, d̂v, d̂ω, ŝv, ŝω)``, ``c' =
    (v', e1, e2, …)`` (the module docstring); on the exact model, and under
    constant speed disturbances once ``d̂ = d``,
    ``ξ''' + α3 ξ'' + α2 ξ' + α1 ξ = 0`` per axis.

    Parameters as :class:`~varipole.controllers.KinematicFlatnessController`, and
    ``observer`` (keyword, rad/s, ``>= 0``): ``λ``, the disturbance
    observer's triple pole (0: none); default :data:`OBSERVER_BANDWIDTH`.
    """

    state_names = ("v",) + INTEGRAL_STATE + KINEMATIC_OBSERVER_STATE
    held_states = (1, 2, 6, 7, 8, 9)
    kernel = staticmethod(_k.kinematic_integral_law)


class IntegralDynamicController(_Integral, DynamicFlatnessController):
    """The dynamic law (21) + (15) with integral action and a disturbance observer: four PD-eigenvalues per axis.

    Internal state ``c = (a, ξx, ξy, v̂, ω̂, d̂v, d̂ω, ŝv, ŝω)``, ``c' =
    (a', e1, e2, …)`` (the module docstring); on the exact model, and under
    constant input disturbances once ``d̂ = d``,
    ``ξ'''' + α4 ξ''' + α3 ξ'' + α2 ξ' + α1 ξ = 0`` per axis.

    Parameters as :class:`~varipole.controllers.DynamicFlatnessController`, and
    ``observer`` (keyword, rad/s, ``>= 0``): ``λ``, the disturbance
    observer's triple pole (0: none); default :data:`OBSERVER_BANDWIDTH`.
    """

    state_names = ("a",) + INTEGRAL_STATE + OBSERVER_STATE
    held_states = (1, 2, 5, 6, 7, 8)
    kernel = staticmethod(_k.dynamic_integral_law)


def integral_state(model: str, y0: ArrayLike, head: ArrayLike) -> Array:
    """The initial state of the law with integral action, from the paper's law's own (``v`` or ``a``).

    ``ξ = 0``; the observer starts on the measurement (kinematic
    ``(x̂, ŷ, θ̂) = (x, y, θ)(t0)``, dynamic ``(v̂, ω̂) = (v, ω)(t0)``) with
    ``d̂ = ŝ = 0``, so that it estimates 0 on the exact model.

    Parameters
    ----------
    model : {"kinematic", "dynamic"}
    y0 : array_like, shape (..., n_plant_state)
    head : array_like, shape (..., 1) or longer (only the first entry is read)

    Returns
    -------
    ndarray, shape (..., 10) (kinematic) or (..., 9) (dynamic)
    """
    y0, head = np.asarray(y0, dtype=float), np.asarray(head, dtype=float)
    shape = np.broadcast_shapes(y0.shape[:-1], head.shape[:-1])
    measured = y0[..., 0:3] if model == "kinematic" else y0[..., 3:5]
    parts = [np.broadcast_to(head[..., :1], shape + (1,)), np.zeros(shape + (2,)),
             np.broadcast_to(measured, shape + measured.shape[-1:]), np.zeros(shape + (4,))]  # fmt: skip
    return np.concatenate(parts, axis=-1)


def integral_controller(model: str, trajectory, poles_x, poles_y, *, robot: RobotParams, v_min: float,
                        observer: float = OBSERVER_BANDWIDTH):  # fmt: skip
    """The law with integral action of ``model`` (``"kinematic"`` or ``"dynamic"``), its observer's pole ``λ``."""
    if model == "kinematic":
        return IntegralKinematicController(trajectory, poles_x, poles_y, v_min=v_min, observer=observer)
    if model == "dynamic":
        return IntegralDynamicController(trajectory, poles_x, poles_y, params=robot, v_min=v_min, observer=observer)
    raise ScenarioError("model", f"integral action needs the kinematic or dynamic model; got {model!r}.")
