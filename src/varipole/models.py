"""Robot models: the kinematic unicycle and the torque-driven dynamic model.

Conventions (SI units throughout):

* pose ``(x, y, theta)``: ``(x, y)`` the centre of the wheel axle in metres,
  ``theta`` the heading in radians, counter-clockwise from the x axis;
* ``v`` the forward speed of the axle centre (m/s), ``omega`` the turning rate
  (rad/s, positive counter-clockwise);
* wheel torques ``tau = (tau_r, tau_l)``, right wheel first; ``tau_r > tau_l``
  turns the robot counter-clockwise.

Every function is batch-first: arrays of shape ``(..., n)`` broadcast over the
leading axes, so one robot and a million robots go through the same code.
The equations are those of METHOD §1-2 (paper eqs. (1), (7), (10)-(15)).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _kernels as _k
from ._numbers import real

__all__ = [
    "RobotParams",
    "Plant",
    "KinematicPlant",
    "DynamicPlant",
    "kinematic_decoupling",
    "dynamic_decoupling",
    "third_derivative_terms",
    "prolonged_kinematic_rhs",
    "prolonged_dynamic_rhs",
]

Array = NDArray[np.float64]


#: Accepted range (inclusive) and unit of each :class:`RobotParams` field: plausible
#: SI values from a 1 g toy to a 10 t vehicle, which keep the model and the
#: MuJoCo body well conditioned.
PARAM_RANGES: dict[str, tuple[float, float, str]] = {
    "mass": (1e-3, 1e4, " kg"),
    "inertia": (1e-6, 1e4, " kg m^2"),
    "com_offset": (0.0, 10.0, " m"),
    "wheel_radius": (1e-3, 10.0, " m"),
    "half_track": (1e-3, 10.0, " m"),
}


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of the dynamic model (METHOD §2).

    Parameters
    ----------
    mass : float
        Robot mass ``m`` in kg.
    inertia : float
        Moment of inertia ``I`` about the centre of mass, kg m^2.
    com_offset : float
        Distance ``d`` from the axle centre forward to the centre of mass, m
        (``>= 0``; the other parameters must be positive). Every field must
        lie in its :data:`PARAM_RANGES` range.
    wheel_radius : float
        Wheel radius ``r``, m.
    half_track : float
        Half the distance between the wheels ``b``, m.

    The defaults are a documented assumption of this project (the paper gives
    no parameters): a 10 kg robot of 0.4 m track with 0.05 m wheels.
    """

    mass: float = 10.0
    inertia: float = 0.5
    com_offset: float = 0.05
    wheel_radius: float = 0.05
    half_track: float = 0.2

    def __post_init__(self) -> None:
        for f in fields(self):
            low, high, unit = PARAM_RANGES[f.name]
            on_axle = f.name == "com_offset"  # the centre of mass may sit on the axle
            value = real(getattr(self, f.name), f"robot.{f.name}", positive=not on_axle, nonnegative=on_axle,
                         low=low, high=high, unit=unit)  # fmt: skip
            object.__setattr__(self, f.name, value)

    @property
    def turning_inertia(self) -> float:
        """``m d^2 + I``, the inertia about the axle centre (kg m^2)."""
        return self.mass * self.com_offset**2 + self.inertia

    def as_array(self) -> Array:
        """``(mass, inertia, com_offset, wheel_radius, half_track)``, the kernels' layout."""
        return np.array([self.mass, self.inertia, self.com_offset, self.wheel_radius, self.half_track])

    def drift(self, v: ArrayLike, omega: ArrayLike) -> Array:
        """The drift ``A(v, omega)`` of ``[v', omega'] = A + B tau``.

        Parameters
        ----------
        v, omega : array_like, shape (...)

        Returns
        -------
        ndarray, shape (..., 2)
        """
        return stack(_k.drift(self.as_array(), np.asarray(v, float), np.asarray(omega, float)))

    @property
    def input_matrix(self) -> Array:
        """The constant input matrix ``B``, shape (2, 2)."""
        m, r, b, j = self.mass, self.wheel_radius, self.half_track, self.turning_inertia
        return np.array([[1 / (m * r), 1 / (m * r)], [b / (r * j), -b / (r * j)]])

    def accelerations(self, v: ArrayLike, omega: ArrayLike, tau: ArrayLike) -> Array:
        """``ū = A(v, omega) + B tau``: the accelerations ``[v', omega']``.

        Parameters
        ----------
        v, omega : array_like, shape (...)
        tau : array_like, shape (..., 2)
            Wheel torques ``(tau_r, tau_l)``, N m.

        Returns
        -------
        ndarray, shape (..., 2)
        """
        tau = components(tau)
        return stack(_k.accelerations(self.as_array(), np.asarray(v, float), np.asarray(omega, float), *tau))

    def torques(self, v: ArrayLike, omega: ArrayLike, ubar: ArrayLike) -> Array:
        """Invert the input transformation: ``tau = B^{-1} (ū - A(v, omega))``.

        Parameters
        ----------
        v, omega : array_like, shape (...)
        ubar : array_like, shape (..., 2)
            Desired accelerations ``(v', omega')``.

        Returns
        -------
        ndarray, shape (..., 2)
            ``(tau_r, tau_l)`` in N m.
        """
        ubar = components(ubar)
        return stack(_k.torques(self.as_array(), np.asarray(v, float), np.asarray(omega, float), *ubar))


def components(a: ArrayLike) -> tuple[Array, ...]:
    """Split the last axis: ``(..., n) -> n`` arrays of shape ``(...)`` (views; of a 1-D array, its numbers)."""
    a = np.asarray(a, dtype=float)
    if a.ndim < 2:  # numpy scalars (and a 0-d array's error), as iterating over a 1-D array gives
        return tuple(np.moveaxis(a, -1, 0))
    return tuple(a[..., j] for j in range(a.shape[-1]))  # a tenth of moveaxis's time for the few columns of a state


def stack(comps: Sequence[ArrayLike]) -> Array:
    """Inverse of :func:`components`: broadcast and stack on a new last axis."""
    return np.stack(np.broadcast_arrays(*comps), axis=-1)


def kinematic_decoupling(
    theta: ArrayLike, v: ArrayLike, ux: ArrayLike, uy: ArrayLike
) -> tuple[Array, Array]:
    """Eq. (7): the inputs of the prolonged kinematic model that give ``z'' = (ux, uy)``.

    Parameters
    ----------
    theta, v, ux, uy : array_like, shape (...)

    Returns
    -------
    u1, u2 : ndarray, shape (...)
        ``u1 = v'`` and ``u2 = omega``. Singular (infinite ``u2``) at ``v = 0``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.asarray(theta, float)
        return _k.kinematic_decoupling((np.cos(theta), np.sin(theta)), *(np.asarray(a, float) for a in (v, ux, uy)))


def third_derivative_terms(
    theta: ArrayLike, v: ArrayLike, omega: ArrayLike, a: ArrayLike
) -> tuple[Array, Array]:
    """Eq. (13)-(14): ``z''' = C + D [w1, ū2]`` on the prolonged dynamic model.

    Parameters
    ----------
    theta, v, omega, a : array_like, shape (...)

    Returns
    -------
    C : ndarray, shape (..., 2)
    D : ndarray, shape (..., 2, 2)
        ``det D = v``.
    """
    theta, v, omega, a = (np.asarray(x, dtype=float) for x in (theta, v, omega, a))
    c, s = np.cos(theta), np.sin(theta)
    C = stack(_k.third_derivative_drift((c, s), v, omega, a))
    D = np.stack([stack([c, -v * s]), stack([s, v * c])], axis=-2)
    return C, D


def dynamic_decoupling(
    theta: ArrayLike, v: ArrayLike, omega: ArrayLike, a: ArrayLike, uxbar: ArrayLike, uybar: ArrayLike
) -> tuple[Array, Array]:
    """Eq. (15): ``[w1, ū2] = D^{-1}([ūx, ūy] - C)``, giving ``z''' = (ūx, ūy)``.

    Parameters
    ----------
    theta, v, omega, a, uxbar, uybar : array_like, shape (...)

    Returns
    -------
    w1, u2bar : ndarray, shape (...)
        ``w1 = a'`` (jerk of the forward motion) and ``ū2 = omega'``. Singular
        at ``v = 0``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        theta, v = np.asarray(theta, float), np.asarray(v, float)
        cs = (np.cos(theta), np.sin(theta))
        omega, a, uxbar, uybar = (np.asarray(x, float) for x in (omega, a, uxbar, uybar))
        return _k.dynamic_decoupling(cs, v, omega, a, uxbar, uybar, v)


def prolonged_kinematic_rhs(q: ArrayLike, u: ArrayLike) -> Array:
    """Eq. (2): the prolonged kinematic model.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        ``(x, y, theta, v)``.
    u : array_like, shape (..., 2)
        ``(u1, u2) = (v', omega)``.

    Returns
    -------
    ndarray, shape (..., 4)
    """
    q, u = components(q), components(u)
    return stack(_k.unicycle_rhs(None, q, (q[3], u[1]), _k.heading(q)) + (u[0],))


def prolonged_dynamic_rhs(q: ArrayLike, w: ArrayLike) -> Array:
    """METHOD §2: the prolonged dynamic model in the transformed inputs.

    Parameters
    ----------
    q : array_like, shape (..., 6)
        ``(x, y, theta, v, omega, a)``, with ``a = ū1`` the prolonged
        acceleration.
    w : array_like, shape (..., 2)
        ``(w1, ū2) = (a', omega')``.

    Returns
    -------
    ndarray, shape (..., 6)
    """
    q, w = components(q), components(w)
    return stack(_k.unicycle_rhs(None, q, (q[3], q[4]), _k.heading(q)) + (q[5], w[1], w[0]))


class Plant(ABC):
    """A robot to be controlled: ``y' = f(y, u)``, time-invariant.

    Subclasses set :attr:`state_names` and :attr:`input_names` and implement
    :meth:`rhs`. Built-in plants also expose their component-form
    :attr:`kernel` (see :mod:`varipole._kernels`) and :attr:`kernel_params`,
    which lets the simulator run them compiled.
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    kernel: Callable[..., tuple[Any, ...]] | None = None

    @property
    def n_state(self) -> int:
        """Length of the state vector."""
        return len(self.state_names)

    @property
    def n_input(self) -> int:
        """Length of the input vector."""
        return len(self.input_names)

    @property
    def kernel_params(self) -> Array:
        """Parameters passed to :attr:`kernel`, a 1-D float array."""
        return np.zeros(1)

    @abstractmethod
    def rhs(self, y: Array, u: Array) -> Array:
        """The time derivative of the state.

        Parameters
        ----------
        y : ndarray, shape (..., n_state)
        u : ndarray, shape (..., n_input)

        Returns
        -------
        ndarray, shape (..., n_state)
        """


class _KernelPlant(Plant):
    kernel: Callable[..., tuple[Any, ...]]

    def rhs(self, y: Array, u: Array) -> Array:
        yc = components(y)
        return stack(self.kernel(self.kernel_params, yc, components(u), _k.heading(yc)))


@dataclass(frozen=True)
class KinematicPlant(_KernelPlant):
    """The unicycle (1): state ``(x, y, theta)``, inputs ``(v, omega)``."""

    state_names = ("x", "y", "theta")
    input_names = ("v", "omega")
    kernel = staticmethod(_k.unicycle_rhs)


@dataclass(frozen=True)
class DynamicPlant(_KernelPlant):
    """The torque-driven model (10): state ``(x, y, theta, v, omega)``, inputs ``(tau_r, tau_l)``.

    Parameters
    ----------
    params : RobotParams
        The physical robot (which may differ from what a controller believes).
    """

    params: RobotParams = RobotParams()
    state_names = ("x", "y", "theta", "v", "omega")
    input_names = ("tau_r", "tau_l")
    kernel = staticmethod(_k.dynamic_rhs)

    @property
    def kernel_params(self) -> Array:
        return self.params.as_array()
