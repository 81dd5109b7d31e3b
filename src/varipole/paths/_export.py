"""A timed trajectory written as a plan CSV (``t, x, y, vx, vy, ax, ay``), readable back as ``type = "samples"``."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from .._errors import OutputError
from .._numbers import quoted, real
from ..trajectories import Trajectory

__all__ = ["PLAN_COLUMNS", "plan_table", "write_plan"]

#: The columns of a plan file.
PLAN_COLUMNS = ("t", "x", "y", "vx", "vy", "ax", "ay")


def plan_table(trajectory: Trajectory, end_time: float, sample_dt: float) -> np.ndarray:
    """Rows ``t, x, y, vx, vy, ax, ay`` every ``sample_dt`` from 0, the last at ``end_time``: shape (N, 7)."""
    sample_dt = real(sample_dt, "sample_dt", positive=True)
    n = max(1, int(np.ceil(end_time / sample_dt - 1e-9)))
    t = np.minimum(np.arange(n + 1) * sample_dt, end_time)
    flag = trajectory.flag(t, 3)
    return np.column_stack([t, flag[:, 0], flag[:, 1], flag[:, 2]])


def write_plan(path: str | os.PathLike[str], table: np.ndarray, *, overwrite: bool = False,
               field: str = "--out") -> None:  # fmt: skip
    """Write ``table`` as CSV to ``path`` atomically (a temporary file beside it, then a rename).

    An existing file is replaced only with ``overwrite``; a folder, a symbolic link or a
    missing parent folder is refused (:class:`~varipole.OutputError`), and nothing is written.
    """
    target = Path(path)
    shown = quoted(str(target))
    if target.is_symlink():
        raise OutputError(field, f"{shown} is a symbolic link; varipole does not write through links.")
    if target.is_dir():
        raise OutputError(field, f"{shown} is a folder; give a file name for the plan CSV.")
    if target.exists() and not overwrite:
        raise OutputError(field, f"{shown} exists; give --overwrite to replace it, or another name.")
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(field, f"the folder of {shown} does not exist.")
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".varipole.tmp", dir=parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(PLAN_COLUMNS) + "\n")
            for row in table:
                f.write(",".join(repr(float(v)) for v in row) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
