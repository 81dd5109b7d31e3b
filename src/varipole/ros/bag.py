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

import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import MissingDependency, ScenarioError
from .._outdir import OutputFolder
from .._run_folder import read_run
from . import messages as msg

try:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
except ImportError:  # pragma: no cover - exercised without the extra
    raise MissingDependency("varipole bag", "rosbags", "ros") from None

__all__ = ["STORAGES", "read_run", "write_bag"]

#: ``--storage`` values and rosbags' plugins.
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}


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

