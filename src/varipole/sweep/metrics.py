"""The per-run metrics of a sweep, reduced from a batch :class:`~varipole.SimulationResult` in the worker.

With ``e(t) = |(e1, e2)|`` the distance to the desired point at the sample
times and ``tol`` the success tolerance:

* ``settling_time``: the first sample time from which ``e <= tol`` holds to
  the end (s); NaN if ``e`` is above ``tol`` at the end;
* ``success``: settled (as above) and not failed;
* ``rms_error_settled``, ``peak_error_settled``: RMS and largest ``e`` from
  the settling time on (m; NaN if not settled);
* ``max_error``, ``final_error``: largest and last ``e`` (m);
* ``effort``: ``sum_k |u(t_k)|^2 * sample_dt``, the commands' squared norm
  integrated over the run (rectangle rule, summed in time order; units of the
  inputs squared times s);
* ``peak_<input>``: largest ``|u_i|`` over the run, per input;
* ``saturated_fraction``: the fraction of control samples whose command
  exceeded a limit (0 without limits);
* ``failed``, ``failed_at`` (s), ``failure``: a run stopped because its state
  or command turned non-finite (or whose scenario the rules refuse), when and why.
"""

from __future__ import annotations

import numpy as np

__all__ = ["metric_columns", "failed_columns"]


def metric_columns(result, tolerance: float) -> dict[str, np.ndarray]:
    """The metric columns of a batch result of shape ``(n, T, ...)``, each shape ``(n,)``.

    Computed time-major, ``(T, n)``: the layout the loops write their samples
    in (``result``'s arrays are views of it), so every pass reads memory in order.
    """
    n = result.y.shape[0]
    t = result.t
    with np.errstate(invalid="ignore"):
        e = np.hypot(np.moveaxis(result.signals["e1"], -1, 0), np.moveaxis(result.signals["e2"], -1, 0))  # (T, n)
        exceed = ~(e <= tolerance)  # NaN counts as above
    info = result.info
    failed = np.asarray(info.get("failed", np.zeros(n, dtype=bool)), dtype=bool).reshape(n)
    T = e.shape[0]
    any_exceed = exceed.any(axis=0)
    last = np.where(any_exceed, T - 1 - np.argmax(exceed[::-1], axis=0), -1)
    settled = ~exceed[-1] & ~failed
    start = np.minimum(last + 1, T - 1)
    after = np.arange(T)[:, None] >= start  # (T, n)
    count = after.sum(axis=0)
    with np.errstate(invalid="ignore", over="ignore"):
        rms = np.sqrt(_time_sums(np.where(after, np.square(e), 0.0)) / count)
        peak = np.where(after, e, -np.inf).max(axis=0)
        u = np.moveaxis(result.u, -2, 0)  # (T, n, n_input)
        squared = np.square(u[..., 0])
        for j in range(1, u.shape[-1]):
            squared = squared + np.square(u[..., j])
        cols = {
            "success": settled,
            "settling_time": np.where(settled, t[start], np.nan),
            "rms_error_settled": np.where(settled, rms, np.nan),
            "peak_error_settled": np.where(settled, peak, np.nan),
            "max_error": e.max(axis=0),
            "final_error": e[-1],
            "effort": _time_sums(squared) * float(t[1] - t[0] if len(t) > 1 else 0.0),
        }
        for j, name in enumerate(result.input_names):
            cols[f"peak_{name}"] = np.abs(u[..., j]).max(axis=0)
    cols["saturated_fraction"] = np.asarray(info.get("saturated_fraction", np.zeros(n)), dtype=float).reshape(n)
    cols["failed"] = failed
    cols["failed_at"] = np.asarray(info.get("failed_at", np.full(n, np.nan)), dtype=float).reshape(n)
    failure = np.full(n, "", dtype=object)
    for f in info.get("failures", ()):
        failure[f.index[0]] = str(f).replace(f"robot {f.index} ", "", 1)
    cols["failure"] = failure
    return cols


def _time_sums(a: np.ndarray) -> np.ndarray:
    """Each run's sum over time of ``(T, n)``, added in time order: the same bits whatever the batch around a run.

    numpy's reductions pick their order of additions by the array's layout
    (pairwise along a contiguous axis), so a run's sum could change in the
    last bit with the number of runs in its batch call; one sample after
    the other, elementwise over the runs, it cannot.
    """
    total = np.array(a[0], dtype=float)
    for row in a[1:]:
        total += row
    return total


def failed_columns(n: int, reason: str, inputs: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """The columns of ``n`` runs that could not run at all (the scenario refused, the call failed)."""
    nan = np.full(n, np.nan)
    cols = {"success": np.zeros(n, dtype=bool)}
    for k in ("settling_time", "rms_error_settled", "peak_error_settled", "max_error", "final_error", "effort",
              *(f"peak_{name}" for name in inputs), "saturated_fraction"):  # fmt: skip
        cols[k] = nan.copy()
    cols.update(failed=np.ones(n, dtype=bool), failed_at=nan.copy(), failure=np.full(n, reason, dtype=object))
    return cols
