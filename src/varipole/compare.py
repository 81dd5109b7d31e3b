"""The comparison suite behind ``varipole compare``: variable poles against the classic controllers.

Everything the suite runs is data:

* :data:`SUITE_TRAJECTORIES`, four desired paths (:class:`SuiteTrajectory`);
  a scenario TOML adds more (:meth:`SuiteTrajectory.from_scenario`);
* :data:`CONDITIONS`, six worlds (:class:`Condition`): the paper's ideal one
  and the 50 Hz digital loop with one real-robot effect added at a time;
* the controllers of :func:`varipole.baselines.baseline_suite`, tuned by its
  rules (``initial`` and ``mean``), the paper's law and, on request, the
  NMPC (:data:`CONTROLLERS`);

on both models. :func:`run_suite` runs every combination (in worker
processes) and returns one :class:`RunResult` per run with the metrics of
:func:`settle_time`, :func:`error_after`, :func:`effort` and
:func:`step_times`; :func:`write_compare` writes ``compare.csv``,
``compare.md`` and ``compare.json`` into a folder atomically. The metric
definitions are those of the README section "Comparison with classic
controllers".
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import __version__
from ._errors import ScenarioError, VaripoleError
from ._kernels import heading, unicycle_rhs
from ._outdir import OutputFolder
from .baselines import (
    POLE_RULES,
    Bandwidth,
    LQRWeights,
    MPCSettings,
    NMPCController,
    baseline_suite,
    nominal_speed,
    reference_motion,
)
from .controllers import Controller, ControlLoop
from .export import atomic_folder, json_ready
from .hardware import ControlSettings, Limits, SensorNoise
from .models import KinematicPlant, Plant, RobotParams
from .scenarios import Scenario, from_dict, trajectory_from_table
from .simulation import SimulationResult, simulate

__all__ = [
    "SETTLE_TOLERANCE",
    "CONTROL_RATE",
    "MPC_RATE",
    "NOISE_SEED",
    "MODELS",
    "CONTROLLERS",
    "SuiteTrajectory",
    "SUITE_TRAJECTORIES",
    "Condition",
    "CONDITIONS",
    "RunResult",
    "Suite",
    "settle_time",
    "error_after",
    "effort",
    "peak_effort",
    "step_times",
    "paper_poles",
    "suite_limits",
    "tuning",
    "select",
    "run_suite",
    "METRICS",
    "CSV_COLUMNS",
    "csv_text",
    "markdown",
    "write_compare",
]

Array = NDArray[np.float64]

#: A run has settled when the distance ``|(e1, e2)|`` stays below this until the end, m.
SETTLE_TOLERANCE = 0.01
#: Rate of the digital loop of every condition but ``ideal``, Hz.
CONTROL_RATE = 50.0
#: Rate of the NMPC in every condition (one nonlinear program per sample), Hz.
MPC_RATE = 20.0
#: Seed of the sensor noise: every controller of a condition sees the same noise sequence.
NOISE_SEED = 2026
#: Duration of the paper's run, over which its pole schedule grows, s.
PAPER_DURATION = 20.0
#: Growth of the paper's PD-eigenvalues, 1/s: ``ρ = -(1 + g t)(1 ∓ i)``, ``-2 - g t``.
PAPER_GROWTH = 0.25
#: Runs of ``--quick`` stop after this many seconds (the controllers stay those of the whole run).
QUICK_DURATION = 1.5
#: ``ControlLoop.step`` calls before timing starts (first-call caches).
WARMUP_STEPS = 5
#: Consecutive control samples, from the start of the run, whose ``ControlLoop.step`` is timed.
TIMING_STEPS = 200
#: The "late" window: the last half of a run (the "after settling" metrics' window if it never settles).
LATE_FRACTION = 0.5
#: The models; each runs its own laws on its own plant.
MODELS = ("kinematic", "dynamic")
#: Controller keys, per model, in table order; ``nmpc`` only with ``with_mpc``.
CONTROLLERS = {
    "kinematic": ("variable-poles", "constant-poles", "kanayama", "ltv-lqr", "nmpc"),
    "dynamic": ("variable-poles", "constant-poles", "fierro-lewis", "ltv-lqr", "nmpc"),
}
#: Initial error of the nominal conditions, as in the paper: 0.1 m behind and 0.1 m
#: left of the desired start, heading 0.5 rad clockwise of it, a third of its speed.
NOMINAL_START = {"along": -0.1, "across": 0.1, "heading": -0.5, "speed": 1.0 / 3.0}
#: Initial error of ``large-error``: 1 m left of the desired start, facing the path.
LARGE_START = {"along": 0.0, "across": 1.0, "heading": -math.pi / 2, "speed": 1.0 / 3.0}
#: Sensor noise of ``noise`` (standard deviations, SI); ``v`` and ``omega`` for the dynamic model only.
NOISE = {"x": 0.002, "y": 0.002, "theta": 0.005, "v": 0.005, "omega": 0.01}
#: Actuator limits of ``limits`` for the default robot (10 kg, r = 5 cm); see :func:`suite_limits`.
LIMITS = {"wheel_torque": 0.2, "wheel_speed": 8.0, "linear_acceleration": 0.5, "angular_acceleration": 3.0}
#: Headroom of every limit over the reference's own demand (:func:`suite_limits`).
LIMIT_HEADROOM = 1.2
#: Model mismatch of ``mismatch``: the plant's parameters are this factor times the believed ones.
MISMATCH = 1.2
#: ... which parameters, per model (the unicycle has only its wheels' radius, through the commanded speeds).
MISMATCHED = {"kinematic": ("wheel_radius",), "dynamic": ("mass", "inertia", "com_offset")}


# --- the metrics ------------------------------------------------------------------------------


def settle_time(t: ArrayLike, distance: ArrayLike, tolerance: float = SETTLE_TOLERANCE) -> float:
    """The first sample time after which ``distance`` stays below ``tolerance`` until the end.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times, increasing.
    distance : array_like, shape (T,)
        ``|(e1, e2)|`` at those times.
    tolerance : float

    Returns
    -------
    float
        ``t[k]`` for the smallest ``k`` with ``distance[k:] < tolerance``;
        ``inf`` if the last sample is not below it (never settled).
    """
    t, d = np.asarray(t, dtype=float), np.asarray(distance, dtype=float)
    outside = np.flatnonzero(~(d < tolerance))  # NaN counts as outside
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    return math.inf if last == t.size - 1 else float(t[last + 1])


def error_after(t: ArrayLike, distance: ArrayLike, start: float) -> tuple[float, float]:
    """RMS and peak of ``distance`` over the samples ``t >= start``.

    Parameters
    ----------
    t, distance : array_like, shape (T,)
    start : float
        Usually the settling time; if the run never settled, the start of
        its last :data:`LATE_FRACTION`.

    Returns
    -------
    (float, float)
        ``sqrt(mean(d²))`` and ``max(d)`` over those samples, m.
    """
    t, d = np.asarray(t, dtype=float), np.asarray(distance, dtype=float)
    window = d[t >= start - 1e-12]
    if window.size == 0:
        raise ScenarioError("start", f"must not exceed the last sample time {t[-1]:g}; got {start:g}.")
    return float(np.sqrt(np.mean(window**2))), float(window.max())


def effort(t: ArrayLike, u: ArrayLike) -> float:
    """The control effort per second, ``(1/T) ∫ u·u dt``.

    Each sample's input is held to the next sample (the rectangle rule; exact
    for the zero-order hold of the sampled runs when the control period is a
    multiple of the sample interval).

    Parameters
    ----------
    t : array_like, shape (T,)
    u : array_like, shape (T, m)
        Plant input: ``(v, ω)`` (kinematic) or ``(tau_r, tau_l)`` (dynamic).

    Returns
    -------
    float
        In the inputs' units squared: m²/s² + rad²/s², or N² m².
    """
    t, u = np.asarray(t, dtype=float), np.asarray(u, dtype=float)
    power = np.sum(u**2, axis=-1)
    return float(np.sum(power[:-1] * np.diff(t)) / (t[-1] - t[0]))


def peak_effort(u: ArrayLike) -> float:
    """The largest instantaneous effort ``max_t u·u``, in the units of :func:`effort`."""
    return float(np.max(np.sum(np.asarray(u, dtype=float) ** 2, axis=-1)))


def step_times(controller: Controller, c0: ArrayLike, t: ArrayLike, y: ArrayLike) -> Array:
    """Wall time of each :meth:`ControlLoop.step` on recorded states, µs.

    The controller runs as it would on a robot: one
    :class:`~varipole.controllers.ControlLoop`, called once per control
    sample with the state recorded at that time. :data:`WARMUP_STEPS` calls
    on a separate loop go first.

    Parameters
    ----------
    controller : Controller
    c0 : array_like, shape (n_state,)
    t : array_like, shape (K,)
        Control sample times.
    y : array_like, shape (K, n_plant_state)
        The plant state at those times.

    Returns
    -------
    ndarray, shape (K,)
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    warm = ControlLoop(controller, c0, t0=float(t[0]))
    for k in range(min(WARMUP_STEPS, t.size)):
        warm.step(float(t[k]), y[k])
    loop = ControlLoop(controller, c0, t0=float(t[0]))
    out = np.empty(t.size)
    clock = time.perf_counter_ns
    for k in range(t.size):
        start = clock()
        loop.step(float(t[k]), y[k])
        out[k] = clock() - start
    return out / 1e3


def _kernel_times(controller: Controller, c0: Array, t: Array, y: Array) -> Array | None:
    """Wall time of the numba-compiled law called from Python on precomputed reference rows, µs.

    ``None`` without a kernel or without numba.
    """
    if controller.kernel is None:
        return None
    try:
        law = controller.compiled_law(y.shape[-1])
    except ScenarioError:  # no numba
        return None
    rows = np.ascontiguousarray(controller.reference(t))
    c = np.ascontiguousarray(c0, dtype=float)
    y = np.ascontiguousarray(y, dtype=float)
    law(rows[0], y[0], c)  # compile or load from the disk cache
    out = np.empty(t.size)
    clock = time.perf_counter_ns
    for k in range(t.size):
        start = clock()
        law(rows[k], y[k], c)
        out[k] = clock() - start
    return out / 1e3


# --- trajectories ------------------------------------------------------------------------------


def paper_poles(model: str, duration: float = PAPER_DURATION) -> list[str]:
    """The paper's PD-eigenvalues as scenario text, their growth stretched over ``duration``.

    ``-(1 + g t)(1 ∓ i)`` (and ``-2 - g t`` for the dynamic model) with
    ``g = 0.25 · 20 / duration``: every run starts and ends with the paper's
    poles; a 20 s run has exactly the paper's schedule.
    """
    g = repr(PAPER_GROWTH * PAPER_DURATION / duration)
    pair = [f"-(1 + {g}*t) + (1 + {g}*t)*I", f"-(1 + {g}*t) - (1 + {g}*t)*I"]
    return pair + [f"-2 - {g}*t"] if model == "dynamic" else pair


def _start_pose(trajectory_table: Mapping[str, Any], duration: float, offset: Mapping[str, float]) -> dict[str, float]:
    """The initial state ``offset`` from the desired start, in the path's frame (see :data:`NOMINAL_START`).

    The path's frame at the start is the desired heading ``θ_r(0)``; a path
    that starts at rest has none, and the direction of its first 1 % of the
    run stands in for it.
    """
    traj = trajectory_from_table(trajectory_table)
    x, y, theta, v = reference_motion(traj, 0.0)[:4]
    if not v > 0:
        dx, dy = traj(0.01 * duration) - traj(0.0)
        theta = math.atan2(dy, dx)
    c, s = math.cos(theta), math.sin(theta)
    return {
        "x": float(x + c * offset["along"] - s * offset["across"]),
        "y": float(y + s * offset["along"] + c * offset["across"]),
        "theta": float(theta + offset["heading"]),
        "v": float(v * offset["speed"]),
    }


@dataclass(frozen=True)
class SuiteTrajectory:
    """A desired path of the suite, with its run length and initial state.

    Parameters
    ----------
    name, description : str
    trajectory : mapping
        The scenario ``[trajectory]`` table (expressions or waypoints).
    duration : float
        Run length, s.
    initial : mapping or None
        ``x, y, theta, v`` (and optionally ``a, omega``); ``None``: the
        paper's initial error :data:`NOMINAL_START` from the desired start.
    robot : mapping
        The scenario ``[robot]`` table (default robot if empty).
    dt, sample_dt : float
        Integration step and output interval, s.
    source : str
        Where it came from: ``"suite"`` or the TOML path.
    """

    name: str
    description: str
    trajectory: Mapping[str, Any]
    duration: float = PAPER_DURATION
    initial: Mapping[str, float] | None = None
    robot: Mapping[str, float] = field(default_factory=dict)
    dt: float = 1e-3
    sample_dt: float = 1e-2
    source: str = "suite"

    @classmethod
    def from_scenario(cls, scenario: Scenario, source: str) -> SuiteTrajectory:
        """Take a scenario's trajectory, duration, time grid, initial state and robot.

        Its poles, ``[control]``, ``[sensors]``, ``[limits]`` and ``[plant]``
        are not used: the suite's controllers and conditions are.

        Raises
        ------
        ScenarioError
            The control periods ``1/50`` and ``1/20`` s are not whole multiples of its ``dt``.
        """
        for rate in (CONTROL_RATE, MPC_RATE):
            steps = 1.0 / (rate * scenario.dt)
            if abs(steps - round(steps)) > 1e-9 * steps:
                raise ScenarioError(
                    "dt", f"of {source!r} must divide the control periods 1/{CONTROL_RATE:g} and 1/{MPC_RATE:g} s; "
                    f"got {scenario.dt:g} s."
                )  # fmt: skip
        return cls(
            name=scenario.name,
            description=scenario.description or f"from {source}",
            trajectory=dict(scenario.source["trajectory"]),
            duration=scenario.duration,
            initial=dict(scenario.initial),
            robot=asdict(scenario.robot),
            dt=scenario.dt,
            sample_dt=scenario.sample_dt,
            source=source,
        )

    def initial_state(self, model: str, offset: Mapping[str, float] | None = None) -> dict[str, float]:
        """The ``[initial]`` table for ``model``: given, or ``offset`` from the desired start."""
        if offset is not None or self.initial is None:
            state = _start_pose(self.trajectory, self.duration, offset or NOMINAL_START)
        else:
            state = {k: float(self.initial[k]) for k in ("x", "y", "theta", "v")}
        if model == "dynamic":
            given = self.initial if (offset is None and self.initial is not None) else {}
            state.update(a=float(given.get("a", 0.0)), omega=float(given.get("omega", 0.0)))
        return state

    def table(self, model: str) -> dict[str, Any]:
        """The scenario table (input of :func:`~varipole.scenarios.from_dict`) of the nominal run."""
        return {
            "name": self.name,
            "description": self.description,
            "model": model,
            "duration": self.duration,
            "dt": self.dt,
            "sample_dt": self.sample_dt,
            "trajectory": dict(self.trajectory),
            "poles": {"x": paper_poles(model, self.duration)},
            "initial": self.initial_state(model),
            "robot": dict(self.robot),
        }


#: The suite's paths: 20 s each (the paper's run), speeds 0.09-0.3 m/s, never stopping.
SUITE_TRAJECTORIES: tuple[SuiteTrajectory, ...] = (
    SuiteTrajectory("paper-s", "the paper's S-curve (METHOD §5), 0.09-0.15 m/s",
                    {"x": "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "y": "-3e-4*t**3 + 9e-3*t**2"}),
    SuiteTrajectory("circle", "circle of radius 0.6 m at 0.2 m/s, one lap",
                    {"x": "0.6*sin(t/3)", "y": "0.6 - 0.6*cos(t/3)"}),
    SuiteTrajectory("figure-eight", "figure-eight 1.2 m x 0.6 m, one loop, 0.13-0.27 m/s, |omega| <= 1 rad/s",
                    {"x": "0.6*sin(pi*t/10)", "y": "0.3*sin(pi*t/5)"}),
    SuiteTrajectory("lissajous", "Lissajous 3:2, 0.9 m x 1.3 m, half its period, 0.09-0.29 m/s, |omega| <= 1.3 rad/s",
                    {"x": "0.45*sin(3*pi*t/20)", "y": "0.65*sin(pi*t/10)"}),
)  # fmt: skip


# --- conditions --------------------------------------------------------------------------------


def suite_limits(scenario: Scenario) -> dict[str, float]:
    """The ``[limits]`` table of the ``limits`` condition for a scenario's robot and trajectory.

    Each limit is the larger of :data:`LIMITS` (torque scaled by ``m r``, wheel
    speed by ``1/r`` from the default :class:`~varipole.models.RobotParams`) and :data:`LIMIT_HEADROOM`
    times the reference's own peak demand over the run, so the limits bind in
    the transient while the reference stays feasible. The kinematic model has
    no torque limit.
    """
    robot, t = scenario.robot, np.linspace(0.0, scenario.duration, 4001)
    motion = reference_motion(scenario.trajectory, t)
    v, w, a, alpha = motion[:, 3], motion[:, 4], motion[:, 5], motion[:, 6]
    b, r = robot.half_track, robot.wheel_radius
    tau = robot.torques(v, w, np.stack([a, alpha], axis=-1))
    demand = {
        "wheel_torque": np.abs(tau).max(),
        "wheel_speed": np.maximum(np.abs(v + b * w), np.abs(v - b * w)).max() / r,
        "linear_acceleration": np.abs(a).max(),
        "angular_acceleration": np.abs(alpha).max(),
    }
    default = RobotParams()
    scale = {"wheel_torque": robot.mass * r / (default.mass * default.wheel_radius),
             "wheel_speed": default.wheel_radius / r,
             "linear_acceleration": 1.0, "angular_acceleration": 1.0}  # fmt: skip
    keys = [k for k in LIMITS if scenario.model == "dynamic" or k != "wheel_torque"]
    return {k: float(max(LIMITS[k] * scale[k], LIMIT_HEADROOM * demand[k])) for k in keys}


@dataclass(frozen=True)
class Condition:
    """One world the controllers run in: the nominal run with one effect added.

    Parameters
    ----------
    name, description : str
    rate : float or None
        Control rate, Hz; ``None`` evaluates the law continuously (the NMPC
        always runs at :data:`MPC_RATE`).
    noise : bool
        Sensor noise :data:`NOISE`, seed :data:`NOISE_SEED` (or the suite's).
    limits : bool
        Actuator limits :func:`suite_limits`.
    mismatch : bool
        The plant's :data:`MISMATCHED` parameters are :data:`MISMATCH` times
        those the controllers believe.
    large_error : bool
        Start :data:`LARGE_START` instead of :data:`NOMINAL_START`.
    """

    name: str
    description: str
    rate: float | None = CONTROL_RATE
    noise: bool = False
    limits: bool = False
    mismatch: bool = False
    large_error: bool = False

    def tables(self, traj: SuiteTrajectory, base: Scenario, *, seed: int = NOISE_SEED) -> dict[str, dict[str, Any]]:
        """What this condition changes in the nominal scenario ``base`` of ``traj``, as scenario tables.

        Keys among ``control``, ``sensors``, ``limits``, ``plant`` (the
        robot simulated, where it differs) and ``initial``, in the format of
        the README's "Scenario format".
        """
        model = base.model
        out: dict[str, dict[str, Any]] = {}
        if self.rate is not None:
            out["control"] = {"rate": self.rate}
        if self.noise:
            keys = ("x", "y", "theta") + (("v", "omega") if model == "dynamic" else ())
            out["sensors"] = {"seed": seed, **{k: NOISE[k] for k in keys}}
        if self.limits:
            out["limits"] = suite_limits(base)
        if self.mismatch:
            out["plant"] = {k: MISMATCH * getattr(base.robot, k) for k in MISMATCHED[model]}
        if self.large_error:
            out["initial"] = traj.initial_state(model, LARGE_START)
        return out

    def apply(self, traj: SuiteTrajectory, base: Scenario, *, seed: int = NOISE_SEED) -> Scenario:
        """The scenario of this condition: ``base`` with :meth:`tables` applied."""
        t = self.tables(traj, base, seed=seed)
        return replace(
            base,
            control=ControlSettings(**t.get("control", {})),
            sensors=SensorNoise(**t.get("sensors", {})),
            limits=Limits(**t.get("limits", {})),
            plant_robot=replace(base.robot, **t.get("plant", {})),
            initial=MappingProxyType(t.get("initial", dict(base.initial))),
        )


#: The conditions, in table order.
CONDITIONS: tuple[Condition, ...] = (
    Condition("ideal", "the paper's world: continuous control, exact model, exact measurements", rate=None),
    Condition("50hz", "digital control at 50 Hz, zero-order hold"),
    Condition("noise", "50 Hz, sensor noise 2 mm, 5 mrad (dynamic: + 5 mm/s, 10 mrad/s)", noise=True),
    Condition("limits", "50 Hz, wheel torque (dynamic), wheel speed and acceleration limits", limits=True),
    Condition("mismatch", "50 Hz, plant 20 % heavier and with more inertia, its centre of mass 20 % further "
              "ahead (dynamic); wheels 20 % larger (kinematic)", mismatch=True),  # fmt: skip
    Condition("large-error", "50 Hz, start 1 m left of the path, facing it (heading off by pi/2)", large_error=True),
)


@dataclass(frozen=True)
class _MiscalibratedUnicycle(KinematicPlant):
    """The unicycle whose wheels are ``scale`` times larger than believed: it moves at ``scale·(v, ω)``."""

    scale: float = 1.0
    kernel = None

    def rhs(self, y: Array, u: Array) -> Array:
        # asarray: the sampled loop hands a plant without a kernel tuples when it drives one robot
        y, u = np.asarray(y, dtype=float), self.scale * np.asarray(u, dtype=float)
        yc = (y[..., 0], y[..., 1], y[..., 2])
        return np.stack(unicycle_rhs(None, yc, (u[..., 0], u[..., 1]), heading(yc)), axis=-1)


def _plant(scenario: Scenario) -> Plant:
    """The simulated robot of a condition's scenario (the unicycle's mismatch is its wheels')."""
    if scenario.model == "kinematic" and scenario.plant_robot != scenario.robot:
        return _MiscalibratedUnicycle(scale=scenario.plant_robot.wheel_radius / scenario.robot.wheel_radius)
    return scenario.plant()


# --- controllers -------------------------------------------------------------------------------


def _bandwidth(base: Scenario, constant: Controller) -> Bandwidth:
    """The bandwidth the baselines of ``baseline_suite`` are tuned to (its rule, repeated for the NMPC)."""
    return Bandwidth.of(constant.poles_x, nominal_speed(base.trajectory, 0.0, base.duration))  # type: ignore[attr-defined]


def _controller(
    base: Scenario, suite: Mapping[str, tuple[Controller, Array]], key: str, limits: Mapping[str, float] | None
) -> tuple[Controller, Array]:
    """Controller ``key`` of ``suite`` (:func:`~varipole.baselines.baseline_suite` of ``base``), with its ``c0``.

    The NMPC is tuned as the suite's LTV-LQR, and knows the actuator limits
    as a box on its inputs: ``|tau| <=`` the torque limit (dynamic);
    ``|v| <= r ω_max`` and ``|ω| <= r ω_max / b`` around the wheel-speed
    limit (kinematic).
    """
    if key != "nmpc":
        return suite[key]
    band = _bandwidth(base, suite["constant-poles"][0])
    bounds = None
    if limits:
        if base.model == "dynamic":
            bounds = (limits["wheel_torque"],) * 2
        else:
            rim = base.robot.wheel_radius * limits["wheel_speed"]
            bounds = (rim, rim / base.robot.half_track)
    settings = MPCSettings(LQRWeights.matched(base.model, band), rate=MPC_RATE, max_input=bounds)
    return NMPCController(base.trajectory, settings, params=base.robot), np.zeros(0)


def tuning(base: Scenario, rule: str) -> dict[str, Any]:
    """The tuning of every baseline for a nominal scenario and rule, for the record."""
    suite = baseline_suite(base, rule=rule)
    const = suite["constant-poles"][0]
    band = _bandwidth(base, const)
    out: dict[str, Any] = {
        "bandwidth": {"frequency": band.frequency, "speed": band.speed, "inner": band.inner},
        "constant_poles": [[z.real, z.imag] for z in const.poles_x.coeffs[:, 0]],  # type: ignore[attr-defined]
    }
    for key, (ctrl, _) in suite.items():
        if hasattr(ctrl, "gains"):
            out[key] = asdict(ctrl.gains)  # type: ignore[attr-defined]
        elif hasattr(ctrl, "weights"):
            out[key] = asdict(ctrl.weights)  # type: ignore[attr-defined]
    out["nmpc"] = {"rate": MPC_RATE, "horizon": MPCSettings.horizon, "substeps": MPCSettings.substeps,
                   "weights": "those of ltv-lqr", "terminal": "the LQR's Riccati matrix"}  # fmt: skip
    return out


# --- one run ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunResult:
    """The metrics of one run: a trajectory, a model, a condition, a controller.

    Attributes
    ----------
    trajectory, model, condition, controller : str
    rule : str
        The tuning rule of a baseline (``"initial"``, ``"mean"``); ``""`` for
        the variable-pole law, which has none.
    status : str
        ``"ok"``, or the error that stopped the run (its metrics are NaN).
    duration : float
        Simulated time, s.
    control_rate : float or None
        Hz; ``None``: continuous.
    settle_time : float
        :func:`settle_time`, s; ``inf`` if it never settled.
    rms_after, peak_after : float
        :func:`error_after` from the settling time (or over the last
        :data:`LATE_FRACTION` if it never settled), m.
    rms_late : float
        RMS distance over the last :data:`LATE_FRACTION` of the run, m.
    rms_run, final_error : float
        RMS distance over the whole run, and the distance at its end, m.
    effort, peak_effort : float
        :func:`effort` and :func:`peak_effort` of the plant input.
    peak_v, peak_omega, peak_tau_r, peak_tau_l : float
        Largest magnitude of each plant input (m/s, rad/s or N m; NaN for the
        other model's inputs).
    saturated_fraction : float
        Fraction of control samples whose command exceeded a limit.
    peak_limit_ratio : float
        Largest command/limit ratio (0 without limits).
    step_us_median, step_us_p99 : float
        :func:`step_times`: median and 99th percentile, µs.
    kernel_us_median : float
        Median time of the numba-compiled law called from Python on
        precomputed reference rows (NaN without a kernel or numba), µs.
    seed : int or None
        Seed of the sensor noise.
    wall_time : float
        Seconds spent simulating.
    t, distance : ndarray, shape (T,)
        Sample times and ``|(e1, e2)|``, for the figures.
    """

    trajectory: str
    model: str
    condition: str
    controller: str
    rule: str
    status: str
    duration: float
    control_rate: float | None
    settle_time: float
    rms_after: float
    peak_after: float
    rms_late: float
    rms_run: float
    final_error: float
    effort: float
    peak_effort: float
    peak_v: float
    peak_omega: float
    peak_tau_r: float
    peak_tau_l: float
    saturated_fraction: float
    peak_limit_ratio: float
    step_us_median: float
    step_us_p99: float
    kernel_us_median: float
    seed: int | None
    wall_time: float
    t: Array = field(repr=False, compare=False, default_factory=lambda: np.zeros(0))
    distance: Array = field(repr=False, compare=False, default_factory=lambda: np.zeros(0))

    @property
    def label(self) -> str:
        """``controller`` or ``controller/rule``."""
        return f"{self.controller}/{self.rule}" if self.rule else self.controller

    @property
    def settled(self) -> bool:
        """Whether the run settled within :data:`SETTLE_TOLERANCE`."""
        return self.status == "ok" and math.isfinite(self.settle_time)

    @classmethod
    def measure(
        cls, result: SimulationResult, *, key: tuple[str, str, str, str, str], timing: Array, kernel: Array | None
    ) -> RunResult:
        """The metrics of a finished run (``key``: trajectory, model, condition, controller, rule)."""
        t = result.t
        d = np.hypot(result.signals["e1"], result.signals["e2"])
        settle = settle_time(t, d)
        late = t[0] + (1.0 - LATE_FRACTION) * (t[-1] - t[0])
        rms_after, peak_after = error_after(t, d, settle if math.isfinite(settle) else late)
        u = np.asarray(result.u)
        peaks = {name: float(np.abs(u[:, j]).max()) for j, name in enumerate(result.input_names)}
        info = result.info
        return cls(
            *key, status="ok", duration=float(t[-1] - t[0]),
            control_rate=1.0 / info["control_period"] if info.get("sampled") else None,
            settle_time=settle, rms_after=rms_after, peak_after=peak_after, rms_late=error_after(t, d, late)[0],
            rms_run=float(np.sqrt(np.mean(d**2))), final_error=float(d[-1]),
            effort=effort(t, u), peak_effort=peak_effort(u),
            **{f"peak_{n}": peaks.get(n, math.nan) for n in ("v", "omega", "tau_r", "tau_l")},
            saturated_fraction=float(info.get("saturated_fraction", 0.0)),
            peak_limit_ratio=float(info.get("peak_limit_ratio", 0.0)),
            step_us_median=float(np.median(timing)), step_us_p99=float(np.percentile(timing, 99)),
            kernel_us_median=float(np.median(kernel)) if kernel is not None else math.nan,
            seed=info.get("seed"), wall_time=result.wall_time, t=t, distance=d,
        )  # fmt: skip

    @classmethod
    def failed(cls, key: tuple[str, str, str, str, str], message: str, duration: float) -> RunResult:
        """A run that stopped with an error: every metric NaN."""
        given = {"status", "duration", "control_rate", "seed", "t", "distance"}
        metrics = {f.name: math.nan for f in fields(cls)[len(key):] if f.name not in given}
        return cls(*key, status=message, duration=duration, control_rate=None, seed=None, **metrics)


@dataclass(frozen=True)
class _Task:
    """The runs of one controller on one trajectory and model, under several conditions (one worker job)."""

    trajectory: SuiteTrajectory
    model: str
    controller: str
    rule: str
    conditions: tuple[Condition, ...]
    quick: bool
    seed: int


def _run_task(task: _Task) -> list[RunResult]:
    base = from_dict(task.trajectory.table(task.model))
    suite = baseline_suite(base, rule=task.rule or POLE_RULES[0])
    with np.errstate(all="ignore"):  # a diverging run ends in a SimulationError, recorded as such
        return [_run_one(task, base, suite, cond) for cond in task.conditions]


def _run_one(
    task: _Task, base: Scenario, suite: Mapping[str, tuple[Controller, Array]], cond: Condition
) -> RunResult:
    key = (task.trajectory.name, task.model, cond.name, task.controller, task.rule)
    duration = base.duration
    if task.quick and duration > QUICK_DURATION:
        duration = max(1, round(QUICK_DURATION / base.sample_dt)) * base.sample_dt
    try:
        sc = cond.apply(task.trajectory, base, seed=task.seed)
        limits = asdict(sc.limits) if sc.limits.active else None
        ctrl, c0 = _controller(base, suite, task.controller, limits)
        y0, c_flat = sc.initial_state()
        c0 = c_flat if ctrl.n_state else c0
        control, sample_dt = sc.control, sc.sample_dt
        if task.controller == "nmpc":
            control = replace(control, rate=MPC_RATE)
            period = 1.0 / MPC_RATE
            if abs(duration / period - round(duration / period)) < 1e-9 * duration / period:
                sample_dt = period  # each logged sample costs the NMPC a cold solve
        sampled = control.rate is not None or sc.sensors.active or sc.limits.active
        # under sampled control every kinematic controller starts from the same applied command (v(0), 0)
        u0 = np.array([sc.initial["v"], 0.0]) if sampled and sc.model == "kinematic" else None
        result = simulate(
            _plant(sc), ctrl, y0, c0, duration=duration, dt=sc.dt, sample_dt=sample_dt,
            control=control, sensors=sc.sensors, limits=sc.limits, geometry=sc.robot, u0=u0,
        )  # fmt: skip
        rate = control.rate or CONTROL_RATE
        stride = max(1, round(1.0 / (rate * sample_dt)))
        t_ctrl, y_ctrl = result.t[::stride][:TIMING_STEPS], result.y[::stride][:TIMING_STEPS]
        timing = step_times(ctrl, c0, t_ctrl, y_ctrl)
        kernel = _kernel_times(ctrl, c0, t_ctrl, y_ctrl)
        return RunResult.measure(result, key=key, timing=timing, kernel=kernel)
    except VaripoleError as exc:
        return RunResult.failed(key, f"failed: {exc}", duration)


# --- the suite ---------------------------------------------------------------------------------


def select(names: Sequence[str] | None, available: Sequence[str], option: str) -> tuple[str, ...]:
    """The requested names in ``available`` order (all when ``names`` is ``None``).

    Raises
    ------
    ScenarioError
        A name not in ``available``, or an empty selection, naming ``option``.
    """
    if names is None:
        return tuple(available)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise ScenarioError(option, f"must name some of {', '.join(available)}; got {unknown[0]!r}.")
    if not names:
        raise ScenarioError(option, "must name at least one.")
    return tuple(n for n in available if n in names)


@dataclass(frozen=True)
class Suite:
    """The runs of :func:`run_suite` and the settings that produced them.

    Attributes
    ----------
    runs : tuple of RunResult
        In the order trajectory, model, condition, controller, rule.
    settings : mapping
        What was run, with which seeds, tunings and versions (``compare.json``).
    """

    runs: tuple[RunResult, ...]
    settings: Mapping[str, Any]


def run_suite(
    *,
    trajectories: Sequence[SuiteTrajectory] = SUITE_TRAJECTORIES,
    conditions: Sequence[Condition] = CONDITIONS,
    models: Sequence[str] = MODELS,
    controllers: Sequence[str] | None = None,
    rules: Sequence[str] | None = None,
    with_mpc: bool = False,
    quick: bool = False,
    seed: int = NOISE_SEED,
    jobs: int = 1,
    progress: Callable[[int, int, str], None] | None = None,
) -> Suite:
    """Run every trajectory under every condition with every controller, on each model.

    Parameters
    ----------
    trajectories, conditions : sequence
        Default: :data:`SUITE_TRAJECTORIES`, :data:`CONDITIONS`.
    models : sequence of {"kinematic", "dynamic"}
    controllers : sequence of str, optional
        Keys of :data:`CONTROLLERS` (those of the other model are skipped);
        default all but ``nmpc``, plus ``nmpc`` with ``with_mpc``.
    rules : sequence of {"initial", "mean"}, optional
        Tuning rules of the baselines (each baseline runs once per rule);
        default both, ``("initial",)`` with ``quick``.
    with_mpc : bool
        Add the NMPC to the default controllers (about 10 s per run).
    quick : bool
        Stop each run after :data:`QUICK_DURATION` s (controllers unchanged)
        and tune by the ``initial`` rule only, unless ``rules`` are given.
    seed : int
        Seed of the sensor noise.
    jobs : int
        Worker processes (1: in this process).
    progress : callable, optional
        Called as ``progress(done, total, what)`` after each job.

    Returns
    -------
    Suite
    """
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError("seed", f"must be a whole number >= 0; got {seed!r}.")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ScenarioError("jobs", f"must be a whole number >= 1; got {jobs!r}.")
    names = [t.name for t in trajectories]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ScenarioError("trajectory", f"names must be unique; {dup!r} appears twice.")
    models = select(models, MODELS, "models")
    rules = select(rules, POLE_RULES, "rules") if rules is not None else (POLE_RULES[:1] if quick else POLE_RULES)
    known = tuple(dict.fromkeys(k for m in MODELS for k in CONTROLLERS[m]))
    wanted = set(select(controllers, known, "controllers") if controllers is not None else
                 (k for k in known if k != "nmpc" or with_mpc))  # fmt: skip
    tasks = []
    for traj in trajectories:
        for model in models:
            for key in CONTROLLERS[model]:
                if key in wanted:
                    for rule in ("",) if key == "variable-poles" else tuple(rules):
                        tasks.append(_Task(traj, model, key, rule, tuple(conditions), quick, seed))
    tasks.sort(key=lambda task: task.controller != "nmpc")  # the long jobs first
    start = time.perf_counter()
    done: list[list[RunResult]] = []

    def report(task: _Task) -> None:
        if progress is not None:
            progress(len(done), len(tasks), f"{task.trajectory.name} {task.model} "
                     f"{task.controller}{'/' + task.rule if task.rule else ''}")  # fmt: skip

    if jobs == 1:
        for task in tasks:
            done.append(_run_task(task))
            report(task)
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # fork where there is one: workers need no importable __main__ (scripts without a main guard work)
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context(method)) as pool:
            futures = {pool.submit(_run_task, task): task for task in tasks}
            try:
                for future in as_completed(futures):
                    done.append(future.result())
                    report(futures[future])
            except BaseException:  # a failure or a signal (SIGTERM): stop now, not after every queued run
                pool.shutdown(wait=True, cancel_futures=True)
                raise
    order = {(t.name, m, c.name, k, r): i for i, (t, m, c, k, r) in enumerate(
        (t, m, c, k, r) for t in trajectories for m in MODELS for c in conditions
        for k in CONTROLLERS[m] for r in ("",) + POLE_RULES)}  # fmt: skip
    runs = sorted((r for batch in done for r in batch),
                  key=lambda r: order[(r.trajectory, r.model, r.condition, r.controller, r.rule)])  # fmt: skip
    keys = sorted({t.controller for t in tasks})
    settings = _settings(trajectories, conditions, models, rules, keys, quick, seed, jobs, time.perf_counter() - start)
    return Suite(tuple(runs), settings)


def _settings(
    trajectories: Sequence[SuiteTrajectory],
    conditions: Sequence[Condition],
    models: Sequence[str],
    rules: Sequence[str],
    controllers: Sequence[str],
    quick: bool,
    seed: int,
    jobs: int,
    wall: float,
) -> dict[str, Any]:
    """``compare.json``: what was run, with which settings, seeds, tunings and versions."""
    tunings = {}
    condition_tables: dict[str, dict[str, Any]] = {c.name: {} for c in conditions}
    for traj in trajectories:
        for model in models:
            base = from_dict(traj.table(model))
            tunings[f"{traj.name}/{model}"] = {rule: tuning(base, rule) for rule in rules}
            for cond in conditions:
                tables = cond.tables(traj, base, seed=seed)
                condition_tables[cond.name][f"{traj.name}/{model}"] = {"initial": dict(base.initial), **tables}
    try:
        import numba

        numba_version: str | None = numba.__version__
    except ImportError:
        numba_version = None
    return {
        "varipole": __version__,
        "quick": quick,
        "run_duration_cap_s": QUICK_DURATION if quick else None,
        "seed": seed,
        "settle_tolerance_m": SETTLE_TOLERANCE,
        "late_fraction": LATE_FRACTION,
        "control_rate_hz": CONTROL_RATE,
        "mpc_rate_hz": MPC_RATE,
        "timing": {"warmup_steps": WARMUP_STEPS, "timed_steps": TIMING_STEPS},
        "metrics": METRICS,
        "controllers": list(controllers),
        "trajectories": [{**asdict(t), "scenario_tables": {m: t.table(m) for m in models}} for t in trajectories],
        "conditions": [{**asdict(c), "tables": condition_tables[c.name]} for c in conditions],
        "models": list(models),
        "rules": list(rules),
        "tuning": tunings,
        "jobs": jobs,
        "wall_time_s": wall,
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": os.cpu_count(), "numpy": np.__version__, "numba": numba_version},  # fmt: skip
    }


# --- outputs -----------------------------------------------------------------------------------

#: What each metric column of ``compare.csv`` means (also written to ``compare.json``).
METRICS = {
    "settle_time": "s; first sample time after which |(e1, e2)| stays below settle_tolerance_m until the end; "
                   "inf if never",
    "rms_after": "m; RMS of |(e1, e2)| from the settling time to the end (the last late_fraction if never settled)",
    "peak_after": "m; largest |(e1, e2)| over the same window",
    "rms_late": "m; RMS of |(e1, e2)| over the last late_fraction of the run",
    "rms_run": "m; RMS of |(e1, e2)| over the whole run",
    "final_error": "m; |(e1, e2)| at the end",
    "effort": "(1/T) ∫ u·u dt of the plant input u = (v, omega) [m²/s² + rad²/s²] or (tau_r, tau_l) [N² m²], "
              "rectangle rule on the output samples",
    "peak_effort": "max over the run of u·u, same units",
    "peak_v, peak_omega, peak_tau_r, peak_tau_l": "largest |u_i| of the plant input applied (m/s, rad/s, N m); "
                                                   "empty for the other model",
    "saturated_fraction": "fraction of control samples whose command exceeded a limit",
    "peak_limit_ratio": "largest command/limit ratio (0 without limits)",
    "step_us_median, step_us_p99": "µs; wall time of ControlLoop.step (reference + law, as on a robot) on the "
                                   "recorded states of the first timed_steps control samples, after warmup_steps",
    "kernel_us_median": "µs; the numba-compiled law called from Python on precomputed reference rows "
                        "(includes numba's call overhead); empty without a kernel or numba",
    "wall_time": "s; time spent simulating the run",
}  # fmt: skip

#: Columns of ``compare.csv``: the fields of :class:`RunResult` without the time series, and the label.
CSV_COLUMNS = ("label",) + tuple(f.name for f in fields(RunResult) if f.name not in ("t", "distance"))


def csv_text(runs: Iterable[RunResult]) -> str:
    """``compare.csv``: one row per run, :data:`CSV_COLUMNS`, numbers in full precision."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for run in runs:
        writer.writerow([_cell(getattr(run, c)) for c in CSV_COLUMNS])
    return buf.getvalue()


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "" if math.isnan(value) else "-inf")
    return str(value)


def _fmt(x: float, unit: float = 1.0, digits: int = 2) -> str:
    """A number for the tables: ``digits`` significant digits, ``-`` for NaN, ``never`` for inf."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if math.isinf(x):
        return "never"
    v = x / unit
    if v == 0:
        return "0"
    if 1e-2 <= abs(v) < 1e4:
        return f"{v:.{max(0, digits - 1 - math.floor(math.log10(abs(v))))}f}"
    return f"{v:.{digits - 1}e}"


def _median(values: Sequence[float]) -> float:
    """The median (``inf`` ranks last); NaN if empty."""
    return float(np.median(np.asarray(values, dtype=float))) if len(values) else math.nan


def _settle_cell(runs: Sequence[RunResult]) -> str:
    """Median settling time (a failed run counts as never settled), with ``n/N`` unless all settled."""
    n = sum(r.settled for r in runs)
    median = _fmt(_median([r.settle_time if r.settled else math.inf for r in runs]))
    return median if n == len(runs) else f"{median} ({n}/{len(runs)})"


def _metric_cell(runs: Sequence[RunResult], name: str, unit: float = 1.0, digits: int = 2) -> str:
    """Median of a metric over the finished runs, noting the failed ones."""
    ok = [getattr(r, name) for r in runs if r.status == "ok"]
    failed = len(runs) - len(ok)
    return _fmt(_median(ok), unit, digits) + (f" ({failed} failed)" if failed else "")


#: Columns of the headline table: (title, condition, metric, unit); ``settle`` is :func:`_settle_cell`.
HEADLINE = (
    ("settle s, ideal", "ideal", "settle", 1.0),
    ("settle s, limits", "limits", "settle", 1.0),
    ("settle s, mismatch", "mismatch", "settle", 1.0),
    ("settle s, large error", "large-error", "settle", 1.0),
    ("RMS late mm, ideal", "ideal", "rms_late", 1e-3),
    ("RMS late mm, 50 Hz", "50hz", "rms_late", 1e-3),
    ("RMS late mm, noise", "noise", "rms_late", 1e-3),
    ("RMS run mm, ideal", "ideal", "rms_run", 1e-3),
    ("peak effort, ideal", "ideal", "peak_effort", 1.0),
    ("peak effort, large error", "large-error", "peak_effort", 1.0),
    ("effort, noise", "noise", "effort", 1.0),
    ("saturated %, limits", "limits", "saturated_fraction", 1e-2),
)


def markdown(suite: Suite) -> str:
    """``compare.md``: the headline table, one table per metric and condition, and every run.

    Every cell of the summary tables is the median over the trajectories of
    one controller, model and condition.
    """
    runs = suite.runs
    conds = list(dict.fromkeys(r.condition for r in runs))
    groups: dict[tuple[str, str], dict[str, list[RunResult]]] = {}
    for r in runs:
        groups.setdefault((r.model, r.label), {}).setdefault(r.condition, []).append(r)
    trajs = list(dict.fromkeys(r.trajectory for r in runs))
    quick = f"; quick mode (runs cut at {QUICK_DURATION:g} s)" if suite.settings.get("quick") else ""
    lines = [
        "# varipole compare",
        "",
        (f"{len(runs)} runs: {len(trajs)} trajectories ({', '.join(trajs)}), {len(conds)} conditions "
         f"({', '.join(conds)}), {len(groups)} controller/model pairs{quick}."),
        "",
        ("Each cell is the median over the trajectories. Settling: to within "
         f"{SETTLE_TOLERANCE * 100:g} cm until the end, `never` where the median run never settled, "
         "`(n/N)` where not every run settled. Errors are distances |(e1, e2)|; \"late\" is the last "
         f"{LATE_FRACTION:.0%} of the run. Effort: (1/T)∫u·u dt, peak effort max u·u, with u = (v, ω) "
         "((m/s)² + (rad/s)²) or (τr, τl) ((N m)²)."),
        "",
    ]

    def row(model: str, label: str, cells: Iterable[str]) -> str:
        return f"| {model} | {label} | " + " | ".join(cells) + " |"

    def cell(rs: Sequence[RunResult], name: str, unit: float) -> str:
        return _settle_cell(rs) if name == "settle" else _metric_cell(rs, name, unit)

    heads = [h for h in HEADLINE if h[1] in conds]
    timing = ("`ControlLoop.step` µs, median / p99", "compiled law µs")
    lines.extend(["## Headline", "", row("model", "controller", [h[0] for h in heads] + list(timing)),
                  "|---|---|" + "---|" * (len(heads) + len(timing))])  # fmt: skip
    for (model, label), by_cond in groups.items():
        every = [r for rs in by_cond.values() for r in rs]
        cells = [cell(by_cond.get(c, []), name, unit) if c in by_cond else "" for _, c, name, unit in heads]
        cells += [f"{_metric_cell(every, 'step_us_median', digits=3)} / {_metric_cell(every, 'step_us_p99', digits=3)}",
                  _metric_cell(every, "kernel_us_median")]  # fmt: skip
        lines.append(row(model, label, cells))
    lines.append("")

    tables = (
        ("Settling time, s", "settle", 1.0),
        ("RMS error after settling, mm", "rms_after", 1e-3),
        ("Peak error after settling, mm", "peak_after", 1e-3),
        ("RMS error over the last half, mm", "rms_late", 1e-3),
        ("RMS error over the whole run, mm", "rms_run", 1e-3),
        ("Effort (1/T)∫u·u dt", "effort", 1.0),
        ("Peak effort max u·u", "peak_effort", 1.0),
        ("Saturated control samples, %", "saturated_fraction", 1e-2),
        ("Largest command/limit ratio", "peak_limit_ratio", 1.0),
    )
    lines.extend(["## By condition", ""])
    for title, name, unit in tables:
        lines.extend([f"### {title}", "", row("model", "controller", conds), "|---|---|" + "---|" * len(conds)])
        for (model, label), by_cond in groups.items():
            lines.append(row(model, label, [cell(by_cond[c], name, unit) if c in by_cond else "" for c in conds]))
        lines.append("")

    failed = [r for r in runs if r.status != "ok"]
    if failed:
        lines.extend(["## Failed runs", ""] + [f"* {r.trajectory}, {r.model}, {r.condition}, {r.label}: {r.status}"
                                               for r in failed] + [""])  # fmt: skip

    cols = ("trajectory", "model", "condition", "controller", "settle s", "RMS after mm", "peak after mm",
            "RMS late mm", "RMS run mm", "effort", "peak effort", "peak v", "peak ω", "peak τr", "peak τl",
            "sat. %", "step µs median / p99")  # fmt: skip
    lines.extend(["## Every run", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)])
    for r in runs:
        values = [_fmt(r.settle_time), _fmt(r.rms_after, 1e-3), _fmt(r.peak_after, 1e-3), _fmt(r.rms_late, 1e-3),
                  _fmt(r.rms_run, 1e-3), _fmt(r.effort), _fmt(r.peak_effort), _fmt(r.peak_v), _fmt(r.peak_omega),
                  _fmt(r.peak_tau_r), _fmt(r.peak_tau_l), _fmt(r.saturated_fraction, 1e-2),
                  f"{_fmt(r.step_us_median, digits=3)} / {_fmt(r.step_us_p99, digits=3)}"]  # fmt: skip
        lines.append("| " + " | ".join([r.trajectory, r.model, r.condition, r.label] + values) + " |")
    lines.append("")
    return "\n".join(lines)


def write_compare(
    out_dir: str | os.PathLike[str] | OutputFolder,
    suite: Suite,
    *,
    figures: Callable[[Path, Suite], None] | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Write ``compare.csv``, ``compare.md``, ``compare.json`` (and ``figures/``) into ``out_dir`` atomically.

    Everything goes to a temporary sibling folder, which replaces ``out_dir``
    as a whole only when every file is complete, and only if varipole wrote
    it (or ``overwrite``): see :func:`varipole.export.atomic_folder`.

    Parameters
    ----------
    out_dir : path-like or OutputFolder
    suite : Suite
    figures : callable, optional
        Called with the (temporary) ``figures`` folder and the suite to fill it.
    overwrite : bool
        Replace a non-empty folder varipole did not write, or changed since.

    Returns
    -------
    list of Path
        The files written, under ``out_dir``.
    """
    with atomic_folder(out_dir, overwrite=overwrite) as tmp:
        (tmp / "compare.csv").write_text(csv_text(suite.runs), encoding="utf-8")
        (tmp / "compare.md").write_text(markdown(suite), encoding="utf-8")
        (tmp / "compare.json").write_text(json.dumps(json_ready(suite.settings), indent=2, ensure_ascii=False) + "\n",
                                          encoding="utf-8")  # fmt: skip
        if figures is not None:
            (tmp / "figures").mkdir()
            figures(tmp / "figures", suite)
        written = sorted(p.relative_to(tmp) for p in tmp.rglob("*") if p.is_file())
    return [Path(out_dir) / p for p in written]
