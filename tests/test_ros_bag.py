"""varipole bag: a run as a ROS 2 bag, read back by rosbags and by the mcap package's ROS 2 decoder.

Oracles: the run folder's own trajectory.csv (what the bag must carry),
rosbags' reader and deserializer, and mcap-ros2-support's decoder, which
decodes from the message definitions stored in the bag (independent of
both varipole and rosbags' serializer).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
rosbags2 = pytest.importorskip("rosbags.rosbag2")
typesys = pytest.importorskip("rosbags.typesys")

from varipole import scenarios  # noqa: E402
from varipole.cli import main  # noqa: E402
from varipole.export import write_run  # noqa: E402

STORE = typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


@pytest.fixture(scope="module", params=["paper-kinematic", "paper-dynamic"])
def run_dir(request, tmp_path_factory):
    sc = replace(scenarios.builtin(request.param), duration=1.0, sample_dt=0.05, settle_time=0.0, report_times=())
    folder = tmp_path_factory.mktemp("run") / request.param
    write_run(folder, sc, sc.simulate(backend="numpy"))
    header = (folder / "trajectory.csv").read_text().splitlines()[0].split(",")
    table = np.loadtxt(folder / "trajectory.csv", delimiter=",", skiprows=1)
    return folder, sc.model, {name: table[:, j] for j, name in enumerate(header)}


def yaw(q):
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def read_rosbags(path):
    out = {}
    with rosbags2.Reader(path) as reader:
        for conn, ns, data in reader.messages():
            out.setdefault(conn.topic, []).append((ns, STORE.deserialize_cdr(data, conn.msgtype)))
    return out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_read_back_by_rosbags_equals_the_run(run_dir, storage, tmp_path, capsys):
    folder, model, col = run_dir
    bag = tmp_path / "bag"
    assert main(["bag", str(folder), "--out", str(bag), "--storage", storage]) == 0
    topics = read_rosbags(bag)
    n = len(col["t"])
    cmd = "/cmd_vel" if model == "kinematic" else "/effort_controller/commands"
    assert {k: len(v) for k, v in topics.items()} == {"/plan": 1, "/odom": n, "/tf": n, cmd: n,
                                                      "/varipole/reference": n, "/varipole/error": n}  # fmt: skip
    stamps = np.array([ns for ns, _ in topics["/odom"]])
    np.testing.assert_array_equal(stamps, np.round(col["t"] * 1e9).astype(np.int64))
    odom = [m for _, m in topics["/odom"]]
    np.testing.assert_array_equal([m.pose.pose.position.x for m in odom], col["x"])
    np.testing.assert_allclose([yaw(m.pose.pose.orientation) for m in odom],
                               np.arctan2(np.sin(col["theta"]), np.cos(col["theta"])), atol=1e-12)  # fmt: skip
    np.testing.assert_array_equal([m.twist.twist.linear.x for m in odom], col["v"])
    err = np.array([[m.vector.x, m.vector.y] for _, m in topics["/varipole/error"]])
    np.testing.assert_array_equal(err, np.stack([col["e1"], col["e2"]], axis=-1))
    if model == "dynamic":  # ros2_control's order: left wheel first
        efforts = np.array([m.data for _, m in topics[cmd]])
        np.testing.assert_array_equal(efforts, np.stack([col["tau_l"], col["tau_r"]], axis=-1))
    plan = topics["/plan"][0][1]
    np.testing.assert_array_equal([p.pose.position.y for p in plan.poses], col["y_d"])


def test_mcap_bag_decoded_by_mcap_ros2_support(run_dir, tmp_path):
    reader = pytest.importorskip("mcap_ros2.reader")
    folder, model, col = run_dir
    bag = tmp_path / "bag"
    assert main(["bag", str(folder), "--out", str(bag)]) == 0
    (mcap_file,) = bag.glob("*.mcap")
    odom, errors = [], []
    for m in reader.read_ros2_messages(str(mcap_file)):
        if m.channel.topic == "/odom":
            odom.append((m.log_time_ns, m.ros_msg.pose.pose.position.y, m.ros_msg.header.frame_id,
                         m.ros_msg.child_frame_id))  # fmt: skip
        elif m.channel.topic == "/varipole/error":
            errors.append(m.ros_msg.vector.z)
    assert [o[0] for o in odom] == np.round(col["t"] * 1e9).astype(np.int64).tolist()
    np.testing.assert_array_equal([o[1] for o in odom], col["y"])
    assert {(o[2], o[3]) for o in odom} == {("odom", "base_link")}
    np.testing.assert_allclose(errors, np.hypot(col["e1"], col["e2"]), rtol=1e-15)


def test_not_a_run_folder_is_bad_input(tmp_path, capsys):
    assert main(["bag", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("varipole: error: `DIR`: must be a folder `varipole run` wrote") and "\n" not in err


def test_bag_refuses_a_folder_it_did_not_write(run_dir, tmp_path, capsys):
    folder, _, _ = run_dir
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["bag", str(folder), "--out", str(mine)]) == 2
    assert (mine / "notes.txt").read_text() == "keep me" and sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


# --- a bag as the desired trajectory -----------------------------------------------------------------


@pytest.fixture(scope="module")
def bag_dir(tmp_path_factory):
    sc = replace(scenarios.builtin("paper-kinematic"), duration=2.0, sample_dt=0.1, settle_time=0.0, report_times=())
    base = tmp_path_factory.mktemp("bagtraj")
    write_run(base / "run", sc, sc.simulate(backend="numpy"))
    assert main(["bag", str(base / "run"), "--out", str(base / "bag")]) == 0
    table = np.loadtxt(base / "run" / "trajectory.csv", delimiter=",", skiprows=1)
    return base / "bag", table  # columns t, x, y, theta, v, omega, x_d, y_d, ...


@pytest.mark.parametrize("topic, cols", [("/odom", (1, 2)), ("/plan", (6, 7))])
def test_bag_topic_as_trajectory_passes_through_its_points(bag_dir, topic, cols):
    """An Odometry topic (the robot's path) or a Path topic (the plan): the trajectory runs through each point."""
    from varipole.scenarios import from_dict

    bag, table = bag_dir
    sc = from_dict({"name": "from-bag", "model": "kinematic", "duration": 2.0,
                    "trajectory": {"type": "bag", "file": str(bag), "topic": topic},
                    "poles": {"x": ["-1 + I", "-1 - I"]}, "initial": {"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.1}})
    np.testing.assert_allclose(sc.trajectory(table[:, 0]), table[:, cols], atol=1e-9)


@pytest.mark.parametrize("table, key, text", [
    ({"topic": "/nothere"}, "trajectory.topic", "no topic '/nothere' in the bag"),
    ({"topic": "/cmd_vel"}, "trajectory.topic", "must be a nav_msgs/msg/Odometry or nav_msgs/msg/Path topic"),
    ({"topic": "/odom", "points": 1}, "trajectory.points", ""),
    ({"topic": "/odom", "file": "/nonexistent/bag"}, "trajectory.file", "must be a ROS 2 bag folder"),
    ({"topic": "/odom", "speed": 1}, "trajectory.speed", "is not a key of a bag trajectory"),
])  # fmt: skip
def test_bad_bag_trajectory_names_the_key(bag_dir, table, key, text):
    from varipole import ScenarioError
    from varipole.ros.trajectory import trajectory_from_bag

    with pytest.raises(ScenarioError, match=f"^`{key}`: {text}"):
        trajectory_from_bag({"type": "bag", "file": str(bag_dir[0]), **table})
