"""The settling time of a run: one definition for ``summary.json`` and ``varipole compare``."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["SETTLE_TOLERANCE", "settle_time"]

#: A run has settled when the distance ``|(e1, e2)|`` stays below this until the end, m.
SETTLE_TOLERANCE = 0.01


def settle_time(t: ArrayLike, distance: ArrayLike, tolerance: float = SETTLE_TOLERANCE) -> float:
    """The first sample time after which ``distance`` stays below ``tolerance`` until the end.

    Parameters
    ----------
    t : array_like, shape (T,)
        Sample times, increasing, s.
    distance : array_like, shape (T,)
        ``|(e1, e2)|`` at those times, m.
    tolerance : float
        m.

    Returns
    -------
    float
        ``t[k]`` for the smallest ``k`` with ``distance[k:] < tolerance``;
        ``inf`` if the last sample is not below it (never settled).
    """
    t, d = np.asarray(t, dtype=float), np.asarray(distance, dtype=float)
    outside = np.flatnonzero(~(d < tolerance))  # NaN counts as outside
    if outside.size == 0:
        return float(t[0])
    last = int(outside[-1])
    return math.inf if last == t.size - 1 else float(t[last + 1])
