"""Why a closed loop failed, in words: the cause named in the one line a user reads.

Shared by the continuous simulator (:mod:`varipole.simulation`) and the
sampled-data loop (:mod:`varipole._sampled`), which import it; it imports
neither.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .controllers import Controller

__all__ = ["HUGE_STATE", "LOW_SPEED", "nonfinite_cause"]

#: A state component beyond this size at the last finite sample: the state overflowed, whatever the law.
HUGE_STATE = 1e100
#: A speed below this at the last finite sample of a law without low-speed guard: the division by ``v`` did it.
LOW_SPEED = 0.05


def nonfinite_cause(
    controller: Controller, y: ArrayLike, c: ArrayLike, state_names: tuple[str, ...], failed: ArrayLike = True
) -> str:
    """Why a loop became non-finite right after the finite sample ``(y, c)``, for an error message.

    Parameters
    ----------
    controller : Controller
    y, c : array_like, shape (..., n_plant_state) and (..., n_state)
        The plant and controller state at the last finite sample.
    state_names : tuple of str
        Names of the plant state.
    failed : array_like of bool, shape (...)
        The robots of the batch that became non-finite.

    Returns
    -------
    str
        A state that grew too large for floating point (a component beyond
        :data:`HUGE_STATE`: an unstable loop, or an initial state too
        large); else a law dividing by a speed gone below :data:`LOW_SPEED`
        with no low-speed guard (singular at zero speed); else the last
        finite state.
    """
    y, c = np.asarray(y, dtype=float), np.asarray(c, dtype=float)
    batch = np.broadcast_shapes(y.shape[:-1], c.shape[:-1], np.shape(failed))
    s = np.concatenate([np.broadcast_to(y, batch + y.shape[-1:]), np.broadcast_to(c, batch + c.shape[-1:])], axis=-1)
    s = s.reshape(-1, s.shape[-1])
    rows = np.flatnonzero(np.broadcast_to(failed, batch)) if batch else np.zeros(1, dtype=int)
    rows = rows if rows.size else np.arange(s.shape[0])
    names = tuple(state_names) + tuple(f"c.{n}" for n in controller.state_names)
    robot, j = np.unravel_index(np.argmax(np.nan_to_num(np.abs(s[rows]), nan=0.0)), (rows.size, s.shape[-1]))
    robot = int(rows[robot])
    where = f" (robot {tuple(int(i) for i in np.unravel_index(robot, batch))})" if batch else ""
    if abs(s[robot, j]) > HUGE_STATE:
        return (f"the state grew too large for floating point ({names[j]} = {s[robot, j]:.3g}{where} at the last "
                "finite sample): an unstable loop (see `varipole gains`) or an initial state too large")  # fmt: skip
    speed = getattr(controller, "speed", None)
    if speed is not None and getattr(controller, "v_min", None) == 0.0:
        v = np.abs(np.broadcast_to(speed(y, c), batch)).reshape(-1)
        robot = int(rows[np.argmin(v[rows])])
        if v[robot] < LOW_SPEED:
            where = f" (robot {tuple(int(i) for i in np.unravel_index(robot, batch))})" if batch else ""
            return (f"the law divides by the speed, down to |v| = {v[robot]:.3g} m/s{where} at the last finite "
                    'sample: it is singular at zero speed (control.low_speed = "guard" bounds the division)')  # fmt: skip
    named = ", ".join(f"{n} = {x:.4g}" for n, x in zip(names, s[robot]))
    return f"the last finite sample was {named}{where}"
