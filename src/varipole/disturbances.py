"""Unmodelled forces on the model plants: drag, rolling resistance, wheel torque bias, a slope.

The paper's law knows none of these; the plants here apply them, so that
integral action (:mod:`varipole.integral`) can be tested without a physics
engine. Every quantity is SI and constant in time:

* ``drag`` (N): a constant force against the heading, ``-drag`` along
  ``(cos θ, sin θ)`` (negative values push forward);
* ``viscous`` (N s/m): rolling resistance ``-viscous v`` along the heading;
* ``coulomb`` (N): dry rolling resistance ``-coulomb sign(v)``, *smoothed* as
  ``-coulomb v / sqrt(v² + coulomb_speed²)`` (``coulomb_speed`` m/s, default
  1e-3), so the plant stays a smooth ODE for RK4 (and a straight-line kernel);
* ``torque_bias`` (N m, right then left): added to each wheel's commanded torque;
* ``slope`` (rad) and ``slope_direction`` (rad, the downhill direction in the
  world frame, counter-clockwise from x): the ground is an incline, gravity
  ``g = 9.80665 m/s²`` has the in-plane component ``g sin(slope)`` downhill,
  acting at the centre of mass (so across the heading it turns the robot by
  ``d F_across`` about the axle).

Dynamic model (METHOD §2): with ``F`` the force along the heading and ``F⊥``
across it, ``v' = A1 + (B(τ + bias))_1 + F/m`` and
``ω' = A2 + (B(τ + bias))_2 + d F⊥/(m d² + I)``: the generalised forces of
the disturbances on the reduced model.

Kinematic model: the unicycle takes speeds, so it sees the disturbances
through its wheels' speed servos. Each wheel is driven by a proportional
servo ``K (commanded - actual wheel speed)`` N m (``servo_gain`` ``K`` in
N m s/rad, default :data:`SERVO_GAIN`), taken in its static limit (the
servo settles much faster than the motion; the first-order lag it has is
neglected): the speeds are the commanded ones plus the servo's steady-state
error, ``v = v_cmd + r² F_total / (2K)``, ``ω = ω_cmd + r² M / (2K b²)``,
``F_total = F + (bias_r + bias_l)/r``, ``M = d F⊥ + b (bias_r - bias_l)/r``,
with the forces at the commanded speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from . import _kernels as _k
from ._errors import ScenarioError
from ._numbers import MAX_MAGNITUDE, describe, real
from .models import DynamicPlant, KinematicPlant, RobotParams

__all__ = ["Disturbance", "DisturbedDynamicPlant", "DisturbedKinematicPlant", "GRAVITY", "SERVO_GAIN", "KEYS",
           "disturbance_from_table", "disturbed_plant"]

#: Standard gravity, m/s^2.
GRAVITY = 9.80665
#: Default stiffness of the kinematic model's wheel-speed servos, N m s/rad per wheel.
SERVO_GAIN = 2.0
#: The ``[plant]`` keys this module reads.
KEYS = ("drag", "viscous", "coulomb", "coulomb_speed", "torque_bias", "slope", "slope_direction", "servo_gain")


@dataclass(frozen=True)
class Disturbance:
    """Constant unmodelled forces on a model plant (see the module docstring for the equations).

    Parameters
    ----------
    drag : float
        N, against the heading.
    viscous : float
        N s/m, ``>= 0``.
    coulomb : float
        N, ``>= 0``.
    coulomb_speed : float
        m/s, ``> 0``: the smoothing of the Coulomb term's sign.
    torque_bias : tuple of float
        ``(bias_r, bias_l)``, N m.
    slope : float
        rad, in ``[0, pi/2)``.
    slope_direction : float
        rad, downhill direction in the world frame.
    servo_gain : float
        N m s/rad, ``> 0``: the kinematic model's wheel servos.
    """

    drag: float = 0.0
    viscous: float = 0.0
    coulomb: float = 0.0
    coulomb_speed: float = 1e-3
    torque_bias: tuple[float, float] = (0.0, 0.0)
    slope: float = 0.0
    slope_direction: float = 0.0
    servo_gain: float = SERVO_GAIN

    def __post_init__(self) -> None:
        high = MAX_MAGNITUDE
        for name, positive, nonnegative in (("drag", False, False), ("viscous", False, True), ("coulomb", False, True),
                                            ("coulomb_speed", True, False), ("slope", False, True),
                                            ("slope_direction", False, False), ("servo_gain", True, False)):  # fmt: skip
            value = real(getattr(self, name), f"plant.{name}", high=high, low=-high, positive=positive,
                         nonnegative=nonnegative)  # fmt: skip
            object.__setattr__(self, name, value)
        if not self.slope < math.pi / 2:
            raise ScenarioError("plant.slope", f"must be less than pi/2 rad (a climbable incline); got {self.slope!r}.")
        bias = self.torque_bias
        if isinstance(bias, (str, bytes)) or not hasattr(bias, "__len__") or len(bias) != 2:
            raise ScenarioError("plant.torque_bias", f"must be [bias_r, bias_l], two numbers in N m; got {describe(bias)}.")
        object.__setattr__(self, "torque_bias", tuple(real(b, f"plant.torque_bias[{i}]", low=-high, high=high)
                                                      for i, b in enumerate(bias)))  # fmt: skip

    @property
    def active(self) -> bool:
        """Whether any force is on (``coulomb_speed`` and ``servo_gain`` alone are not forces)."""
        return any((self.drag, self.viscous, self.coulomb, self.slope, *self.torque_bias))

    @property
    def gravity(self) -> tuple[float, float]:
        """``(gx, gy)``: the in-plane component of gravity in the world frame, m/s^2."""
        g = GRAVITY * math.sin(self.slope)
        return g * math.cos(self.slope_direction), g * math.sin(self.slope_direction)

    def as_array(self) -> NDArray[np.float64]:
        """``(drag, viscous, coulomb, coulomb_speed, bias_r, bias_l, gx, gy)``, the kernels' layout."""
        return np.array([self.drag, self.viscous, self.coulomb, self.coulomb_speed, *self.torque_bias, *self.gravity])

    def record(self) -> dict[str, Any]:
        """The settings as plain data, for ``summary.json``."""
        return {f.name: list(getattr(self, f.name)) if f.name == "torque_bias" else getattr(self, f.name)
                for f in fields(self)}  # fmt: skip


@dataclass(frozen=True)
class DisturbedDynamicPlant(DynamicPlant):
    """The dynamic model (10) under a :class:`Disturbance`; state and inputs as :class:`DynamicPlant`."""

    disturbance: Disturbance = Disturbance()
    kernel = staticmethod(_k.disturbed_dynamic_rhs)

    @property
    def kernel_params(self) -> NDArray[np.float64]:
        return np.concatenate([self.params.as_array(), self.disturbance.as_array()])


@dataclass(frozen=True)
class DisturbedKinematicPlant(KinematicPlant):
    """The unicycle behind wheel-speed servos under a :class:`Disturbance` (the module docstring's model).

    Parameters
    ----------
    params : RobotParams
        The physical robot (mass for the slope, ``d``, ``r`` and ``b``).
    disturbance : Disturbance
    """

    params: RobotParams = RobotParams()
    disturbance: Disturbance = Disturbance()
    kernel = staticmethod(_k.disturbed_unicycle_rhs)

    @property
    def kernel_params(self) -> NDArray[np.float64]:
        d = self.disturbance
        return np.concatenate([self.params.as_array(), d.as_array(), [d.servo_gain]])


def disturbance_from_table(table: Mapping[str, Any], model: str) -> Disturbance:
    """The :class:`Disturbance` of a ``[plant]`` table's :data:`KEYS` (absent keys: none).

    Raises
    ------
    ScenarioError
        A value breaks its rule, or ``servo_gain`` is given for the dynamic model.
    """
    values = {k: table[k] for k in KEYS if k in table}
    if "torque_bias" in values:
        if not isinstance(values["torque_bias"], list):
            raise ScenarioError("plant.torque_bias", f"must be [bias_r, bias_l], two numbers in N m; got {describe(values['torque_bias'])}.")
        values["torque_bias"] = tuple(values["torque_bias"])
    if model == "dynamic" and "servo_gain" in values:
        raise ScenarioError("plant.servo_gain", "applies to the kinematic model only (its wheel-speed servos).")
    return Disturbance(**values)


def disturbed_plant(model: str, robot: RobotParams, disturbance: Disturbance):
    """The model plant of ``model`` with ``robot``'s parameters under ``disturbance``."""
    if model == "kinematic":
        return DisturbedKinematicPlant(params=robot, disturbance=disturbance)
    return DisturbedDynamicPlant(params=robot, disturbance=disturbance)
