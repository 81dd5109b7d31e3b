"""Closed-loop simulation of a plant and a controller.

One entry point, :func:`simulate`, with a registry of methods
(:data:`METHODS`):

* ``"rk4"`` (default): classic fixed-step Runge-Kutta on the joint state
  ``s = (y, c)`` of plant and controller, the control law evaluated at every
  stage. On the exact model the tracking error then equals the solution of
  the designed error equation to the integration error (~1e-10 m at
  ``dt = 1 ms`` on the paper's scenarios). Time-only work (feedforward and
  gains) is computed for all stage times at once, in chunks.
* ``"dop853"``: scipy's adaptive 8th-order method, for a high-accuracy
  reference.

Arrays are batch-first: initial states of shape ``(..., n)`` give results of
shape ``(..., T, n)``, time the last axis before the components.
"""

from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Mapping, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _cbackend, _engines
from ._diagnosis import nonfinite_cause
from ._engines import BACKENDS  # noqa: F401  (public here)
from ._errors import ScenarioError, SimulationError
from ._failures import isolating, robot_seeds, stop_failed
from ._grid import MAX_STEPS, TimeGrid, sample_grid  # noqa: F401  (MAX_STEPS, sample_grid: public here)
from ._memory import (  # noqa: F401  (public here)
    CHUNK_STEPS,
    FIRST_CHUNK_STEPS,
    LONG_RUN_STEPS,
    REF_WIDTH,
    RunSize,
    _size,
    available_memory,
    estimate_run,
    scenario_size,
)
from ._numbers import describe, finite_array
from .controllers import Controller
from .hardware import ControlSettings, Hardware, Limits, SensorNoise
from .models import Plant, RobotParams
from .registry import model_of

if TYPE_CHECKING:
    from ._sampled import SteppedPlant, Stepper

__all__ = [
    "SimulationResult", "simulate", "METHODS", "sample_grid", "RunSize", "estimate_run", "scenario_size",
    "available_memory", "AtSamples",
]  # fmt: skip

Array = NDArray[np.float64]



@dataclass(frozen=True)
class SimulationResult:
    """A simulated closed loop, sampled every ``sample_dt``.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times, s.
    y : ndarray, shape (..., T, n_plant_state)
        Plant state.
    c : ndarray, shape (..., T, n_controller_state)
        Controller internal state.
    u : ndarray, shape (..., T, n_input)
        Plant input commanded at the sample times.
    signals : mapping of str to ndarray, shape (..., T)
        Named signals from :meth:`Controller.signals` (errors ``e1``, ``e2``,
        desired ``x_d``, ``y_d``, intermediate inputs).
    state_names, input_names : tuple of str
    method : str
    dt : float
        Fixed step (``rk4``) or ``nan`` (adaptive).
    n_rhs : int
        Closed-loop right-hand-side evaluations.
    wall_time : float
        Seconds spent integrating.
    info : mapping
        ``sampled`` (bool), ``method`` and ``backend`` (the engine that
        ran: ``"c"``, ``"numba"`` or ``"numpy"``, whatever was asked; a sampled run says ``"c"`` when
        its plant stepped in C); for sampled runs also ``control_period`` (s),
        ``hold`` (``"sample"`` or ``"midpoint"``, what ran), ``seed`` (the noise seed used, or None), ``saturated_fraction``
        (shape ``(...)``, the fraction of control samples whose command
        exceeded a limit) and ``peak_limit_ratio`` (the largest command over
        limit ratio).
    """

    t: Array
    y: Array
    c: Array
    u: Array
    signals: Mapping[str, Array]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    method: str
    dt: float
    n_rhs: int
    wall_time: float = field(compare=False)
    info: Mapping[str, Any] = field(default_factory=dict, compare=False)

    @property
    def position_error(self) -> Array:
        """``(e1, e2) = (x - x_d, y - y_d)``, shape ``(..., T, 2)``."""
        return np.stack([self.signals["e1"], self.signals["e2"]], axis=-1)

    def _after(self, after: float) -> Array:
        mask = self.t >= after - 1e-12
        if not mask.any():
            raise ScenarioError("after", f"must not exceed the last sample time {self.t[-1]:g}; got {after}.")
        return np.hypot(self.signals["e1"][..., mask], self.signals["e2"][..., mask])

    def max_error(self, *, after: float = 0.0) -> Array:
        """Largest distance to the desired point at samples ``t >= after``, shape ``(...)``."""
        return self._after(after).max(axis=-1)

    def rms_error(self, *, after: float = 0.0) -> Array:
        """Root-mean-square distance to the desired point at samples ``t >= after``, shape ``(...)``."""
        d = self._after(after)
        return np.sqrt(np.mean(d**2, axis=-1))

    def error_at(self, times: ArrayLike) -> Array:
        """``(e1, e2)`` at the given sample times, shape ``(..., len(times), 2)``.

        Each time must be a sample time (within 1e-9 s).
        """
        times = np.atleast_1d(np.asarray(times, dtype=float))
        idx = np.searchsorted(self.t, times - 1e-9)
        idx = np.clip(idx, 0, len(self.t) - 1)
        bad = np.abs(self.t[idx] - times) > 1e-9
        if np.any(bad):
            raise ScenarioError("times", f"must be sample times of the run; got {times[bad][0]:g}.")
        return self.position_error[..., idx, :]

    def peaks(self) -> dict[str, Array]:
        """Largest magnitude over time of every input and internal signal, each shape ``(...)``."""
        return {k: np.abs(v).max(axis=-1) for k, v in self.signals.items() if k not in _POSE_SIGNALS}

    def __repr__(self) -> str:
        from ._reprs import result_repr

        return result_repr(self)

    def _repr_html_(self) -> str:
        """Jupyter's view: the run and its metrics as a table, ``|e|`` as a small log-scale line."""
        from ._reprs import result_html

        return result_html(self)


_POSE_SIGNALS = frozenset({"x", "y", "theta", "x_d", "y_d", "e1", "e2", "limit_ratio", "pole_scale"})


def _rk4(plant, controller, s0, t0, dt, steps, stride, *, backend="auto", isolate=False, samples=None):
    engine, runner = _engines.select(plant, controller, s0, steps, backend, isolate)
    out = np.empty((steps // stride + 1,) + s0.shape)
    out[0] = s0
    s = s0
    chunk = max(1, CHUNK_STEPS // stride) * stride
    done, bad, at_samples = 0, -1, None
    plan = controller._reference_plan() if hasattr(runner, "flat") else None
    if plan is not None:  # the reference computed in C beside the C loop, no Python between chunks
        first = max(1, FIRST_CHUNK_STEPS // stride) * stride
        ran = runner.flat(plan, s, t0, dt, steps, stride, out[1:], first, chunk, not isolate, samples)
        if ran is not None:
            s, bad, done, ref, law = ran
            at_samples = None if ref is None else AtSamples(ref, *(law or (None, None)))
    starts = range(done, steps, chunk)  # the rest (all without a plan; from a flagged chunk on, to name the error)

    def reference(step: int) -> Array:
        n = min(chunk, steps - step)
        return controller.reference(t0 + (step + 0.5 * np.arange(2 * n + 1)) * dt)

    with _cbackend.reused_memory():  # each chunk's reference reuses the buffers of the one before
        ref = reference(done) if done < steps and (isolate or bad < 0) else None
        for i, step in enumerate(starts):
            if bad >= 0 and not isolate:
                break
            n = min(chunk, steps - step)
            rows = out[step // stride + 1 : (step + n) // stride + 1]
            later = starts[i + 1] if i + 1 < len(starts) else None
            if later is not None and getattr(runner, "releases_gil", False):
                # the compiled loop integrates this chunk while this thread computes the next reference
                s, bad, ref = _overlapped(functools.partial(runner, ref, s, dt, n, stride, rows),
                                          functools.partial(reference, later))  # fmt: skip
            else:
                s, bad = runner(ref, s, dt, n, stride, rows)
                ref = None if later is None else reference(later)
            bad = bad if bad < 0 else step + bad
    if bad >= 0 and not isolate:  # with `isolate`, _failures.stop_failed finds the failed robots afterwards
        last, ny = out[bad // stride - 1], plant.n_state
        cause = nonfinite_cause(controller, last[..., :ny], last[..., ny:], plant.state_names,
                                ~np.isfinite(out[bad // stride]).all(axis=-1))  # fmt: skip
        raise SimulationError(
            f"the closed loop became non-finite between t = {t0 + (bad - stride) * dt:.6g} s "
            f"and t = {t0 + bad * dt:.6g} s: {cause}"
        )
    return out, 4 * steps, engine, at_samples


_WORKER: list[Any] = []  # one thread for the compiled loops, created on first use


def _overlapped(integrate: Callable[[], tuple], prepare: Callable[[], Array]) -> tuple:
    """``integrate()`` on the worker thread while ``prepare()`` runs here: ``(*integrate(), prepare())``.

    An error of ``prepare`` (a later time's reference) is raised only after
    the integration ended and was found finite, so errors keep their order
    in time.
    """
    if not _WORKER:
        from concurrent.futures import ThreadPoolExecutor

        _WORKER.append(ThreadPoolExecutor(max_workers=1, thread_name_prefix="varipole-rk4"))
    future = _WORKER[0].submit(integrate)
    try:
        nxt = prepare()
    except BaseException:
        s, bad = future.result()
        if bad >= 0:
            return s, bad, None
        raise
    return (*future.result(), nxt)


def _dop853(plant, controller, s0, t0, dt, steps, stride, *, rtol=1e-10, atol=1e-12):
    from scipy.integrate import solve_ivp

    ny = plant.n_state
    f = _engines.closed_loop(plant, controller, ny)
    shape = s0.shape

    def rhs(t: float, flat: Array) -> Array:
        return f(controller.reference(t), flat.reshape(shape)).ravel()

    t1 = t0 + steps * dt
    t_eval = t0 + np.arange(steps // stride + 1) * (stride * dt)
    t_eval[-1] = t1
    sol = solve_ivp(rhs, (t0, t1), s0.ravel(), method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol)
    if not sol.success or sol.y.shape[1] != t_eval.size:
        raise SimulationError(f"DOP853 failed: {sol.message}")
    return np.moveaxis(sol.y, -1, 0).reshape((t_eval.size,) + shape), sol.nfev, "numpy", None


class AtSamples(NamedTuple):
    """What an integration computed at the sample times on its way (``rk4`` in C beside its loop).

    ``ref``: the controller's reference rows, shape ``(T, width)``; ``u`` and ``c_dot``: the law's
    commands and rates at the samples, samples first (``(T, ..., n_input)``, ``(T, ..., n_state)``),
    or None where it did not compute them.
    """

    ref: Array
    u: Array | None = None
    c_dot: Array | None = None


#: The integration methods :func:`simulate` accepts; each returns the samples, the right-hand-side
#: evaluations, the engine that ran (``"c"``, ``"numba"`` or ``"numpy"``) and what it computed at the
#: sample times ``samples`` on the way (:class:`AtSamples`; ``rk4`` in C), else None.
METHODS: dict[str, Callable[..., tuple[Array, int, str, AtSamples | None]]] = {"rk4": _rk4, "dop853": _dop853}


def simulate(
    plant: Plant | SteppedPlant,
    controller: Controller,
    y0: ArrayLike,
    c0: ArrayLike | None = None,
    *,
    duration: float,
    dt: float = 1e-3,
    sample_dt: float | None = None,
    t0: float = 0.0,
    method: str = "rk4",
    backend: str = "auto",
    control: ControlSettings | None = None,
    sensors: SensorNoise | None = None,
    limits: Limits | None = None,
    hardware: Hardware | None = None,
    u0: ArrayLike | None = None,
    max_memory: int | str | None = None,
    on_failure: str = "raise",
    noise_seeds: ArrayLike | None = None,
    signals: bool = True,
    **options: Any,
) -> SimulationResult:
    """Simulate the closed loop of ``plant`` and ``controller``.

    With ideal settings (no control rate, no noise, no limits) the law is
    evaluated continuously, at every RK4 stage. Otherwise the loop is
    sampled-data: the controller runs every ``1/control.rate`` s (every
    ``dt`` if no rate is given) with a zero-order hold, delayed and noisy
    measurements and actuator limits, and the plant is integrated with RK4 at
    ``dt`` between samples.

    Parameters
    ----------
    plant : Plant or SteppedPlant
        An ODE plant, or one that steps itself (a MuJoCo body,
        :class:`varipole.mujoco_plant.MujocoPlant`), which always runs
        sampled (every ``dt`` without a control rate).
    controller : Controller
    y0 : array_like, shape (..., n_plant_state)
        Initial plant state.
    c0 : array_like, shape (..., n_controller_state), optional
        Initial controller state; broadcast against ``y0``; default
        ``controller.initial_state(y0, t0)``.
    duration : float
        Simulated time, s.
    dt : float
        Integration step (``rk4``), s; also the unit of the sample grid.
    sample_dt : float, optional
        Output interval, a whole multiple of ``dt``; default ``dt``.
    t0 : float
        Start time.
    method : {"rk4", "dop853"}
        ``dop853`` only for continuous control.
    backend : {"auto", "c", "numba", "numpy"}
        Engine of the continuous ``rk4`` loop (see :data:`BACKENDS`): the C
        extension built at install, numba's compiled loop, or numpy. ``"auto"``
        picks the fastest for the whole job, loading and compiling included:
        C for a built-in pair (a big batch on every core,
        ``$VARIPOLE_NUM_THREADS`` to say how many), numba where the extension
        was not built, numpy for other plants and laws.
        ``result.info["backend"]`` says which ran.
    control : ControlSettings, optional
        Control rate, measurement delay and low-speed policy.
    sensors : SensorNoise, optional
        Measurement noise; the seed used is recorded in ``result.info["seed"]``.
    limits : Limits, optional
        Actuator limits.
    hardware : Hardware, optional
        ``control``, ``sensors`` and ``limits`` as one bundle
        (:class:`~varipole.hardware.Hardware`), instead of those three, with
        the robot whose wheel geometry (and, dynamic model, whose model)
        the limits are enforced with: default the controller's ``params``
        (the robot it believes in), else ``RobotParams()``.
    u0 : array_like, shape (..., n_input), optional
        Sampled runs: the command applied before the first sample, from
        which acceleration limits count (a robot already moving); default
        the kinematic flatness law's ``(v(0), 0)``, otherwise zero.
    max_memory : int or str, optional
        Refuse (:class:`~varipole.ResourceError`) a run whose estimated peak
        memory (:func:`estimate_run`) exceeds this many bytes (or a text such
        as ``"2GiB"``); default the memory available now (MemAvailable).
    on_failure : {"raise", "stop"}
        A robot whose state (or sampled command) turns non-finite: ``raise``
        a :class:`~varipole.SimulationError` for the run (default), or
        ``stop`` that robot (its samples from then on are NaN), run the
        others on, and report it in ``result.info``: ``failed`` (bool, shape
        ``(...)``), ``failed_at`` (s, NaN for robots that ran to the end) and
        ``failures`` (:class:`~varipole._failures.RobotFailure` records:
        index, time, cause).
    noise_seeds : array_like of int, shape (...), optional
        A noise seed per robot (broadcast against the batch), instead of
        ``sensors.seed``: robot ``b``'s noise is then that of a run of it
        alone with ``sensors.seed = noise_seeds[b]``, whatever the batch
        (``result.info["seed"]`` lists them).
    signals : bool
        ``False``: of the named signals keep only the errors ``e1`` and
        ``e2`` (continuous loops of the built-in laws; the same values), which
        saves one evaluation of the law at every sample (what a sweep's
        metrics need).
    **options
        ``rtol`` and ``atol`` for ``dop853``.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ScenarioError
        Bad grid or method; a plant and a controller that do not fit
        together; initial states that are not finite numbers of the plant's
        and the controller's sizes, do not broadcast or are empty.
    ResourceError
        The run would need more memory than ``max_memory``; nothing large
        was allocated.
    SimulationError
        The loop became non-finite, the speed fell below ``control.v_min``
        under the ``error`` policy, or the solver failed.
    """
    from ._sampled import ModelStepper, SteppedPlant, run_sampled

    y0, c0, batch = _entry_checks(plant, controller, y0, c0, float(t0))
    isolate = isolating(on_failure)
    if method not in METHODS:
        raise ScenarioError("method", f"must be one of {sorted(METHODS)}; got {method!r}.")
    hardware = _hardware(hardware, control, sensors, limits, controller)
    stepped = isinstance(plant, SteppedPlant)
    sampled = hardware.sampled or stepped
    if sampled and method != "rk4":
        what = f"the {plant.method} plant steps itself" if isinstance(plant, SteppedPlant) else "sampled control uses 'rk4'"
        raise ScenarioError("method", f"{method!r} integrates continuous control only; {what}.")
    sample_dt = dt if sample_dt is None else sample_dt
    grid = TimeGrid(duration, dt, sample_dt, hardware.control.period if sampled else None)
    steps, stride = grid.steps, grid.stride
    extra = plant.extra_bytes(steps, float(dt)) if isinstance(plant, SteppedPlant) else (0, {})
    _size(plant, controller, grid, batch, sampled, extra).check(max_memory)
    t = t0 + np.arange(grid.samples) * sample_dt  # the sample times, of every loop's samples
    start = time.perf_counter()
    info: dict[str, Any] = {"sampled": sampled}
    if sampled:
        stepper: Stepper = (plant.stepper(y0, batch=batch, dt=float(dt)) if isinstance(plant, SteppedPlant)
                            else ModelStepper(plant, y0, batch, compiled=backend in ("auto", "c")))  # fmt: skip
        rec = run_sampled(
            stepper, controller, c0, t0=float(t0), grid=grid, hardware=hardware, model=model_of(plant),
            u0=None if u0 is None else np.asarray(u0, dtype=float), isolate=isolate,
            noise_seeds=robot_seeds(noise_seeds, batch),
        )  # fmt: skip
        traj_y, traj_c, n_rhs = rec.y, rec.c, (rec.n_steps if stepped else 4 * steps)
        # the sampled loop runs in Python; its plant steps in C where the extension holds the kernel
        engine = plant.method if isinstance(plant, SteppedPlant) else ("c" if stepper.compiled else "numpy")
        method = plant.method if isinstance(plant, SteppedPlant) else method
    else:
        assert isinstance(plant, Plant)  # a stepped plant always runs sampled
        s0 = np.concatenate([a if a.shape[:-1] == batch else np.broadcast_to(a, batch + a.shape[-1:]) for a in (y0, c0)],
                            axis=-1)  # fmt: skip
        if method == "rk4":
            options = {**options, "backend": backend, "isolate": isolate, "samples": t}
        traj, n_rhs, engine, at = METHODS[method](plant, controller, s0, float(t0), float(dt), steps, stride,
                                                  **options)  # fmt: skip
        traj_y, traj_c = traj[..., : plant.n_state], traj[..., plant.n_state :]
    wall = time.perf_counter() - start
    y, c = _samples_last(traj_y), _samples_last(traj_c)  # (..., T, n)
    info.update(backend=engine, method=method)
    if sampled:
        y = y[..., : plant.n_state]  # a view: stopping a failed robot below also stops its records
        info.update(rec.info())
        if isinstance(plant, SteppedPlant):
            info.update(plant.info(stepper))
    if isolate:
        failed = stop_failed(controller, plant.state_names, t, y, c, *((rec.t_ctrl, rec.u_ctrl) if sampled else ()))
        info.update(failed)
    with np.errstate(all="ignore") if isolate else contextlib.nullcontext():
        if sampled:
            u, named = rec.signals(controller, t, stepper.state_names, stepper.record_names)
        else:
            samples = traj if engine == "c" else None  # the C law's commands at the C loop's samples
            with _cbackend.reused_memory():  # the reference at the samples, as the loop's chunks
                u, named = _continuous_outputs(plant, controller, t, y, c, hardware.control, signals, samples, at)
    return SimulationResult(
        t=t,
        y=y,
        c=c,
        u=u,
        signals=named,
        state_names=plant.state_names,
        input_names=controller.input_names,
        method=method,
        dt=float("nan") if method == "dop853" else float(dt),
        n_rhs=n_rhs,
        wall_time=wall,
        info=info,
    )


def _continuous_outputs(plant, controller, t, y, c, control, named=True, samples=None, at=None) -> tuple:
    """``(u, signals)`` of a continuous loop at the sample times; the low-speed rule checked.

    ``named=False``: only ``e1, e2`` of the signals, where the law's reference holds the desired point.
    ``samples``: the C loop's samples, shape ``(T, ..., ns)`` (``y`` and ``c`` are views of them): the
    commands are then its law's, computed in C (:func:`varipole._cbackend.commands`). ``at``: what the
    run computed at ``t`` on its way (:class:`AtSamples`; default: computed here).
    """
    ref = controller.reference(t) if at is None else at.ref  # for the commands and (Controller.signals) the signals
    made = None if at is None or at.u is None else (at.u, at.c_dot)  # the C law's commands and rates, made
    own = type(controller).signals is not Controller.signals
    law = None  # the C law's (u, c') where they make the signals (no auxiliary signals to take from numpy's)
    if samples is None:
        u, _ = controller.law(ref, y, c)
    elif named and not own and getattr(controller, "n_aux", None) == 0:
        rates = made or _cbackend.commands(controller, ref, samples, plant.n_state, rates=True)
        law = tuple(_samples_last(a) for a in rates)
        u = law[0]
    else:
        u = _samples_last(made[0] if made else _cbackend.commands(controller, ref, samples, plant.n_state))
    if not named and not own and hasattr(controller, "split_reference"):
        zd = controller.split_reference(ref)[0][..., 0, :]  # the desired point, as signals_at takes it
        signals = {"e1": y[..., 0] - zd[..., 0], "e2": y[..., 1] - zd[..., 1]}
    elif law is not None:
        signals = controller.signals_at(ref, y, c, law)
    else:
        signals = controller.signals(t, y, c) if own else controller.signals_at(ref, y, c)
    if control.low_speed == "error" and hasattr(controller, "speed"):
        _check_speed(controller, t, y, c, control.v_min, plant)
    return u, signals


def _samples_last(a: Array) -> Array:
    """``np.moveaxis(a, 0, -2)``: the loops' samples-first ``(T, ..., n)`` as results hold them, ``(..., T, n)``;
    one robot's ``(T, n)`` as it is (the same view moveaxis would make, without its microseconds)."""
    return a if a.ndim == 2 else np.moveaxis(a, 0, -2)


def _hardware(hardware, control, sensors, limits, controller) -> Hardware:
    """The one :class:`Hardware` bundle of a :func:`simulate` call, from ``hardware=`` or its three parts.

    The robot is the controller's belief (its ``params``) unless the bundle names one.
    """
    if hardware is None:
        believed = getattr(controller, "params", None)
        robot = believed if isinstance(believed, RobotParams) else None
        return Hardware(control or ControlSettings(), sensors or SensorNoise(), limits or Limits(), robot)
    if not isinstance(hardware, Hardware):
        raise ScenarioError("hardware", f"must be a varipole.hardware.Hardware; got {describe(hardware)}.")
    given = [k for k, v in (("control", control), ("sensors", sensors), ("limits", limits)) if v is not None]
    if given:
        raise ScenarioError("hardware", f"give either `hardware` or {', '.join(f'`{k}`' for k in given)}, not both.")
    return hardware


def _entry_checks(
    plant: Plant | SteppedPlant, controller: Controller, y0: ArrayLike, c0: ArrayLike | None, t0: float = 0.0
) -> tuple[Array, Array, tuple]:
    """``(y0, c0, batch)``: the initial states as float arrays and their batch shape, once the pair fits.

    :func:`simulate`'s checks of its arguments, before any work.

    Raises
    ------
    ScenarioError
        Naming the argument: a plant or controller of another type, a
        controller commanding other inputs than the plant takes, initial
        states that are not numbers, of the wrong size or not finite,
        batches that do not broadcast together, an empty batch.
    """
    from ._sampled import SteppedPlant

    if not isinstance(plant, (Plant, SteppedPlant)):
        raise ScenarioError("plant", f"must be a varipole.models.Plant; got {describe(plant)}.")
    if not isinstance(controller, Controller):
        raise ScenarioError("controller", f"must be a varipole.controllers.Controller; got {describe(controller)}.")
    if controller.input_names and tuple(controller.input_names) != tuple(plant.input_names):
        raise ScenarioError(
            "controller", f"{type(controller).__name__} commands ({', '.join(controller.input_names)}) but "
            f"{type(plant).__name__} takes ({', '.join(plant.input_names)}): pair each model's plant with its "
            "own controller.",
        )  # fmt: skip
    model = model_of(plant)
    y0 = finite_array(y0, "y0", plant.n_state, f"the {model} model" if model else type(plant).__name__)
    if c0 is None:
        c0 = controller.initial_state(y0, t0)
    c0 = finite_array(c0, "c0", controller.n_state, type(controller).__name__)
    try:
        batch = np.broadcast_shapes(y0.shape[:-1], c0.shape[:-1])
    except ValueError:
        raise ScenarioError(
            "c0", f"its batch shape {c0.shape[:-1]} does not broadcast against `y0`'s {y0.shape[:-1]}."
        ) from None
    if 0 in batch:
        key, arr = ("y0", y0) if 0 in y0.shape[:-1] else ("c0", c0)
        raise ScenarioError(key, f"must hold at least one initial state; got shape {arr.shape}.")
    return y0, c0, batch


def _check_speed(controller, t, y, c, v_min, plant) -> None:
    from ._sampled import low_speed_message

    v = controller.speed(y, c)  # (..., T)
    low = np.abs(v) < v_min
    if np.any(low):
        first = int(np.nonzero(low.reshape(-1, low.shape[-1]).any(axis=0))[0][0])
        raise SimulationError(
            low_speed_message(t[first], v[..., first], y[..., first, :], low[..., first], v_min, plant.state_names)
        )
