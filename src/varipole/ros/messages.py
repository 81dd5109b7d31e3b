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
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, TypeVar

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


_U32, _TIME, _POSE, _COV, _TWIST = (struct.Struct(f) for f in ("<I", "<iI", "<7d", "<36d", "<6d"))
#: The encapsulation header of little-endian plain CDR, what ROS 2 writes.
_CDR_LE = b"\x00\x01\x00\x00"


def _plain_cdr(strings_after_stamp: tuple[str, ...], stamp: "Time", doubles: list[float]) -> bytes:
    """Little-endian plain CDR of ``(Time stamp, strings..., doubles...)``: the stamped messages' layout."""
    out = bytearray(_TIME.pack(stamp.sec, stamp.nanosec))
    for text in strings_after_stamp:
        raw = text.encode("utf-8") + b"\x00"
        out += b"\x00" * (-len(out) % 4) + _U32.pack(len(raw)) + raw
    out += b"\x00" * (-len(out) % 8)
    return _CDR_LE + bytes(out) + struct.pack(f"<{len(doubles)}d", *doubles)


_S = TypeVar("_S", bound=type[IdlStruct])


def _fast_cdr(cls: _S) -> _S:
    """Give a message class with a ``_fields`` method a :mod:`struct` writer for plain CDR.

    Each node writes one or more of these every cycle; Cyclone DDS's generic
    serializer takes 0.05-0.2 ms a message, this a few microseconds (the bytes
    are tested equal to rosbags'). Other encodings go the generic way.
    """
    generic = cls.serialize

    def serialize(self, buffer=None, endianness=None, use_version_2: bool | None = None) -> bytes:
        if buffer is None and endianness is None and not use_version_2:
            return _plain_cdr(*self._fields())
        return generic(self, buffer, endianness, use_version_2)

    serialize.__doc__ = generic.__doc__
    setattr(cls, "serialize", serialize)  # a method replaced on the class (mypy forbids assigning to one)
    return cls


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


@_fast_cdr
@dataclass
class Vector3Stamped(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3Stamped_"):
    header: Header = field(default_factory=Header)
    vector: Vector3 = field(default_factory=Vector3)

    def _fields(self):
        v = self.vector
        return (self.header.frame_id,), self.header.stamp, [v.x, v.y, v.z]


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


@_fast_cdr
@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)

    def _fields(self):
        return (self.header.frame_id,), self.header.stamp, _pose_doubles(self.pose)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: Annotated[Sequence[float64], array(float64, 36)] = _zeros(36)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)

    def serialize(self, buffer=None, endianness=None, use_version_2: bool | None = None) -> bytes:
        """Cyclone DDS's serializer, with a fast path for plain CDR (the command a controller sends each cycle)."""
        if buffer is None and endianness is None and not use_version_2:
            return _CDR_LE + _TWIST.pack(*_twist_doubles(self))
        return super().serialize(buffer, endianness, use_version_2)


@_fast_cdr
@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = field(default_factory=Header)
    twist: Twist = field(default_factory=Twist)

    def _fields(self):
        return (self.header.frame_id,), self.header.stamp, _twist_doubles(self.twist)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: Annotated[Sequence[float64], array(float64, 36)] = _zeros(36)


@_fast_cdr
@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)

    def _fields(self):
        doubles = [*_pose_doubles(self.pose.pose), *self.pose.covariance, *_twist_doubles(self.twist.twist),
                   *self.twist.covariance]  # fmt: skip
        return (self.header.frame_id, self.child_frame_id), self.header.stamp, doubles

    @classmethod
    def deserialize(cls, data: bytes, has_header: bool = True, use_version_2: bool | None = None) -> "Odometry":
        """Cyclone DDS's deserializer, with a fast path for little-endian plain CDR (what ROS 2 writes).

        The generic deserializer takes about 0.15 ms for an odometry message,
        a third of the controller's latency budget; this reads the same fields
        with :mod:`struct` (tested equal on rosbags' bytes).
        """
        if has_header and use_version_2 is None and bytes(data[:2]) == b"\x00\x01":
            try:
                return _odometry_le(memoryview(data)[4:])
            except (struct.error, UnicodeDecodeError, ValueError):
                pass  # malformed: let the generic deserializer say so
        return super().deserialize(data, has_header=has_header, use_version_2=use_version_2)


@dataclass
class Path(IdlStruct, typename="nav_msgs::msg::dds_::Path_"):
    header: Header = field(default_factory=Header)
    poses: Annotated[Sequence[PoseStamped], sequence(PoseStamped)] = field(default_factory=list)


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
    transforms: Annotated[Sequence[TransformStamped], sequence(TransformStamped)] = field(default_factory=list)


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
    dim: Annotated[Sequence[MultiArrayDimension], sequence(MultiArrayDimension)] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: Annotated[Sequence[float64], sequence(float64)] = field(default_factory=list)

    def serialize(self, buffer=None, endianness=None, use_version_2: bool | None = None) -> bytes:
        """Cyclone DDS's serializer, with a fast path for plain CDR (the efforts a controller sends each cycle)."""
        if buffer is None and endianness is None and not use_version_2:
            out = bytearray(_U32.pack(len(self.layout.dim)))
            for d in self.layout.dim:
                text = d.label.encode("utf-8") + b"\x00"
                out += _U32.pack(len(text)) + text + b"\x00" * (-len(text) % 4) + struct.pack("<II", d.size, d.stride)
            out += struct.pack("<II", self.layout.data_offset, len(self.data))
            if self.data:
                out += b"\x00" * (-len(out) % 8) + struct.pack(f"<{len(self.data)}d", *self.data)
            return _CDR_LE + bytes(out)
        return super().serialize(buffer, endianness, use_version_2)




def _string(body: memoryview, pos: int) -> tuple[str, int]:
    """A CDR string at ``pos`` (aligned to 4): ``(text, end)``."""
    pos += -pos % 4
    (n,) = _U32.unpack_from(body, pos)
    if n == 0 or pos + 4 + n > len(body):
        raise ValueError("bad string length")
    return bytes(body[pos + 4 : pos + 3 + n]).decode("utf-8"), pos + 4 + n


def _odometry_le(body: memoryview) -> Odometry:
    """An :class:`Odometry` from its little-endian plain-CDR body (after the 4-byte encapsulation header)."""
    sec, nanosec = _TIME.unpack_from(body, 0)
    frame, pos = _string(body, 8)
    child, pos = _string(body, pos)
    pos += -pos % 8
    x, y, z, qx, qy, qz, qw = _POSE.unpack_from(body, pos)
    pose_cov = list(_COV.unpack_from(body, pos + 56))
    lx, ly, lz, ax, ay, az = _TWIST.unpack_from(body, pos + 344)
    twist_cov = list(_COV.unpack_from(body, pos + 392))
    return Odometry(
        header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame), child_frame_id=child,
        pose=PoseWithCovariance(pose=Pose(position=Point(x, y, z), orientation=Quaternion(qx, qy, qz, qw)),
                                covariance=pose_cov),
        twist=TwistWithCovariance(twist=Twist(linear=Vector3(lx, ly, lz), angular=Vector3(ax, ay, az)),
                                  covariance=twist_cov),
    )  # fmt: skip


def _pose_doubles(p: Pose) -> list[float]:
    a, q = p.position, p.orientation
    return [a.x, a.y, a.z, q.x, q.y, q.z, q.w]


def _twist_doubles(t: Twist) -> list[float]:
    a, b = t.linear, t.angular
    return [a.x, a.y, a.z, b.x, b.y, b.z]


def ros_name(cls: type[IdlStruct]) -> str:
    """The ROS 2 name of a message class: ``geometry_msgs::msg::dds_::Twist_`` -> ``geometry_msgs/msg/Twist``."""
    package, kind, _, name = cls.__idl_typename__.split("::")
    return f"{package}/{kind}/{name[:-1]}"


#: The ROS 2 name of every message type above, e.g. ``"geometry_msgs/msg/Twist"``, to its class.
TYPES: dict[str, type[IdlStruct]] = {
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
