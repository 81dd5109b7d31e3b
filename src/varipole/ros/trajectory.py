"""A ROS 2 bag as the desired trajectory: ``[trajectory] type = "bag"``.

Read by :func:`varipole.scenarios.trajectory_from_table` (needs the ``ros``
extra's rosbags). An ``Odometry`` topic is a timed trajectory; a ``Path``
topic, with increasing pose stamps, too.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._errors import MissingDependency, ScenarioError

try:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - exercised without the extra
    raise MissingDependency("a bag trajectory", "rosbags", "ros") from None

__all__ = ["MAX_BAG_POINTS", "trajectory_from_bag"]


#: Most waypoints a bag trajectory keeps (evenly spaced messages; the quintic spline runs through them).
MAX_BAG_POINTS = 200


def trajectory_from_bag(table: Any) -> Any:
    """The ``[trajectory] type = "bag"`` trajectory: ``file`` (a ROS 2 bag folder) and ``topic``.

    An ``nav_msgs/msg/Odometry`` topic is a timed trajectory: its positions at
    their header stamps (relative to the first). A ``nav_msgs/msg/Path``
    topic (its last message) is taken with its poses' stamps, which must
    increase (a path without times needs a time parametrisation, not done
    here). At most ``points`` (default :data:`MAX_BAG_POINTS`) evenly spaced
    messages are kept and joined by :class:`~varipole.trajectories.WaypointTrajectory`
    (at rest at both ends).

    Raises
    ------
    ScenarioError
        Naming ``trajectory.file``, ``trajectory.topic`` or ``trajectory.points``.
    """
    from .._numbers import whole
    from ..trajectories import WaypointTrajectory

    unknown = set(table) - {"type", "file", "topic", "points"}
    if unknown:
        raise ScenarioError(f"trajectory.{sorted(unknown)[0]}", "is not a key of a bag trajectory (file, topic, points).")
    for key in ("file", "topic"):
        if not isinstance(table.get(key), str) or not table[key]:
            raise ScenarioError(f"trajectory.{key}", f"must be a text; got {table.get(key)!r}.")
    points = whole(table.get("points", MAX_BAG_POINTS), "trajectory.points", minimum=2)
    try:
        reader = Reader(table["file"])
        reader.open()
    except Exception as exc:  # rosbags' errors for a missing or malformed bag
        raise ScenarioError("trajectory.file", f"must be a ROS 2 bag folder; {table['file']!r}: {exc}.") from None
    try:
        conns = [c for c in reader.connections if c.topic == table["topic"]]
        if not conns:
            have = ", ".join(sorted({c.topic for c in reader.connections}))
            raise ScenarioError("trajectory.topic", f"no topic {table['topic']!r} in the bag; it has {have}.")
        kind = conns[0].msgtype
        if kind not in ("nav_msgs/msg/Odometry", "nav_msgs/msg/Path"):
            raise ScenarioError("trajectory.topic", f"must be a nav_msgs/msg/Odometry or nav_msgs/msg/Path topic; "
                                f"{table['topic']!r} is {kind}.")  # fmt: skip
        store = get_typestore(Stores.ROS2_HUMBLE)
        decoded: list[Any] = [store.deserialize_cdr(data, kind) for _, _, data in reader.messages(connections=conns)]
    finally:
        reader.close()
    if kind == "nav_msgs/msg/Path":
        stamped = [(p.header.stamp, p.pose.position) for p in (decoded[-1].poses if decoded else [])]
    else:
        stamped = [(m.header.stamp, m.pose.pose.position) for m in decoded]
    rows = np.array([[s.sec * 1e9 + s.nanosec, p.x, p.y] for s, p in stamped], dtype=float).reshape(-1, 3)
    if len(rows) < 2 or not np.all(np.diff(rows[:, 0]) > 0):
        raise ScenarioError("trajectory.topic", f"needs at least 2 messages (poses) with increasing stamps; "
                            f"{table['topic']!r} has {len(rows)}.")  # fmt: skip
    keep = np.unique(np.round(np.linspace(0, len(rows) - 1, min(points, len(rows)))).astype(int))
    rows = rows[keep]
    return WaypointTrajectory((rows[:, 0] - rows[0, 0]) * 1e-9, rows[:, 1:], field="trajectory")
