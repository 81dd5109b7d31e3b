"""The ROS 2 messages varipole speaks, as Cyclone DDS IDL structs.

Each class carries ROS 2's DDS type name (``pkg::msg::dds_::Name_``), its
fields in ROS 2's order and types, so Cyclone DDS writes exactly the CDR
bytes a ROS 2 node (and rosbags' serializer) writes for the same message.
:data:`TYPES` maps the ROS 2 names (``geometry_msgs/msg/Twist``) to them.

Also the small conversions every node needs: ROS time and seconds,
heading and quaternion, and the message a pose becomes.
"""

# no ``from __future__ import annotations``: Cyclone DDS reads the field types from the annotations

import math
from dataclasses import dataclass, field

from .._errors import MissingDependency

try:
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import array, float64, int32, sequence, uint32
except ImportError:  # pragma: no cover - exercised without the extra
    raise MissingDependency("varipole.ros", "cyclonedds", "ros") from None

__all__ = [
    "Time", "Header", "Vector3", "Vector3Stamped", "Point", "Quaternion", "Pose", "PoseStamped",
    "PoseWithCovariance", "Twist", "TwistStamped", "TwistWithCovariance", "Odometry", "Path", "Transform",
    "TransformStamped", "TFMessage", "Float64", "MultiArrayDimension", "MultiArrayLayout", "Float64MultiArray",
    "TYPES", "ros_name", "to_stamp", "stamp_ns", "yaw", "quaternion", "pose",
]  # fmt: skip


def _zeros(n: int):
    return field(default_factory=lambda: [0.0] * n)


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3Stamped(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3Stamped_"):
    header: Header = field(default_factory=Header)
    vector: Vector3 = field(default_factory=Vector3)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = _zeros(36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = _zeros(36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class Path(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header = field(default_factory=Header)
    poses: sequence[PoseStamped] = field(default_factory=list)


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: float64 = 0.0


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


def ros_name(cls: type) -> str:
    """The ROS 2 name of a message class: ``geometry_msgs::msg::dds_::Twist_`` -> ``geometry_msgs/msg/Twist``."""
    package, kind, _, name = cls.__idl_typename__.split("::")
    return f"{package}/{kind}/{name[:-1]}"


#: The ROS 2 name of every message type above, e.g. ``"geometry_msgs/msg/Twist"``, to its class.
TYPES: dict[str, type] = {
    ros_name(c): c
    for c in (Time, Header, Vector3, Vector3Stamped, Point, Quaternion, Pose, PoseStamped, PoseWithCovariance,
              Twist, TwistStamped, TwistWithCovariance, Odometry, Path, Transform, TransformStamped, TFMessage,
              Float64, MultiArrayDimension, MultiArrayLayout, Float64MultiArray)
}  # fmt: skip


def to_stamp(ns: int) -> Time:
    """A ROS time from integer nanoseconds."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def stamp_ns(stamp: Time) -> int:
    """Integer nanoseconds of a ROS time."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def yaw(q: Quaternion) -> float:
    """The heading (rad, in ``(-pi, pi]``) of a rotation, about the z axis (REP-103)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion(theta: float) -> Quaternion:
    """The rotation by ``theta`` (rad) about the z axis."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * theta), w=math.cos(0.5 * theta))


def pose(x: float, y: float, theta: float) -> Pose:
    """A planar pose in the message form."""
    return Pose(position=Point(x=float(x), y=float(y), z=0.0), orientation=quaternion(float(theta)))
