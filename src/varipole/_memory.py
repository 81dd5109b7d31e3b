"""What a run will allocate, estimated before it allocates anything.

:func:`estimate_run` is calibrated on the built-in laws; :class:`RunSize`
refuses (:class:`~varipole.ResourceError`) a run that would not fit, naming
the setting to change. :func:`varipole.simulate` checks every run with it;
the CLI prints a notice for long ones.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Mapping

from ._errors import ResourceError
from ._grid import TimeGrid
from ._numbers import byte_size, bytes_text

__all__ = ["RunSize", "estimate_run", "scenario_size", "available_memory", "REF_WIDTH", "LONG_RUN_STEPS",
           "CHUNK_STEPS", "FIRST_CHUNK_STEPS"]  # fmt: skip

#: Stage times evaluated per batch of reference computations in ``rk4``.
CHUNK_STEPS = 2048
#: Steps of a run's first chunk where the C loop computes the reference itself: small, so that the integration
#: starts soon; the chunks after it grow by a quarter up to CHUNK_STEPS, their reference computed on a second
#: thread while the chunk before is integrated.
FIRST_CHUNK_STEPS = 256

#: Columns assumed for a reference row (the built-in laws use 10 and 14).
REF_WIDTH = 16
#: Runs with more steps than this print a notice before they start (CLI).
LONG_RUN_STEPS = 10**7


@dataclass(frozen=True)
class RunSize:
    """What a run will allocate, estimated before it allocates anything (see :func:`estimate_run`).

    Attributes
    ----------
    steps, samples, control_samples, robots : int
        Integration steps, output samples, control samples (0 for
        continuous control) and robots in the batch.
    nbytes : int
        Estimated peak memory of :func:`simulate`, bytes.
    key : str
        The setting whose array dominates the estimate: ``sample_dt``
        (output samples), ``dt`` (reference chunks, which grow with
        ``sample_dt / dt``) or ``control.rate`` (control records).
    """

    steps: int
    samples: int
    control_samples: int
    robots: int
    nbytes: int
    key: str

    def describe(self) -> str:
        """``"1e+08 steps, 10000001 samples x 1 robot, about 2.1 GiB"``."""
        return (f"{self.steps:.3g} steps, {self.samples} samples x {self.robots} robot{'s' * (self.robots != 1)}, "
                f"about {bytes_text(self.nbytes)}")  # fmt: skip

    def check(self, max_memory: Any = None) -> None:
        """Raise :class:`ResourceError` if the estimate exceeds ``max_memory`` (default: the memory available).

        ``max_memory`` is a byte count or a text such as ``"2GiB"``; when it is
        given it replaces the machine's available memory as the limit.
        """
        if max_memory is not None:
            limit = byte_size(max_memory, "max_memory")
            what = f"the {bytes_text(limit)} allowed (max_memory, --max-memory)"
        else:
            limit = available_memory()
            what = f"the {bytes_text(limit)} of memory available now" if limit is not None else ""
        if limit is None or self.nbytes <= limit:
            return
        fix = {"sample_dt": "raise `sample_dt` or shorten `duration`", "dt": "raise `dt` or lower `sample_dt`",
               "control.rate": "lower `control.rate` or shorten `duration`",
               "fps": "lower `fps` (or leave out the GIF) or shorten `duration`"}[self.key]  # fmt: skip
        if self.robots > 1:
            fix += ", or simulate fewer robots at once"
        raise ResourceError(self.key, f"the run needs {self.describe()}, more than {what}: {fix}.")


def _size(plant, controller, grid: TimeGrid, batch, sampled, extra=(0, {})) -> RunSize:
    """The :class:`RunSize` of a :func:`simulate` call; ``extra``: a stepped plant's own memory."""
    return estimate_run(
        steps=grid.steps, stride=grid.stride, robots=math.prod(batch), n_state=plant.n_state + controller.n_state,
        n_input=len(controller.input_names), sampled=sampled, control_steps=grid.sub if sampled else 1,
        extra_per_sample=extra[0], extra=extra[1],
    )  # fmt: skip


def scenario_size(scenario: Any) -> RunSize:
    """The :class:`RunSize` of ``scenario.simulate()`` on the model plant (one robot), without running it."""
    return _size(scenario.plant(), scenario.controller(), scenario.grid, (), scenario.hardware.sampled)


def proc_bytes(path: str) -> bytes:
    """The first 4 KiB of a file of /proc, read at its file descriptor (the kernel writes the text anew at
    each read; a few µs, where ``open`` and its buffers take tens). Raises OSError where it cannot be read."""
    fd = os.open(path, os.O_RDONLY)
    try:
        return os.read(fd, 4096)
    finally:
        os.close(fd)


def available_memory() -> int | None:
    """Bytes of memory available now: ``MemAvailable`` of /proc/meminfo, else free pages; ``None`` if unknown."""
    try:
        data = proc_bytes("/proc/meminfo")
        at = data.find(b"\nMemAvailable:")
        if at >= 0:
            return int(data[at + 14 : data.index(b"kB", at)]) * 1024
    except (OSError, ValueError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def estimate_run(
    *,
    steps: int,
    stride: int,
    robots: int,
    n_state: int,
    n_input: int,
    sampled: bool,
    control_steps: int = 1,
    extra_per_sample: int = 0,
    extra: Mapping[str, int] | None = None,
) -> RunSize:
    """Estimate the peak memory of a run from its grid, before allocating (calibrated on the built-ins).

    Per output sample: the states, the commands and about ``REF_WIDTH``
    signals per robot, and a reference row; per reference chunk of
    the continuous loop (at least 2048 steps, a whole number of samples):
    two chunks of ``2 * chunk + 1`` rows alive and their temporaries; per
    control sample of a sampled loop: the noise, measurement, command and
    limit records per robot and a reference row (as Python floats for one
    robot). Measured peaks of the built-in laws are 0.7 to 0.95 of this.

    Parameters
    ----------
    steps, stride : int
        From :func:`sample_grid`.
    robots : int
        Robots in the batch.
    n_state : int
        Plant plus controller state components.
    n_input : int
        Plant inputs.
    sampled : bool
        Sampled-data loop (records per control sample) or continuous ``rk4``.
    control_steps : int
        Integration steps per control sample.
    extra_per_sample : int
        Further bytes per output sample (e.g. a MuJoCo body's records).
    extra : mapping of str to int, optional
        Further bytes by the setting they grow with (e.g. ``{"fps": ...}``
        for the frames of a GIF).
    """
    samples = steps // stride + 1
    per_sample = 8 * (robots * (n_state + n_input + REF_WIDTH) + REF_WIDTH + 1) + extra_per_sample
    parts = {"sample_dt": samples * per_sample}
    n_ctrl = -(-steps // control_steps) if sampled else 0
    if sampled:
        per_ctrl = 8 * robots * (2 * n_state + n_input + 2) + 8 * REF_WIDTH * (5 if robots == 1 else 1)
        parts["control.rate"] = n_ctrl * per_ctrl
    else:
        chunk = min(steps, max(1, CHUNK_STEPS // stride) * stride)
        parts["dt"] = int(3.5 * 8 * (2 * chunk + 1) * REF_WIDTH)
    parts.update(extra or {})
    return RunSize(steps=steps, samples=samples, control_samples=n_ctrl, robots=robots,
                   nbytes=sum(parts.values()), key=max(parts, key=parts.get))  # fmt: skip
