"""The classic feedback baselines with component kernels: Kanayama, Fierro-Lewis, LTV-LQR.

Each runs compiled in the simulator (numba) like the flatness laws.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _kernels as _k
from .._errors import ScenarioError
from ..controllers import Controller
from ..models import RobotParams, components, stack
from ..trajectories import Trajectory
from . import _kernels as _bk
from .tuning import ERROR_STATES, FierroLewisGains, KanayamaGains, LQRWeights, RiccatiTable, reference_motion

Array = NDArray[np.float64]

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
    plant_state_size = 3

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
    plant_state_size = 5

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
