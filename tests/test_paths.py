"""Geometric paths, timed plans and limit-aware timing (varipole.paths).

Oracles: analytic curves and their derivatives, finite differences, the
plan's own samples and velocities (python-control's flatsys planner), the
time-optimal durations of toppra (tests/paths_support.py), and the torque
formula of METHOD §2 written out here.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from varipole import ScenarioError, VaripoleWarning
from varipole.hardware import Limits
from varipole.models import RobotParams
from varipole.paths import (
    SampledTrajectory,
    path_from_expressions,
    path_from_points,
    read_plan,
    read_route,
    time_path,
)
from varipole.scenarios import from_dict, load, trajectory_from_table

LIMITS = Limits(wheel_torque=0.5, wheel_speed=10.0, linear_acceleration=1.0, angular_acceleration=4.0)
ROBOT = RobotParams()
MARGIN = 0.8


def figure_eight(n: int = 41) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n)
    return np.column_stack([2 * np.sin(a), np.sin(2 * a)])


def write_csv(path, header, rows) -> None:
    path.write_text(",".join(header) + "\n" + "".join(",".join(repr(float(v)) for v in r) + "\n" for r in rows))


@pytest.fixture(scope="module")
def timed_eight():
    return time_path(path_from_points(figure_eight()), LIMITS, ROBOT, margin=MARGIN)


@pytest.fixture(scope="module")
def lane_change():
    """A lane change planned by python-control's flatsys.point_to_point: 161 samples over 8 s, 0.25 m/s at both ends."""
    fs = pytest.importorskip("control.flatsys")

    def forward(x, u, params={}):
        c, s = np.cos(x[2]), np.sin(x[2])
        return [np.array([x[0], u[0] * c, -u[0] * u[1] * s]), np.array([x[1], u[0] * s, u[0] * u[1] * c])]

    def reverse(zflag, params={}):
        zx, zy = zflag
        v = np.hypot(zx[1], zy[1])
        return (np.array([zx[0], zy[0], np.arctan2(zy[1], zx[1])]),
                np.array([v, (zx[1] * zy[2] - zy[1] * zx[2]) / v**2]))  # fmt: skip

    sys = fs.FlatSystem(forward, reverse, inputs=2, states=3)
    t = np.linspace(0.0, 8.0, 161)
    plan = fs.point_to_point(sys, t, [0, 0, 0], [0.25, 0], [2.0, 0.5, 0], [0.25, 0], basis=fs.PolyFamily(8))
    return plan, t


# --- samples ------------------------------------------------------------------


def test_samples_keep_the_plans_positions_and_end_speeds(lane_change, tmp_path):
    plan, t = lane_change
    x, u = plan.eval(t)
    write_csv(tmp_path / "plan.csv", ("t", "x", "y"), np.column_stack([t, x[0], x[1]]))
    traj = read_plan(tmp_path / "plan.csv")
    assert np.abs(traj(t) - x[:2].T).max() < 1e-12
    speed = np.hypot(*traj(t, 1).T)
    assert abs(speed[0] - 0.25) < 1e-6 and abs(speed[-1] - 0.25) < 1e-6
    fine = np.linspace(0.0, 8.0, 321)
    xf, uf = plan.eval(fine)
    assert np.abs(np.hypot(*traj(fine, 1).T) - uf[0]).max() < 1e-5


def test_samples_velocity_columns_are_the_end_conditions(lane_change, tmp_path):
    plan, t = lane_change
    x, u = plan.eval(t[::8])  # sparse: the interpolant alone would miss the end velocity
    v = np.column_stack([u[0] * np.cos(x[2]), u[0] * np.sin(x[2])])
    write_csv(tmp_path / "plan.csv", ("t", "x", "y", "vx", "vy"), np.column_stack([t[::8], x[0], x[1], v]))
    traj = read_plan(tmp_path / "plan.csv")
    assert np.abs(traj(t[[0, -1]], 1) - v[[0, -1]]).max() < 1e-12


def test_samples_match_an_analytic_curve_to_the_third_derivative():
    t = np.linspace(0.0, 4.0, 201)
    traj = SampledTrajectory(t, np.column_stack([np.sin(t), 0.1 * t**3]))
    inner = np.linspace(0.5, 3.5, 301)
    exact = [np.column_stack([np.sin(inner), 0.1 * inner**3]), np.column_stack([np.cos(inner), 0.3 * inner**2]),
             np.column_stack([-np.sin(inner), 0.6 * inner]), np.column_stack([-np.cos(inner), 0.6 + 0 * inner])]  # fmt: skip
    for k, tol in enumerate((1e-11, 1e-9, 1e-7, 1e-5)):
        assert np.abs(traj(inner, k) - exact[k]).max() < tol, k


def test_samples_continue_at_the_final_velocity_after_the_end():
    t = np.linspace(0.0, 2.0, 21)
    traj = SampledTrajectory(t, np.column_stack([0.5 * t, 0 * t]))
    assert np.allclose(traj(np.array([3.0])), [[1.5, 0.0]], atol=1e-12)
    assert np.allclose(traj(np.array([3.0]), 1), [[0.5, 0.0]], atol=1e-12)
    assert np.allclose(traj(np.array([3.0]), 2), 0.0)


def test_samples_smoothing_stays_within_the_noise(tmp_path):
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 10.0, 501)
    clean = np.column_stack([0.3 * t, np.sin(0.5 * t)])
    traj = SampledTrajectory(t, clean + rng.normal(0, 0.002, clean.shape), smoothing=0.002)
    err = np.hypot(*(traj(t) - clean).T)
    assert np.sqrt(np.mean(err**2)) < 0.002 * np.sqrt(2)
    assert np.abs(traj(t[50:-50], 1) - np.column_stack([0.3 + 0 * t, 0.5 * np.cos(0.5 * t)])[50:-50]).max() < 0.02


def test_a_scenario_runs_a_plan_file_relative_to_itself(lane_change, tmp_path):
    plan, t = lane_change
    x, _ = plan.eval(t)
    (tmp_path / "plans").mkdir()
    write_csv(tmp_path / "plans" / "lane.csv", ("t", "x", "y", "note"), np.column_stack([t, x[0], x[1], 0 * t]))
    (tmp_path / "lane.toml").write_text(
        'name = "lane"\nmodel = "kinematic"\nduration = 8.0\n[trajectory]\ntype = "samples"\nfile = "plans/lane.csv"\n'
        '[poles]\nx = ["-2", "-3"]\n[initial]\nx = 0.0\ny = 0.0\ntheta = 0.0\nv = 0.25\n'
    )
    sc = load(tmp_path / "lane.toml")
    assert np.abs(sc.trajectory(t) - x[:2].T).max() < 1e-12


# --- geometric paths -------------------------------------------------------------


def test_path_passes_through_its_points_with_continuous_third_derivative():
    pts = figure_eight()
    path = path_from_points(pts)
    seg = path.segments[0]
    u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    assert np.abs(seg.curve(u, 0) - pts).max() < 1e-12
    knots = u[3:-3]  # interior knots of the quintic interpolant
    for k in range(4):
        jump = np.abs(seg.curve(knots + 1e-9, k) - seg.curve(knots - 1e-9, k)).max()
        assert jump < 1e-5, (k, jump)


def test_path_derivatives_agree_with_finite_differences():
    seg = path_from_points(figure_eight()).segments[0]
    s = np.linspace(0.1, seg.length - 0.1, 20001)
    h = s[1] - s[0]
    for k in range(3):
        fd = np.gradient(seg.curve(s, k), h, axis=0)[2:-2]
        assert np.abs(fd - seg.curve(s, k + 1)[2:-2]).max() < 1e-4 * max(1.0, np.abs(seg.curve(s, k + 1)).max())


def test_smoothing_path_follows_a_noisy_circle():
    rng = np.random.default_rng(1)
    a = np.linspace(0.0, 1.5 * np.pi, 400)
    pts = np.column_stack([np.cos(a), np.sin(a)]) + rng.normal(0, 0.003, (a.size, 2))
    seg = path_from_points(pts, smoothing=0.003).segments
    assert len(seg) == 1
    s = np.linspace(0.2, seg[0].length - 0.2, 500)
    z1, z2 = seg[0].curve(s, 1), seg[0].curve(s, 2)
    radius = np.hypot(*seg[0].curve(s, 0).T)
    curvature = (z1[:, 0] * z2[:, 1] - z1[:, 1] * z2[:, 0]) / np.hypot(*z1.T) ** 3
    assert np.abs(radius - 1).max() < 0.005
    assert np.abs(curvature - 1).max() < 0.2


def test_cusp_splits_the_path_and_the_robot_stops_there():
    pts = np.array([[0.0, 0.0], [0.5, 0.0], [1.0, 0.1], [1.5, 0.3], [1.2, 0.6], [0.9, 0.8], [0.5, 0.9]])
    path = path_from_points(pts)
    assert [s.direction for s in path.segments] == [1, -1]
    timed = time_path(path, Limits(wheel_speed=10.0, linear_acceleration=1.0), ROBOT)
    cusp = timed.pieces[1].start
    assert np.allclose(timed(np.array([cusp]), 0), [pts[3]], atol=1e-12)
    assert np.abs(timed(np.array([cusp]), 1)).max() < 1e-12


@pytest.mark.parametrize("noise", [0.0, 0.003])
def test_segments_meeting_at_a_cusp_share_point_and_tangent_line(noise):
    c = np.linspace(0.0, 1.0, 40)
    pts = np.vstack([np.column_stack([2 * c, 0.5 * np.sin(np.pi * c)]),  # the reversed tangents 8 degrees apart
                     np.column_stack([2 - 1.2 * c[1:], 0.4 * np.sin(np.pi * c[1:])])])  # fmt: skip
    pts = pts + np.random.default_rng(3).normal(0.0, noise, pts.shape)
    path = path_from_points(pts, smoothing=noise or None)
    first, second = path.segments
    assert (first.direction, second.direction) == (1, -1)
    end, start = first.curve(np.array([first.length]), 0)[0], second.curve(np.array([0.0]), 0)[0]
    np.testing.assert_allclose(end, start, rtol=0, atol=1e-12)
    t_in, t_out = first.curve(np.array([first.length]), 1)[0], second.curve(np.array([0.0]), 1)[0]
    cross = t_in[0] * t_out[1] - t_in[1] * t_out[0]
    assert abs(cross) / (np.hypot(*t_in) * np.hypot(*t_out)) < 1e-12  # one line
    assert np.dot(t_in, t_out) < 0  # along which the motion reverses
    if not noise:  # still through every point
        for seg, part in ((first, pts[:40]), (second, pts[39:])):
            u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(part, axis=0).T))])
            np.testing.assert_allclose(seg.curve(u, 0), part, rtol=0, atol=1e-12)
    # the timed reference's heading (the velocity's direction times the driving direction) is continuous
    timed = time_path(path, Limits(wheel_speed=10.0, linear_acceleration=1.0), ROBOT)
    cusp = timed.pieces[1].start
    before, after = timed(np.array([cusp - 1e-3]), 1)[0], -timed(np.array([cusp + 1e-3]), 1)[0]
    turn = np.arctan2(before[0] * after[1] - before[1] * after[0], np.dot(before, after))
    assert abs(turn) < 1e-3


def test_expression_path_in_s():
    path = path_from_expressions("2*cos(s)", "sin(s)", (0.0, np.pi))
    seg = path.segments[0]
    assert np.allclose(seg.curve(np.array([np.pi / 2]), 0), [[2 * np.cos(np.pi / 2), 1.0]])
    assert np.allclose(seg.curve(np.array([0.0]), 3), [[0.0, -1.0]])


# --- limit-aware timing --------------------------------------------------------


def test_timed_reference_stays_within_the_limits_on_a_dense_grid(timed_eight):
    """Demands from finite differences of the position and METHOD §2's torque formula."""
    t = np.linspace(0.0, timed_eight.end_time, 400001)
    h = t[1] - t[0]
    z = timed_eight(t)
    d1 = np.gradient(z, h, axis=0)
    d2 = np.gradient(d1, h, axis=0)
    v = np.hypot(*d1.T)
    theta = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    moving = v > 1e-3
    omega = np.where(moving, (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(v, 1e-3) ** 2, 0.0)
    a = np.gradient(v, h)
    alpha = np.gradient(omega, h)
    m, i_c, d, r, b = ROBOT.mass, ROBOT.inertia, ROBOT.com_offset, ROBOT.wheel_radius, ROBOT.half_track
    j = m * d**2 + i_c
    lin = m * r / 2 * (a - d * omega**2)
    turn = r * j / (2 * b) * (alpha + d * m * omega * v / j)
    inner = slice(10, -10)
    ratio = {
        "wheel_speed": ((v + b * np.abs(omega)) / r / LIMITS.wheel_speed)[inner],
        "linear_acceleration": (np.abs(a) / LIMITS.linear_acceleration)[inner],
        "angular_acceleration": (np.abs(alpha) / LIMITS.angular_acceleration)[moving][10:-10],
        "wheel_torque": (np.maximum(np.abs(lin + turn), np.abs(lin - turn)) / LIMITS.wheel_torque)[moving][10:-10],
    }
    for name, r_ in ratio.items():
        assert r_.max() <= MARGIN * 1.002, (name, r_.max())
    assert max(r_.max() for r_ in ratio.values()) > 0.97 * MARGIN  # and some limit binds
    assert theta.size  # heading defined along the way


def test_timing_records_its_check(timed_eight):
    info = timed_eight.info
    assert info["duration"] == pytest.approx(timed_eight.end_time)
    assert info["binding"] in info["ratios"]
    assert info["peak_ratio"] == pytest.approx(max(info["ratios"].values()))
    assert info["peak_ratio"] <= MARGIN * (1 + 1e-6)


def test_s_of_t_is_smooth_and_at_rest_at_both_ends(timed_eight):
    t = np.linspace(0.0, timed_eight.end_time, 200001)
    flag = timed_eight.flag(t, 5)
    for k in range(1, 4):  # z', z'', z''' at rest at the ends
        assert np.abs(flag[[0, -1], k]).max() < 1e-9, k
    for k in range(4):  # continuity: no jump between neighbouring samples beyond the next derivative's bound
        step = np.abs(np.diff(flag[:, k], axis=0)).max()
        assert step <= (t[1] - t[0]) * np.abs(flag[:, k + 1]).max() * 1.01 + 1e-12, k
    assert np.abs(flag[:, 3]).max() < 50  # bounded jerk


@pytest.mark.parametrize(
    "limits",
    [LIMITS, Limits(wheel_torque=0.3), Limits(linear_acceleration=0.5, angular_acceleration=1.0, wheel_speed=8.0)],
    ids=["all", "torque", "kinematic"],
)
def test_duration_within_15_percent_of_toppra(limits):
    pytest.importorskip("toppra")
    from paths_support import toppra_duration

    path = path_from_points(figure_eight())
    optimum = toppra_duration(path.segments[0], limits, ROBOT, MARGIN)
    ours = time_path(path, limits, ROBOT, margin=MARGIN).end_time
    assert optimum * 0.99 <= ours <= 1.15 * optimum, (ours, optimum)


def test_time_path_from_points_array_matches_path():
    pts = figure_eight(21)
    a = time_path(pts, Limits(wheel_speed=8.0, linear_acceleration=0.5), ROBOT)
    assert a.end_time > 0 and a.info["segments"] == 1


def test_max_speed_bounds_the_speed():
    timed = time_path(figure_eight(), Limits(linear_acceleration=1.0), ROBOT, max_speed=0.2, margin=1.0)
    t = np.linspace(0.0, timed.end_time, 20001)
    speed = np.hypot(*timed(t, 1).T)
    assert 0.19 < speed.max() <= 0.2 * 1.001


def test_sharp_corner_is_refused_naming_the_place_and_limit():
    path = path_from_expressions("s**3", "s**2", (-1.0, 1.0))  # z' = 0 at s = 0: a corner
    with pytest.raises(ScenarioError, match=r"no timing can move along the path at s = 1 .*\(x, y\) = \(0, 0\).*"
                       r"`limits\.(wheel_speed|angular_acceleration)`"):  # fmt: skip
        time_path(path, LIMITS, ROBOT)


def test_no_speed_bound_is_refused():
    with pytest.raises(ScenarioError, match=r"^`limits`: nothing bounds the speed"):
        time_path(np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]), Limits(angular_acceleration=1.0), ROBOT)


def test_margin_out_of_range_is_refused():
    with pytest.raises(ScenarioError, match=r"^`margin`"):
        time_path(figure_eight(), LIMITS, ROBOT, margin=1.5)


# --- scenarios, errors and warnings ----------------------------------------------


def route_scenario(trajectory: dict, duration: float = 40.0) -> dict:
    return {
        "name": "route", "model": "dynamic", "duration": duration, "trajectory": trajectory,
        "poles": {"x": ["-2", "-2.5", "-3"]}, "initial": {"x": 0.0, "y": 0.0, "theta": 0.785, "v": 0.0},
        "control": {"rate": 50.0}, "limits": dict(wheel_torque=0.5, wheel_speed=10.0, linear_acceleration=1.0,
                                                  angular_acceleration=4.0),
    }  # fmt: skip


def test_path_scenario_uses_the_scenarios_limits(tmp_path):
    write_csv(tmp_path / "route.csv", ("x", "y"), figure_eight())
    sc = from_dict(route_scenario({"type": "path", "file": "route.csv"}), base=tmp_path)
    assert sc.trajectory.info["peak_ratio"] <= MARGIN * (1 + 1e-6)
    loose = from_dict(route_scenario({"type": "path", "file": "route.csv", "margin": 0.4}, duration=80.0), base=tmp_path)
    assert loose.trajectory.end_time > sc.trajectory.end_time


def test_late_end_is_warned_with_the_end_time():
    with pytest.warns(VaripoleWarning, match=r"ends at t = \d.* after `duration` = 5 s"):
        from_dict(route_scenario({"type": "path", "points": figure_eight(21).tolist()}, duration=5.0))


def test_stretched_waypoints_ending_late_say_the_stretch():
    table = route_scenario({"type": "waypoints", "points": [[0, 0, 0], [2, 1, 0]], "max_speed": 0.1})
    with pytest.warns(VaripoleWarning, match=r"times stretched \d.* times"):
        from_dict(table | {"duration": 5.0})


def test_on_time_end_gives_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", VaripoleWarning)
        from_dict(route_scenario({"type": "path", "points": figure_eight(21).tolist()}, duration=60.0))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x,z\n0,0\n1,1\n", r"line 1: the header must name the columns x, y"),
        ("x,y\n0,0\n1,abc\n", r"line 3, column 2 \(y\): must be a finite number .* got 'abc'"),
        ("x,y\n0,0\ninf,1\n", r"line 3, column 1 \(x\): must be a finite number"),
        ("x,y\n0,0\n1,1,2\n", r"line 3: has 3 column\(s\); the header has 2"),
        ("x,y\n0,0\n1,1\n1,1\n", r"line 4: repeats the previous point \(1, 1\)"),
        ("x,y\n0,0\n", r"needs at least 2 points; got 1"),
        ("", r"is empty"),
    ],
    ids=["header", "text", "inf", "width", "duplicate", "one-point", "empty"],
)
def test_route_csv_errors_name_file_line_and_column(tmp_path, monkeypatch, text, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "r.csv").write_text(text)
    with pytest.raises(ScenarioError, match=r"^`trajectory\.file`: 'r\.csv'(, |: | )" + message):
        read_route("r.csv")


def test_unreadable_file_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match=r"^`trajectory\.file`: cannot read .*missing\.csv"):
        trajectory_from_table({"type": "path", "file": "missing.csv"}, base=tmp_path, limits=LIMITS)


def test_plan_times_must_increase(tmp_path):
    (tmp_path / "p.csv").write_text("t,x,y\n0,0,0\n1,1,0\n1,2,0\n")
    with pytest.raises(ScenarioError, match=r"line 4: times must increase strictly; got t = 1 after 1"):
        read_plan(tmp_path / "p.csv")


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"type": "path"}, "trajectory"),
        ({"type": "path", "points": [[0, 0], [1, 1]], "file": "a.csv"}, "trajectory"),
        ({"type": "path", "points": [[0, 0], [1]]}, r"trajectory\.points\[1\]"),
        ({"type": "path", "points": [[0, 0], [1, 1]], "timing": "fast"}, r"trajectory\.timing"),
        ({"type": "path", "points": [[0, 0], [1, 1]], "smoothing": -1.0}, r"trajectory\.smoothing"),
        ({"type": "path", "points": [[0, 0], [1, 1]], "margin": 2.0}, r"trajectory\.margin"),
        ({"type": "path", "x": "cos(s)", "y": "sin(t)", "s": [0, 1]}, r"trajectory\.y"),
        ({"type": "path", "x": "cos(s)", "y": "sin(s)"}, r"trajectory\.s"),
        ({"type": "path", "points": [[0, 0], [1, 1]], "speed": 1.0}, r"trajectory\.speed"),
        ({"type": "samples"}, "trajectory"),
        ({"type": "samples", "points": [[0, 0, 0]]}, "trajectory.points"),
    ],
)
def test_table_errors_name_the_key(table, field):
    with pytest.raises(ScenarioError, match="^`" + field + "`"):
        trajectory_from_table(table, limits=LIMITS)


# --- command line --------------------------------------------------------------


def test_retime_writes_a_plan_that_reads_back_as_samples(tmp_path, capsys):
    from varipole.cli import main

    write_csv(tmp_path / "route.csv", ("x", "y"), figure_eight())
    out = tmp_path / "plan.csv"
    assert main(["retime", str(tmp_path / "route.csv"), "--out", str(out), "--limits", "wheel_torque=0.5",
                 "wheel_speed=10", "linear_acceleration=1", "angular_acceleration=4"]) == 0  # fmt: skip
    assert "binding" in capsys.readouterr().out
    timed = time_path(read_route(tmp_path / "route.csv"), LIMITS, ROBOT)
    plan = read_plan(out)
    t = np.linspace(0.0, timed.end_time, 5001)
    assert np.abs(plan(t) - timed(t)).max() < 1e-6
    assert np.abs(plan(t, 1) - timed(t, 1)).max() < 1e-4


def test_the_retime_parser_names_every_limit_without_importing_numpy():
    """Its help lists the limits by hand (so building the command line imports no numpy): they are Limits'."""
    import subprocess
    import sys
    from dataclasses import fields

    from varipole._cli_features import _RETIME_LIMITS

    assert _RETIME_LIMITS == tuple(f.name for f in fields(Limits))
    code = "import sys, varipole.cli as c; c._parser(); assert 'numpy' not in sys.modules, 'numpy imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_retime_refuses_an_existing_file_and_bad_limits(tmp_path, capsys):
    from varipole.cli import main

    write_csv(tmp_path / "route.csv", ("x", "y"), figure_eight(21))
    (tmp_path / "plan.csv").write_text("mine\n")
    route = str(tmp_path / "route.csv")
    assert main(["retime", route, "--out", str(tmp_path / "plan.csv"), "--limits", "wheel_speed=10"]) == 2
    assert (tmp_path / "plan.csv").read_text() == "mine\n"
    assert main(["retime", route, "--out", str(tmp_path / "p2.csv"), "--limits", "wheel_sped=10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("varipole: error: `--out`: ") and "exists" in err[0]
    assert err[1].startswith("varipole: error: `--limits`: must be KEY=VALUE")
    assert not (tmp_path / "p2.csv").exists()


def test_run_summary_shows_the_timing(tmp_path):
    from varipole.cli import main

    write_csv(tmp_path / "route.csv", ("x", "y"), np.array([[0.0, 0.0], [0.5, 0.1], [1.0, 0.0]]))
    table = route_scenario({"type": "path", "file": "route.csv"}, duration=6.0)
    lines = ['name = "route"', 'model = "dynamic"', "duration = 6.0", "dt = 0.005", "[trajectory]", 'type = "path"',
             'file = "route.csv"', "[poles]", 'x = ["-2", "-2.5", "-3"]', "[initial]", "x = 0.0", "y = 0.0",
             "theta = 0.2", "v = 0.0", "[limits]"] + [f"{k} = {v}" for k, v in table["limits"].items()]  # fmt: skip
    (tmp_path / "route.toml").write_text("\n".join(lines) + "\n")
    assert main(["run", str(tmp_path / "route.toml"), "--no-plots", "--out", str(tmp_path / "out")]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["trajectory"]["binding"] in summary["trajectory"]["ratios"]
    assert summary["trajectory"]["duration"] < 6.0


def test_the_export_document_runs_and_its_plan_keeps_its_end_speed(tmp_path, monkeypatch):
    """docs/exporting-plans.md: its python block writes the CSV its scenario block reads."""
    pytest.importorskip("control.flatsys")
    import re
    from pathlib import Path

    import tomllib

    text = (Path(__file__).resolve().parents[1] / "docs" / "exporting-plans.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scenario = re.search(r"```toml\n(name = .*?)```", text, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "exporting-plans.md", "exec"), {})
    sc = from_dict(tomllib.loads(scenario), base=tmp_path)
    speed = np.hypot(*sc.trajectory(np.array([0.0, 8.0]), 1).T)
    assert np.abs(speed - 0.25).max() < 1e-9  # the plan's own end speeds (its rows hold them to ~1e-10)


# --- time scaling under saturation -----------------------------------------------


def test_clock_is_continuous_and_its_s_integrates_its_rate():
    from varipole.paths._scaling import ClockScale

    clock = ClockScale(min_scale=0.3, bandwidth=5.0, margin=0.9)
    clock.reset((), 0.0)
    rng = np.random.default_rng(4)
    for ratio in np.concatenate([rng.uniform(0.0, 3.0, 60), np.zeros(100)]):
        clock.observe(ratio, 0.02)
    edges = 0.02 * np.arange(1, 160)
    for n in range(3):  # s, ṡ, s̈ continuous across the periods
        left, right = clock.derivatives(edges - 1e-9, 3)[n], clock.derivatives(edges + 1e-9, 3)[n]
        assert np.abs(left - right).max() < 1e-6, n
    t = np.linspace(0.0, 3.2, 32001)
    s, s_dot = clock.derivatives(t, 2)
    integral = np.concatenate([[0.0], np.cumsum((s_dot[1:] + s_dot[:-1]) / 2 * np.diff(t))])
    assert np.abs(s - integral).max() < 1e-8
    assert s_dot.min() < 0.9 and abs(s_dot[-1] - 1.0) < 0.02  # slowed, then back to real time


def test_time_scaled_trajectory_is_the_base_on_an_unslowed_clock():
    from varipole.paths._scaling import TimeScaledTrajectory

    base = SampledTrajectory(np.linspace(0, 4, 41), np.column_stack([np.linspace(0, 2, 41), np.sin(np.linspace(0, 4, 41))]))
    scaled = TimeScaledTrajectory(base)
    t = np.linspace(0.0, 4.0, 101)
    assert np.abs(scaled.flag(t, 4) - base.flag(t, 4)).max() < 1e-12


@pytest.mark.parametrize(
    ("control", "extra", "message"),
    [
        ({"rate": 50.0, "time_scaling": 1}, {}, r"^`control\.time_scaling`: must be true or false"),
        ({"rate": 50.0, "time_scaling": True}, {"limits": None}, r"^`control\.time_scaling`: .*needs a \[limits\]"),
        ({"rate": 50.0, "time_scaling": True}, {"adaptive": True}, r"^`control\.time_scaling`: and limit-aware poles"),
    ],
    ids=["not-bool", "no-limits", "with-adaptive-poles"],
)
def test_time_scaling_settings_are_checked(control, extra, message):
    table = route_scenario({"type": "waypoints", "points": [[0, 0, 0], [10, 1, 0.5]]}, duration=10.0) | {"control": control}
    if "limits" in extra:
        del table["limits"]
    if "adaptive" in extra:
        table["poles"] = dict(table["poles"], adaptive={})
    with pytest.raises(ScenarioError, match=message):
        from_dict(table)


@pytest.mark.slow
def test_time_scaling_rescues_the_saturated_figure_eight():
    """The suite's dynamic figure-eight under all limits: without time scaling it ends 0.29 m off (issue 13)."""
    from dataclasses import replace

    from varipole.compare.suite import CONDITIONS, SUITE_TRAJECTORIES
    from varipole.paths._scaling import TimeScaledTrajectory

    traj = next(t for t in SUITE_TRAJECTORIES if t.name == "figure-eight")
    limits = next(c for c in CONDITIONS if c.name == "limits")
    sc = limits.apply(traj, from_dict(traj.table("dynamic")))
    scaled = replace(sc, trajectory=TimeScaledTrajectory(sc.trajectory))
    result = scaled.simulate()
    err = np.hypot(*result.position_error.T)
    assert err[-1] < 0.01
    assert np.sqrt(np.mean(err[result.t >= 10.0] ** 2)) < 1e-3
    t, s, s_dot = scaled.trajectory.clock.history()
    assert s_dot.min() < 1.0 and s[-1] < t[-1]  # the clock did slow down


def test_retime_takes_robot_and_limits_from_a_scenario(tmp_path, capsys):
    from varipole.cli import main

    write_csv(tmp_path / "route.csv", ("x", "y"), figure_eight(21))
    out = tmp_path / "plan.csv"
    assert main(["retime", str(tmp_path / "route.csv"), "--scenario", "paper-dynamic-limits", "--out", str(out),
                 "--margin", "0.5"]) == 0  # fmt: skip
    sc = load("paper-dynamic-limits")
    expected = time_path(read_route(tmp_path / "route.csv"), sc.limits, sc.robot, margin=0.5)
    plan = read_plan(out)
    assert plan.end_time == pytest.approx(expected.end_time, abs=1e-9)
    assert "wheel_torque" in capsys.readouterr().out


def test_time_scaling_is_a_suite_controller_run_only_when_named():
    from varipole.compare.run import select
    from varipole.compare.suite import CONTROLLERS, ON_REQUEST, SUITE_TRAJECTORIES, _controller
    from varipole.paths._scaling import TimeScaledTrajectory

    traj = next(t for t in SUITE_TRAJECTORIES if t.name == "figure-eight")
    base = from_dict(traj.table("dynamic"))
    ctrl = _controller(base, {}, "time-scaling", None)
    assert isinstance(ctrl.trajectory, TimeScaledTrajectory) and ctrl.adaptation is ctrl.trajectory.clock
    assert "time-scaling" in CONTROLLERS["dynamic"] and "time-scaling" in ON_REQUEST
    assert select(["time-scaling"], CONTROLLERS["dynamic"], "controllers") == ("time-scaling",)


def test_table_options_direction_and_smooth_time():
    pts = figure_eight(21).tolist()
    fwd = trajectory_from_table({"type": "path", "points": pts}, limits=LIMITS)
    rev = trajectory_from_table({"type": "path", "points": pts, "direction": "reverse"}, limits=LIMITS)
    gentle = trajectory_from_table({"type": "path", "points": pts, "smooth_time": 0.5}, limits=LIMITS)
    assert [p.segment.direction for p in fwd.pieces] == [1] and [p.segment.direction for p in rev.pieces] == [-1]
    assert gentle.end_time > fwd.end_time

    def jerk(traj):
        return np.abs(traj(np.linspace(0.0, traj.end_time, 40001), 3)).max()

    assert jerk(gentle) < jerk(fwd)
