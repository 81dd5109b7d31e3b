"""Scenarios: a validated, immutable description of one run, read from TOML.

The format (every key documented in the README)::

    name = "paper-kinematic"
    model = "kinematic"          # or "dynamic"
    duration = 20.0              # s
    dt = 0.001                   # integration step, s
    sample_dt = 0.01             # output interval, s

    [trajectory]                 # desired axle centre, text in t
    x = "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"
    y = "-3e-4*t**3 + 9e-3*t**2"

    [poles]                      # PD-eigenvalues per axis
    x = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]

    [initial]
    x = -0.1
    y = 0.1
    theta = -0.5
    v = 0.05

Every rule is checked when the scenario is built, and a broken one raises
:class:`~varipole.ScenarioError` naming the key.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np
from numpy.typing import NDArray

from . import _toml
from ._errors import ScenarioError
from ._grid import TimeGrid, control_grid
from ._numbers import MAX_MAGNITUDE, describe, quoted, real
from ._toml import MAX_FILE_SIZE, MAX_NESTING, REQUIRED  # noqa: F401  (MAX_*: documented here)
from .controllers import Controller
from .disturbances import KEYS as DISTURBANCE_KEYS
from .disturbances import Disturbance, disturbance_from_table, disturbed_plant
from .estimator import EstimatorSettings, estimator_from_table
from .hardware import ControlSettings, Hardware, Limits, SensorNoise
from .models import Plant, RobotParams
from .poles import ExpressionPoles, LimitAwarePoles, PoleScale, PoleSchedule
from .registry import MODELS as _REGISTRY
from .registry import model_named
from .spectral import gains_from_spectrum
from .trajectories import ExpressionTrajectory, Trajectory, WaypointTrajectory

__all__ = ["Scenario", "load", "from_dict", "trajectory_from_table", "builtin_names", "builtin", "MODELS"]

#: The models a scenario may name, with the order of their error equation (see :data:`varipole.registry.MODELS`).
MODELS = MappingProxyType({name: m.order for name, m in _REGISTRY.items()})

_TOP_KEYS = {"name", "description", "model", "plant", "duration", "dt", "sample_dt", "trajectory", "poles",
             "initial", "robot", "metrics", "control", "sensors", "limits", "estimator"}  # fmt: skip
#: Values of the top-level ``plant`` key: the model the law was derived from
#: (with the ``[plant]`` table's parameters), or a MuJoCo body.
PLANT_KINDS = ("model", "mujoco")
_INITIAL_DEFAULTS = {"a": 0.0, "omega": 0.0}
#: Points per second of run (at least 201) at which trajectories and poles are
#: checked for finiteness, conjugate symmetry and distinctness when loaded.
CHECK_RATE = 20.0
#: Most points of that check grid, whatever the duration (a long run is checked more sparsely).
MAX_CHECK_POINTS = 200_001
#: Longest ``description``, characters; other strings (but ``name``) are bounded by
#: :data:`~varipole.expressions.MAX_LENGTH`.
MAX_DESCRIPTION = 10_000
#: The rule of ``name`` (it becomes a folder name): 1-100 ASCII letters, digits,
#: ``-``, ``_`` and ``.``, not starting with ``.``.
NAME_RULE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")


@dataclass(frozen=True)
class Scenario:
    """One run: model, trajectory, poles, initial state, robot, time grid.

    Build it with :func:`load`, :func:`from_dict` or :func:`builtin`; they
    validate every field.

    Attributes
    ----------
    name, description : str
    model : {"kinematic", "dynamic"}
    duration, dt, sample_dt : float
        Run length, integration step and output interval, s.
    trajectory : Trajectory
    poles_x, poles_y : PoleSchedule
    initial : mapping of str to float
        ``x, y, theta, v`` (and ``a, omega`` for the dynamic model).
    robot : RobotParams
        The robot the controller believes in (dynamic law; wheel geometry
        for wheel-speed limits).
    plant_robot : RobotParams
        The robot simulated: ``robot`` overridden by the ``[plant]`` table
        (model mismatch).
    plant_kind : {"model", "mujoco"}
        What is simulated: the paper's model, or a MuJoCo body.
    control : ControlSettings
        Control rate, measurement delay, low-speed policy.
    sensors : SensorNoise
        Measurement noise and its seed.
    limits : Limits
        Actuator limits.
    report_times : tuple of float
        Times at which the summary reports the error.
    settle_time : float
        The summary's "after transient" metrics use samples ``t >= settle_time``.
    integral : bool
        Integral action (``[poles] integral``, :mod:`varipole.integral`):
        the poles then list ``order + 1`` PD-eigenvalues per axis.
    disturbance : Disturbance
        Unmodelled forces on the model plant (``[plant]`` drag, rolling
        resistance, torque bias, slope; :mod:`varipole.disturbances`).
    estimator : EstimatorSettings or None
        A flat-output Kalman filter between the sensors and the law
        (``[estimator]``, :mod:`varipole.estimator`).
    disturbance_observer : float or None
        ``[poles] disturbance_observer``, rad/s: the double pole ``λ`` of the
        disturbance observer of the law with integral action
        (:mod:`varipole.integral`; 0 turns it off); ``None``:
        :data:`varipole.integral.OBSERVER_BANDWIDTH`.
    source : mapping
        The table the scenario was read from, for the record.
    """

    name: str
    model: str
    duration: float
    dt: float
    sample_dt: float
    trajectory: Trajectory
    poles_x: PoleSchedule
    poles_y: PoleSchedule
    initial: Mapping[str, float]
    robot: RobotParams = RobotParams()
    plant_robot: RobotParams = RobotParams()
    plant_kind: str = "model"
    control: ControlSettings = ControlSettings()
    sensors: SensorNoise = SensorNoise()
    limits: Limits = Limits()
    description: str = ""
    report_times: tuple[float, ...] = ()
    settle_time: float = 0.0
    integral: bool = False
    disturbance: Disturbance = Disturbance()
    estimator: EstimatorSettings | None = None
    disturbance_observer: float | None = None
    source: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __repr__(self) -> str:
        from ._reprs import scenario_repr

        return scenario_repr(self)

    def _repr_html_(self) -> str:
        """Jupyter's view: model, grid, trajectory, poles, initial state, robot and limits as a table."""
        from ._reprs import scenario_html

        return scenario_html(self)

    @property
    def order(self) -> int:
        """Order of the error equation per axis (2 kinematic, 3 dynamic)."""
        return _REGISTRY[self.model].order

    @property
    def grid(self) -> TimeGrid:
        """The run's time grid (steps, samples, control periods), checked when the scenario was made."""
        return TimeGrid(self.duration, self.dt, self.sample_dt, self.control.period)

    @property
    def hardware(self) -> Hardware:
        """The control settings, sensors, limits and the controller's robot, as one bundle."""
        return Hardware(self.control, self.sensors, self.limits, self.robot)

    def plant(self) -> Plant:
        """The simulated robot (under its :attr:`disturbance`, if any)."""
        if self.disturbance.active:
            return disturbed_plant(self.model, self.plant_robot, self.disturbance)
        return _REGISTRY[self.model].plant(self.plant_robot)

    def controller(self) -> Controller:
        """The paper's law for this model (with integral action if :attr:`integral`, a filter if :attr:`estimator`)."""
        v_min = 0.0 if self.control.low_speed == "none" else self.control.v_min
        if self.integral:
            from .integral import integral_controller

            observer = {} if self.disturbance_observer is None else {"observer": self.disturbance_observer}
            ctrl = integral_controller(self.model, self.trajectory, self.poles_x, self.poles_y, robot=self.robot,
                                       v_min=v_min, **observer)  # fmt: skip
        else:
            ctrl = _REGISTRY[self.model].controller(self.trajectory, self.poles_x, self.poles_y, robot=self.robot,
                                                   v_min=v_min)  # fmt: skip
        if self.estimator is not None:
            ctrl.estimator = self.flat_kalman()
        return ctrl

    def flat_kalman(self):
        """A fresh :class:`~varipole.estimator.FlatKalman` of :attr:`estimator`'s settings."""
        from .estimator import FlatKalman

        assert self.estimator is not None
        sigma = self.estimator.measurement_noise or max(self.sensors.x, self.sensors.y)
        speed = self.estimator.speed_noise or (self.sensors.v if self.model == "dynamic" else None)
        return FlatKalman(self.model, self.estimator, sigma=sigma, speed_sigma=speed)

    def on_model(self) -> "Scenario":
        """The same scenario on the model the law was derived from (``plant_kind = "model"``)."""
        return replace(self, plant_kind="model")

    def initial_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(y0, c0)``: the plant's and the controller's initial state (integrators at 0, observer on ``y0``)."""
        y0, c0 = _REGISTRY[self.model].initial_state(self.initial)
        if not self.integral:
            return y0, c0
        from .integral import integral_state

        return y0, integral_state(self.model, y0, c0)

    def simulate(self, **options: Any):
        """Run the scenario on its plant.

        ``options`` go to :func:`varipole.simulation.simulate`, or, with
        ``plant = "mujoco"``, to :func:`varipole.mujoco_plant.simulate_mujoco`.
        """
        if self.plant_kind == "mujoco":
            from .mujoco_plant import simulate_mujoco

            return simulate_mujoco(self, **options)
        from .simulation import simulate

        y0, c0 = self.initial_state()
        return simulate(
            self.plant(), self.controller(), y0, c0,
            duration=self.duration, dt=self.dt, sample_dt=self.sample_dt, hardware=self.hardware, **options,
        )  # fmt: skip


# --- reading --------------------------------------------------------------------


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    folder = resources.files("varipole") / "builtin_scenarios"
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def builtin(name: str) -> Scenario:
    """A built-in scenario by name (see :func:`builtin_names`)."""
    names = builtin_names()
    if name not in names:
        raise ScenarioError("scenario", f"no built-in scenario {quoted(name)}; the built-ins are {', '.join(names)}; "
                            "or give a file as a path ending in .toml (or containing a /).")  # fmt: skip
    data = (resources.files("varipole") / "builtin_scenarios" / f"{name}.toml").read_bytes()
    return from_dict(_toml.parse(_toml.decode(data, name), name))


def load(spec: str | Path) -> Scenario:
    """A scenario from a built-in name or a path to a ``.toml`` file.

    ``spec`` is read as a path when it is a :class:`~pathlib.Path`, contains
    a path separator or ends in ``.toml``; otherwise it names a built-in (so
    a file or folder of that name in the current folder does not hide it).
    The file must be a regular file of at most :data:`MAX_FILE_SIZE` bytes of
    UTF-8 text (a leading byte-order mark is allowed).
    """
    text = str(spec)
    separators = {os.sep, "/"} | ({os.altsep} if os.altsep else set())
    if not isinstance(spec, Path) and not text.endswith(".toml") and not separators & set(text):
        return builtin(text)
    data = _toml.parse(_toml.decode(_toml.read_file(text), repr(text)), repr(text))
    return from_dict(data, base=Path(text).parent)


def _expression_text(value: Any, name: str) -> str:
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise ScenarioError(name, f"must be an expression in t (a string) or a number; got {describe(value)}.")
    if not isinstance(value, str):
        if not math.isfinite(value):
            raise ScenarioError(name, f"must be finite; got {value!r}.")
        return repr(float(value))
    return value


def _poles(table: Mapping[str, Any], axis: str, order: int, model: str, integral: bool = False) -> list[str]:
    name = f"poles.{axis}"
    value = table[axis]
    if not isinstance(value, list):
        raise ScenarioError(name, f"must be a list of {order} PD-eigenvalues; got {describe(value)}.")
    if integral and len(value) not in (order, order + 1):
        raise ScenarioError(name, f"must list {order + 1} PD-eigenvalues for the {model} model with integral action "
                            f"(or {order}, and the default extra one); got {len(value)}.")  # fmt: skip
    if not integral and len(value) != order:
        raise ScenarioError(name, f"must list {order} PD-eigenvalues for the {model} model; got {len(value)}.")
    texts = [_expression_text(v, f"{name}[{i}]") for i, v in enumerate(value)]
    if integral and len(texts) == order:
        from .integral import default_integral_pole

        texts.append(default_integral_pole(texts))
    return texts


def _check_grid(sc_duration: float) -> NDArray[np.float64]:
    """``CHECK_RATE`` points per second of run, at least 201 and at most ``MAX_CHECK_POINTS``."""
    return np.linspace(0.0, sc_duration, int(min(max(201, CHECK_RATE * sc_duration + 1), MAX_CHECK_POINTS)))


def _check_finite(values: NDArray, t: NDArray, name: str, what: str, *, high: float | None = None) -> None:
    """Raise naming the first time where ``values`` is not finite (or, with ``high``, exceeds it in magnitude)."""
    rows = values.reshape(t.shape[0], -1)
    for bad, rule in ((~np.isfinite(rows), "is not finite"), (np.abs(rows) > (np.inf if high is None else high), "")):
        if bad.any():
            i = np.nonzero(bad.any(axis=1))[0][0]
            rule = rule or f"is {np.abs(rows[i]).max():.3g} in magnitude, more than {high:g}"
            raise ScenarioError(name, f"{what} {rule} at t = {t[i]:g} s.")


def _monic(roots: NDArray[np.complex128]) -> NDArray[np.complex128]:
    """Coefficients of ``prod_k (z - roots[i, k])`` for every row ``i``, highest power first (``np.poly`` per row)."""
    coeffs = np.zeros((roots.shape[0], roots.shape[1] + 1), dtype=complex)
    coeffs[:, 0] = 1.0
    for k in range(roots.shape[1]):
        coeffs[:, 1 : k + 2] -= roots[:, k : k + 1] * coeffs[:, : k + 1]
    return coeffs


def _check_poles(poles: PoleSchedule, t: NDArray, name: str) -> None:
    rho = poles.derivatives(t, poles.n)
    for k in range(poles.n):
        _check_finite(rho[:, k], t, f"{name}[{k}]", "this PD-eigenvalue or one of its derivatives")
    coeffs = _monic(rho[:, :, 0])  # real iff closed under conjugation
    scale = np.maximum(np.abs(coeffs).max(axis=1), 1.0)
    bad = np.abs(coeffs.imag).max(axis=1) > 1e-9 * scale
    if bad.any():
        raise ScenarioError(
            name,
            f"the PD-eigenvalues must be real or in complex-conjugate pairs; at t = {t[bad][0]:g} s they are "
            + ", ".join(f"{z:.4g}" for z in rho[np.argmax(bad), :, 0])
            + ".",
        )
    gains_from_spectrum(rho, t=t, field=name)  # raises SingularityError naming the time


def from_dict(data: Mapping[str, Any], *, base: Path | None = None) -> Scenario:
    """Validate a scenario table (as read from TOML) and build the scenario.

    ``base`` is the folder relative file names in the table are taken from
    (the scenario file's; default: the current folder).

    Raises
    ------
    ScenarioError
        The first broken rule, naming its key.
    SingularityError
        The PD-eigenvalues of an axis coincide at some time (named).
    """
    if not isinstance(data, Mapping):
        raise ScenarioError("scenario", f"must be a table; got {describe(data)}.")
    _toml.check_keys(data, _TOP_KEYS, "")
    name = _toml.string(data, "name")
    if not NAME_RULE.fullmatch(name):
        raise ScenarioError("name", "must be 1-100 characters of ASCII letters, digits, '-', '_' and '.', not "
                            f"starting with '.' (it names the output folder); got {quoted(name)}.")  # fmt: skip
    description = _toml.string(data, "description", default="", max_length=MAX_DESCRIPTION)
    model = model_named(_toml.string(data, "model")).name
    order = MODELS[model]
    duration = _toml.number(data, "duration", "", positive=True)
    dt = _toml.number(data, "dt", "", 1e-3, positive=True)
    sample_dt = _toml.number(data, "sample_dt", "", 1e-2, positive=True)
    TimeGrid(duration, dt, sample_dt)

    # every key is read and checked first; only then are trajectory and poles evaluated on the check grid
    trajectory_t = _toml.table(data, "trajectory")
    poles_t = _toml.table(data, "poles")
    _toml.check_keys(poles_t, ("x", "y", "adaptive", "integral", "max_bandwidth", "disturbance_observer"), "poles")
    integral = poles_t.get("integral", False)
    if not isinstance(integral, bool):
        raise ScenarioError("poles.integral", f"must be true or false; got {describe(integral)}.")
    observer = None
    if "disturbance_observer" in poles_t:
        if not integral:
            raise ScenarioError("poles.disturbance_observer", "belongs to the law with integral action: it needs "
                                "`integral = true`.")  # fmt: skip
        observer = real(poles_t["disturbance_observer"], "poles.disturbance_observer", nonnegative=True,
                        high=MAX_MAGNITUDE)  # fmt: skip
    if "x" not in poles_t:
        raise ScenarioError("poles.x", f"is missing (a list of {order} PD-eigenvalues is required).")
    px_texts = _poles(poles_t, "x", order, model, integral)
    poles_x: PoleSchedule = ExpressionPoles(px_texts, field="poles.x")
    if "y" in poles_t:
        poles_y: PoleSchedule = ExpressionPoles(_poles(poles_t, "y", order, model, integral), field="poles.y")
    else:
        poles_y = poles_x
    if "max_bandwidth" in poles_t:  # bounded pole growth (varipole.bandwidth)
        from .bandwidth import BoundedPoles

        bound = _toml.number(poles_t, "max_bandwidth", "poles", positive=True)
        same = poles_y is poles_x
        poles_x = BoundedPoles(poles_x, bound)
        poles_y = poles_x if same else BoundedPoles(poles_y, bound)
    checked = [(poles_x, "poles.x")] + ([(poles_y, "poles.y")] if poles_y is not poles_x else [])
    adaptive_t = poles_t.get("adaptive")
    if adaptive_t is not None:
        if not isinstance(adaptive_t, dict):
            raise ScenarioError("poles.adaptive", f"must be a table; got {describe(adaptive_t)}.")
        _toml.check_keys(adaptive_t, ("min_scale", "bandwidth", "margin"), "poles.adaptive")
        scale = PoleScale(**{k: _toml.number(adaptive_t, k, "poles.adaptive", d) for k, d in
                             (("min_scale", 0.2), ("bandwidth", 4.0), ("margin", 0.9))})  # fmt: skip
        same = poles_y is poles_x
        poles_x = LimitAwarePoles(poles_x, scale)
        poles_y = poles_x if same else LimitAwarePoles(poles_y, scale)

    init_t = _toml.table(data, "initial")
    keys = _REGISTRY[model].initial_keys
    _toml.check_keys(init_t, keys, "initial")
    initial = {k: _toml.number(init_t, k, "initial", _INITIAL_DEFAULTS.get(k, REQUIRED)) for k in keys}

    robot_t = _toml.table(data, "robot", required=False)
    _toml.check_keys(robot_t, tuple(RobotParams.__dataclass_fields__), "robot")
    robot = RobotParams(**{k: _toml.number(robot_t, k, "robot", getattr(RobotParams, k)) for k in
                           RobotParams.__dataclass_fields__})  # fmt: skip

    # `plant = "mujoco"`, or a [plant] table of robot parameters (model mismatch) with an optional `kind`
    as_table = isinstance(data.get("plant"), dict)
    plant_t = data["plant"] if as_table else {}
    _toml.check_keys(plant_t, ("kind", *RobotParams.__dataclass_fields__, *DISTURBANCE_KEYS), "plant")
    if as_table:
        plant_kind = _toml.string(plant_t, "kind", "plant", default="model")
    else:
        plant_kind = _toml.string(data, "plant", default="model")
    if plant_kind not in PLANT_KINDS:
        key = "plant.kind" if as_table else "plant"
        raise ScenarioError(key, f"must be one of {', '.join(map(repr, PLANT_KINDS))}; got {quoted(plant_kind)}.")
    try:
        plant_robot = RobotParams(**{k: _toml.number(plant_t, k, "plant", getattr(robot, k)) for k in
                                     RobotParams.__dataclass_fields__})  # fmt: skip
    except ScenarioError as exc:
        raise ScenarioError(exc.field.replace("robot.", "plant.", 1), exc.message) from None
    disturbance = disturbance_from_table(plant_t, model)
    if disturbance.active and plant_kind != "model":
        key = next(k for k in DISTURBANCE_KEYS if k in plant_t)
        raise ScenarioError(f"plant.{key}", "applies to the model plants only (the MuJoCo body has its own physics).")

    control = _settings(data, "control", ControlSettings, {"rate": "number", "delay": "int", "low_speed": "str",
                                                           "v_min": "number", "time_scaling": "bool",
                                                           "hold": "str"})  # fmt: skip
    sensors = _settings(data, "sensors", SensorNoise, {k: "number" for k in ("x", "y", "theta", "v", "omega")}
                        | {"seed": "int"})  # fmt: skip
    if model == "kinematic" and (sensors.v or sensors.omega):
        raise ScenarioError("sensors.v" if sensors.v else "sensors.omega",
                            "applies to the dynamic model only (the kinematic plant's state is the pose).")  # fmt: skip
    limits = _settings(data, "limits", Limits, {k: "number" for k in Limits.__dataclass_fields__})
    if model == "kinematic" and limits.wheel_torque is not None:
        raise ScenarioError("limits.wheel_torque", "applies to the dynamic model only (the kinematic plant takes speeds).")
    control_grid(control.period, dt)
    if adaptive_t is not None and not limits.active:
        raise ScenarioError("poles.adaptive", "adapts the poles to actuator limits: it needs a [limits] table.")
    if control.delay and control.period is not None and control.delay * control.period >= duration:
        raise ScenarioError("control.delay", f"must be shorter than the run ({duration:g} s); got "
                            f"{control.delay} samples = {control.delay * control.period:g} s.")  # fmt: skip

    # a path is timed within the limits and the robot: read after them
    trajectory = trajectory_from_table(trajectory_t, base=base, limits=limits, robot=robot)
    _warn_late_end(trajectory, duration)
    if control.time_scaling:
        trajectory = _time_scaled(trajectory, limits, adaptive_t is not None)
    estimator = estimator_from_table(data.get("estimator"))
    if estimator is not None:
        if not Hardware(control, sensors, limits, robot).sampled:
            raise ScenarioError("estimator", "filters the measurements of a digital controller: it needs a sampled "
                                "loop ([control] rate, [sensors] or [limits]).")  # fmt: skip
        if estimator.measurement_noise is None and not max(sensors.x, sensors.y) > 0:
            raise ScenarioError("estimator.measurement_noise", "is needed when [sensors] x and y are 0 (its default).")

    metrics_t = _toml.table(data, "metrics", required=False)
    _toml.check_keys(metrics_t, ("times", "settle_time"), "metrics")
    settle = _toml.number(metrics_t, "settle_time", "metrics", duration / 2)
    if not 0 <= settle <= duration:
        raise ScenarioError("metrics.settle_time", f"must lie in [0, duration = {duration:g}]; got {settle:g}.")
    default_times = sorted({round(duration * q / sample_dt) * sample_dt for q in (0.25, 0.5, 0.75, 1.0)})
    times = metrics_t.get("times", default_times)
    if not isinstance(times, list):
        raise ScenarioError("metrics.times", f"must be a list of times; got {describe(times)}.")
    report = tuple(_report_time(v, i, duration, sample_dt) for i, v in enumerate(times))

    grid = _check_grid(duration)
    flag = trajectory.flag(grid, order + 1)
    for i, axis in enumerate("xy"):
        _check_finite(flag[..., i], grid, f"trajectory.{axis}", f"the trajectory or one of its first {order} derivatives",
                      high=MAX_MAGNITUDE)  # fmt: skip
    for poles, key in checked:
        _check_poles(poles, grid, key)

    return Scenario(
        name=name,
        model=model,
        duration=duration,
        dt=dt,
        sample_dt=sample_dt,
        trajectory=trajectory,
        poles_x=poles_x,
        poles_y=poles_y,
        initial=MappingProxyType(initial),
        robot=robot,
        plant_robot=plant_robot,
        plant_kind=plant_kind,
        control=control,
        sensors=sensors,
        limits=limits,
        description=description,
        report_times=report,
        settle_time=settle,
        integral=integral,
        disturbance=disturbance,
        estimator=estimator,
        disturbance_observer=observer,
        source=MappingProxyType(dict(data)),
    )


def _time_scaled(trajectory: Trajectory, limits: Limits, adaptive: bool) -> Trajectory:
    """``[control] time_scaling = true``: the trajectory on a clock that slows under saturation."""
    if not limits.active:
        raise ScenarioError("control.time_scaling", "slows the reference when a command exceeds a limit: it needs "
                            "a [limits] table.")  # fmt: skip
    if adaptive:
        raise ScenarioError("control.time_scaling", "and limit-aware poles ([poles.adaptive]) both answer the "
                            "limits; choose one.")  # fmt: skip
    from .paths._scaling import TimeScaledTrajectory

    return TimeScaledTrajectory(trajectory)


def _warn_late_end(trajectory: Trajectory, duration: float) -> None:
    """One warning when a trajectory with an end (waypoints, a path, a plan) ends after the run: it would be cut."""
    end = getattr(trajectory, "end_time", None)
    if end is None or end <= duration * (1 + 1e-9):
        return
    import warnings

    from ._errors import VaripoleWarning

    scale = getattr(trajectory, "time_scale", 1.0)
    why = f" (its times stretched {scale:.4g} times by max_speed / max_acceleration)" if scale != 1.0 else ""
    warnings.warn(f"`trajectory`: ends at t = {end:.6g} s{why}, after `duration` = {duration:g} s: the run stops "
                  f"{end - duration:.4g} s before the end of the trajectory; set `duration` to at least {end:.6g} "
                  "s to run all of it.", VaripoleWarning, stacklevel=3)  # fmt: skip


def trajectory_from_table(
    table: Mapping[str, Any], *, base: Path | None = None, limits: Limits | None = None,
    robot: RobotParams | None = None,
) -> Trajectory:  # fmt: skip
    """A validated trajectory from a ``[trajectory]`` table.

    ``type`` is ``"expression"`` (``x``, ``y`` in ``t``), ``"waypoints"``,
    ``"bag"`` (a ROS 2 bag), ``"samples"`` (a timed plan, rows ``t, x, y``)
    or ``"path"`` (a geometric path timed within ``limits`` for ``robot``;
    see :mod:`varipole.paths`). ``base`` is the folder relative ``file``
    names are taken from.
    """
    kind = _toml.string(table, "type", "trajectory", default="expression")
    if kind in ("samples", "path"):
        from . import paths

        if kind == "samples":
            return paths.trajectory_from_samples_table(table, base=base)
        return paths.trajectory_from_path_table(table, base=base, limits=limits, robot=robot)
    if kind == "expression":
        _toml.check_keys(table, ("type", "x", "y"), "trajectory")
        texts = []
        for axis in ("x", "y"):
            if axis not in table:
                raise ScenarioError(f"trajectory.{axis}", "is missing (an expression in t is required).")
            texts.append(_expression_text(table[axis], f"trajectory.{axis}"))
        return ExpressionTrajectory(*texts)
    if kind == "bag":  # a ROS 2 bag's Odometry or Path topic (needs the ros extra)
        from .ros.trajectory import trajectory_from_bag

        return trajectory_from_bag(table)
    if kind != "waypoints":
        raise ScenarioError("trajectory.type", "must be 'expression', 'waypoints', 'samples', 'path' or 'bag'; "
                            f"got {quoted(kind)}.")  # fmt: skip
    _toml.check_keys(table, ("type", "points", "stops", "max_speed", "max_acceleration"), "trajectory")
    rows = _toml.number_rows(table, "points", "trajectory", 3, "[t, x, y] waypoints", "[t, x, y]")
    stops = table.get("stops", [])
    if not isinstance(stops, list):
        raise ScenarioError("trajectory.stops", f"must be a list of waypoint times; got {describe(stops)}.")
    stops = [_toml.number({"trajectory.stops": v}, "trajectory.stops", "") for v in stops]
    max_speed, max_acceleration = (_toml.number(table, k, "trajectory", None, positive=True) if k in table else None
                                   for k in ("max_speed", "max_acceleration"))  # fmt: skip
    arr = np.array(rows)
    return WaypointTrajectory(arr[:, 0], arr[:, 1:], stops=stops, max_speed=max_speed,
                              max_acceleration=max_acceleration)  # fmt: skip


def _settings(data: Mapping[str, Any], key: str, cls: type, kinds: Mapping[str, str]) -> Any:
    """Build a settings dataclass from an optional table, checking key names and types."""
    table = _toml.table(data, key, required=False)
    _toml.check_keys(table, tuple(kinds), key)
    values: dict[str, Any] = {}
    for k, kind in kinds.items():
        if k not in table:
            continue
        v = table[k]
        ok = {
            "number": not isinstance(v, bool) and isinstance(v, (int, float)),
            "int": not isinstance(v, bool) and isinstance(v, int),
            "str": isinstance(v, str),
            "bool": isinstance(v, bool),
        }[kind]
        if not ok:
            want = {"number": "a number", "int": "a whole number", "str": "a string", "bool": "true or false"}[kind]
            raise ScenarioError(f"{key}.{k}", f"must be {want}; got {describe(v)}.")
        if kind == "str":
            _toml.string(table, k, key)  # bounded length
        if kind == "number" and not math.isfinite(v):
            raise ScenarioError(f"{key}.{k}", f"must be finite; got {v!r}.")
        values[k] = float(v) if kind == "number" else v
    return cls(**values)


def _report_time(value: Any, i: int, duration: float, sample_dt: float) -> float:
    name = f"metrics.times[{i}]"
    t = _toml.number({name: value}, name, "")
    k = round(t / sample_dt)
    if not 0 <= t <= duration or abs(k * sample_dt - t) > 1e-9 * max(1.0, t):
        raise ScenarioError(name, f"must be a sample time in [0, {duration:g}] (a multiple of sample_dt); got {t:g}.")
    return k * sample_dt
