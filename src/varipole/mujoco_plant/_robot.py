"""A compiled MuJoCo robot, and the same robot as a plant of :func:`varipole.simulate`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._sampled import SteppedPlant, Stepper
from ..hardware import Limits
from ..models import RobotParams
from ..registry import MODELS, model_named
from ._body import SETTLE_TIME, BodyDetails, _mujoco, body_effects, mjcf

Array = NDArray[np.float64]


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


@dataclass(frozen=True)
class MujocoPlant(SteppedPlant):
    """A MuJoCo body as a plant of :func:`varipole.simulate`: sampled, one robot, stepping its physics at ``dt``.

    Parameters
    ----------
    robot : RobotParams
        The simulated robot (its body is generated by :func:`mjcf`).
    model : {"kinematic", "dynamic"}
        Torque motors (dynamic) or wheel-speed servos taking ``(v, omega)`` (kinematic).
    details : BodyDetails
        The body's wheels, caster and floor.
    limits : Limits
        Actuator ranges written into the MJCF.
    onboard : RobotParams, optional
        The wheel geometry the robot's onboard conversion of a kinematic
        command believes in; default ``robot``.
    initial_twist : (float, float), optional
        Kinematic model: the body's speed and turning rate at ``t = 0``
        (its state holds the pose only); default at rest.
    frames : Frames, optional
        Render the run offscreen to a GIF.
    """

    robot: RobotParams = RobotParams()
    model: str = "dynamic"
    details: BodyDetails = BodyDetails()
    limits: Limits = Limits()
    onboard: RobotParams | None = None
    initial_twist: tuple[float, float] | None = None
    frames: Any = None
    method = "mujoco"

    def __post_init__(self) -> None:
        model_named(self.model)

    @property
    def state_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return MODELS[self.model].state_names

    @property
    def input_names(self) -> tuple[str, ...]:  # type: ignore[override]
        return MODELS[self.model].input_names

    def stepper(self, y0: Array, *, batch: tuple[int, ...], dt: float) -> MujocoStepper:
        if batch:
            raise ScenarioError("y0", f"the MuJoCo plant simulates one robot at a time; got a batch of shape {batch}.")
        return MujocoStepper(self, np.asarray(y0, dtype=float), dt)

    def extra_bytes(self, steps: int, dt: float) -> tuple[int, dict[str, int]]:
        frames = 0 if self.frames is None else self.frames.frame_bytes(steps)
        return 8 * len(BODY_RECORDS), {"fps": frames}

    def info(self, stepper: Stepper) -> dict:
        mujoco = _mujoco()
        return {"plant": "mujoco", "mujoco_version": mujoco.__version__, "details": asdict(self.details),
                "body_effects": asdict(body_effects(self.robot, self.details))}  # fmt: skip


#: The body's state, in the dynamic controller's layout.
STATE_NAMES = MODELS["dynamic"].state_names
#: What the body reports at output samples beyond the controller's state (signals of a run).
BODY_RECORDS = ("wheel_speed_r", "wheel_speed_l", "slip_r", "slip_l", "slip_lateral", "caster_load")


class MujocoStepper(Stepper):
    """:class:`MujocoRobot` under :func:`~varipole._sampled.run_sampled`: one physics step per ``dt``."""

    what = "the MuJoCo simulation"

    def __init__(self, plant: MujocoPlant, y0: Array, dt: float) -> None:
        self.batch, self.state_names = (), plant.state_names
        self.plant, self.ny = plant, len(plant.state_names)
        self.record_names = plant.state_names + STATE_NAMES[self.ny :] + BODY_RECORDS
        self.robot = MujocoRobot(plant.robot, plant.model, plant.details, timestep=dt, limits=plant.limits)
        self.robot.reset(*y0, *(plant.initial_twist or ()))
        self.onboard = plant.onboard or plant.robot
        self.frames = plant.frames
        if self.frames is not None:
            self.frames.capture(self.robot, 0)

    def state(self) -> Array:
        return self.robot.state()[: self.ny]

    def record(self) -> Array:
        r = self.robot
        return np.concatenate([r.state(), r.wheel_speeds(), r.slip(), [r.caster_load()]])

    def hold(self, u: Array) -> None:
        self.robot.command(u, self.onboard)

    def step(self, h: float) -> None:
        self.robot.step()
        if self.frames is not None:
            self.frames.capture(self.robot, self.robot.n_steps)

    def diverged(self) -> bool:
        return self.robot.diverged()

