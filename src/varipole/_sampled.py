"""Sampled-data closed loop: a digital controller with a zero-order hold.

The controller runs every control period ``T``: it reads a measurement
(delayed by whole samples, with seeded Gaussian noise), computes a command,
the actuators enforce the limits, the controller's internal state is synced
to what was applied (no wind-up), and the command is held while the plant
steps at ``dt``. The internal state integrates its rate over the period,
exactly as :class:`varipole.controllers.ControlLoop` does on a robot.

:func:`run_sampled` is the one loop; a plant enters it as a :class:`Stepper`
(the model plants as :class:`ModelStepper`, RK4 on their ODE; a MuJoCo body
as :class:`varipole.mujoco_plant.MujocoStepper`), and the run comes back as
a frozen :class:`SampledRecord` that builds its own signals.
"""

from __future__ import annotations

import contextlib
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ._diagnosis import nonfinite_cause
from ._errors import ScenarioError, SimulationError
from ._grid import TimeGrid
from ._kernels import heading
from ._rk4 import rk4_step
from .controllers import Controller
from .hardware import Hardware, SensorNoise, apply_limits
from .models import Plant

Array = NDArray[np.float64]

#: Passes of ``control.hold = "midpoint"``'s prediction (predictor, corrector): a third changes little.
MIDPOINT_PASSES = 2


class Stepper(ABC):
    """A plant as the sampled-data loop drives it: hold a command, take fixed steps, report the state.

    The model plants integrate their ODE (:class:`ModelStepper`); a MuJoCo
    body steps its physics (:mod:`varipole.mujoco_plant`). One small
    abstract method per job; :func:`run_sampled` drives it (and the ROS
    simulated robot, :mod:`varipole.ros.sim`, one period at a time).

    Attributes
    ----------
    batch : tuple of int
        Robots driven at once.
    state_names : tuple of str
        The true state :meth:`state` reports, in the controller's layout.
    record_names : tuple of str
        What :meth:`record` reports at output samples: the state first,
        then anything else the plant can tell (a body's wheel speeds, say).
    what : str
        Names the plant in messages ("the plant state").
    compiled : bool
        Whether the model's steps run in C (recorded as the run's ``backend``).
    """

    batch: tuple[int, ...]
    state_names: tuple[str, ...]
    record_names: tuple[str, ...]
    what: str = "the plant state"
    compiled: bool = False

    @abstractmethod
    def state(self) -> Array:
        """The true state now, shape ``batch + (n_state,)``."""

    @abstractmethod
    def hold(self, u: Array) -> None:
        """Apply the command ``u`` (shape ``batch + (n_input,)``) until the next call."""

    @abstractmethod
    def step(self, h: float) -> None:
        """Advance ``h`` seconds with the command held."""

    def record(self) -> Array:
        """What is logged at an output sample, shape ``batch + (len(record_names),)``; default the state."""
        return self.state()

    def diverged(self) -> bool:
        """Whether the plant failed in a way its state does not show (a physics engine's warnings)."""
        return False


class SteppedPlant(ABC):
    """A plant that only steps (a physics engine), not an ODE: :func:`varipole.simulate` runs it sampled.

    Subclasses set :attr:`state_names`, :attr:`input_names`, :attr:`model`
    and :attr:`method` and implement :meth:`stepper`.

    Attributes
    ----------
    model : {"kinematic", "dynamic"}
        The model whose controllers drive it (and whose limits apply).
    method : str
        What integrates it, recorded as ``result.method`` and ``info["backend"]``.
    """

    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    model: str
    method: str

    @property
    def n_state(self) -> int:
        """Length of the state vector."""
        return len(self.state_names)

    @abstractmethod
    def stepper(self, y0: Array, *, batch: tuple[int, ...], dt: float) -> Stepper:
        """A fresh :class:`Stepper` started at ``y0`` that steps ``dt`` at a time."""

    def extra_bytes(self, steps: int, dt: float) -> tuple[int, dict[str, int]]:
        """Memory beyond the loop's records: ``(bytes per output sample, {setting: bytes})``."""
        return 0, {}

    def info(self, stepper: Stepper) -> dict:
        """Entries of ``result.info`` after a run of ``stepper``."""
        return {}


class ModelStepper(Stepper):
    """An ODE plant under a held command, one :func:`~varipole._rk4.rk4_step` per step.

    A plant whose kernel the C extension holds steps in C, one robot or a
    batch (the same step, :func:`varipole._cbackend.hold_stepper`), unless
    ``compiled`` is false; else one robot with a component kernel steps
    tuples of Python floats (the fastest Python path); otherwise the stacked
    arrays ``(..., n)``. :attr:`compiled` says whether C steps it.
    """

    def __init__(self, plant: Plant, y0: Array, batch: tuple[int, ...], *, compiled: bool = True) -> None:
        self.batch, self.state_names, self.record_names = batch, plant.state_names, plant.state_names
        in_c = None
        if compiled and plant.kernel is not None:
            from . import _cbackend

            in_c = _cbackend.hold_stepper(plant)
        self.compiled = in_c is not None
        self.scalar = not batch and plant.kernel is not None and not self.compiled
        if in_c is not None:

            def advance(h: float) -> None:  # self.y in place
                in_c(self.y, self.u, h, 1)

        elif self.scalar:
            rhs, p = plant.kernel, plant.kernel_params

            def f(u: tuple, y: tuple) -> tuple:
                return rhs(p, y, u, heading(y))

            def advance(h: float) -> None:
                self.y = rk4_step(f, self.y, h, (self.u, self.u, self.u))

        else:

            def f_stacked(u: Array, y: tuple[Array]) -> tuple[Array]:  # the stacked state as one component
                return (plant.rhs(y[0], u),)

            def advance(h: float) -> None:
                self.y = rk4_step(f_stacked, (self.y,), h, (self.u, self.u, self.u))[0]

        self._advance = advance
        self.u: tuple | Array = ()
        self.start(y0)

    def start(self, y0: Array) -> None:
        """Continue from the state ``y0`` (shape ``(n_state,)`` or ``batch + (n_state,)``)."""
        if self.scalar:
            self.y: tuple | Array = tuple(np.asarray(y0, dtype=float).tolist())
        else:
            self.y = np.broadcast_to(y0, self.batch + y0.shape[-1:]).astype(float)  # a fresh array: C steps it in place

    def state(self) -> Array:
        return np.array(self.y) if self.scalar or self.compiled else self.y  # C steps self.y in place

    def hold(self, u: Array) -> None:
        if self.compiled:  # one row per robot, C-contiguous
            self.u = np.array(np.broadcast_to(u, self.batch + np.shape(u)[-1:]), dtype=float)
        else:
            self.u = tuple(u.tolist()) if self.scalar else u

    def step(self, h: float) -> None:
        self._advance(h)


def resolve_seed(sensors: SensorNoise) -> int | None:
    """The seed a run uses: the given one, or a fresh one from the OS when noise is on."""
    if not sensors.active:
        return sensors.seed
    if sensors.seed is not None:
        return sensors.seed
    return int(np.random.SeedSequence().entropy % (2**63))


def sensor_noise(
    sensors: SensorNoise, state_names: tuple[str, ...], count: int, batch: tuple[int, ...] = (), *,
    seed: int | None, noise_seeds: NDArray[np.int64] | None = None,
) -> Array | None:
    """The measurement noise of ``count`` samples, shape ``(count, *batch, n_state)``; ``None`` without noise.

    Drawn from ``seed`` in one stream (or each robot from its own
    ``noise_seeds`` entry, :func:`robot_noise`), scaled by the standard
    deviations of ``sensors`` for ``state_names``.
    """
    if not sensors.active:
        return None
    ny = len(state_names)
    if noise_seeds is None:
        unit = np.random.default_rng(seed).normal(size=(count,) + batch + (ny,))
    else:
        unit = robot_noise(noise_seeds, count, batch, ny)
    return unit * sensors.sigma(state_names)


class Measurement:
    """What a digital controller reads at sample ``k``: the true state ``delay`` samples old, plus noise row ``k``.

    Used by :class:`DigitalController` and by the ROS simulated robot, which
    publishes what the controller would measure.

    Parameters
    ----------
    delay : int
        Samples of measurement delay (the first samples read the oldest state there is).
    noise : ndarray, shape (K, ..., n_state), or None
        From :func:`sensor_noise`.
    """

    def __init__(self, delay: int, noise: Array | None) -> None:
        self.delay, self.noise = delay, noise
        self.history: list[Array] = []  # true states at the last samples, for the delay

    def __call__(self, k: int, y_true: Array) -> Array:
        self.history.append(np.array(y_true, dtype=float))
        if len(self.history) > self.delay + 1:
            self.history.pop(0)
        meas = self.history[max(0, len(self.history) - 1 - self.delay)]
        return meas if self.noise is None else meas + self.noise[k]


class DigitalController:
    """The controller side of a sampled-data loop, whatever the plant.

    At each control sample :meth:`sample` takes the true plant state, makes
    the measurement (``control.delay`` samples old, plus seeded noise),
    applies the low-speed policy, computes the command, enforces the limits,
    syncs the internal state to what was applied, updates limit-aware poles
    and records everything; between samples :meth:`advance` integrates the
    internal state at its held rate. :func:`run_sampled` drives the model
    plants with it, :mod:`varipole.mujoco_plant` a MuJoCo body.

    Parameters
    ----------
    controller : Controller
    c0 : ndarray, shape (..., n_controller_state)
    batch : tuple of int
    state_names : tuple of str
        The plant state's names (noise layout, messages).
    n_ctrl : int
        Control samples in the run.
    t0, period : float
    hardware : Hardware
        Control settings, sensors, limits and the robot whose geometry the
        limits are enforced with.
    model : {"kinematic", "dynamic"} or None
    u0 : ndarray, shape (..., n_input), optional
        The command applied before the first sample, from which acceleration
        limits count; default: for the kinematic flatness law its prolonged
        speed ``(v(0), 0)``, otherwise zero.
    """

    def __init__(
        self,
        controller: Controller,
        c0: Array,
        *,
        batch: tuple[int, ...],
        state_names: tuple[str, ...],
        n_ctrl: int,
        t0: float,
        period: float,
        hardware: Hardware,
        model: str | None,
        u0: Array | None = None,
        isolate: bool = False,
        noise_seeds: NDArray[np.int64] | None = None,
    ) -> None:
        control, sensors, limits = hardware.control, hardware.sensors, hardware.limits
        if limits.active and model is None:
            raise ScenarioError("limits", "need a plant of the kinematic or dynamic model.")
        self.controller, self.control, self.limits, self.geometry, self.model = (
            controller, control, limits, hardware.robot, model
        )  # fmt: skip
        self.state_names, self.batch, self.period = state_names, batch, period
        self.isolate = isolate  # a non-finite command is left for varipole._failures to stop its robot
        self.c = np.broadcast_to(c0, batch + c0.shape[-1:]).astype(float)
        self.c_dot = np.zeros_like(self.c)
        self.t_ctrl = t0 + np.arange(n_ctrl) * period
        self.seed = resolve_seed(sensors) if noise_seeds is None or not sensors.active else noise_seeds.tolist()
        nu = len(controller.input_names)
        self.measure = Measurement(control.delay, sensor_noise(sensors, state_names, n_ctrl, batch, seed=self.seed,
                                                               noise_seeds=noise_seeds))  # fmt: skip
        self.adaptation = getattr(controller, "adaptation", None)
        if self.adaptation is not None:
            self.adaptation.reset(batch, t0)
        self.midpoint = control.holds_midpoint(model)
        if self.midpoint:
            if model is None:
                raise ScenarioError("control.hold", "'midpoint' predicts with the controller's model: it needs a plant "
                                    "of the kinematic or dynamic model.")  # fmt: skip
            from .registry import MODELS

            believed = MODELS[model].plant(hardware.robot)  # the robot the controller believes in
            self.predictor = ModelStepper(believed, np.zeros(batch + (believed.n_state,)), batch)
        fast = self.adaptation is None
        self._law = self._fast_law(self.t_ctrl) if fast else None
        self._law_mid = self._fast_law(self.t_ctrl + period / 2) if fast and self.midpoint else None
        self.estimator = getattr(controller, "estimator", None)  # a flat-output filter (varipole.estimator)
        if self.estimator is not None:
            self.estimator.reset(period)
        self.check_speed = control.low_speed == "error" and hasattr(controller, "speed")
        self.u_prev = np.zeros(batch + (nu,))
        if u0 is not None:
            self.u_prev[...] = u0
        elif model == "kinematic" and controller.state_names[:1] == ("v",):  # the speed the robot already has
            self.u_prev[..., 0] = self.c[..., 0]
        self.meas = np.empty((n_ctrl,) + batch + (len(state_names),))
        self.c_ctrl = np.empty((n_ctrl,) + self.c.shape)
        self.u = np.empty((n_ctrl,) + batch + (nu,))
        self.ratio = np.zeros((n_ctrl,) + batch)
        self.scale = np.ones((n_ctrl,) + batch)
        self.refs: list[Array] = []
        self._last_time = float(t0)  # of sample_at

    def _fast_law(self, times: Array):
        """``law(k, y, c)`` on reference rows precomputed at ``times``; component kernel on floats for one robot."""
        ctrl = self.controller
        ref = ctrl.reference(times)
        if ctrl.kernel is None or self.batch:
            return lambda k, y, c: ctrl.law(ref[k], y, c)
        kernel, params, rows = ctrl.kernel, ctrl.kernel_params, ref.tolist()

        def law(k: int, y: Array, c: Array) -> tuple[Array, Array]:
            with np.errstate(divide="ignore", invalid="ignore"):
                yc = tuple(y.tolist())
                u, c_dot, _ = kernel(params, rows[k], yc, tuple(c.tolist()), heading(yc))
            return np.array(u, dtype=float), np.array(c_dot, dtype=float)

        return law

    def sample(self, k: int, y_true: Array) -> Array:
        """The command applied from control sample ``k``, given the true state then."""
        ctrl, t = self.controller, self.t_ctrl[k]
        meas = self._estimated(self.measure(k, y_true), self.c)
        c = c_law = self.c
        if self.check_speed:
            v = ctrl.speed(meas, c)
            low = np.abs(v) < self.control.v_min
            if np.any(low):
                raise SimulationError(low_speed_message(t, v, meas, low, self.control.v_min, self.state_names))
        if self._law is not None:
            u, self.c_dot = self._law(k, meas, c)
        else:  # stateful reference (limit-aware poles): computed now, kept for the record
            ref = ctrl.reference(t)
            self.refs.append(np.broadcast_to(ref, self.batch + ref.shape[-1:]))
            u, self.c_dot = ctrl.law(ref, meas, c)
        y_cmd, c_cmd = meas, c  # the state the held command is computed for
        if self.midpoint:
            y_cmd, c_cmd, u = self._at_midpoint(k, t, meas, c, u)
        if self.limits.active:
            u, ratio = apply_limits(self.limits, self.model, self.geometry, y_cmd, u, self.u_prev, self.period)
            synced = ctrl.sync(y_cmd, c_cmd, u)
            # midpoint: the state at the sample moves by what the limits took at the middle of the period
            c = self.c = c + (synced - c_cmd) if self.midpoint else synced
            c_cmd = synced
            self.c_dot = ctrl.held_rate(c, self.c_dot, ratio > 1.0 + 1e-12)  # integrators held (anti-windup)
        else:
            ratio = np.zeros(self.batch)
        if self.adaptation is not None:
            self.scale[k] = self.adaptation.state[..., 0]
            self.adaptation.observe(ratio, self.period)
        if self.estimator is not None:  # the applied command: a measurement of the flat input
            self.estimator.command(y_cmd, c_cmd, u, self.c_dot, ctrl)
        self.meas[k], self.c_ctrl[k], self.u[k], self.ratio[k] = meas, c, u, ratio
        if not self.isolate and not np.all(np.isfinite(u)):
            cause = nonfinite_cause(ctrl, meas, c_law, self.state_names, ~np.isfinite(u).all(axis=-1))
            raise SimulationError(f"the command became non-finite at t = {t:.6g} s: {cause}")
        self.u_prev = u
        return u

    def _at_midpoint(self, k: int, t: float, meas: Array, c: Array, u: Array) -> tuple[Array, Array, Array]:
        """``control.hold = "midpoint"``: ``(y, c, u)`` at the middle of the period, the law evaluated there.

        A predictor-corrector step: the controller's model predicts the plant
        state half a period ahead under the command (one RK4 step), the
        internal state is advanced by the mean of its rates at the sample and
        at the midpoint, and the law at ``t + T/2`` gives the command; the
        second pass predicts under that command itself. The command held
        over the period is then the law at the middle of the motion it
        makes, and its rate is the one ``c`` integrates over the period (the
        midpoint rule). Sets :attr:`c_dot`.
        """
        half, rate = self.period / 2, self.c_dot
        plant = self.predictor
        for _ in range(MIDPOINT_PASSES):
            plant.start(meas)
            plant.hold(u)
            plant.step(half)
            y_mid, c_mid = plant.state(), c + (rate + self.c_dot) / 2 * half
            if self._law_mid is not None:
                u, self.c_dot = self._law_mid(k, y_mid, c_mid)
            else:  # stateful reference: a pure function of time until the sample is observed
                u, self.c_dot = self.controller.law(self.controller.reference(t + half), y_mid, c_mid)
        return y_mid, c_mid, u

    def _estimated(self, meas: Array, c: Array) -> Array:
        """What the law reads: the measurement, or the plant state a flat-output filter estimates from it."""
        return meas if self.estimator is None else self.estimator.update(meas, c)

    def advance(self, h: float) -> None:
        """Integrate the internal state over ``h`` at the held rate."""
        self.c = self.c + self.c_dot * h

    def sample_at(self, t: float, y_true: Array) -> tuple[Array, Array]:
        """``(u, reference row)``: one sample at a time of the robot's clock, not of a fixed grid (a ROS node).

        The internal state first integrates its held rate from the previous
        sample (or ``t0``) to ``t``; the reference is computed at ``t``; the
        rest is :meth:`sample`. Build the controller with ``n_ctrl=1``: the
        records then hold the last sample only. ``t`` must not precede the
        previous sample (the caller's rule).
        """
        self.advance(t - self._last_time)
        self._law = self._law_mid = None  # the reference at this sample's own time (the stateful path)
        self.t_ctrl[0] = t
        self.refs.clear()
        u = self.sample(0, y_true)
        self._last_time = t
        return u, self.refs[-1]

    def records(self) -> dict:
        """The controller's part of a :class:`SampledRecord`."""
        return {
            "t_ctrl": self.t_ctrl, "meas": self.meas, "c_ctrl": self.c_ctrl, "u_ctrl": self.u,
            "ratio": self.ratio, "period": self.period, "hold": "midpoint" if self.midpoint else "sample",
            "seed": self.seed, "pole_scale": self.scale if self.adaptation is not None else None,
            "ref": np.stack(self.refs) if self.refs else None,
        }  # fmt: skip


@dataclass(frozen=True)
class SampledRecord:
    """What one sampled-data run recorded; :meth:`signals` turns it into a result's signals.

    Attributes
    ----------
    y : ndarray, shape (T, ..., n_record)
        The stepper's records at the output samples (the true state first).
    c : ndarray, shape (T, ..., n_controller_state)
        The controller state at the output samples.
    t_ctrl : ndarray, shape (K,)
        Control sample times, s.
    meas, c_ctrl, u_ctrl : ndarray, shape (K, ..., n)
        What the controller measured, its state and the applied command at each sample.
    ratio : ndarray, shape (K, ...)
        Command over limit ratio at each sample (0 without limits).
    period : float
        Control period, s.
    hold : {"sample", "midpoint"}
        What was held over each period (``control.hold`` resolved).
    seed : int or None
        The noise seed used.
    pole_scale : ndarray, shape (K, ...), or None
        Limit-aware poles' time scale at each sample.
    ref : ndarray, shape (K, ..., width), or None
        Reference rows of a stateful reference (limit-aware poles).
    n_steps : int
        Integration (or physics) steps taken.
    """

    y: Array
    c: Array
    t_ctrl: Array
    meas: Array
    c_ctrl: Array
    u_ctrl: Array
    ratio: Array
    period: float
    hold: str
    seed: int | None
    pole_scale: Array | None
    ref: Array | None
    n_steps: int

    def info(self) -> dict:
        """The sampled-run entries of ``result.info``."""
        ratio = np.moveaxis(self.ratio, 0, -1)  # (..., K)
        return {
            "control_period": self.period, "hold": self.hold, "seed": self.seed,
            "saturated_fraction": (ratio > 1.0 + 1e-12).mean(axis=-1), "peak_limit_ratio": ratio.max(axis=-1),
        }  # fmt: skip

    def signals(
        self, controller: Controller, t: Array, state_names: tuple[str, ...], record_names: tuple[str, ...]
    ) -> tuple[Array, dict[str, Array]]:
        """``(u, signals)`` at the output times ``t``: the controller's view at its samples, held.

        Names of plant states come from the true state at the output times,
        the desired point from the controller's trajectory at the output
        times, names of plant inputs from the applied (limited) command, the
        stepper's further records under their names; the rest (the law's
        intermediate signals) from the controller's computation at the last
        control sample, held.
        """
        rec = np.moveaxis(self.y, 0, -2)  # (..., T, n_record)
        k_out = zoh_index(t, self.t_ctrl, self.period)
        k, back = np.unique(k_out, return_inverse=True)  # the law's signals once per control sample used
        meas = np.moveaxis(self.meas, 0, -2)[..., k, :]
        c_ctrl = np.moveaxis(self.c_ctrl, 0, -2)[..., k, :]
        u = np.moveaxis(self.u_ctrl, 0, -2)[..., k_out, :]
        if self.ref is not None:  # stateful references (adaptive poles): the rows used
            law_signals = controller.signals_at(np.moveaxis(self.ref, 0, -2)[..., k, :], meas, c_ctrl)
        else:
            law_signals = controller.signals(self.t_ctrl[k], meas, c_ctrl)
        signals = {name: np.asarray(v)[..., back] for name, v in law_signals.items()}
        for j, name in enumerate(state_names):
            if name in signals:
                signals[name] = rec[..., j]
        for j, name in enumerate(controller.input_names):
            if name in signals:
                signals[name] = u[..., j]
        trajectory = getattr(controller, "trajectory", None)
        shape = rec.shape[:-1]
        if trajectory is not None and "x_d" in signals:  # the desired point at the output times, not held
            zd = trajectory(t)
            signals["x_d"], signals["y_d"] = np.broadcast_to(zd[..., 0], shape), np.broadcast_to(zd[..., 1], shape)
        if "x_d" in signals:
            signals["e1"] = signals["x"] - signals["x_d"]
            signals["e2"] = signals["y"] - signals["y_d"]
        signals["limit_ratio"] = np.moveaxis(self.ratio, 0, -1)[..., k_out]
        if self.pole_scale is not None:
            signals["pole_scale"] = np.moveaxis(self.pole_scale, 0, -1)[..., k_out]
        for j, name in enumerate(record_names[len(state_names):], start=len(state_names)):
            signals[name] = rec[..., j]
        return u, signals


def run_sampled(
    stepper: Stepper,
    controller: Controller,
    c0: Array,
    *,
    t0: float,
    grid: TimeGrid,
    hardware: Hardware,
    model: str | None,
    u0: Array | None = None,
    isolate: bool = False,
    noise_seeds: NDArray[np.int64] | None = None,
) -> SampledRecord:
    """The one sampled-data loop: drive ``stepper`` with a digital ``controller`` over ``grid``.

    Every control period the controller samples the stepper's true state
    (:class:`DigitalController`), the command is held while the stepper
    takes the period's steps, and the stepper's records and the controller
    state are logged every ``stride`` steps. With ``isolate`` a robot gone
    non-finite does not stop the loop (``simulate(..., on_failure="stop")``);
    ``noise_seeds`` gives each robot its own noise seed.

    Raises
    ------
    SimulationError
        The command or the plant became non-finite (naming the robot and
        the likely cause), or the speed fell below ``control.v_min`` under
        the ``error`` policy.
    """
    digital = DigitalController(
        controller, c0, batch=stepper.batch, state_names=stepper.state_names, n_ctrl=grid.control_samples, t0=t0,
        period=grid.period,
        hardware=hardware, model=model, u0=u0, isolate=isolate, noise_seeds=noise_seeds,
    )  # fmt: skip
    with np.errstate(all="ignore") if isolate else contextlib.nullcontext():
        return _loop(stepper, digital, controller, t0, grid, isolate)


def _loop(stepper: Stepper, digital: DigitalController, controller: Controller, t0: float, grid: TimeGrid,
          isolate: bool) -> SampledRecord:  # fmt: skip
    """:func:`run_sampled`'s loop proper."""
    dt, steps, stride, sub, batch = grid.dt, grid.steps, grid.stride, grid.sub, stepper.batch
    n_out = steps // stride + 1
    first = stepper.record()
    out_y = np.empty((n_out,) + first.shape)
    out_c = np.empty((n_out,) + digital.c.shape)
    out_y[0], out_c[0] = first, digital.c
    y, i = stepper.state(), 0
    for k in range(grid.control_samples):
        stepper.hold(digital.sample(k, y))
        for _ in range(min(sub, steps - i)):
            stepper.step(dt)
            digital.advance(dt)
            i += 1
            if i % stride == 0:
                out_y[i // stride], out_c[i // stride] = stepper.record(), digital.c
        y, y_before = stepper.state(), y
        if stepper.diverged() or (not isolate and not np.all(np.isfinite(y))):
            bad = ~np.isfinite(y).all(axis=-1) if not stepper.diverged() else np.ones(batch, dtype=bool)
            cause = nonfinite_cause(controller, y_before, digital.c_ctrl[k], stepper.state_names, bad)
            raise SimulationError(f"{stepper.what} became non-finite by t = {t0 + i * dt:.6g} s: {cause}")
    return SampledRecord(y=out_y, c=out_c, n_steps=steps, **digital.records())


def robot_noise(seeds: NDArray[np.int64], n_ctrl: int, batch: tuple[int, ...], ny: int) -> Array:
    """Unit Gaussian noise, shape ``(n_ctrl, *batch, ny)``, each robot's from its own seed.

    Robot ``b`` gets ``default_rng(seeds[b]).normal(size=(n_ctrl, ny))``:
    what a run of that robot alone with ``sensors.seed = seeds[b]`` draws, so
    its noise does not depend on the batch it is in.
    """
    seeds = np.broadcast_to(seeds, batch)
    out = np.empty((n_ctrl,) + batch + (ny,))
    for idx in np.ndindex(*batch):
        out[(slice(None),) + idx] = np.random.default_rng(int(seeds[idx])).normal(size=(n_ctrl, ny))
    return out


def low_speed_message(
    t: float, v: Array, meas: Array, low: NDArray[np.bool_], v_min: float, state_names: tuple[str, ...]
) -> str:
    idx = np.argwhere(np.atleast_1d(low))[0] if np.ndim(low) else ()
    v0 = float(np.asarray(v)[tuple(idx)])
    state = np.asarray(meas)[tuple(idx)]
    where = f" (robot {tuple(int(i) for i in idx)})" if len(idx) else ""
    named = ", ".join(f"{n} = {x:.4g}" for n, x in zip(state_names, state))
    return (
        f"speed |v| = {abs(v0):.3g} m/s fell below control.v_min = {v_min:g} m/s at t = {t:.6g} s{where}; "
        f"measured {named}. Use control.low_speed = \"guard\" to drive through stops."
    )


def zoh_index(t_out: Array, t_ctrl: Array, period: float) -> NDArray[np.intp]:
    """For each output time, the control sample whose command is held then."""
    k = np.floor((t_out - t_ctrl[0]) / period + 1e-9).astype(np.intp)
    return np.clip(k, 0, len(t_ctrl) - 1)

