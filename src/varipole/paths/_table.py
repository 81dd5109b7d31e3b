"""The ``[trajectory] type = "path"`` and ``type = "samples"`` tables of a scenario.

Read by :func:`varipole.scenarios.trajectory_from_table`. A ``file`` given
relative is taken relative to the scenario file's folder (the current
folder for a table given from Python without one).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .. import _toml
from .._errors import ScenarioError
from .._numbers import describe, quoted
from ..hardware import Limits
from ..models import RobotParams
from ._csv import read_columns, resolve
from ._geometry import GeometricPath, path_from_expressions, path_from_points
from ._samples import SampledTrajectory
from ._timing import DEFAULT_MARGIN, TimedPath, time_path

__all__ = ["PATH_KEYS", "SAMPLES_KEYS", "trajectory_from_path_table", "trajectory_from_samples_table", "read_route",
           "read_plan"]

#: The keys of a ``type = "path"`` table.
PATH_KEYS = ("type", "points", "file", "x", "y", "s", "smoothing", "timing", "margin", "max_speed", "direction",
             "smooth_time")
#: The keys of a ``type = "samples"`` table.
SAMPLES_KEYS = ("type", "file", "points", "smoothing")
#: Values of a path's ``timing`` key.
TIMINGS = ("limits",)
DIRECTIONS = {"forward": 1, "reverse": -1}


def _smoothing(table: Mapping[str, Any]) -> float | None:
    if "smoothing" not in table:
        return None
    value = _toml.number(table, "smoothing", "trajectory")
    if value < 0:
        raise ScenarioError("trajectory.smoothing", f"must be >= 0 (the noise of the points, m); got {value:g}.")
    return value


def _rows(table: Mapping[str, Any], width: int, what: str) -> np.ndarray:
    """``table["points"]`` as rows of ``width`` numbers (``what``: "[x, y] points", the messages' words)."""
    return np.array(_toml.number_rows(table, "points", "trajectory", width, what, what.rstrip("s")),
                    dtype=float).reshape(-1, width)  # fmt: skip


def read_route(path: str | Path, *, smoothing: float | None = None, direction: int = 1,
               field: str = "trajectory.file") -> GeometricPath:  # fmt: skip
    """A :class:`GeometricPath` through the ``x, y`` columns of a CSV file (a header row; other columns ignored)."""
    cols, lines = read_columns(Path(path), ("x", "y"), field=field)
    pts = np.column_stack([cols["x"], cols["y"]])
    return path_from_points(pts, smoothing=smoothing, direction=direction, field=field, lines=lines,
                            origin=quoted(str(path)))  # fmt: skip


def _file(table: Mapping[str, Any], base: Path | None) -> Path:
    name = _toml.string(table, "file", "trajectory")
    return resolve(name, base)


def trajectory_from_path_table(
    table: Mapping[str, Any], *, base: Path | None = None, limits: Limits | None = None,
    robot: RobotParams | None = None,
) -> TimedPath:  # fmt: skip
    """A geometric path (``points``, ``file`` or ``x``, ``y`` in ``s`` with ``s = [start, end]``) timed within the limits.

    Raises
    ------
    ScenarioError
        Naming the key (and for a file, its line and column).
    """
    _toml.check_keys(table, PATH_KEYS, "trajectory")
    sources = [k for k in ("points", "file", "x") if k in table]
    if len(sources) != 1:
        raise ScenarioError("trajectory", "a path needs exactly one of `points`, `file`, or `x` and `y` "
                            f"(expressions in s, with `s = [start, end]`); got {', '.join(sources) or 'none'}.")  # fmt: skip
    timing = _toml.string(table, "timing", "trajectory", default="limits")
    if timing not in TIMINGS:
        raise ScenarioError("trajectory.timing", f"must be one of {', '.join(map(repr, TIMINGS))}; got {quoted(timing)}.")
    way = _toml.string(table, "direction", "trajectory", default="forward")
    if way not in DIRECTIONS:
        raise ScenarioError("trajectory.direction", f"must be 'forward' or 'reverse'; got {quoted(way)}.")
    smoothing = _smoothing(table)
    if "points" in table:
        path = path_from_points(_rows(table, 2, "[x, y] points"), smoothing=smoothing, direction=DIRECTIONS[way])
    elif "file" in table:
        path = read_route(_file(table, base), smoothing=smoothing, direction=DIRECTIONS[way])
    else:
        for key in ("y", "s"):
            if key not in table:
                raise ScenarioError(f"trajectory.{key}", "is missing (a path in s needs `x`, `y` and `s = [start, end]`).")
        span = table["s"]
        if not isinstance(span, list) or len(span) != 2:
            raise ScenarioError("trajectory.s", f"must be [start, end]; got {describe(span)}.")
        texts = [_toml.string(table, k, "trajectory") for k in ("x", "y")]
        path = path_from_expressions(*texts, tuple(span), direction=DIRECTIONS[way])
    margin = _toml.number(table, "margin", "trajectory", DEFAULT_MARGIN, positive=True)
    max_speed = _toml.number(table, "max_speed", "trajectory", None, positive=True) if "max_speed" in table else None
    smooth = _toml.number(table, "smooth_time", "trajectory", None, positive=True) if "smooth_time" in table else None
    try:
        return time_path(path, limits or Limits(), robot or RobotParams(), margin=margin, max_speed=max_speed,
                         smooth_time=smooth)  # fmt: skip
    except ScenarioError as exc:
        if exc.field in ("margin", "max_speed"):
            raise ScenarioError(f"trajectory.{exc.field}", exc.message) from None
        raise


def trajectory_from_samples_table(table: Mapping[str, Any], *, base: Path | None = None) -> SampledTrajectory:
    """A timed plan from ``file`` (columns ``t, x, y``; optional ``vx, vy``) or ``points = [[t, x, y], ...]``."""
    _toml.check_keys(table, SAMPLES_KEYS, "trajectory")
    if ("file" in table) == ("points" in table):
        raise ScenarioError("trajectory", "a samples trajectory needs exactly one of `file` (a CSV of t, x, y) "
                            "or `points` ([[t, x, y], ...]).")  # fmt: skip
    smoothing = _smoothing(table)
    if "points" in table:
        rows = _rows(table, 3, "[t, x, y] samples")
        return SampledTrajectory(rows[:, 0], rows[:, 1:], smoothing=smoothing, field="trajectory.points")
    return read_plan(_file(table, base), smoothing=smoothing)


def read_plan(path: str | Path, *, smoothing: float | None = None, field: str = "trajectory.file") -> SampledTrajectory:
    """A :class:`SampledTrajectory` from a CSV file with columns ``t, x, y`` (and optionally ``vx, vy``)."""
    cols, lines = read_columns(Path(path), ("t", "x", "y"), field=field, optional=("vx", "vy"))
    vel = np.column_stack([cols["vx"], cols["vy"]]) if "vx" in cols and "vy" in cols else None
    return SampledTrajectory(cols["t"], np.column_stack([cols["x"], cols["y"]]), velocities=vel, smoothing=smoothing,
                             field=field, lines=lines, origin=quoted(str(path)))  # fmt: skip
