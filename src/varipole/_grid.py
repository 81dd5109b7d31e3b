"""The time grid of a run, checked in one place: integration steps, output samples, control periods.

:func:`sample_grid` and :func:`control_grid` are pure rules on numbers; the
scenario reader, the simulator, the sampled-data loop and the MuJoCo loop
all call them, so a grid is refused with the same message whoever reads it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from ._errors import ScenarioError
from ._numbers import real

__all__ = ["MAX_STEPS", "TimeGrid", "sample_grid", "control_grid"]


#: Most integration steps one run may take (``duration / dt``): beyond, a run
#: takes hours even compiled, and the step grid's float arithmetic degrades.
MAX_STEPS = 2**31


def _seconds(value: Any, key: str) -> float:
    """A time-grid key: a positive finite number of seconds."""
    try:
        return real(value, key, positive=True)
    except ScenarioError:
        raise ScenarioError(key, f"must be a positive finite number of seconds; got {value!r}.") from None


def sample_grid(duration: float, dt: float, sample_dt: float) -> tuple[int, int]:
    """Validate the time grid; return ``(steps, stride)``.

    ``sample_dt`` must be a whole multiple of ``dt`` and ``duration`` of
    ``sample_dt`` (to 1e-9 relative), so every sample falls on a step; the
    run may take at most :data:`MAX_STEPS` steps. Ratios are compared as
    floats before any rounding, so ``duration = 1e308`` or ``dt = 5e-324``
    are refused naming the key, not overflowed.
    """
    duration, dt, sample_dt = (_seconds(v, k) for k, v in (("duration", duration), ("dt", dt), ("sample_dt", sample_dt)))
    per_sample, samples_f = sample_dt / dt, duration / sample_dt  # inf or 0.0 on over/underflow
    if not per_sample <= MAX_STEPS:
        raise ScenarioError("dt", f"`sample_dt` / `dt` = {sample_dt:g} s / {dt:g} s is {per_sample:.3g} steps per "
                            f"sample; at most {MAX_STEPS} steps per run: raise `dt` or lower `sample_dt`.")  # fmt: skip
    stride = round(per_sample)
    if stride < 1 or abs(stride * dt - sample_dt) > 1e-9 * sample_dt:
        raise ScenarioError("sample_dt", f"must be a whole multiple of `dt` = {dt:g}; got {sample_dt:g}.")
    if not samples_f * stride <= MAX_STEPS:
        key, fix = ("duration", "shorten `duration`") if samples_f > MAX_STEPS else ("dt", "raise `dt` or shorten `duration`")
        raise ScenarioError(key, f"{duration:g} s at `dt` = {dt:g} s is {samples_f * stride:.3g} steps; at most "
                            f"{MAX_STEPS} steps per run: {fix}.")  # fmt: skip
    samples = round(samples_f)
    if samples < 1 or abs(samples * sample_dt - duration) > 1e-9 * duration:
        raise ScenarioError("duration", f"must be a whole multiple of `sample_dt` = {sample_dt:g}; got {duration:g}.")
    return samples * stride, stride


def control_grid(period: float | None, dt: float) -> tuple[float, int]:
    """``(period, steps per period)``; no rate means a sample every step."""
    period = dt if period is None else period
    sub = round(period / dt)
    if sub < 1 or abs(sub * dt - period) > 1e-9 * period:
        raise ScenarioError(
            "control.rate", f"its period 1/rate = {period:g} s must be a whole multiple of `dt` = {dt:g} s."
        )
    return period, sub


@dataclass(frozen=True)
class TimeGrid:
    """A run's time grid, checked once when made: steps of ``dt``, samples every ``sample_dt``, control periods.

    Parameters
    ----------
    duration, dt, sample_dt : float
        Seconds (see :func:`sample_grid` for the rules).
    control_period : float or None
        ``1/control.rate``, a whole multiple of ``dt``; ``None``: a control
        sample every step.

    Attributes
    ----------
    steps : int
        Integration steps.
    stride : int
        Steps per output sample.
    period : float
        Control period, s (``dt`` without a rate).
    sub : int
        Steps per control period.
    """

    duration: float
    dt: float
    sample_dt: float
    control_period: float | None = None
    steps: int = field(init=False)
    stride: int = field(init=False)
    period: float = field(init=False)
    sub: int = field(init=False)

    def __post_init__(self) -> None:
        steps, stride = sample_grid(self.duration, self.dt, self.sample_dt)
        period, sub = control_grid(self.control_period, float(self.dt))
        for name, value in (("duration", float(self.duration)), ("dt", float(self.dt)),
                            ("sample_dt", float(self.sample_dt)), ("steps", steps), ("stride", stride),
                            ("period", period), ("sub", sub)):  # fmt: skip
            object.__setattr__(self, name, value)

    @property
    def samples(self) -> int:
        """Output samples, the first at the start included."""
        return self.steps // self.stride + 1

    @property
    def control_samples(self) -> int:
        """Control samples of a sampled run."""
        return -(-self.steps // self.sub)

