"""varipole ros control / ros sim: the nodes over DDS on the loopback interface, on a random domain.

Oracles: the in-process sampled run of the same scenario (``simulate`` at the
same rate, no delay), which the two-process lockstep run must equal; messages
the test itself writes and reads on the wire (watchdog, dropped odometry,
signals); the exit-status contract.
"""

from __future__ import annotations

import math
import signal
import time
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

import ros_support as rs  # noqa: E402  (sets the loopback configuration first)

from varipole import scenarios  # noqa: E402
from varipole.cli import main  # noqa: E402
from varipole.ros import messages as m  # noqa: E402
from varipole.ros._node import NodeOptions  # noqa: E402
from varipole.ros.control import LiveLaw  # noqa: E402
from varipole.ros.sim import SimNode  # noqa: E402
from varipole.ros.wire import Participant, domain_id, matched  # noqa: E402

#: After our side matched the controller's, time for its side to match ours (a reader drops what it has not
#: matched yet), s.
SETTLE = 0.5
#: Lockstep target of the issue: the tracking error of the two processes equals the in-process run's, m.
LOCKSTEP_TOL = 1e-9


def in_process(scenario, rate=50.0):
    return replace(scenario, control=replace(scenario.control, rate=rate)).simulate()


def at(result, times):
    idx = np.searchsorted(result.t, np.asarray(times) - 1e-9)
    assert np.allclose(result.t[idx], times, atol=1e-9)
    return idx


# --- the law, without the wire ---------------------------------------------------------------


@pytest.mark.parametrize(("name", "hold"), [
    ("paper-kinematic", "sample"), ("paper-dynamic-limits", "sample"), ("paper-dynamic-limits-adaptive", "sample"),
    ("paper-kinematic", "midpoint"), ("paper-dynamic-limits", "midpoint"), ("paper-dynamic-limits-adaptive", "midpoint"),
])  # fmt: skip
def test_live_law_gives_simulates_commands(name, hold):
    """Fed the states of the in-process run at its control instants, the node's law gives its commands."""
    sc = replace(scenarios.builtin(name), duration=4.0)
    sc = replace(sc, control=replace(sc.control, rate=50.0, hold=hold))
    ref = in_process(sc)
    law = LiveLaw(replace(sc, control=replace(sc.control, rate=50.0)))
    k = at(ref, np.arange(0, 200) * 0.02)
    for t, y, u in zip(ref.t[k], ref.y[k], ref.u[k]):
        got, _ = law.step(float(t), y)
        np.testing.assert_allclose(got, u, rtol=1e-12, atol=1e-12)


def test_live_law_off_grid_time_uses_reference_at_that_time():
    sc = scenarios.builtin("paper-kinematic")
    law = LiveLaw(replace(sc, control=replace(sc.control, rate=50.0)))
    y0, _ = sc.initial_state()
    _, ref = law.step(0.0123, y0)
    np.testing.assert_allclose(ref[:2], sc.trajectory(0.0123), rtol=0, atol=1e-15)


# --- two processes in lockstep ------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper-kinematic", "paper-dynamic"])
def test_lockstep_two_processes_equal_in_process_run(name):
    """The controller as its own process, this process the simulated robot: the error equals simulate's."""
    sc, domain = replace(scenarios.builtin(name), duration=10.0), rs.random_domain()  # 20 s: the independent robot
    with rs.node("ros", "control", name, "--domain", str(domain), "--duration", "10") as ctrl:
        result = SimNode(sc, NodeOptions(domain=domain, timeout=10.0), lockstep=True, wait=30.0).run()
        status, out, err = rs.finish(ctrl)
    assert status == 0, err
    assert result.missed == 0 and len(result.u) == 500
    ref = in_process(sc)
    k = at(ref, result.t)
    assert np.abs(ref.position_error[k] - result.error).max() <= LOCKSTEP_TOL, f"domain {domain}"
    assert "end of scenario: 500 cycles, 0 dropped" in out


def test_lockstep_with_the_robots_noise_delay_and_mismatch_equals_in_process_run():
    """The simulated robot applies [sensors] (from the scenario's seed), control.delay and [plant]: still equal."""
    name = "paper-dynamic-noise-mismatch"
    sc = replace(scenarios.builtin(name), duration=3.0)
    sc = replace(sc, control=replace(sc.control, delay=2))
    domain = rs.random_domain()
    with rs.node("ros", "control", name, "--domain", str(domain), "--duration", "3") as ctrl:
        result = SimNode(sc, NodeOptions(domain=domain, timeout=10.0), lockstep=True, wait=30.0).run()
        status, _, err = rs.finish(ctrl)
    assert status == 0, err
    ref = sc.simulate()
    assert result.seed == ref.info["seed"] == 2026
    k = at(ref, result.t)
    assert np.abs(ref.position_error[k] - result.error).max() <= LOCKSTEP_TOL, f"domain {domain}"


@pytest.mark.parametrize("flags", [(), ("--stamped",)])
def test_both_nodes_from_the_command_line(flags):
    domain = str(rs.random_domain())
    common = ["--domain", domain, "--duration", "1", *flags]
    with rs.node("ros", "control", "paper-kinematic", *common) as ctrl, \
            rs.node("ros", "sim", "paper-kinematic", "--lockstep", "--timeout", "10", *common) as sim:  # fmt: skip
        s_status, s_out, s_err = rs.finish(sim)
        c_status, c_out, c_err = rs.finish(ctrl)
    assert (s_status, c_status) == (0, 0), s_err + c_err
    assert "end of scenario: 50 cycles, 0 missed" in s_out
    assert "end of scenario: 50 cycles, 0 dropped, watchdog 0" in c_out


# --- the controller's guards, driven from this process ----------------------------------------------


class Robot:
    """A test robot on the wire: publishes odometry, collects the commands."""

    def __init__(self, domain, cmd_cls=m.Twist, cmd_topic="/cmd_vel"):
        self.p = Participant(domain)
        self.odom = self.p.writer("/odom", m.Odometry)
        self.cmd = self.p.reader(cmd_topic, cmd_cls)
        self.commands = []

    def await_controller(self, timeout=30.0):
        end = time.monotonic() + timeout
        while not (matched(self.odom) and matched(self.cmd)):
            assert time.monotonic() < end, "the controller did not appear"
            time.sleep(0.01)
        time.sleep(SETTLE)

    def send(self, t, x=-0.1, y=0.1, theta=-0.5, w=None):
        ns = 1_000_000_000 + round(t * 1e9)
        pose = m.pose(x, y, theta)
        if w is not None:
            pose.orientation.w = w
        self.odom.write(m.Odometry(header=m.Header(stamp=m.to_stamp(ns), frame_id="odom"),
                                   child_frame_id="base_link", pose=m.PoseWithCovariance(pose=pose)))

    def collect(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.p.wait(end - time.monotonic())
            self.commands += [s for s in self.cmd.take(64) if s.sample_info.valid_data]
        return self.commands


def is_zero(twist):
    return twist.linear.x == 0.0 and twist.angular.z == 0.0


def test_watchdog_then_sigterm_zero_commands_and_summary():
    domain = rs.random_domain()
    with rs.node("ros", "control", "paper-kinematic", "--domain", str(domain), "--timeout", "0.3") as ctrl:
        robot = Robot(domain)
        robot.await_controller()
        for k in range(5):
            robot.send(0.02 * k)
        cmds = robot.collect(1.0)  # odometry stopped: the watchdog fires once after 0.3 s
        assert len(cmds) == 6 and not any(is_zero(c) for c in cmds[:5]) and is_zero(cmds[5])
        ctrl.send_signal(signal.SIGTERM)
        status, out, err = rs.finish(ctrl)
        assert is_zero(robot.collect(0.3)[-1]) and len(robot.commands) == 7
    assert status == 0, err
    assert "watchdog: no odometry on /odom for 0.3 s" in err
    assert out.startswith("varipole ros control: SIGTERM: 5 cycles, 0 dropped, watchdog 1") and out.count("\n") == 1


def test_non_finite_and_out_of_order_odometry_are_dropped():
    domain = rs.random_domain()
    with rs.node("ros", "control", "paper-kinematic", "--domain", str(domain), "--timeout", "5") as ctrl:
        robot = Robot(domain)
        robot.await_controller()
        robot.send(0.0)
        robot.send(0.04)
        robot.send(0.02)  # out of order
        robot.send(0.06, x=math.nan)  # non-finite
        robot.send(0.06, w=math.inf)  # a non-finite heading
        robot.send(0.08)
        assert len(robot.collect(0.5)) == 3
        ctrl.send_signal(signal.SIGINT)
        status, out, err = rs.finish(ctrl)
    assert status == 0, err
    assert out.startswith("varipole ros control: SIGINT: 3 cycles, 3 dropped, watchdog 0")


def test_efforts_go_left_wheel_first_by_default():
    """ros2_control's convention: Float64MultiArray data = [left, right]; right,left swaps them."""
    from varipole.ros._node import Wire

    assert Wire("dynamic", NodeOptions()).encode((1.5, -2.5)).data == [-2.5, 1.5]
    assert Wire("dynamic", NodeOptions(wheel_order=("right", "left"))).encode((1.5, -2.5)).data == [1.5, -2.5]
    assert Wire("dynamic", NodeOptions()).decode(m.Float64MultiArray(data=[-2.5, 1.5])) == (1.5, -2.5)


def test_dynamic_law_publishes_efforts_over_dds():
    """The efforts on the wire are the law's torques for the odometry sent, in the asked wheel order."""
    sc = scenarios.builtin("paper-dynamic")
    y0, _ = sc.initial_state()
    tau_r, tau_l = LiveLaw(replace(sc, control=replace(sc.control, rate=50.0))).step(0.0, y0)[0]
    domain = rs.random_domain()
    with rs.node("ros", "control", "paper-dynamic", "--domain", str(domain), "--wheel-order", "right,left") as ctrl:
        robot = Robot(domain, m.Float64MultiArray, "/effort_controller/commands")
        robot.await_controller()
        robot.odom.write(m.Odometry(header=m.Header(stamp=m.to_stamp(1_000_000_000), frame_id="odom"),
                                    pose=m.PoseWithCovariance(pose=m.pose(*y0[:3])),
                                    twist=m.TwistWithCovariance(twist=m.Twist(m.Vector3(y0[3], 0, 0),
                                                                              m.Vector3(0, 0, y0[4])))))  # fmt: skip
        got = list(robot.collect(0.5)[0].data)
        ctrl.send_signal(signal.SIGTERM)
        rs.finish(ctrl)
    np.testing.assert_allclose(got, [tau_r, tau_l], rtol=1e-12)


def test_plan_is_latched_for_a_late_subscriber():
    domain = rs.random_domain()
    with rs.node("ros", "control", "paper-kinematic", "--domain", str(domain)) as ctrl:
        time.sleep(1.5)  # the node is up and has published /plan before anyone listens
        p = Participant(domain)
        reader = p.reader("/plan", m.Path, "latched")
        end, paths = time.monotonic() + 20, []
        while not paths and time.monotonic() < end:
            p.wait(0.5)
            paths = [s for s in reader.take(4) if s.sample_info.valid_data]
        ctrl.send_signal(signal.SIGTERM)
        rs.finish(ctrl)
    assert len(paths) == 1
    sc = scenarios.builtin("paper-kinematic")
    xy = np.array([[q.pose.position.x, q.pose.position.y] for q in paths[0].poses])
    np.testing.assert_allclose(xy, sc.trajectory(np.linspace(0, sc.duration, len(xy))), atol=1e-12)
    assert paths[0].header.frame_id == "odom"


# --- the simulated robot's watchdog -----------------------------------------------------------------


def test_sim_applies_zero_after_its_timeout():
    """Real time: a command, then silence; the odometry's twist (the applied command) drops to zero."""
    domain = rs.random_domain()
    with rs.node("ros", "sim", "paper-kinematic", "--domain", str(domain), "--duration", "1.2",
                 "--timeout", "0.3") as sim:  # fmt: skip
        p = Participant(domain)
        odom = p.reader("/odom", m.Odometry)
        cmd = p.writer("/cmd_vel", m.Twist)
        end = time.monotonic() + 30
        while not (matched(odom) and matched(cmd)):
            assert time.monotonic() < end
            time.sleep(0.01)
        speeds, sent = [], 0
        while sim.poll() is None and time.monotonic() < end:
            p.wait(0.1)
            for s in odom.take(64):
                if s.sample_info.valid_data:
                    speeds.append(s.twist.twist.linear.x)
                    if sent < 5:
                        cmd.write(m.Twist(linear=m.Vector3(0.3, 0, 0)))
                        sent += 1
        status, out, err = rs.finish(sim)
    assert status == 0, err
    assert 0.3 in speeds[:8] and speeds[-1] == 0.0
    assert "end of scenario: 60 cycles" in out


# --- options --------------------------------------------------------------------------------------


def test_domain_comes_from_ros_domain_id(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert domain_id() == 42
    assert domain_id("7") == 7
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert domain_id() == 0


@pytest.mark.parametrize("args, env, text", [
    (["--domain", "233"], {}, "`--domain`: must be a whole number from 0 to 232; got 233."),
    ([], {"ROS_DOMAIN_ID": "x1"}, "`ROS_DOMAIN_ID`: must be a whole number from 0 to 232; got 'x1'."),
    (["--wheel-order", "left,left"], {}, "`--wheel-order`: must be left,right or right,left"),
    (["--odom-topic", "/odom//x"], {}, "`--odom-topic`: must be a ROS 2 topic name"),
    (["--timeout", "0"], {}, "`--timeout`: must be positive"),
])  # fmt: skip
def test_bad_options_exit_2_in_one_line(args, env, text, capsys, monkeypatch):
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    domain = [] if env or "--domain" in args else ["--domain", str(rs.random_domain())]
    assert main(["ros", "control", "paper-kinematic", *domain, *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("varipole: error: ") and text in err[0]


@pytest.mark.parametrize("name", ["paper-kinematic-mujoco", "paper-dynamic-mujoco"])
def test_lockstep_on_the_mujoco_body_equals_simulate_mujoco(name):
    pytest.importorskip("mujoco")
    sc = replace(scenarios.builtin(name), duration=2.0)
    domain = rs.random_domain()
    with rs.node("ros", "control", name, "--domain", str(domain), "--duration", "2") as ctrl:
        result = SimNode(sc, NodeOptions(domain=domain, timeout=10.0), lockstep=True, wait=30.0).run()
        status, _, err = rs.finish(ctrl)
    assert status == 0, err
    ref = in_process(sc)  # simulate_mujoco at 50 Hz
    assert ref.method == "mujoco"
    k = at(ref, result.t)
    assert np.abs(ref.position_error[k] - result.error).max() <= LOCKSTEP_TOL, f"domain {domain}"


def test_sim_without_a_controller_fails_in_one_line():
    domain = str(rs.random_domain())
    with rs.node("ros", "sim", "paper-kinematic", "--domain", domain, "--wait", "1") as sim:
        status, out, err = rs.finish(sim)
    assert status == 1 and out == ""
    assert err.strip() == (f"varipole: run failed: no controller appeared within 1 s: nobody reads /odom and writes "
                           f"/cmd_vel on domain {domain}")  # fmt: skip


def test_a_dds_configuration_that_cannot_start_fails_in_one_line():
    bad = '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="nosuch0"/></Interfaces>' \
          "</General></Domain></CycloneDDS>"  # fmt: skip
    with rs.node("ros", "control", "paper-kinematic", "--domain", str(rs.random_domain()),
                 env=rs.node_env(CYCLONEDDS_URI=bad)) as ctrl:  # fmt: skip
        status, out, err = rs.finish(ctrl)
    assert status == 1
    assert err.strip().splitlines()[-1].startswith("varipole: run failed: could not join DDS domain")


def test_a_law_failure_sends_zero_and_exits_1(tmp_path):
    """Under low_speed = "error" a speed below v_min stops the node: a zero command, then one line, status 1."""
    path = tmp_path / "slow.toml"
    path.write_text('name = "slow"\nmodel = "kinematic"\nduration = 5.0\n[trajectory]\nx = "0.1*t"\ny = "0"\n'
                    '[poles]\nx = ["-1 + I", "-1 - I"]\n[initial]\nx = 0.0\ny = 0.0\ntheta = 0.0\nv = 0.0\n'
                    '[control]\nlow_speed = "error"\n')  # fmt: skip
    domain = rs.random_domain()
    with rs.node("ros", "control", str(path), "--domain", str(domain)) as ctrl:
        robot = Robot(domain)
        robot.await_controller()
        robot.send(0.0, x=0.0, y=0.0, theta=0.0)
        status, out, err = rs.finish(ctrl, timeout=30)
        cmds = robot.collect(0.3)
    assert status == 1 and out == ""
    assert err.strip().splitlines()[-1].startswith("varipole: run failed: speed |v| = 0 m/s fell below control.v_min")
    assert len(cmds) == 1 and is_zero(cmds[0])
