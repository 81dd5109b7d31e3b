"""Time scaling under saturation (``[control] time_scaling = true``): the reference's clock slows down.

When a command exceeds a limit, the reference is followed more slowly:
``z_d(t) = z(s(t))`` with ``ṡ < 1`` (Dahl and Nielsen, "Torque-limited path
following by on-line trajectory time scaling", IEEE Trans. Robotics and
Automation, 1990), and ``ṡ`` returns to 1 when the limits allow. ``ṡ`` is
the factor of a :class:`~varipole.poles.PoleScale`: after each control
sample it heads for ``ṡ · sqrt(margin / ratio)`` (not below ``min_scale``)
when the command/limit ratio exceeded ``margin``, else for 1, through a
critically damped third-order filter with its jerk held over each period; so
``s``, ``ṡ``, ``s̈`` are continuous and ``s⃛`` is known exactly at every
control sample, as the laws need. The clock keeps its history, so the
reference can be evaluated at any past time (the run's records).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._errors import ScenarioError
from .._series import check_order
from ..poles import PoleScale
from ..trajectories import Trajectory
from ._timing import compose

__all__ = ["ClockScale", "TimeScaledTrajectory"]


class ClockScale(PoleScale):
    """``ṡ`` as a limit-driven factor, with ``s = ∫ ṡ`` and the history of both.

    Parameters are those of :class:`~varipole.poles.PoleScale` (``min_scale``: the slowest clock rate).
    """

    def reset(self, batch: tuple[int, ...], t0: float = 0.0) -> None:
        """Start a run at ``s = t0``, ``ṡ = 1``; one robot only (the reference is shared)."""
        if batch:
            raise ScenarioError("control.time_scaling", f"slows one robot's reference; got a batch of {batch}.")
        super().reset(batch, t0)
        self.s = float(t0)
        self._rows: list[tuple[float, ...]] = []  # per finished period: t, s, ṡ, s̈, s⃛(t), s⁗ (held)

    def follow(self, target: ArrayLike, period: float) -> None:
        """Advance one period (see :meth:`PoleScale.follow`), integrating ``s`` exactly."""
        t, (v, a, j) = self.time, (float(x) for x in self.state[..., :3])
        super().follow(target, period)
        snap = (float(self.state[..., 2]) - j) / period  # the jerk of ṡ held over the period: s⁗
        self._rows.append((t, self.s, v, a, j, snap))
        self.s += v * period + a * period**2 / 2 + j * period**3 / 6 + snap * period**4 / 24

    def derivatives(self, t: ArrayLike, count: int) -> list[NDArray[np.float64]]:
        """``s, ṡ, s̈, …`` (``count`` of them) at ``t``: exact within every finished period, then extrapolated."""
        t = np.asarray(t, dtype=float)
        now = (self.time, self.s, *(float(x) for x in self.state[..., :3]), 0.0)
        if np.all(t >= self.time):  # during a run: the current period
            rows, i = np.array([now]), np.zeros(t.shape, dtype=int)
        else:
            rows = np.array(self._rows + [now])
            i = np.clip(np.searchsorted(rows[:, 0], t, side="right") - 1, 0, len(rows) - 1)
        tau = t - rows[i, 0]
        c = [rows[i, 1], rows[i, 2], rows[i, 3], rows[i, 4], rows[i, 5]]  # s and its derivatives, Taylor at t_i
        out = []
        for n in range(count):
            term = np.zeros_like(tau)
            for m in range(n, 5):
                term = term + c[m] * tau ** (m - n) / float(np.prod(np.arange(1, m - n + 1)))
            out.append(term)
        return out

    def history(self) -> tuple[NDArray, NDArray, NDArray]:
        """``(t, s, ṡ)`` at the control samples so far."""
        rows = np.array(self._rows + [(self.time, self.s, float(self.state[..., 0]), 0.0, 0.0, 0.0)])
        return rows[:, 0], rows[:, 1], rows[:, 2]


class TimeScaledTrajectory(Trajectory):
    """``z(s(t))``: a trajectory followed on the clock of a :class:`ClockScale`.

    Parameters
    ----------
    base : Trajectory
    clock : ClockScale
        Its ``ṡ`` is driven by the sampled loop (as limit-aware poles' factor is).
    """

    def __init__(self, base: Trajectory, clock: ClockScale | None = None) -> None:
        self.base = base
        self.clock = clock if clock is not None else ClockScale()
        self.info: Mapping[str, Any] = dict(getattr(base, "info", None) or {}) | {"time_scaling": True}

    def flag(self, t: ArrayLike, count: int) -> NDArray[np.float64]:
        """Derivatives ``0 … count-1`` of ``z(s(t))``: shape ``(..., count, 2)``."""
        d = self.clock.derivatives(t, count)
        base = self.base.flag(d[0], count)
        return compose([base[..., k, :] for k in range(count)], d[1:])

    def __call__(self, t: ArrayLike, order: int = 0) -> NDArray[np.float64]:
        order = check_order(order)
        return self.flag(t, order + 1)[..., order, :]

    def __repr__(self) -> str:
        return f"TimeScaledTrajectory({self.base!r})"
