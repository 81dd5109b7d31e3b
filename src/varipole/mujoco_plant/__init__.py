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
* :class:`MujocoPlant` is that body as a plant of :func:`varipole.simulate`:
  it enters varipole's one sampled-data loop as a stepper
  (:class:`MujocoStepper`), so it takes everything a model plant takes
  (control rate, delay, noise, limits, limit-aware poles).
* :func:`simulate_mujoco` runs a scenario's controller against it and can
  render the run to a GIF offscreen.

MuJoCo is an optional dependency (``pip install 'varipole[mujoco]'``),
imported only when one of these functions runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ._body import DETAIL_RANGES, GRAVITY, SETTLE_TIME, BodyDetails, BodyEffects, body_effects, equivalent_params, mjcf
from ._frames import Frames
from ._robot import MujocoPlant, MujocoRobot, MujocoStepper

if TYPE_CHECKING:  # pragma: no cover
    from ..scenarios import Scenario
    from ..simulation import SimulationResult

__all__ = [
    "GRAVITY", "SETTLE_TIME", "DETAIL_RANGES", "BodyDetails", "BodyEffects", "mjcf", "body_effects",
    "equivalent_params", "MujocoRobot", "MujocoPlant", "MujocoStepper", "simulate_mujoco", "scenario_plant",
]  # fmt: skip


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
        not positive, or a bad ``video`` path, ``fps`` or ``size``.
    SimulationError
        The command or the physics became non-finite, the speed fell below
        ``control.v_min`` under the ``error`` policy, or rendering failed.
    """
    from ..simulation import simulate

    frames = None
    if video is not None:
        desired = scenario.trajectory(np.linspace(0.0, scenario.duration, 101))  # (101, 2)
        frames = Frames(Path(video), fps, size, dt=scenario.dt, desired=desired,
                        half_track=scenario.plant_robot.half_track)  # fmt: skip
    plant = scenario_plant(scenario, details=details, frames=frames)
    y0, c0 = scenario.initial_state()
    result = simulate(
        plant, scenario.controller(), y0, c0, duration=scenario.duration, dt=scenario.dt,
        sample_dt=scenario.sample_dt, hardware=scenario.hardware, max_memory=max_memory,
    )  # fmt: skip
    if frames is not None:
        frames.write()
    return result


def scenario_plant(scenario: Scenario, *, details: BodyDetails = BodyDetails(), frames: Frames | None = None
                   ) -> MujocoPlant:  # fmt: skip
    """The MuJoCo body a scenario runs against: its ``plant_robot``, limits and onboard geometry (``robot``).

    On the kinematic model the body starts moving as the law commands at
    ``t = 0``, as the unicycle does (its state holds the pose only).
    """
    twist = None
    if scenario.model == "kinematic":
        y0, c0 = scenario.initial_state()
        u0, _ = scenario.controller()(0.0, y0, c0)
        twist = (float(u0[0]), float(u0[1]))
    return MujocoPlant(robot=scenario.plant_robot, model=scenario.model, details=details, limits=scenario.limits,
                       onboard=scenario.robot, initial_twist=twist, frames=frames)  # fmt: skip
