"""The controller against MuJoCo: a differential-drive robot in a physics engine.

Every other plant in varipole is the model the laws were derived from. This
one is a rigid-body simulation nobody here wrote: MuJoCo integrates a chassis
on two wheels and a caster, with contacts, friction and the wheels' own
inertia, and the controller only sees what sensors report.

* :func:`mjcf` generates the robot's MJCF model from :class:`RobotParams`
  (what the paper's model knows) and :class:`BodyDetails` (what a real body
  adds): a chassis of mass ``m`` and yaw inertia ``I`` with its centre of mass
  ``d`` ahead of the axle, two wheels of radius ``r`` at ``±b`` on hinges
  driven by torque motors (dynamic model) or velocity servos (kinematic
  model), a ball caster ahead that carries part of the weight, a floor with
  friction.
* :func:`body_effects` sizes what the body has that the paper's model ignores,
  and :func:`equivalent_params` gives the paper's-model parameters that the
  body obeys exactly while its wheels roll without slipping and its caster is
  frictionless.
* :class:`MujocoRobot` wraps the compiled model: place it, read its sensors,
  command it, step it.
* :func:`simulate_mujoco` runs a scenario's controller against it as a
  digital controller would: sampled at ``control.rate`` with a zero-order
  hold, noisy and delayed measurements, actuator limits with anti-windup; it
  returns a :class:`~varipole.simulation.SimulationResult` like any run, and
  can render the run to a GIF offscreen.

MuJoCo is an optional dependency (``pip install 'varipole[mujoco]'``),
imported only when one of these functions runs.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._errors import MissingDependency, ScenarioError, SimulationError
from ._grid import control_grid, sample_grid
from ._numbers import real
from .hardware import Limits
from .models import RobotParams

if TYPE_CHECKING:  # pragma: no cover
    from .scenarios import Scenario
    from .simulation import SimulationResult

__all__ = [
    "GRAVITY",
    "SETTLE_TIME",
    "BodyDetails",
    "BodyEffects",
    "mjcf",
    "body_effects",
    "equivalent_params",
    "MujocoRobot",
    "simulate_mujoco",
]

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


class MujocoRobot:
    """A compiled MuJoCo robot from :func:`mjcf`: place it, sense, command, step.

    Parameters
    ----------
    robot : RobotParams
        The simulated robot.
    model : {"kinematic", "dynamic"}
    details : BodyDetails
    timestep : float
        Physics step, s.
    limits : Limits
        Actuator ranges written into the MJCF.

    Attributes
    ----------
    xml : str
        The MJCF text.
    mj_model, mj_data
        MuJoCo's ``MjModel`` and ``MjData``.
    """

    def __init__(
        self,
        robot: RobotParams,
        model: str,
        details: BodyDetails = BodyDetails(),
        *,
        timestep: float = 1e-3,
        limits: Limits = Limits(),
    ) -> None:
        mujoco = _mujoco()
        self.robot, self.model, self.details = robot, model, details
        self.xml = mjcf(robot, model, details, timestep=timestep, limits=limits)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.mj_data = mujoco.MjData(self.mj_model)
        self._step = mujoco.mj_step
        self._contact_force = mujoco.mj_contactForce
        m = self.mj_model
        self._sensor = {
            m.sensor(i).name: slice(m.sensor_adr[i], m.sensor_adr[i] + m.sensor_dim[i]) for i in range(m.nsensor)
        }
        self._wheel_dof = tuple(int(m.joint(j).dofadr[0]) for j in ("right", "left"))
        self._caster = int(m.geom("caster").id)
        warn = mujoco.mjtWarning
        self._bad = tuple(int(w) for w in (warn.mjWARN_BADCTRL, warn.mjWARN_BADQPOS, warn.mjWARN_BADQVEL,
                                           warn.mjWARN_BADQACC))  # fmt: skip
        self._theta = 0.0
        self.n_steps = 0

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return float(self.mj_data.time)

    def reset(self, x: float, y: float, theta: float, v: float = 0.0, omega: float = 0.0) -> None:
        """Place the robot resting on the floor at pose ``(x, y, theta)``, moving at ``(v, omega)``, wheels rolling.

        The body first settles at rest for :data:`SETTLE_TIME` with the
        actuators off (the contacts' soft penetration and the chassis'
        pitch onto its caster), then is moved to the pose, given the
        velocities and its clock set to 0.

        Parameters
        ----------
        x, y, theta : float
            Axle centre (m) and heading (rad).
        v, omega : float
            Forward speed (m/s) and turning rate (rad/s).
        """
        mujoco = _mujoco()
        m, d = self.mj_model, self.mj_data
        r, b = self.robot.wheel_radius, self.robot.half_track
        mujoco.mj_resetData(m, d)
        for _ in range(max(1, round(SETTLE_TIME / m.opt.timestep))):
            self._step(m, d)
        height, rest = float(d.qpos[2]), d.qpos[3:7].copy()
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, np.array([math.cos(theta / 2), 0.0, 0.0, math.sin(theta / 2)]), rest)
        d.qpos[:] = m.qpos0
        d.qpos[0:7] = [x, y, height, *quat]
        d.qvel[:] = 0.0
        d.qvel[0:3] = [v * math.cos(theta), v * math.sin(theta), 0.0]  # world frame
        d.qvel[3:6] = [0.0, 0.0, omega]  # body frame
        d.qvel[self._wheel_dof[0]] = (v + b * omega) / r
        d.qvel[self._wheel_dof[1]] = (v - b * omega) / r
        d.ctrl[:] = 0.0
        d.time = 0.0
        self._theta = theta
        self.n_steps = 0
        mujoco.mj_forward(m, d)

    def _read(self, name: str) -> Array:
        return self.mj_data.sensordata[self._sensor[name]]

    def state(self) -> Array:
        """The true state from the sensors: ``(x, y, theta, v, omega)``, shape (5,).

        ``theta`` is unwrapped against the previous call (calls must come at
        least every half turn); ``v`` and ``omega`` are the axle centre's
        forward speed and the yaw rate in the body frame.
        """
        pos, xaxis = self._read("axle_pos"), self._read("axle_xaxis")
        heading = math.atan2(xaxis[1], xaxis[0])
        self._theta += (heading - self._theta + math.pi) % (2 * math.pi) - math.pi
        return np.array([pos[0], pos[1], self._theta, self._read("axle_vel")[0], self._read("axle_gyro")[2]])

    def wheel_speeds(self) -> Array:
        """``(ω_r, ω_l)``, rad/s, shape (2,)."""
        return np.concatenate([self._read("wheel_r"), self._read("wheel_l")])

    def slip(self) -> Array:
        """``(slip_r, slip_l, slip_lateral)``, m/s, shape (3,).

        Longitudinal slip of each tyre, hub speed minus ``r ω``
        (``v ± b omega - r ω_{r,l}``), and the sideways speed of the axle
        centre, which the paper's no-slip constraint sets to zero.
        """
        vel = self._read("axle_vel")
        omega = self._read("axle_gyro")[2]
        r, b = self.robot.wheel_radius, self.robot.half_track
        w_r, w_l = self.wheel_speeds()
        return np.array([vel[0] + b * omega - r * w_r, vel[0] - b * omega - r * w_l, vel[1]])

    def caster_load(self) -> float:
        """Normal force of the floor on the caster, N (0 when it is lifted)."""
        d = self.mj_data
        force = np.zeros(6)
        total = 0.0
        for i in range(d.ncon):
            con = d.contact[i]
            if self._caster in (con.geom1, con.geom2):
                self._contact_force(self.mj_model, d, i, force)
                total += force[0]
        return total

    def command(self, u: ArrayLike, geometry: RobotParams) -> None:
        """Set the actuators for a controller command, held until the next call.

        Parameters
        ----------
        u : array_like, shape (2,)
            Dynamic model: wheel torques ``(tau_r, tau_l)``, N m. Kinematic
            model: ``(v, omega)``, converted to wheel speeds
            ``((v ± b omega)/r)`` with ``geometry``.
        geometry : RobotParams
            The wheel geometry the robot's onboard conversion believes in.
        """
        u0, u1 = (float(x) for x in np.asarray(u, dtype=float))
        ctrl = self.mj_data.ctrl
        if self.model == "dynamic":
            ctrl[0], ctrl[1] = u0, u1
        else:
            r, b = geometry.wheel_radius, geometry.half_track
            ctrl[0], ctrl[1] = (u0 + b * u1) / r, (u0 - b * u1) / r

    def diverged(self) -> bool:
        """Whether MuJoCo met a non-finite or huge control, position, velocity or acceleration since :meth:`reset`.

        MuJoCo then zeroes the control or resets its state and warns instead
        of failing; this reads those warnings.
        """
        return any(self.mj_data.warning[k].number > 0 for k in self._bad)

    def step(self, n: int = 1) -> None:
        """Advance the physics ``n`` steps with the actuators held."""
        for _ in range(n):
            self._step(self.mj_model, self.mj_data)
        self.n_steps += n


def _grid(scenario: Scenario) -> tuple[int, int, int, float]:
    """``(steps, stride, sub, period)``: physics steps, steps per output sample and per control sample."""
    steps, stride = sample_grid(scenario.duration, scenario.dt, scenario.sample_dt)
    period, sub = control_grid(scenario.control.period, scenario.dt)
    return steps, stride, sub, period


def simulate_mujoco(
    scenario: Scenario,
    *,
    details: BodyDetails = BodyDetails(),
    video: str | Path | None = None,
    fps: float = 10.0,
    size: tuple[int, int] = (360, 480),
    max_memory: int | str | None = None,
) -> SimulationResult:
    """Run a scenario's controller against the MuJoCo body of its ``plant_robot``.

    The physics steps at the scenario's ``dt``. Every control period
    (``1/control.rate``, or every step without a rate) the controller reads
    the sensors (the true state of :meth:`MujocoRobot.state` at that
    instant, or ``control.delay`` samples earlier, plus seeded Gaussian noise
    of the ``sensors`` standard deviations), computes its command, the limits
    are enforced (:func:`varipole.hardware.apply_limits` with the
    controller's ``robot`` geometry) and the controller's state is synced to
    what was applied (anti-windup); the command is held and the controller's
    internal state integrates its rate over the period.

    Parameters
    ----------
    scenario : Scenario
        Any scenario; its ``plant_kind`` is not consulted.
    details : BodyDetails
        The body's wheels, caster and floor.
    video : str or Path, optional
        Write a GIF of the run there (needs an OpenGL context; headless:
        ``MUJOCO_GL=egl``, set by default on Linux without a display).
    fps : float
        GIF frames per simulated second, played in real time.
    size : (int, int)
        Frame height and width, pixels (at most 960 x 1280).
    max_memory : int or str, optional
        As for :func:`~varipole.simulation.simulate`: refuse a run whose
        estimated memory (records and GIF frames) exceeds it; default the
        memory available.

    Returns
    -------
    SimulationResult
        Sampled every ``sample_dt`` (T samples): ``y`` (T, 3) or (T, 5) the
        true state in the controller's layout, ``c`` (T, n_c) the controller
        state, ``u`` (T, 2) the applied command. ``signals`` (each (T,))
        holds the pose, desired point and errors at the output times, the
        true ``v`` and ``omega``, the applied inputs (``u2`` is the applied
        ``omega`` command of the kinematic law), the law's other outputs held
        from the last control sample, and the body's ``wheel_speed_r``,
        ``wheel_speed_l`` (rad/s), ``slip_r``, ``slip_l``, ``slip_lateral``
        (m/s), ``caster_load`` (N) and ``limit_ratio``. ``method`` is
        ``"mujoco"``, ``dt`` the physics step, ``n_rhs`` the physics steps;
        ``info`` as for sampled runs of :func:`~varipole.simulation.simulate`
        plus ``plant``, ``mujoco_version``, ``details`` and ``body_effects``.

    Raises
    ------
    ScenarioError
        MuJoCo is not installed (one line saying how to install it), the
        control period is not a whole multiple of ``dt``, ``com_offset`` is
        not positive, the poles adapt (``poles.adaptive``, not supported
        here yet), or a bad ``video`` path, ``fps`` or ``size``.
    SimulationError
        The command or the physics became non-finite, the speed fell below
        ``control.v_min`` under the ``error`` policy, or rendering failed.
    """
    from dataclasses import asdict
    from types import SimpleNamespace

    from ._sampled import DigitalController
    from .simulation import SimulationResult, _sampled_signals, estimate_run

    mujoco = _mujoco()
    steps, stride, sub, period = _grid(scenario)
    model = scenario.model
    controller = scenario.controller()
    if getattr(controller, "adaptation", None) is not None:
        raise ScenarioError(
            "poles.adaptive", "is not supported on the MuJoCo plant yet; remove it or use the model plant."
        )
    y0, c0 = scenario.initial_state()
    names = ("x", "y", "theta", "v", "omega")[: y0.size]
    ny = len(names)
    frames = _Frames(Path(video), fps, size, scenario) if video is not None else None
    frame_bytes = 0 if frames is None else (steps // frames.every + 1) * frames.size[0] * frames.size[1]
    estimate_run(
        steps=steps, stride=stride, robots=1, n_state=ny + c0.size, n_input=2, sampled=True, control_steps=sub,
        extra_per_sample=8 * 14, extra={"fps": frame_bytes},  # the body's 6 records and 8 more signals
    ).check(max_memory)  # fmt: skip

    robot = MujocoRobot(scenario.plant_robot, model, details, timestep=scenario.dt, limits=scenario.limits)
    if model == "kinematic":  # the robot already moves as the law commands at t = 0, as the unicycle does
        u0, _ = controller(0.0, y0, c0)
        robot.reset(*y0, float(u0[0]), float(u0[1]))
    else:
        robot.reset(*y0)

    n_ctrl = -(-steps // sub)
    digital = DigitalController(
        controller, c0, batch=(), state_names=names, n_ctrl=n_ctrl, t0=0.0, period=period,
        control=scenario.control, sensors=scenario.sensors, limits=scenario.limits, geometry=scenario.robot,
        model=model,
    )  # fmt: skip
    n_out = steps // stride + 1
    out_state = np.empty((n_out, 5))
    out_c = np.empty((n_out, c0.size))
    out_body = np.empty((n_out, 6))  # wheel speeds (2), slip (3), caster load
    started = time.perf_counter()
    for i in range(steps + 1):
        if i % sub == 0 and i < steps:
            k = i // sub
            state = robot.state()[:ny]
            if robot.diverged() or not math.isfinite(state.sum()):
                raise SimulationError(f"the MuJoCo simulation became non-finite by t = {digital.t_ctrl[k]:.6g} s")
            robot.command(digital.sample(k, state), scenario.robot)
        if i % stride == 0:
            j = i // stride
            out_state[j], out_c[j] = robot.state(), digital.c
            out_body[j, :2], out_body[j, 2:5], out_body[j, 5] = robot.wheel_speeds(), robot.slip(), robot.caster_load()
        if frames is not None:
            frames.capture(robot, i)
        if i < steps:
            robot.step()
            digital.advance(scenario.dt)
    wall = time.perf_counter() - started
    if robot.diverged() or not np.all(np.isfinite(out_state)):
        raise SimulationError(f"the MuJoCo simulation became non-finite by t = {scenario.duration:.6g} s")
    if frames is not None:
        frames.write()
    rec = digital.records()
    rec_ratio, seed = rec["ratio"], rec["seed"]

    t = np.arange(n_out) * scenario.sample_dt
    y = out_state[:, :ny]
    # the model loop's logging (pose and desired point at the output times, applied inputs, the
    # law's signals held), then what only the body has: its true velocities and its wheels
    u, signals = _sampled_signals(SimpleNamespace(state_names=names), controller, t, y, rec)
    signals.update(v=out_state[:, 3], omega=out_state[:, 4])
    if model == "kinematic":
        signals["u2"] = u[:, 1]
    for j, name in enumerate(("wheel_speed_r", "wheel_speed_l", "slip_r", "slip_l", "slip_lateral", "caster_load")):
        signals[name] = out_body[:, j]
    info = {
        "sampled": True,
        "backend": "mujoco",
        "method": "mujoco",
        "plant": "mujoco",
        "mujoco_version": mujoco.__version__,
        "control_period": period,
        "seed": seed,
        "saturated_fraction": float((rec_ratio > 1.0 + 1e-12).mean()),
        "peak_limit_ratio": float(rec_ratio.max()),
        "details": asdict(details),
        "body_effects": asdict(body_effects(scenario.plant_robot, details)),
    }
    return SimulationResult(
        t=t,
        y=y,
        c=out_c,
        u=u,
        signals=signals,
        state_names=names,
        input_names=controller.input_names,
        method="mujoco",
        dt=float(scenario.dt),
        n_rhs=robot.n_steps,
        wall_time=wall,
        info=info,
    )


class _Frames:
    """Offscreen frames of a run, from above and behind, with the desired path drawn; written as a GIF."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int], scenario: Scenario) -> None:
        if path.suffix.lower() != ".gif":
            raise ScenarioError("video", f"must be a path ending in .gif; got {str(path)!r}.")
        real(fps, "fps", positive=True, high=1 / scenario.dt, unit=" Hz (1/dt)")
        height, width = size
        if not (0 < height <= 960 and 0 < width <= 1280):
            raise ScenarioError("size", f"must be (height, width) within (960, 1280) pixels; got {size!r}.")
        self.path, self.size = path, (int(height), int(width))
        self.every = max(1, round(1.0 / (fps * scenario.dt)))
        self.duration_ms = 1000.0 * self.every * scenario.dt
        t = np.linspace(0.0, scenario.duration, 101)
        self.desired = scenario.trajectory(t)  # (101, 2)
        lo, hi = self.desired.min(axis=0), self.desired.max(axis=0)
        self.lookat = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        self.distance = 1.6 * max(float(np.max(hi - lo)), 4 * scenario.plant_robot.half_track)
        self.trail: list[Array] = []
        self.images: list[Any] = []
        self.renderer: Any = None

    def capture(self, robot: MujocoRobot, i: int) -> None:
        if i % self.every:
            return
        mujoco = _mujoco()
        if self.renderer is None:
            try:
                self.renderer = mujoco.Renderer(robot.mj_model, *self.size)
            except Exception as exc:  # MuJoCo raises several kinds when no GL context can be made
                raise SimulationError(
                    f"rendering needs an OpenGL context ({type(exc).__name__}: {exc}); headless, install Mesa's "
                    "EGL (apt-get install libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl before mujoco is imported."
                ) from None
            self.camera = mujoco.MjvCamera()
            self.camera.lookat[:] = self.lookat
            self.camera.distance, self.camera.azimuth, self.camera.elevation = self.distance, 90.0, -55.0
        self.trail.append(robot.state()[:2].copy())
        self.renderer.update_scene(robot.mj_data, self.camera)
        scene = self.renderer.scene
        for points, rgba in ((self.desired, (0.1, 0.1, 0.1, 1.0)), (self.trail, (0.85, 0.2, 0.1, 1.0))):
            for a, b in zip(points[:-1], points[1:]):
                if scene.ngeom >= scene.maxgeom:
                    break
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
                                    np.array(rgba, dtype=np.float32))  # fmt: skip
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, 3.0, np.array([a[0], a[1], 0.002]),
                                     np.array([b[0], b[1], 0.002]))  # fmt: skip
                scene.ngeom += 1
        from PIL import Image

        self.images.append(Image.fromarray(self.renderer.render()).convert("P", palette=Image.Palette.ADAPTIVE))

    def write(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        first, *rest = self.images
        first.save(self.path, save_all=True, append_images=rest, duration=self.duration_ms, loop=0)
