"""``varipole bag``: a finished run as a ROS 2 bag (MCAP or SQLite 3 storage).

The run is a folder ``varipole run`` wrote (``trajectory.csv`` and
``summary.json``). The bag holds, stamped in run time (``t = 0`` is the
epoch), at every output sample:

* ``/odom`` (``nav_msgs/msg/Odometry``, frames ``odom`` -> ``base_link``),
* ``/tf`` (``tf2_msgs/msg/TFMessage``, the same transform),
* the command: ``/cmd_vel`` (``geometry_msgs/msg/Twist``) for the kinematic
  model, ``/effort_controller/commands`` (``std_msgs/msg/Float64MultiArray``,
  left wheel first) for the dynamic one,
* ``/varipole/reference`` (``geometry_msgs/msg/PoseStamped``) and
  ``/varipole/error`` (``geometry_msgs/msg/Vector3Stamped``: ``e1, e2, |e|``),

and ``/plan`` (``nav_msgs/msg/Path``, the desired path) once at ``t = 0``.
Messages are written by :mod:`varipole.ros.messages` (the bytes are ROS 2's
CDR); rosbags writes the bag and its ROS 2 message definitions.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import MissingDependency, ScenarioError
from .._outdir import OutputFolder
from . import messages as msg

try:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - exercised without the extra
    raise MissingDependency("varipole bag", "rosbags", "ros") from None

__all__ = ["STORAGES", "read_run", "write_bag"]

#: ``--storage`` values and rosbags' plugins.
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


def read_run(run_dir: str | os.PathLike[str], *, field: str = "DIR") -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(summary, columns)`` of a run folder: ``summary.json`` and ``trajectory.csv`` by column name.

    Raises
    ------
    ScenarioError
        Not a run folder of varipole (a file missing, unreadable or of another shape).
    """
    folder = Path(run_dir)
    try:
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        with open(folder / "trajectory.csv", encoding="utf-8") as f:
            header = f.readline().strip().split(",")
            table = np.loadtxt(f, delimiter=",", ndmin=2)
    except (OSError, ValueError) as exc:
        raise ScenarioError(field, f"must be a folder `varipole run` wrote (summary.json and trajectory.csv); "
                            f"{os.fspath(run_dir)!r}: {getattr(exc, 'strerror', None) or exc}.") from None  # fmt: skip
    model = summary.get("model") if isinstance(summary, dict) else None
    need = {"t", "x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2"} | (
        {"tau_r", "tau_l"} if model == "dynamic" else set())  # fmt: skip
    if model not in ("kinematic", "dynamic") or not need <= set(header) or table.shape[1] != len(header):
        raise ScenarioError(field, f"must be a folder `varipole run` wrote; {os.fspath(run_dir)!r} has no model "
                            "or lacks columns of trajectory.csv.")  # fmt: skip
    return summary, {name: table[:, j] for j, name in enumerate(header)}


def _headings(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The heading of a sampled path, from its differences (the last repeats the one before)."""
    if len(x) < 2:
        return np.zeros_like(x)
    h = np.arctan2(np.diff(y), np.diff(x))
    return np.append(h, h[-1])


def _messages(summary: dict[str, Any], col: dict[str, np.ndarray]):
    """``(topic, ros type, ns, message)`` of the whole run, in time order."""
    t = col["t"]
    stamps = [round(s * 1e9) for s in t.tolist()]
    heading_d = _headings(col["x_d"], col["y_d"])
    kinematic = summary["model"] == "kinematic"
    plan = msg.Path(header=msg.Header(stamp=msg.to_stamp(0), frame_id="odom"), poses=[
        msg.PoseStamped(header=msg.Header(stamp=msg.to_stamp(ns), frame_id="odom"), pose=msg.pose(xd, yd, hd))
        for ns, xd, yd, hd in zip(stamps, col["x_d"].tolist(), col["y_d"].tolist(), heading_d.tolist())])
    yield "/plan", plan, stamps[0] if stamps else 0
    rows = zip(stamps, *(col[k].tolist() for k in ("x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2")),
               heading_d.tolist(), *((col["tau_r"].tolist(), col["tau_l"].tolist()) if not kinematic else ()))
    for ns, x, y, theta, v, w, xd, yd, e1, e2, hd, *tau in rows:
        header = msg.Header(stamp=msg.to_stamp(ns), frame_id="odom")
        pose = msg.pose(x, y, theta)
        twist = msg.Twist(linear=msg.Vector3(v, 0.0, 0.0), angular=msg.Vector3(0.0, 0.0, w))
        yield "/odom", msg.Odometry(header=header, child_frame_id="base_link", pose=msg.PoseWithCovariance(pose=pose),
                                    twist=msg.TwistWithCovariance(twist=twist)), ns  # fmt: skip
        transform = msg.Transform(translation=msg.Vector3(x, y, 0.0), rotation=pose.orientation)
        yield "/tf", msg.TFMessage(transforms=[msg.TransformStamped(header=header, child_frame_id="base_link",
                                                                    transform=transform)]), ns  # fmt: skip
        if kinematic:
            yield "/cmd_vel", twist, ns
        else:
            dims = [msg.MultiArrayDimension(label="wheels", size=2, stride=2)]
            yield "/effort_controller/commands", msg.Float64MultiArray(
                layout=msg.MultiArrayLayout(dim=dims), data=[tau[1], tau[0]]), ns  # fmt: skip
        yield "/varipole/reference", msg.PoseStamped(header=header, pose=msg.pose(xd, yd, hd)), ns
        yield "/varipole/error", msg.Vector3Stamped(header=header, vector=msg.Vector3(e1, e2, math.hypot(e1, e2))), ns


def write_bag(
    run_dir: str | os.PathLike[str],
    out: str | os.PathLike[str] | OutputFolder,
    *,
    storage: str = "mcap",
) -> dict[str, int]:
    """Write the run in ``run_dir`` as a ROS 2 bag folder ``out``, atomically; return messages per topic.

    Parameters
    ----------
    run_dir : path-like
        A folder ``varipole run`` wrote.
    out : path-like or OutputFolder
        The bag folder (replaced whole only if varipole wrote it, see
        :mod:`varipole._outdir`).
    storage : {"mcap", "sqlite3"}

    Raises
    ------
    ScenarioError
        ``run_dir`` is not a run folder, or ``storage`` unknown.
    OutputError
        ``out`` is refused; nothing is written.
    """
    if storage not in STORAGES:
        raise ScenarioError("--storage", f"must be one of {', '.join(STORAGES)}; got {storage!r}.")
    summary, col = read_run(run_dir)
    from ..export import atomic_folder

    store = get_typestore(Stores.ROS2_HUMBLE)
    counts: dict[str, int] = {}
    with atomic_folder(out) as tmp:
        inner = tmp / Path(os.fspath(out)).name  # rosbags makes the bag folder itself; its files move up after
        with Writer(inner, version=9, storage_plugin=STORAGES[storage]) as writer:
            connections: dict[str, Any] = {}
            for topic, message, ns in _messages(summary, col):
                if topic not in connections:
                    connections[topic] = writer.add_connection(topic, msg.ros_name(type(message)), typestore=store)
                writer.write(connections[topic], ns, message.serialize())
                counts[topic] = counts.get(topic, 0) + 1
        for item in inner.iterdir():
            shutil.move(str(item), tmp / item.name)
        inner.rmdir()
    return counts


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
    from rosbags.rosbag2 import Reader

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
        decoded = [store.deserialize_cdr(data, kind) for _, _, data in reader.messages(connections=conns)]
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
