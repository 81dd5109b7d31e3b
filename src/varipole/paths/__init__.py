"""Paths in, within the limits: geometric paths, timed plans and limit-aware timing.

* :func:`path_from_points`, :func:`path_from_expressions`: a :class:`GeometricPath`
  (no clock), quintic splines split at cusps.
* :func:`time_path`: the fastest smooth timing within a margin of the limits,
  a :class:`TimedPath` (a :class:`~varipole.trajectories.Trajectory`).
* :class:`SampledTrajectory`: a timed plan made elsewhere (rows ``t, x, y``).
* :func:`trajectory_from_path_table`, :func:`trajectory_from_samples_table`: the
  ``[trajectory] type = "path"`` and ``"samples"`` tables of a scenario.
"""

from ._geometry import GeometricPath, PathSegment, cusp_indices, path_from_expressions, path_from_points
from ._samples import SampledTrajectory
from ._table import read_plan, read_route, trajectory_from_path_table, trajectory_from_samples_table
from ._timing import DEFAULT_MARGIN, TimedPath, demands, time_path

__all__ = [
    "GeometricPath",
    "PathSegment",
    "SampledTrajectory",
    "TimedPath",
    "DEFAULT_MARGIN",
    "cusp_indices",
    "demands",
    "path_from_expressions",
    "path_from_points",
    "read_plan",
    "read_route",
    "time_path",
    "trajectory_from_path_table",
    "trajectory_from_samples_table",
]
