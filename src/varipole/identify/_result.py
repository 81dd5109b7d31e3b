"""The result of an identification: estimates with their intervals, the fit, the excitation verdict."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..models import RobotParams

__all__ = ["Estimate", "Identification", "Z95", "VISIBLE", "CONDITION_TARGET"]

Array = NDArray[np.float64]

#: The two-sided 95 % quantile of the normal distribution.
Z95 = 1.959963984540054
#: A parameter counts as seen when its standard error is at most this fraction of its scale.
VISIBLE = 0.05
#: The excitation is called good when the regression's condition number is at most this.
CONDITION_TARGET = 20.0


@dataclass(frozen=True)
class Estimate:
    """One estimated quantity with its standard error and 95 % interval (``value ± 1.96 std_error``)."""

    name: str
    value: float
    std_error: float
    unit: str = ""

    @property
    def low(self) -> float:
        """Lower end of the 95 % interval."""
        return self.value - Z95 * self.std_error

    @property
    def high(self) -> float:
        """Upper end of the 95 % interval."""
        return self.value + Z95 * self.std_error

    def covers(self, truth: float) -> bool:
        """Whether ``truth`` lies in the 95 % interval."""
        return self.low <= truth <= self.high

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "std_error": self.std_error, "ci95": [self.low, self.high], "unit": self.unit}


@dataclass(frozen=True, eq=False)
class Identification:
    """The result of :func:`identify`.

    Attributes
    ----------
    robot : RobotParams
        The identified robot: ``mass``, ``inertia``, ``com_offset`` estimated,
        ``wheel_radius`` and ``half_track`` as given.
    mass, com_offset, inertia : Estimate
        ``m`` (kg), ``d`` (m), ``I`` (kg m², about the centre of mass).
    covariance : ndarray, shape (3, 3)
        Of ``(m, d, I)``.
    theta : tuple of Estimate
        ``θ1..θ4`` then, with ``friction="contact"``, the drag terms ``c_v``
        (m/s²) and ``c_omega`` (rad/s²).
    theta_covariance : ndarray, shape (p, p)
        Of ``theta``, ``p`` = 4 or 6.
    t : ndarray, shape (k,)
        Times of the windows used (their centres), s.
    measured, predicted : ndarray, shape (k, 2)
        ``(v', ω')`` from the differentiator and from the fitted model (both
        through the same filter; the prediction includes the slip term
        ``u ω`` when used), m/s², rad/s².
    residuals : ndarray, shape (k, 2)
        ``measured - predicted``.
    window : int
        Differentiator window, samples (``window_s`` in s).
    noise : (float, float)
        Estimated noise of ``v`` (m/s) and ``ω`` (rad/s).
    condition_number : float
        Of the regression with unit-norm columns (the larger of the two
        equations'); ``condition_numbers`` per equation ``(v', ω')``.
    unseen : tuple of str
        Parameters the data cannot see: standard error above
        :data:`VISIBLE` of their scale (``|value|``; for ``com_offset`` at
        least 2 % of ``b``).
    consistency : (float, float)
        The minimum-distance statistic and its p-value (χ², 1 degree of freedom).
    lateral_slip : bool
        Whether the sideways slip from the pose was accounted for.
    saturated, excluded : int
        Samples at the torque limit, windows left out because they hold one.
    friction : {"contact", "none"}
    contact_distance : float or None
        ``L`` of the drag contact chosen, m.
    torque_hold : {"zoh", "linear"}
        How the torques were integrated between samples.
    warnings : tuple of str
        What the user should know: a likely saturation, residuals larger than
        the noise, a failed consistency test, a non-physical estimate.
    info : dict
        The candidate windows, rate, samples, duration, source, options.
    """

    robot: RobotParams
    mass: Estimate
    com_offset: Estimate
    inertia: Estimate
    covariance: Array
    theta: tuple[Estimate, ...]
    theta_covariance: Array
    t: Array
    measured: Array
    predicted: Array
    window: int
    window_s: float
    noise: tuple[float, float]
    condition_number: float
    condition_numbers: tuple[float, float]
    unseen: tuple[str, ...]
    consistency: tuple[float, float]
    saturated: int
    excluded: int
    lateral_slip: bool
    friction: str
    contact_distance: float | None
    torque_hold: str
    warnings: tuple[str, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def residuals(self) -> Array:
        """``measured - predicted``, shape (k, 2)."""
        return self.measured - self.predicted

    @property
    def estimates(self) -> tuple[Estimate, Estimate, Estimate]:
        """``(mass, com_offset, inertia)``."""
        return self.mass, self.com_offset, self.inertia

    @property
    def verdict(self) -> str:
        """One line on the excitation."""
        c = self.condition_number
        if self.unseen:
            return (f"poorly excited: the data cannot see {', '.join(self.unseen)} (condition number {c:.3g}); "
                    "drive a planned excitation (`varipole identify --plan`).")  # fmt: skip
        good = "well" if c <= CONDITION_TARGET else "adequately"
        return f"{good} excited: condition number {c:.3g} (target <= {CONDITION_TARGET:g}); every parameter is seen."
