"""What the comparison suite runs, as data: the paths, the conditions, the controllers and their tuning."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._errors import ScenarioError, VaripoleError
from .._kernels import heading, unicycle_rhs
from ..baselines import (
    POLE_RULES,
    Bandwidth,
    LQRWeights,
    MPCSettings,
    NMPCController,
    baseline_suite,
    nominal_speed,
    reference_motion,
)
from ..controllers import Controller
from ..hardware import ControlSettings, Limits, SensorNoise
from ..models import KinematicPlant, Plant, RobotParams
from ..registry import MODELS as _REGISTRY
from ..scenarios import Scenario, from_dict, trajectory_from_table

Array = NDArray[np.float64]

#: Rate of the digital loop of every condition but ``ideal``, Hz.
CONTROL_RATE = 50.0
#: Rate of the NMPC in every condition (one nonlinear program per sample), Hz.
MPC_RATE = 20.0
#: What every sampled loop of the suite holds over a period (``[control] hold``): the law at the sample, the
#: classical zero-order-hold emulation the baselines were designed for, so that the suite compares laws, not
#: holds (the default ``auto`` would predict to the midpoint for the model plants, and run the NMPC's program
#: three times a sample).
SUITE_HOLD = "sample"
#: Seed of the sensor noise: every controller of a condition sees the same noise sequence.
NOISE_SEED = 2026
#: Duration of the paper's run, over which its pole schedule grows, s.
PAPER_DURATION = 20.0
#: Growth of the paper's PD-eigenvalues, 1/s: ``ρ = -(1 + g t)(1 ∓ i)``, ``-2 - g t``.
PAPER_GROWTH = 0.25
#: The models; each runs its own laws on its own plant.
MODELS = tuple(_REGISTRY)
#: Controller keys, per model, in table order; ``nmpc`` only with ``with_mpc``; ``time-scaling`` (the
#: variable-poles law with ``[control] time_scaling``) only when asked for by name.
CONTROLLERS = {
    "kinematic": ("variable-poles", "integral", "flat-kalman", "flat-kalman-bounded", "time-scaling", "constant-poles",
                  "kanayama", "ltv-lqr", "nmpc"),
    "dynamic": ("variable-poles", "integral", "flat-kalman", "flat-kalman-bounded", "time-scaling", "constant-poles",
                "fierro-lewis", "ltv-lqr", "nmpc"),
}  # fmt: skip
#: Controllers of :data:`CONTROLLERS` run only when named (``nmpc`` also with ``with_mpc``), besides :data:`VARIANTS`.
ON_REQUEST = ("nmpc", "time-scaling")
#: Variants of the variable-pole law (issue 17), run when named in ``controllers`` (not by default), untuned:
#: ``[poles] integral = true`` (default extra eigenvalue); the flat-output Kalman filter (noise levels those
#: of :data:`NOISE`, in every sampled condition; the ``ideal`` condition has no measurements to filter);
#: the same with ``[poles] max_bandwidth =`` :data:`VARIANT_BANDWIDTH`.
VARIANTS = ("integral", "flat-kalman", "flat-kalman-bounded")
#: ``max_bandwidth`` of the ``flat-kalman-bounded`` variant, rad/s.
VARIANT_BANDWIDTH = 6.0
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
    def from_scenario(cls, scenario: Scenario, source: str, models: Sequence[str] = MODELS) -> SuiteTrajectory:
        """Take a scenario's trajectory, duration, time grid, initial state and robot.

        Its poles, ``[control]``, ``[sensors]``, ``[limits]`` and ``[plant]``
        are not used: the suite's controllers and conditions are. The path is
        checked here, by tuning every baseline to it on each of ``models`` by
        every rule and building every condition, so that a path the suite
        cannot run is refused before any run starts.

        Raises
        ------
        ScenarioError
            ``dt``: the control periods ``1/50`` and ``1/20`` s are not whole
            multiples of it; ``trajectory``: the suite's controllers or
            conditions cannot be built for it (the reason in the message).
        """
        for rate in (CONTROL_RATE, MPC_RATE):
            steps = 1.0 / (rate * scenario.dt)
            if abs(steps - round(steps)) > 1e-9 * steps:
                raise ScenarioError(
                    "dt", f"of {source!r} must divide the control periods 1/{CONTROL_RATE:g} and 1/{MPC_RATE:g} s; "
                    f"got {scenario.dt:g} s."
                )  # fmt: skip
        traj = cls(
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
        for model in models:
            for rule in POLE_RULES:
                try:
                    with np.errstate(all="ignore"):  # overflows end in a check's error, named below
                        base = from_dict(traj.table(model))
                        tuning(base, rule)
                        for cond in CONDITIONS:
                            cond.tables(traj, base)
                except (VaripoleError, ArithmeticError) as exc:
                    if isinstance(exc, ScenarioError):
                        reason = f"its {exc}" if exc.field else str(exc)
                    else:
                        reason = f"a gain is out of the float range ({type(exc).__name__})"
                    raise ScenarioError("trajectory", f"the suite cannot build its controllers for this path on the "
                                        f"{model} model (rule {rule!r}): {reason.rstrip('.')}.") from None  # fmt: skip
        return traj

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
            out["control"] = {"rate": self.rate, "hold": SUITE_HOLD}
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
class _MiscalibratedUnicycle(Plant):
    """The unicycle whose wheels are ``scale`` times larger than believed: it moves at ``scale·(v, ω)``.

    A :class:`~varipole.models.Plant` of the kinematic model without a component kernel (the engines compile
    the built-in kernels, which know nothing of ``scale``): its :meth:`rhs` runs on arrays.
    """

    scale: float = 1.0
    model = "kinematic"
    state_names = KinematicPlant.state_names
    input_names = KinematicPlant.input_names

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
    base: Scenario, suite: Mapping[str, Controller], key: str, limits: Mapping[str, float] | None
) -> Controller:
    """Controller ``key`` of ``suite`` (:func:`~varipole.baselines.baseline_suite` of ``base``).

    The NMPC is tuned as the suite's LTV-LQR, and knows the actuator limits
    as a box on its inputs: ``|tau| <=`` the torque limit (dynamic);
    ``|v| <= r ω_max`` and ``|ω| <= r ω_max / b`` around the wheel-speed
    limit (kinematic).
    """
    if key in VARIANTS:
        return variant_controller(base, key)
    if key == "time-scaling":  # the scenario's law on a clock that slows under saturation
        from ..paths._scaling import TimeScaledTrajectory

        return replace(base, trajectory=TimeScaledTrajectory(base.trajectory)).controller()
    if key != "nmpc":
        return suite[key]
    band = _bandwidth(base, suite["constant-poles"])
    bounds = None
    if limits:
        if base.model == "dynamic":
            bounds = (limits["wheel_torque"],) * 2
        else:
            rim = base.robot.wheel_radius * limits["wheel_speed"]
            bounds = (rim, rim / base.robot.half_track)
    settings = MPCSettings(LQRWeights.matched(base.model, band), rate=MPC_RATE, max_input=bounds)
    return NMPCController(base.trajectory, settings, params=base.robot)


def variant_controller(base: Scenario, key: str) -> Controller:
    """The variable-pole law of ``base`` with the changes of variant ``key`` (one of :data:`VARIANTS`)."""
    table = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in base.source.items()}
    poles = table["poles"]
    if key == "integral":
        poles["integral"] = True
    else:
        table["control"] = {"rate": CONTROL_RATE, "hold": SUITE_HOLD}  # the filter needs a sampled loop; the condition's settings win
        speed = {"speed_noise": NOISE["v"]} if base.model == "dynamic" else {}
        table["estimator"] = {"kind": "flat-kalman", "measurement_noise": NOISE["x"], **speed}
        if key == "flat-kalman-bounded":
            poles["max_bandwidth"] = VARIANT_BANDWIDTH
    return from_dict(table).controller()


def tuning(base: Scenario, rule: str) -> dict[str, Any]:
    """The tuning of every baseline for a nominal scenario and rule, for the record."""
    suite = baseline_suite(base, rule=rule)
    const = suite["constant-poles"]
    band = _bandwidth(base, const)
    out: dict[str, Any] = {
        "bandwidth": {"frequency": band.frequency, "speed": band.speed, "inner": band.inner},
        "constant_poles": [[z.real, z.imag] for z in const.poles_x.coeffs[:, 0]],  # type: ignore[attr-defined]
    }
    for key, ctrl in suite.items():
        if hasattr(ctrl, "gains"):
            out[key] = asdict(ctrl.gains)
        elif hasattr(ctrl, "weights"):
            out[key] = asdict(ctrl.weights)
    out["nmpc"] = {"rate": MPC_RATE, "horizon": MPCSettings.horizon, "substeps": MPCSettings.substeps,
                   "weights": "those of ltv-lqr", "terminal": "the LQR's Riccati matrix"}  # fmt: skip
    return out
