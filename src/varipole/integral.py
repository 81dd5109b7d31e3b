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

Anti-windup: while the actuator limits cut the command, the integrators are
held (``ξ' = 0`` over that control period), see :meth:`held_rate`.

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
from .controllers import DynamicFlatnessController, KinematicFlatnessController
from .models import RobotParams

__all__ = ["IntegralKinematicController", "IntegralDynamicController", "default_integral_pole",
           "integral_controller", "INTEGRAL_STATE"]

Array = NDArray[np.float64]

#: Names of the integral states, after the law's own (``v`` or ``a``).
INTEGRAL_STATE = ("xi_x", "xi_y")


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
    """What both integral laws add to the paper's: two integrators, reset at the start and held on saturation."""

    integral = True

    def initial_state(self, y0: ArrayLike, t0: float = 0.0) -> Array:
        """The paper's law's prolonged state, then ``ξ = (0, 0)``, shape ``(..., 3)``."""
        c = super().initial_state(y0, t0)  # type: ignore[misc]
        return np.concatenate([c, np.zeros(c.shape[:-1] + (2,))], axis=-1)

    def sync(self, y: Array, c: Array, u_applied: Array) -> Array:
        """The prolonged state follows what was applied; the integrators are kept."""
        c = np.asarray(c, dtype=float)
        head = super().sync(y, c[..., :1], u_applied)  # type: ignore[misc]
        return np.concatenate([np.broadcast_to(head, c.shape[:-1] + (1,)), c[..., 1:]], axis=-1)

    def held_rate(self, c: Array, c_dot: Array, saturated: NDArray[np.bool_]) -> Array:
        """``ξ' = 0`` where the command was cut (anti-windup); the prolonged state's rate is kept."""
        c_dot = np.array(c_dot, dtype=float)
        c_dot[..., 1:] = np.where(np.asarray(saturated)[..., None], 0.0, c_dot[..., 1:])
        return c_dot

    def _named(self, y: tuple, c: tuple, u: tuple, c_dot: tuple, aux: tuple) -> dict[str, Array]:
        out = super()._named(y, c, u, c_dot, aux)  # type: ignore[misc]
        out.update(xi_x=c[1], xi_y=c[2])
        return out


class IntegralKinematicController(_Integral, KinematicFlatnessController):
    """The kinematic law (19) + (7) with integral action: three PD-eigenvalues per axis.

    Internal state ``c = (v, ξx, ξy)``, ``c' = (u1, e1, e2)``; on the exact
    model ``ξ''' + α3 ξ'' + α2 ξ' + α1 ξ = 0`` per axis. Parameters as
    :class:`~varipole.controllers.KinematicFlatnessController`.
    """

    state_names = ("v",) + INTEGRAL_STATE
    kernel = staticmethod(_k.kinematic_integral_law)


class IntegralDynamicController(_Integral, DynamicFlatnessController):
    """The dynamic law (21) + (15) with integral action: four PD-eigenvalues per axis.

    Internal state ``c = (a, ξx, ξy)``, ``c' = (w1, e1, e2)``; on the exact
    model ``ξ'''' + α4 ξ''' + α3 ξ'' + α2 ξ' + α1 ξ = 0`` per axis.
    Parameters as :class:`~varipole.controllers.DynamicFlatnessController`.
    """

    state_names = ("a",) + INTEGRAL_STATE
    kernel = staticmethod(_k.dynamic_integral_law)


def integral_controller(model: str, trajectory, poles_x, poles_y, *, robot: RobotParams, v_min: float):
    """The law with integral action of ``model`` (``"kinematic"`` or ``"dynamic"``)."""
    if model == "kinematic":
        return IntegralKinematicController(trajectory, poles_x, poles_y, v_min=v_min)
    if model == "dynamic":
        return IntegralDynamicController(trajectory, poles_x, poles_y, params=robot, v_min=v_min)
    raise ScenarioError("model", f"integral action needs the kinematic or dynamic model; got {model!r}.")
