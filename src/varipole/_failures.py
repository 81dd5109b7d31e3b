"""Robots of a batch that failed, found after the loop and stopped (``simulate(..., on_failure="stop")``).

A robot fails when its state (or, in a sampled loop, its command) turns
non-finite: an unstable loop, or a law that turned singular (it divides by
the speed). With ``on_failure="stop"`` the loops integrate on past such a
robot (every robot of a batch is independent, so the others are unchanged to
the bit); this module then finds each failed robot's first non-finite
sample, says why in the words of :func:`varipole._diagnosis.nonfinite_cause`,
and stops it: its samples from then on are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._diagnosis import nonfinite_cause
from ._errors import ScenarioError
from ._numbers import whole

__all__ = ["RobotFailure", "ON_FAILURE", "stop_failed", "isolating", "robot_seeds"]

#: Values of :func:`varipole.simulate`'s ``on_failure``: ``raise`` a :class:`~varipole.SimulationError`
#: for the whole batch, or ``stop`` the failed robots and run the others on.
ON_FAILURE = ("raise", "stop")


@dataclass(frozen=True)
class RobotFailure:
    """One robot of a batch stopped by a failure.

    Attributes
    ----------
    index : tuple of int
        The robot's index in the batch (``()`` for one robot).
    time : float
        The first sample time (or control time) at which it was non-finite, s.
    cause : str
        Why, in words (a state too large, a law singular at zero speed, ...).
    """

    index: tuple[int, ...]
    time: float
    cause: str

    def __str__(self) -> str:
        where = f"robot {self.index}" if self.index else "the robot"
        return f"{where} became non-finite by t = {self.time:.6g} s: {self.cause}"


def stop_failed(controller, state_names, t, y, c, t_ctrl=None, u_ctrl=None) -> dict:
    """Find the failed robots, set their samples from the failure on to NaN (in place), describe them.

    Parameters
    ----------
    controller : Controller
    state_names : tuple of str
        The plant state's names.
    t : ndarray, shape (T,)
    y, c : ndarray, shape (..., T, n_plant_state) and (..., T, n_controller_state)
        Written in place.
    t_ctrl : ndarray, shape (K,), optional
    u_ctrl : ndarray, shape (K, ..., n_input), optional
        A sampled loop's commands: a non-finite one also fails its robot, at its control time.

    Returns
    -------
    dict
        ``failed`` (bool, shape ``(...)``), ``failed_at`` (s, shape ``(...)``,
        NaN where the robot ran to the end) and ``failures`` (a tuple of
        :class:`RobotFailure`, in the batch's order).
    """
    if all(np.isfinite(np.sum(a)) for a in (y, c) + (() if u_ctrl is None else (u_ctrl,))):
        # none failed (the usual case), seen in one pass: a sum is finite only if every term is (one that
        # overflows only sends the batch to the search below)
        shape = y.shape[:-2]
        return {"failed": np.zeros(shape, dtype=bool), "failed_at": np.full(shape, np.nan), "failures": ()}
    bad = ~(np.isfinite(y).all(axis=-1) & np.isfinite(c).all(axis=-1))  # (..., T)
    failed = bad.any(axis=-1)
    first = np.where(failed, np.argmax(bad, axis=-1), -1)
    failed_at = np.where(failed, t[np.maximum(first, 0)], np.nan)
    if u_ctrl is not None:
        bad_u = ~np.isfinite(np.moveaxis(u_ctrl, 0, -2)).all(axis=-1)  # (..., K)
        any_u = bad_u.any(axis=-1)
        t_u = np.where(any_u, t_ctrl[np.argmax(bad_u, axis=-1)], np.inf)
        failed_at = np.where(any_u, np.fmin(failed_at, t_u), failed_at)
        failed = failed | any_u
    failures = []
    for index in map(tuple, np.argwhere(np.atleast_1d(failed) if failed.ndim == 0 else failed)):
        index = tuple(int(i) for i in index)[: failed.ndim]
        k = int(np.searchsorted(t, failed_at[index] - 1e-12))  # the first sample not before the failure
        last = max(0, min(k, int(first[index]) if first[index] >= 0 else k) - 1)  # the last finite sample
        cause = nonfinite_cause(controller, y[index + (last,)], c[index + (last,)], state_names)
        failures.append(RobotFailure(index, float(failed_at[index]), cause))
        y[index + (slice(k, None),)] = np.nan
        c[index + (slice(k, None),)] = np.nan
    return {"failed": failed, "failed_at": failed_at, "failures": tuple(failures)}


def isolating(on_failure: str) -> bool:
    """Whether :func:`varipole.simulate` stops failed robots (``on_failure="stop"``) instead of raising."""
    if on_failure not in ON_FAILURE:
        raise ScenarioError("on_failure", f"must be one of {', '.join(map(repr, ON_FAILURE))}; got {on_failure!r}.")
    return on_failure == "stop"


def robot_seeds(seeds: ArrayLike | None, batch: tuple[int, ...]) -> NDArray[np.int64] | None:
    """``simulate``'s ``noise_seeds``: whole numbers >= 0 broadcast to the batch's shape, or None.

    Robots with their own seeds keep their noise whatever batch they run
    in, so a batch that stops one failed robot reproduces the others alone.
    """
    if seeds is None:
        return None
    arr = np.asarray(seeds, dtype=object)
    try:
        arr = np.broadcast_to(arr, batch)
    except ValueError:
        raise ScenarioError("noise_seeds", f"its shape {arr.shape} does not broadcast against the batch {batch}.") from None
    return np.array([whole(v, "noise_seeds", minimum=0) for v in arr.reshape(-1)], dtype=np.int64).reshape(batch)

