"""A recorded drive from a ROS 2 bag: odometry and wheel-effort topics, resampled to a constant rate.

Read with `rosbags <https://gitlab.com/ternaris/rosbags>`_ (an optional
dependency, ``pip install 'varipole[ros]'``), imported only here:

* odometry, ``nav_msgs/msg/Odometry``: ``v = twist.twist.linear.x``,
  ``ω = twist.twist.angular.z``, the pose from ``pose.pose`` (yaw from the
  quaternion), stamped by its header (the bag's log time if the header is 0);
* wheel efforts, ``std_msgs/msg/Float64MultiArray`` with two values, left
  wheel first (as ``varipole bag`` and a ros2_control effort controller
  listing the left joint first write them; ``right_first`` swaps), stamped
  by the bag's log time.

The drive is sampled at the odometry's median rate from the first time both
topics have spoken: speeds and pose linearly interpolated, torques held from
the last command (a command is applied until the next).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .._errors import MissingDependency, ScenarioError

__all__ = ["bag_columns"]


def bag_columns(path: str | os.PathLike[str], *, odom_topic: str = "/odom",
                effort_topic: str = "/effort_controller/commands", right_first: bool = False) -> dict[str, np.ndarray]:  # fmt: skip
    """The drive recorded in a ROS 2 bag, as columns (see the module's notes).

    Returns
    -------
    dict
        ``t`` (from 0), ``v``, ``omega``, ``tau_r``, ``tau_l``, each (n,), and
        ``pose`` (n, 3), for :class:`~varipole.identify.Drive`.

    Raises
    ------
    MissingDependency
        rosbags is not installed.
    ScenarioError
        The bag cannot be read, a topic is missing, of another type or too
        short, an effort message does not hold two values.
    """
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise MissingDependency("reading a ROS 2 bag", "rosbags", "ros") from None
    p = Path(path)
    odom, effort = [], []
    try:
        with AnyReader([p]) as reader:
            found = {c.topic: c.msgtype for c in reader.connections}
            for topic, kind, option in ((odom_topic, "nav_msgs/msg/Odometry", "odom_topic"),
                                        (effort_topic, "std_msgs/msg/Float64MultiArray", "effort_topic")):  # fmt: skip
                if topic not in found:
                    raise ScenarioError(option, f"the bag {str(p)!r} has no topic {topic!r}; it has "
                                        f"{', '.join(sorted(found)) or 'none'}.")  # fmt: skip
                if found[topic] != kind:
                    raise ScenarioError(option, f"{topic!r} carries {found[topic]}; {kind} is needed.")
            wanted = [c for c in reader.connections if c.topic in (odom_topic, effort_topic)]
            for conn, stamp, raw in reader.messages(connections=wanted):
                m = reader.deserialize(raw, conn.msgtype)
                if conn.topic == odom_topic:
                    ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec or stamp
                    q = m.pose.pose.orientation
                    yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                    odom.append((ns, m.twist.twist.linear.x, m.twist.twist.angular.z,
                                 m.pose.pose.position.x, m.pose.pose.position.y, yaw))  # fmt: skip
                else:
                    data = np.asarray(m.data, dtype=float)
                    if data.size != 2:
                        raise ScenarioError("effort_topic", f"{effort_topic!r} must hold two efforts (the wheels); "
                                            f"a message at {stamp * 1e-9:.9g} s holds {data.size}.")  # fmt: skip
                    left, right = (data[1], data[0]) if right_first else (data[0], data[1])
                    effort.append((stamp, right, left))
    except ScenarioError:
        raise
    except Exception as exc:  # rosbags' own errors: a broken or foreign file
        raise ScenarioError("DATA", f"cannot read the bag {str(p)!r}: {exc}.") from None
    for rows, option, topic in ((odom, "odom_topic", odom_topic), (effort, "effort_topic", effort_topic)):
        if len(rows) < 2:
            raise ScenarioError(option, f"{topic!r} has {len(rows)} message(s) in {str(p)!r}; a drive needs many.")
    o = np.array(sorted(odom))
    e = np.array(sorted(effort))
    t_o, t_e = o[:, 0] * 1e-9, e[:, 0] * 1e-9
    step = float(np.median(np.diff(t_o)))
    if not step > 0:
        raise ScenarioError("odom_topic", f"the stamps of {odom_topic!r} do not increase.")
    start, end = max(t_o[0], t_e[0]), t_o[-1]
    n = int(math.floor((end - start) / step + 1e-9)) + 1
    t = start + step * np.arange(max(n, 0))
    cols = [np.interp(t, t_o, o[:, k]) for k in range(1, 6)]
    cols[4] = np.interp(t, t_o, np.unwrap(o[:, 5]))
    held = np.searchsorted(t_e, t + 1e-9 * step, side="right") - 1  # the last command at or before t
    v, w, x, y, yaw = cols
    return {"t": t - t[0] if t.size else t, "v": v, "omega": w, "tau_r": e[held, 1], "tau_l": e[held, 2],
            "pose": np.stack([x, y, yaw], axis=-1)}  # fmt: skip
