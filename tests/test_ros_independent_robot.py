"""An independent robot on the DDS wire drives varipole's controller node; its error equals simulate's.

The robot below shares no code with varipole: its message types are written
here from ROS 2's message definitions (``nav_msgs/msg/Odometry``,
``geometry_msgs/msg/Twist``, ``std_msgs/msg/Float64MultiArray``), it talks
plain Cyclone DDS with ROS 2's topic names and QoS, and it integrates its own
model (METHOD §1-2) with its own RK4, the command held over each 20 ms
period. Only the oracle, the in-process sampled run at 50 Hz, is varipole's.
"""

# no `from __future__ import annotations`: Cyclone DDS reads the field types from the annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

import ros_support as rs  # noqa: E402  (loopback configuration first)
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.qos import Policy, Qos  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

PERIOD, DT, STEPS = 0.02, 0.001, 20
TOL = 1e-9  # m, the lockstep target


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
class Vec_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quat_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point_ = field(default_factory=Point_)
    orientation: Quat_ = field(default_factory=Quat_)


@dataclass
class PoseCov_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose_ = field(default_factory=Pose_)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Twist_(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vec_ = field(default_factory=Vec_)
    angular: Vec_ = field(default_factory=Vec_)


@dataclass
class TwistCov_(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist_ = field(default_factory=Twist_)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry_(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    pose: PoseCov_ = field(default_factory=PoseCov_)
    twist: TwistCov_ = field(default_factory=TwistCov_)


@dataclass
class Dim_(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class Layout_(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[Dim_] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Efforts_(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: Layout_ = field(default_factory=Layout_)
    data: sequence[float64] = field(default_factory=list)


# --- the robot's own models (METHOD §1-2) -------------------------------------------------------

M, INERTIA, D, R, B = 10.0, 0.5, 0.05, 0.05, 0.2  # paper-dynamic's [robot]


def unicycle(s, u):
    return np.array([u[0] * math.cos(s[2]), u[0] * math.sin(s[2]), u[1]])


def torque_driven(s, tau):
    j = M * D * D + INERTIA
    dv = D * s[4] ** 2 + (tau[0] + tau[1]) / (M * R)
    dw = -D * M * s[4] * s[3] / j + B * (tau[0] - tau[1]) / (R * j)
    return np.array([s[3] * math.cos(s[2]), s[3] * math.sin(s[2]), s[4], dv, dw])


def rk4(f, s, u, h):
    k1 = f(s, u)
    k2 = f(s + 0.5 * h * k1, u)
    k3 = f(s + 0.5 * h * k2, u)
    k4 = f(s + h * k3, u)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def drive(domain, dynamic, s0, cycles):
    """Publish odometry, wait for each command, integrate; the states at the control instants."""
    dp = DomainParticipant(domain)
    reliable = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile,
                   Policy.History.KeepLast(10))  # fmt: skip
    odom = DataWriter(dp, Topic(dp, "rt/odom", Odometry_), reliable)
    cmd_type, cmd_name = (Efforts_, "rt/effort_controller/commands") if dynamic else (Twist_, "rt/cmd_vel")
    cmd = DataReader(dp, Topic(dp, cmd_name, cmd_type), reliable)
    ws = WaitSet(dp)
    ws.attach(ReadCondition(cmd, ViewState.Any | InstanceState.Any | SampleState.NotRead))
    end = time.monotonic() + 30
    while not (odom.get_publication_matched_status().current_count and cmd.get_subscription_matched_status().current_count):
        assert time.monotonic() < end, "no controller"
        time.sleep(0.01)
    time.sleep(0.5)  # the controller's side matches ours too (a reader drops what it has not matched yet)
    s, states = np.array(s0, dtype=float), []
    f = torque_driven if dynamic else unicycle
    for k in range(cycles + 1):
        states.append(s)
        q = Quat_(z=math.sin(s[2] / 2), w=math.cos(s[2] / 2))
        twist = Twist_(Vec_(s[3], 0, 0), Vec_(0, 0, s[4])) if dynamic else Twist_()
        message = Odometry_(header=Header_(Time_(100 + k // 50, (k % 50) * 20_000_000), "odom"),
                            child_frame_id="base_link", pose=PoseCov_(Pose_(Point_(s[0], s[1], 0), q)),
                            twist=TwistCov_(twist))  # fmt: skip
        odom.write(message)
        if k == cycles:
            break
        got, tries = [], 0
        while not got:  # a robot sends its odometry again when no command comes (the controller ignores a copy)
            if not ws.wait(duration(seconds=0.5)):
                tries += 1
                assert tries < 20, f"no command for cycle {k}"
                odom.write(message)
            got = [c for c in cmd.take(8) if c.sample_info.valid_data]
        c = got[0]
        u = (c.data[1], c.data[0]) if dynamic else (c.linear.x, c.angular.z)  # efforts: left, right
        for _ in range(STEPS):
            s = rk4(f, s, u, DT)
    odom.wait_for_acks(duration(seconds=1))
    return np.array(states)


@pytest.mark.parametrize("name, dynamic, s0", [
    ("paper-kinematic", False, [-0.1, 0.1, -0.5]),
    ("paper-dynamic", True, [-0.1, 0.1, -0.5, 0.05, 0.0]),
])  # fmt: skip
def test_independent_robot_tracks_as_simulate_says(name, dynamic, s0):
    from varipole import scenarios

    domain = rs.random_domain()
    with rs.node("ros", "control", name, "--domain", str(domain)) as ctrl:
        states = drive(domain, dynamic, s0, cycles=1000)
        status, out, err = rs.finish(ctrl)
    assert status == 0, err
    sc = scenarios.builtin(name)
    ref = replace(sc, control=replace(sc.control, rate=50.0)).simulate()
    t = np.arange(1001) * PERIOD
    idx = np.searchsorted(ref.t, t - 1e-9)
    ours = states[:, :2] - sc.trajectory(t)
    assert np.abs(ours - ref.position_error[idx]).max() <= TOL, f"domain {domain}"
