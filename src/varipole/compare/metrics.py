"""The metrics of a comparison run: settling time, error after a time, effort, compute time per step."""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._settle import SETTLE_TOLERANCE, settle_time  # noqa: F401  (the compare API's names)
from ..controllers import Controller, ControlLoop

Array = NDArray[np.float64]

#: ``ControlLoop.step`` calls before timing starts (first-call caches).
WARMUP_STEPS = 5
#: Consecutive control samples, from the start of the run, whose ``ControlLoop.step`` is timed.
TIMING_STEPS = 200


# --- the metrics ------------------------------------------------------------------------------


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
