"""Running the suite: one run and its :class:`RunResult`, every combination in worker processes."""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .. import __version__
from .._errors import ScenarioError, VaripoleError
from .._numbers import whole
from ..baselines import POLE_RULES, baseline_suite
from ..controllers import Controller
from ..scenarios import Scenario, from_dict
from ..simulation import SimulationResult, simulate
from .metrics import (
    METRICS,
    SETTLE_TOLERANCE,
    TIMING_STEPS,
    WARMUP_STEPS,
    _kernel_times,
    effort,
    error_after,
    peak_effort,
    settle_time,
    step_times,
)
from .suite import (
    CONDITIONS,
    CONTROL_RATE,
    CONTROLLERS,
    MODELS,
    MPC_RATE,
    NOISE_SEED,
    ON_REQUEST,
    SUITE_HOLD,
    SUITE_TRAJECTORIES,
    VARIANTS,
    Condition,
    SuiteTrajectory,
    _controller,
    _plant,
    tuning,
)

Array = NDArray[np.float64]

#: Runs of ``--quick`` stop after this many seconds (the controllers stay those of the whole run).
QUICK_DURATION = 1.5
#: The "late" window: the last half of a run (the "after settling" metrics' window if it never settles).
LATE_FRACTION = 0.5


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
            peak_v=peaks.get("v", math.nan), peak_omega=peaks.get("omega", math.nan),
            peak_tau_r=peaks.get("tau_r", math.nan), peak_tau_l=peaks.get("tau_l", math.nan),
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
        metrics: dict[str, Any] = {f.name: math.nan for f in fields(cls)[len(key):] if f.name not in given}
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
    task: _Task, base: Scenario, suite: Mapping[str, Controller], cond: Condition
) -> RunResult:
    key = (task.trajectory.name, task.model, cond.name, task.controller, task.rule)
    duration = base.duration
    if task.quick and duration > QUICK_DURATION:
        duration = max(1, round(QUICK_DURATION / base.sample_dt)) * base.sample_dt
    try:
        sc = cond.apply(task.trajectory, base, seed=task.seed)
        limits = asdict(sc.limits) if sc.limits.active else None
        ctrl = _controller(base, suite, task.controller, limits)
        y0, c_flat = sc.initial_state()
        c0 = c_flat if ctrl.n_state else ctrl.initial_state(y0)
        if ctrl.n_state > len(c_flat):  # a variant with integrators (VARIANTS): they start at 0, its observer on y0
            from ..integral import integral_state

            c0 = integral_state(sc.model, y0, c_flat)
        control, sample_dt = sc.control, sc.sample_dt
        if task.controller == "nmpc":
            control = replace(control, rate=MPC_RATE, hold=SUITE_HOLD)
            period = 1.0 / MPC_RATE
            if abs(duration / period - round(duration / period)) < 1e-9 * duration / period:
                sample_dt = period  # each logged sample costs the NMPC a cold solve
        hardware = replace(sc.hardware, control=control)
        # under sampled control every kinematic controller starts from the same applied command (v(0), 0)
        u0 = np.array([sc.initial["v"], 0.0]) if hardware.sampled and sc.model == "kinematic" else None
        result = simulate(_plant(sc), ctrl, y0, c0, duration=duration, dt=sc.dt, sample_dt=sample_dt,
                          hardware=hardware, u0=u0)  # fmt: skip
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
        Called as ``progress(0, total, "")`` before the first job, then as
        ``progress(done, total, what)`` after each job (``what`` names it).

    Returns
    -------
    Suite
    """
    whole(seed, "seed", minimum=0)
    whole(jobs, "jobs", minimum=1)
    names = [t.name for t in trajectories]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ScenarioError("trajectory", f"names must be unique; {dup!r} appears twice.")
    models = select(models, MODELS, "models")
    rules = select(rules, POLE_RULES, "rules") if rules is not None else (POLE_RULES[:1] if quick else POLE_RULES)
    known = tuple(dict.fromkeys(k for m in MODELS for k in CONTROLLERS[m]))
    wanted = set(select(controllers, known, "controllers") if controllers is not None else
                 (k for k in known if (k not in ON_REQUEST or (k == "nmpc" and with_mpc)) and k not in VARIANTS))  # fmt: skip
    tasks = []
    for traj in trajectories:
        for model in models:
            for key in CONTROLLERS[model]:
                if key in wanted:
                    for rule in ("",) if key in ("variable-poles", "time-scaling") or key in VARIANTS else tuple(rules):
                        tasks.append(_Task(traj, model, key, rule, tuple(conditions), quick, seed))
    tasks.sort(key=lambda task: task.controller != "nmpc")  # the long jobs first
    start = time.perf_counter()
    done: list[list[RunResult]] = []

    def report(task: _Task) -> None:
        if progress is not None:
            progress(len(done), len(tasks), f"{task.trajectory.name} {task.model} "
                     f"{task.controller}{'/' + task.rule if task.rule else ''}")  # fmt: skip

    if progress is not None:
        progress(0, len(tasks), "")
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
