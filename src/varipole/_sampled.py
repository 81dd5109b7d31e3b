"""Sampled-data closed loop: a digital controller with a zero-order hold.

The controller runs every control period ``T``: it reads a measurement
(delayed by whole samples, with seeded Gaussian noise), computes a command,
the actuators enforce the limits, the controller's internal state is synced
to what was applied (no wind-up), and the command is held while the plant is
integrated with fixed-step RK4 at ``dt``. The internal state integrates its
rate over the period, exactly as :class:`varipole.controllers.ControlLoop`
does on a robot.
"""

from __future__ import annotations

import contextlib

import numpy as np
from numpy.typing import NDArray

from ._diagnosis import nonfinite_cause
from ._errors import ScenarioError, SimulationError
from ._grid import control_grid
from ._kernels import heading
from ._rk4 import rk4_step
from .controllers import Controller
from .hardware import ControlSettings, Limits, SensorNoise, apply_limits
from .models import Plant, RobotParams, stack

Array = NDArray[np.float64]


def _plant_step(plant: Plant, scalar: bool):
    """One RK4 step of the plant alone with the input held: ``(y, u, h) -> y``.

    ``scalar``: ``y`` and ``u`` are tuples of Python floats (one robot, the
    plant's component kernel); otherwise arrays ``(..., n)`` and ``(..., m)``.
    """
    if plant.kernel is not None and scalar:
        rhs, p = plant.kernel, plant.kernel_params

        def f(u: tuple, y: tuple) -> tuple:
            return rhs(p, y, u, heading(y))

        def step(y: tuple, u: tuple, h: float) -> tuple:
            return rk4_step(f, y, h, (u, u, u))

        return step

    def f_array(u: Array, y: tuple[Array]) -> tuple[Array]:  # the stacked state as one component
        return (plant.rhs(y[0], u),)

    def step_array(y: Array, u: Array, h: float) -> Array:
        return rk4_step(f_array, (y,), h, (u, u, u))[0]

    return step_array


def resolve_seed(sensors: SensorNoise) -> int | None:
    """The seed a run uses: the given one, or a fresh one from the OS when noise is on."""
    if not sensors.active:
        return sensors.seed
    if sensors.seed is not None:
        return sensors.seed
    return int(np.random.SeedSequence().entropy % (2**63))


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
    control, sensors, limits : settings
    geometry : RobotParams
        What the limits are enforced with.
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
        control: ControlSettings,
        sensors: SensorNoise,
        limits: Limits,
        geometry: RobotParams,
        model: str | None,
        u0: Array | None = None,
        isolate: bool = False,
        noise_seeds: NDArray[np.int64] | None = None,
    ) -> None:
        if limits.active and model is None:
            raise ScenarioError("limits", "need a plant of the kinematic or dynamic model.")
        self.controller, self.control, self.limits, self.geometry, self.model = (
            controller, control, limits, geometry, model
        )  # fmt: skip
        self.state_names, self.batch, self.period = state_names, batch, period
        self.isolate = isolate  # a non-finite command is left for varipole._failures to stop its robot
        self.c = np.broadcast_to(c0, batch + c0.shape[-1:]).astype(float)
        self.c_dot = np.zeros_like(self.c)
        self.t_ctrl = t0 + np.arange(n_ctrl) * period
        self.seed = resolve_seed(sensors) if noise_seeds is None or not sensors.active else noise_seeds.tolist()
        ny, nu = len(state_names), len(controller.input_names)
        if not sensors.active:
            self.noise = None
        elif noise_seeds is None:
            self.noise = np.random.default_rng(self.seed).normal(size=(n_ctrl,) + batch + (ny,)) * sensors.sigma(state_names)
        else:
            self.noise = robot_noise(noise_seeds, n_ctrl, batch, ny) * sensors.sigma(state_names)
        self.adaptation = getattr(controller, "adaptation", None)
        if self.adaptation is not None:
            self.adaptation.reset(batch, t0)
        self._law = self._fast_law() if self.adaptation is None else None
        self.check_speed = control.low_speed == "error" and hasattr(controller, "speed")
        self.u_prev = np.zeros(batch + (nu,))
        if u0 is not None:
            self.u_prev[...] = u0
        elif model == "kinematic" and controller.state_names[:1] == ("v",):  # the speed the robot already has
            self.u_prev[..., 0] = self.c[..., 0]
        self.history: list[Array] = []  # true states at control instants, for the delay
        self.meas = np.empty((n_ctrl,) + batch + (ny,))
        self.c_ctrl = np.empty((n_ctrl,) + self.c.shape)
        self.u = np.empty((n_ctrl,) + batch + (nu,))
        self.ratio = np.zeros((n_ctrl,) + batch)
        self.scale = np.ones((n_ctrl,) + batch)
        self.refs: list[Array] = []

    def _fast_law(self):
        """``law(k, y, c)`` on precomputed reference rows; component kernel on floats for one robot."""
        ctrl = self.controller
        ref = ctrl.reference(self.t_ctrl)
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
        self.history.append(np.array(y_true, dtype=float))
        if len(self.history) > self.control.delay + 1:
            self.history.pop(0)
        meas = self.history[max(0, len(self.history) - 1 - self.control.delay)]
        if self.noise is not None:
            meas = meas + self.noise[k]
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
        if self.limits.active:
            u, ratio = apply_limits(self.limits, self.model, self.geometry, meas, u, self.u_prev, self.period)
            c = self.c = ctrl.sync(meas, c, u)
        else:
            ratio = np.zeros(self.batch)
        if self.adaptation is not None:
            self.scale[k] = self.adaptation.state[..., 0]
            self.adaptation.observe(ratio, self.period)
        self.meas[k], self.c_ctrl[k], self.u[k], self.ratio[k] = meas, c, u, ratio
        if not self.isolate and not np.all(np.isfinite(u)):
            cause = nonfinite_cause(ctrl, meas, c_law, self.state_names, ~np.isfinite(u).all(axis=-1))
            raise SimulationError(f"the command became non-finite at t = {t:.6g} s: {cause}")
        self.u_prev = u
        return u

    def advance(self, h: float) -> None:
        """Integrate the internal state over ``h`` at the held rate."""
        self.c = self.c + self.c_dot * h

    def records(self) -> dict:
        """What :func:`varipole.simulation.simulate` turns into signals and ``info``."""
        return {
            "t_ctrl": self.t_ctrl, "meas": self.meas, "c_ctrl": self.c_ctrl, "u_ctrl": self.u,
            "ratio": self.ratio, "period": self.period, "seed": self.seed,
            "pole_scale": self.scale if self.adaptation is not None else None,
            "ref": np.stack(self.refs) if self.refs else None,
        }  # fmt: skip


def run_sampled(
    plant: Plant,
    controller: Controller,
    y0: Array,
    c0: Array,
    *,
    t0: float,
    dt: float,
    steps: int,
    stride: int,
    control: ControlSettings,
    sensors: SensorNoise,
    limits: Limits,
    geometry: RobotParams,
    model: str | None,
    u0: Array | None = None,
    isolate: bool = False,
    noise_seeds: NDArray[np.int64] | None = None,
) -> dict:
    """Integrate the sampled-data loop; return the recorded arrays (see :func:`varipole.simulation.simulate`).

    With ``isolate`` a robot gone non-finite does not stop the loop (``simulate(..., on_failure="stop")``).
    """
    with np.errstate(all="ignore") if isolate else contextlib.nullcontext():
        return _run_sampled(plant, controller, y0, c0, t0=t0, dt=dt, steps=steps, stride=stride, control=control,
                            sensors=sensors, limits=limits, geometry=geometry, model=model, u0=u0, isolate=isolate,
                            noise_seeds=noise_seeds)


def _run_sampled(plant, controller, y0, c0, *, t0, dt, steps, stride, control, sensors, limits, geometry, model,
                 u0=None, isolate=False, noise_seeds=None) -> dict:
    period, sub = control_grid(control.period, dt)
    batch = np.broadcast_shapes(y0.shape[:-1], c0.shape[:-1])
    y = np.broadcast_to(y0, batch + y0.shape[-1:]).astype(float)
    n_ctrl = -(-steps // sub)
    digital = DigitalController(
        controller, c0, batch=batch, state_names=plant.state_names, n_ctrl=n_ctrl, t0=t0, period=period,
        control=control, sensors=sensors, limits=limits, geometry=geometry, model=model, u0=u0, isolate=isolate,
        noise_seeds=noise_seeds,
    )  # fmt: skip
    scalar = len(batch) == 0 and plant.kernel is not None  # component kernel on Python floats
    step = _plant_step(plant, scalar)
    n_out = steps // stride + 1
    out_y = np.empty((n_out,) + y.shape)
    out_c = np.empty((n_out,) + digital.c.shape)
    out_y[0], out_c[0] = y, digital.c
    i = 0
    for k in range(n_ctrl):
        u = digital.sample(k, y)
        held = tuple(u.tolist()) if scalar else tuple(np.moveaxis(u, -1, 0))
        yc = tuple(y.tolist()) if scalar else tuple(np.moveaxis(y, -1, 0))
        for _ in range(min(sub, steps - i)):
            if scalar:
                yc = step(yc, held, dt)
            else:
                yc = tuple(np.moveaxis(step(stack(yc), u, dt), -1, 0))
            digital.advance(dt)
            i += 1
            if i % stride == 0:
                out_y[i // stride] = np.array(yc) if scalar else stack(yc)
                out_c[i // stride] = digital.c
        y, y_before = (np.array(yc) if scalar else stack(yc)), y
        if not isolate and not np.all(np.isfinite(y)):
            cause = nonfinite_cause(controller, y_before, digital.c_ctrl[k], plant.state_names,
                                    ~np.isfinite(y).all(axis=-1))  # fmt: skip
            raise SimulationError(f"the plant state became non-finite by t = {t0 + i * dt:.6g} s: {cause}")
    return {"y": out_y, "c": out_c, "n_rhs": 4 * steps, **digital.records()}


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

