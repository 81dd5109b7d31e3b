"""The MuJoCo body: what it adds to the paper's robot, what that costs, and its MJCF text."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._errors import MissingDependency, ScenarioError
from .._numbers import real
from ..hardware import Limits
from ..models import RobotParams

Array = NDArray[np.float64]

#: Standard gravity in the MJCF, m/s^2.
GRAVITY = 9.81
#: Time the body rests on the floor before a run, s (see :meth:`MujocoRobot.reset`).
SETTLE_TIME = 0.5


def _mujoco() -> Any:
    """Import MuJoCo, or raise the one-line install hint.

    On a Linux machine without a display, MuJoCo's offscreen rendering is set
    to EGL first (``MUJOCO_GL`` is read when MuJoCo is imported); a value the
    user set is kept.
    """
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
    except ImportError:
        raise MissingDependency("plant 'mujoco'", "mujoco", "mujoco") from None
    return mujoco


@dataclass(frozen=True)
class BodyDetails:
    """What the MuJoCo body has beyond :class:`RobotParams`, as ratios so any robot gets one.

    Parameters
    ----------
    wheel_mass_ratio : float
        Mass of each wheel over the chassis mass ``m`` (default 0.02). Each
        wheel is a uniform disc: spin inertia ``m_w r^2 / 2``.
    wheel_width_ratio : float
        Wheel width over the wheel radius ``r`` (default 0.5).
    caster_distance_ratio : float
        Distance of the caster's contact ahead of the axle over the centre of
        mass offset ``d`` (default 3, > 1): the caster carries
        ``1 / caster_distance_ratio`` of the chassis weight at rest.
    caster_radius_ratio : float
        Radius of the caster ball over ``r`` (default 0.5).
    caster_friction : float
        Sliding friction coefficient of the caster on the floor (default
        0.01, a rolling-resistance-sized drag); 0 makes the caster
        frictionless (``condim="1"``).
    floor_friction : float
        Sliding friction coefficient of the tyres on the floor (default 1).
    servo_time_constant : float
        Time constant of the kinematic model's wheel-speed servos with the
        robot's mass reflected to the wheels, s (default 0.02).
    """

    wheel_mass_ratio: float = 0.02
    wheel_width_ratio: float = 0.5
    caster_distance_ratio: float = 3.0
    caster_radius_ratio: float = 0.5
    caster_friction: float = 0.01
    floor_friction: float = 1.0
    servo_time_constant: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            low, high = DETAIL_RANGES[f.name]
            frictionless = f.name == "caster_friction"  # may be 0
            value = real(getattr(self, f.name), f"details.{f.name}", positive=not frictionless,
                         nonnegative=frictionless, low=low, high=high)  # fmt: skip
            object.__setattr__(self, f.name, value)
        if self.caster_distance_ratio <= 1.0:
            raise ScenarioError(
                "details.caster_distance_ratio",
                f"must exceed 1 (the caster must sit ahead of the centre of mass); got {self.caster_distance_ratio!r}.",
            )


#: Accepted range (inclusive) of each :class:`BodyDetails` field, within which
#: every robot of :data:`varipole.models.PARAM_RANGES` builds and steps in MuJoCo.
DETAIL_RANGES: dict[str, tuple[float, float]] = {
    "wheel_mass_ratio": (1e-3, 1.0),
    "wheel_width_ratio": (1e-2, 10.0),
    "caster_distance_ratio": (1.0, 100.0),
    "caster_radius_ratio": (1e-2, 1.0),
    "caster_friction": (0.0, 10.0),
    "floor_friction": (1e-2, 10.0),
    "servo_time_constant": (1e-4, 10.0),
}


@dataclass(frozen=True)
class BodyEffects:
    """The size of what the MuJoCo body has and the paper's model ignores (see :func:`body_effects`).

    Attributes
    ----------
    wheel_mass : float
        Mass of one wheel, kg.
    wheel_spin_inertia : float
        Inertia of one wheel about its axle, kg m^2.
    effective_mass : float
        ``M = m + 2 m_w + 2 J_w / r^2``: the mass the wheel torques
        accelerate, kg.
    effective_turning_inertia : float
        ``J = I + m d^2 + 2 m_w b^2 + 2 J_t + 2 J_w b^2 / r^2`` about the
        axle centre (``J_t`` a wheel's inertia about a diameter), kg m^2.
    mass_excess, turning_inertia_excess : float
        ``M / m - 1`` and ``J / (I + m d^2) - 1``: how much heavier the
        body is than the controller's model.
    caster_distance : float
        Caster contact ahead of the axle, m.
    caster_load : float
        Normal force on the caster at rest, ``m g d / caster_distance``, N.
    caster_drag : float
        Sliding friction force of the caster, ``caster_friction * caster_load``, N.
    caster_deceleration : float
        ``caster_drag / M``: the deceleration the drag causes, m/s^2.
    tip_back_acceleration : float
        ``g d / r``: forward acceleration at which the caster would lift
        (the chassis' centre of mass sits at axle height ``r``), m/s^2.
    """

    wheel_mass: float
    wheel_spin_inertia: float
    effective_mass: float
    effective_turning_inertia: float
    mass_excess: float
    turning_inertia_excess: float
    caster_distance: float
    caster_load: float
    caster_drag: float
    caster_deceleration: float
    tip_back_acceleration: float


def _require_offset(robot: RobotParams) -> None:
    if robot.com_offset <= 0:
        raise ScenarioError(
            "plant.com_offset",
            "must be positive for the MuJoCo body: with the centre of mass on the axle the caster "
            f"carries no load and the chassis tips; got {robot.com_offset!r}.",
        )


def _wheel_inertias(robot: RobotParams, details: BodyDetails) -> tuple[float, float, float]:
    """``(m_w, J_w, J_t)``: a wheel's mass, spin inertia and inertia about a diameter (uniform disc)."""
    r = robot.wheel_radius
    m_w = details.wheel_mass_ratio * robot.mass
    width = details.wheel_width_ratio * r
    return m_w, 0.5 * m_w * r**2, m_w * (3 * r**2 + width**2) / 12


def body_effects(robot: RobotParams, details: BodyDetails = BodyDetails()) -> BodyEffects:
    """Size what the MuJoCo body of ``robot`` adds to the paper's model.

    Parameters
    ----------
    robot : RobotParams
        The simulated robot (a scenario's ``plant_robot``).
    details : BodyDetails

    Returns
    -------
    BodyEffects
    """
    _require_offset(robot)
    m, d, r, b = robot.mass, robot.com_offset, robot.wheel_radius, robot.half_track
    m_w, j_w, j_t = _wheel_inertias(robot, details)
    mass = m + 2 * m_w + 2 * j_w / r**2
    turning = robot.turning_inertia + 2 * m_w * b**2 + 2 * j_t + 2 * j_w * b**2 / r**2
    distance = details.caster_distance_ratio * d
    load = m * GRAVITY * d / distance
    drag = details.caster_friction * load
    return BodyEffects(
        wheel_mass=m_w,
        wheel_spin_inertia=j_w,
        effective_mass=mass,
        effective_turning_inertia=turning,
        mass_excess=mass / m - 1,
        turning_inertia_excess=turning / robot.turning_inertia - 1,
        caster_distance=distance,
        caster_load=load,
        caster_drag=drag,
        caster_deceleration=drag / mass,
        tip_back_acceleration=GRAVITY * d / r,
    )


def equivalent_params(robot: RobotParams, details: BodyDetails = BodyDetails()) -> RobotParams:
    """The paper's-model parameters that the MuJoCo body obeys when rolling without slip or caster drag.

    With massive wheels the reduced dynamics read
    ``M v' = m d omega^2 + (tau_r + tau_l)/r`` and
    ``J omega' = -m d omega v + b (tau_r - tau_l)/r`` (``M``, ``J`` of
    :class:`BodyEffects`). The paper's model (METHOD §2) has the same form
    with ``mass = M``, ``com_offset = m d / M`` and
    ``inertia = J - M (m d / M)^2``.

    Parameters
    ----------
    robot : RobotParams
    details : BodyDetails

    Returns
    -------
    RobotParams
    """
    eff = body_effects(robot, details)
    mass = eff.effective_mass
    offset = robot.mass * robot.com_offset / mass
    return RobotParams(
        mass=mass,
        inertia=eff.effective_turning_inertia - mass * offset**2,
        com_offset=offset,
        wheel_radius=robot.wheel_radius,
        half_track=robot.half_track,
    )


def mjcf(
    robot: RobotParams,
    model: str,
    details: BodyDetails = BodyDetails(),
    *,
    timestep: float = 1e-3,
    limits: Limits = Limits(),
) -> str:
    """The MJCF model of a differential-drive robot on a floor.

    The chassis body's frame is the axle centre, at height ``r``; its inertial
    is the robot's mass ``m`` at ``(d, 0, 0)`` with inertia
    ``diag(I, I, I)`` (the planar model fixes only the yaw inertia ``I``;
    roll and pitch are set equal to it). Wheels are uniform discs on hinges
    about the body's ``y`` axis, the right one at ``y = -b``; positive joint
    speed rolls forward. Their tyres collide as spheres of radius ``r``,
    one contact point each (cylinders touched the floor at their rims
    intermittently, kicking the loads); the discs are drawn. The caster is a ball fixed to the chassis whose
    contact parameters win over the floor's (``priority``): frictionless
    with ``condim="1"``, or sliding friction ``caster_friction``.

    Actuators: ``tau_r``, ``tau_l`` torque motors (``model="dynamic"``) or
    ``w_r``, ``w_l`` velocity servos taking wheel speeds in rad/s
    (``model="kinematic"``, gain ``(M r^2 / 2) / servo_time_constant``);
    their control range is the scenario's wheel torque, resp. wheel speed,
    limit, so the body itself cannot exceed it.

    Sensors: ``axle_pos`` (framepos), ``axle_xaxis`` (framexaxis),
    ``axle_vel`` (velocimeter, body frame), ``axle_gyro`` (gyro, body frame),
    ``wheel_r``, ``wheel_l`` (jointvel), all at the axle centre.

    Parameters
    ----------
    robot : RobotParams
        The simulated robot.
    model : {"kinematic", "dynamic"}
        Which actuators.
    details : BodyDetails
    timestep : float
        Physics step, s.
    limits : Limits

    Returns
    -------
    str
        MJCF text for :meth:`mujoco.MjModel.from_xml_string`.
    """
    if model not in ("kinematic", "dynamic"):
        raise ScenarioError("model", f"must be 'kinematic' or 'dynamic'; got {model!r}.")
    real(timestep, "dt", positive=True)  # the physics step
    eff = body_effects(robot, details)
    m, inertia, d, r, b = robot.mass, robot.inertia, robot.com_offset, robot.wheel_radius, robot.half_track
    m_w, j_w, j_t = _wheel_inertias(robot, details)
    half_width = 0.5 * details.wheel_width_ratio * r
    rc = details.caster_radius_ratio * r
    xc = eff.caster_distance
    mu, mu_c = details.floor_friction, details.caster_friction
    caster_contact = 'condim="1"' if mu_c == 0 else f'condim="3" friction="{mu_c!r} 0 0"'
    # visual plate, no collisions, no mass (the body's <inertial> is explicit)
    plate_x0, plate_x1 = -0.5 * b, xc + rc
    plate = (
        f'<geom name="plate" type="box" contype="0" conaffinity="0" group="1" rgba="0.2 0.45 0.8 1" '
        f'size="{(plate_x1 - plate_x0) / 2!r} {max(b - 2 * half_width, 0.25 * b)!r} {0.15 * r!r}" '
        f'pos="{(plate_x1 + plate_x0) / 2!r} 0 {0.4 * r!r}"/>'
    )
    if model == "dynamic":
        rng = "" if limits.wheel_torque is None else f' ctrlrange="{-limits.wheel_torque!r} {limits.wheel_torque!r}"'
        actuators = "\n".join(
            f'    <motor name="{name}" joint="{joint}"{rng}/>' for name, joint in (("tau_r", "right"), ("tau_l", "left"))
        )
    else:
        kv = 0.5 * eff.effective_mass * r**2 / details.servo_time_constant
        rng = "" if limits.wheel_speed is None else f' ctrlrange="{-limits.wheel_speed!r} {limits.wheel_speed!r}"'
        actuators = "\n".join(
            f'    <velocity name="{name}" joint="{joint}" kv="{kv!r}"{rng}/>' for name, joint in (("w_r", "right"), ("w_l", "left"))
        )

    def wheel(name: str, y: float) -> str:
        return (
            f'      <body name="{name}_wheel" pos="0 {y!r} 0">\n'
            f'        <joint name="{name}" type="hinge" axis="0 1 0"/>\n'
            f'        <inertial pos="0 0 0" mass="{m_w!r}" diaginertia="{j_t!r} {j_w!r} {j_t!r}"/>\n'
            f'        <geom name="{name}_tyre" type="sphere" size="{r!r}" group="3" friction="{mu!r} 0.005 0.0001"/>\n'
            f'        <geom name="{name}_disc" type="cylinder" size="{r!r} {half_width!r}" zaxis="0 1 0" '
            f'contype="0" conaffinity="0" group="1" rgba="0.15 0.15 0.15 1"/>\n'
            f"      </body>"
        )

    return f"""<mujoco model="varipole-diff-drive">
  <option timestep="{timestep!r}" gravity="0 0 {-GRAVITY!r}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><global offwidth="1280" offheight="960"/><quality shadowsize="0"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.92" rgb2="0.8 0.8 0.8" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="4 4" texuniform="true"/>
  </asset>
  <worldbody>
    <light pos="0 0 4" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" material="grid" friction="{mu!r} 0.005 0.0001"/>
    <body name="chassis" pos="0 0 {r!r}">
      <freejoint name="root"/>
      <inertial pos="{d!r} 0 0" mass="{m!r}" diaginertia="{inertia!r} {inertia!r} {inertia!r}"/>
      <site name="axle" pos="0 0 0"/>
      {plate}
      <geom name="caster" type="sphere" size="{rc!r}" pos="{xc!r} 0 {rc - r!r}" priority="1" {caster_contact} rgba="0.7 0.7 0.7 1"/>
{wheel("right", -b)}
{wheel("left", b)}
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
  <sensor>
    <framepos name="axle_pos" objtype="site" objname="axle"/>
    <framexaxis name="axle_xaxis" objtype="site" objname="axle"/>
    <velocimeter name="axle_vel" site="axle"/>
    <gyro name="axle_gyro" site="axle"/>
    <jointvel name="wheel_r" joint="right"/>
    <jointvel name="wheel_l" joint="left"/>
  </sensor>
</mujoco>
"""
