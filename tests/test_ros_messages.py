"""varipole.ros.messages: every message's bytes are rosbags' CDR serialization of the same message.

rosbags is an independent, pure-Python implementation of ROS 2's message
definitions and CDR; its ROS 2 Humble type store is the oracle for field
names, order, types and the encoding (alignment included).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from varipole.ros import messages as m  # noqa: E402

STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_HUMBLE)


def to_rosbags(msg):
    """The same message built from rosbags' own class (fields by name: a missing or extra one fails)."""
    cls = STORE.types[m.ros_name(type(msg))]
    values = {}
    for name in msg.__dataclass_fields__:
        value = getattr(msg, name)
        if hasattr(value, "__idl_typename__"):
            value = to_rosbags(value)
        elif isinstance(value, list) and value and hasattr(value[0], "__idl_typename__"):
            value = [to_rosbags(v) for v in value]
        elif isinstance(value, list):
            value = np.array(value, dtype=np.float64)
        values[name] = value
    return cls(**values)


def header(sec=1_765_000_000, nanosec=123_456_789, frame="odom"):
    return m.Header(stamp=m.Time(sec=sec, nanosec=nanosec), frame_id=frame)


def twist(v=0.31, w=-1.25):
    return m.Twist(linear=m.Vector3(v, 0.0, 0.0), angular=m.Vector3(0.0, 0.0, w))


def stamped_pose(i):
    return m.PoseStamped(header=header(nanosec=i, frame="map"), pose=m.pose(0.1 * i, -0.2 * i, 0.3 * i))


#: One message of every type varipole uses, with unaligned strings and odd lengths where they can be.
SAMPLES = {
    "Time": m.Time(sec=-3, nanosec=999_999_999),
    "Header": header(frame="base_link"),
    "Vector3": m.Vector3(1.5, -2.0, 3.25),
    "Vector3Stamped": m.Vector3Stamped(header=header(frame="o"), vector=m.Vector3(1e-9, -0.5, 0.5)),
    "Point": m.Point(1.0, 2.0, 0.0),
    "Quaternion": m.quaternion(0.7),
    "Pose": m.pose(1.0, -2.0, 3.0),
    "PoseStamped": stamped_pose(7),
    "PoseWithCovariance": m.PoseWithCovariance(pose=m.pose(0.5, 0.25, -1.0), covariance=[i / 7 for i in range(36)]),
    "Twist": twist(),
    "TwistStamped": m.TwistStamped(header=header(frame="ab"), twist=twist(-0.1, 2.0)),
    "TwistWithCovariance": m.TwistWithCovariance(twist=twist(), covariance=[float(i) for i in range(36)]),
    "Odometry": m.Odometry(
        header=header(frame="odom"), child_frame_id="base_link",
        pose=m.PoseWithCovariance(pose=m.pose(0.1, 0.2, 0.3), covariance=[0.01 * i for i in range(36)]),
        twist=m.TwistWithCovariance(twist=twist(0.05, 0.01), covariance=[-0.5 * i for i in range(36)]),
    ),
    "Path": m.Path(header=header(frame="odom"), poses=[stamped_pose(i) for i in range(3)]),
    "Transform": m.Transform(translation=m.Vector3(1.0, 2.0, 0.0), rotation=m.quaternion(-2.0)),
    "TransformStamped": m.TransformStamped(header=header(), child_frame_id="base_link",
                                           transform=m.Transform(m.Vector3(0.5, 0.0, 0.0), m.quaternion(1.0))),
    "TFMessage": m.TFMessage(transforms=[m.TransformStamped(header=header(), child_frame_id=f"b{i}") for i in range(2)]),
    "Float64": m.Float64(data=math.pi),
    "MultiArrayDimension": m.MultiArrayDimension(label="wheels", size=2, stride=2),
    "MultiArrayLayout": m.MultiArrayLayout(dim=[m.MultiArrayDimension("x", 3, 3)], data_offset=1),
    "Float64MultiArray": m.Float64MultiArray(data=[0.25, -1.5, 1e300]),
}


def test_every_type_has_a_sample():
    assert sorted(n.rsplit("/", 1)[1] for n in m.TYPES) == sorted(SAMPLES)


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_bytes_equal_rosbags_cdr(name):
    msg = SAMPLES[name]
    ours = msg.serialize()
    theirs = bytes(STORE.serialize_cdr(to_rosbags(msg), m.ros_name(type(msg))))
    assert ours == theirs


@pytest.mark.parametrize("name", sorted(SAMPLES))
def test_rosbags_bytes_read_back(name):
    msg = SAMPLES[name]
    data = bytes(STORE.serialize_cdr(to_rosbags(msg), m.ros_name(type(msg))))
    assert type(msg).deserialize(data) == msg


@pytest.mark.parametrize("name", sorted(m.TYPES))
def test_dds_type_name_is_ros2s(name):
    package, kind, short = name.split("/")
    assert m.TYPES[name].__idl_typename__ == f"{package}::{kind}::dds_::{short}_"
    assert name in STORE.types


@pytest.mark.parametrize("theta", [0.0, 1.0, -2.5, math.pi - 1e-9, 3.0 * math.pi / 2])
def test_yaw_inverts_quaternion(theta):
    wrapped = math.atan2(math.sin(theta), math.cos(theta))
    assert m.yaw(m.quaternion(theta)) == pytest.approx(wrapped, abs=1e-12)


def test_stamp_round_trip():
    ns = 1_765_000_123_987_654_321
    stamp = m.to_stamp(ns)
    assert (stamp.sec, stamp.nanosec) == (1_765_000_123, 987_654_321)
    assert m.stamp_ns(stamp) == ns


@pytest.mark.parametrize("frame, child", [("", ""), ("o", "base_link"), ("odom", "b"), ("abcdefg", "robot_1/base")])
def test_odometry_fast_reader_equals_generic_on_rosbags_bytes(frame, child):
    """The struct fast path of Odometry.deserialize reads rosbags' bytes as Cyclone DDS's own deserializer does."""
    msg = SAMPLES["Odometry"]
    msg = m.Odometry(header=m.Header(stamp=msg.header.stamp, frame_id=frame), child_frame_id=child,
                     pose=msg.pose, twist=msg.twist)
    data = bytes(STORE.serialize_cdr(to_rosbags(msg), "nav_msgs/msg/Odometry"))
    assert m.Odometry.deserialize(data) == m.Odometry.__idl__.deserialize(data) == msg


def test_odometry_big_endian_goes_the_generic_way():
    msg = SAMPLES["Odometry"]
    data = bytes(STORE.serialize_cdr(to_rosbags(msg), "nav_msgs/msg/Odometry", little_endian=False))
    assert data[:2] == b"\x00\x00"
    assert m.Odometry.deserialize(data) == msg


@pytest.mark.parametrize("msg", [
    m.Float64MultiArray(),
    m.Float64MultiArray(layout=m.MultiArrayLayout(dim=[m.MultiArrayDimension("wheels", 2, 2)]), data=[0.5, -0.25]),
    m.Float64MultiArray(layout=m.MultiArrayLayout(dim=[m.MultiArrayDimension("abc", 2, 2),
                                                       m.MultiArrayDimension("", 1, 1)], data_offset=3), data=[1.0]),
    m.Twist(linear=m.Vector3(-0.0, 1e-300, math.inf), angular=m.Vector3(2.0, -3.0, 4.0)),
])  # fmt: skip
def test_fast_command_serializers_equal_rosbags(msg):
    """Twist and Float64MultiArray write themselves with struct; the bytes are still rosbags'."""
    assert msg.serialize() == bytes(STORE.serialize_cdr(to_rosbags(msg), m.ros_name(type(msg))))


def test_the_command_line_loads_no_dds_package():
    import subprocess
    import sys

    code = ("import sys, varipole.cli; varipole.cli._parser(); heavy = {'cyclonedds', 'rosbags', 'mcap'}; "
            "assert not heavy & set(sys.modules), sorted(heavy & set(sys.modules))")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("module, package", [("varipole.ros.messages", "cyclonedds"), ("varipole.ros.bag", "rosbags"),
                                             ("varipole.ros.trajectory", "rosbags")])  # fmt: skip
def test_without_the_extra_the_error_names_it(module, package):
    import subprocess
    import sys

    code = (f"import sys; sys.modules[{package!r}] = None\n"
            f"try:\n    import {module}\nexcept ImportError as e:\n    print(type(e).__name__, e)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout
    assert out.startswith("MissingDependency") and "pip install 'varipole[ros]'" in out and package in out
