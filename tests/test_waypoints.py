"""Tests of varipole.trajectories.WaypointTrajectory and the ``type = "waypoints"`` scenario table.

Oracles: interpolation (the curve passes through each waypoint at its
time); central finite differences for the derivatives; rest (zero velocity
and acceleration) at the ends and at every stop; continuity of the third and
fourth derivatives across interior waypoints (a quintic spline is C^4);
the closed form of the two-point rest-to-rest quintic
``s(τ) = 10τ³ - 15τ⁴ + 6τ⁵``: peak speed ``15/8 · L/T`` (at τ = 1/2) and
peak acceleration ``10/√3 · L/T²`` (at τ = 1/2 ∓ √3/6), hence the time
scale ``λ = max(1, v_pk/v_max, sqrt(a_pk/a_max))``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from varipole._errors import ScenarioError
from varipole.scenarios import from_dict
from varipole.trajectories import WaypointTrajectory

#: Interpolation of the waypoints (m).
INTERP_TOL = 1e-12
#: Central differences with step FD_STEP against the analytic derivative (SI units).
FD_STEP = 1e-4
FD_TOL = 1e-6
#: Jump of a derivative across a waypoint, evaluated at ±JUMP_EPS (SI units).
JUMP_EPS = 1e-7
JUMP_TOL = 1e-6
#: The peaks after time scaling are found on a grid; they may exceed the limit by this (relative).
PEAK_RTOL = 1e-5
#: One of the two limits is reached within this (relative).
TIGHT_RTOL = 1e-2
#: The closed-form time scale of the two-point quintic (relative; the class samples 4001 points).
SCALE_RTOL = 1e-6

TIMES = [0.0, 3.0, 5.0, 8.0, 12.0, 15.0, 18.0]
POINTS = [[0.0, 0.0], [0.5, 0.2], [1.0, 0.1], [1.4, -0.2], [1.0, -0.5], [0.6, -0.3], [0.2, 0.0]]
STOPS = [8.0]
NON_STOP_INTERIOR = [3.0, 5.0, 12.0, 15.0]


@pytest.fixture(scope="module")
def path():
    return WaypointTrajectory(TIMES, POINTS, stops=STOPS)


def _dense(w, n=20001):
    return np.linspace(w._bounds[0], w.end_time, n)


def test_passes_through_every_waypoint_at_its_time(path):
    np.testing.assert_allclose(path(np.array(TIMES)), POINTS, rtol=0, atol=INTERP_TOL)
    assert path.time_scale == 1.0 and path.end_time == 18.0
    assert len(path.segments) == 2  # split at the stop


@pytest.mark.parametrize("order", [1, 2, 3])
def test_derivatives_match_central_differences_away_from_stops(path, order):
    rng = np.random.default_rng(0)
    t = rng.uniform(0.05, 17.95, 200)
    t = t[np.abs(t - 8.0) > 0.01]  # the stop: the jerk jumps there
    fd = (path(t + FD_STEP, order - 1) - path(t - FD_STEP, order - 1)) / (2 * FD_STEP)
    np.testing.assert_allclose(path(t, order), fd, rtol=0, atol=FD_TOL)


@pytest.mark.parametrize("t", [0.0, 8.0, 18.0], ids=["start", "stop", "end"])
def test_rests_at_start_end_and_stops(path, t):
    for order in (1, 2):
        for side in (-JUMP_EPS, 0.0, JUMP_EPS):
            np.testing.assert_allclose(path(t + side, order), [0.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(path(t, order), [0.0, 0.0], atol=1e-13)


def test_stop_is_a_cusp_where_the_motion_may_reverse():
    """Out along x and back: the velocity points +x before the stop and -x after."""
    w = WaypointTrajectory([0.0, 4.0, 8.0], [[0.0, 0.0], [1.0, 0.0], [0.0, 0.2]], stops=[4.0])
    before, after = w(np.array([3.9, 4.1]), 1)
    assert before[0] > 0 > after[0]


@pytest.mark.parametrize("t", NON_STOP_INTERIOR)
@pytest.mark.parametrize("order", [3, 4])
def test_third_and_fourth_derivatives_are_continuous_at_interior_waypoints(path, t, order):
    jump = path(t + JUMP_EPS, order) - path(t - JUMP_EPS, order)
    assert np.abs(jump).max() < JUMP_TOL
    # the fifth is not (a quintic's knots): the check above would see a jump if there were one
    assert np.abs(path(t + JUMP_EPS, 5) - path(t - JUMP_EPS, 5)).max() > 1e-3


def test_holds_the_position_outside_its_time_range(path):
    t = np.array([-5.0, -0.1, 18.1, 100.0])
    np.testing.assert_allclose(path(t), [POINTS[0], POINTS[0], POINTS[-1], POINTS[-1]], atol=INTERP_TOL)
    for order in (1, 2, 3, 4):
        np.testing.assert_array_equal(path(t, order), 0.0)


def test_is_batch_first():
    w = WaypointTrajectory([0.0, 2.0, 5.0], [[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]])
    t = np.linspace(-1, 6, 12).reshape(3, 4)
    out = w(t, 1)
    assert out.shape == (3, 4, 2)
    np.testing.assert_array_equal(out[1, 2], w(t[1, 2], 1))
    assert w.flag(t, 4).shape == (3, 4, 4, 2)


# --- the two-point quintic and time scaling ----------------------------------------------------------

def test_two_point_segment_is_the_rest_to_rest_quintic():
    p0, p1, t0, t1 = np.array([0.1, -0.2]), np.array([1.3, 0.4]), 1.0, 5.0
    w = WaypointTrajectory([t0, t1], [p0, p1])
    tau = np.linspace(0, 1, 11)
    t = t0 + tau * (t1 - t0)
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    np.testing.assert_allclose(w(t), p0 + np.outer(s, p1 - p0), atol=1e-14)
    ds = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / (t1 - t0)
    np.testing.assert_allclose(w(t, 1), np.outer(ds, p1 - p0), atol=1e-14)


def _quintic_scale(L, T, v_max, a_max):
    v_pk, a_pk = 15 / 8 * L / T, 10 / math.sqrt(3) * L / T**2
    return max(1.0, v_pk / v_max if v_max else 1.0, math.sqrt(a_pk / a_max) if a_max else 1.0)


@pytest.mark.parametrize(("v_max", "a_max"), [
    (0.1, None),      # the speed limit sets λ
    (None, 0.01),     # the acceleration limit sets λ
    (0.2, 0.01),      # both given, acceleration binds
    (0.05, 0.5),      # both given, speed binds
    (10.0, 10.0),     # both loose: λ = 1
])  # fmt: skip
def test_time_scale_of_the_two_point_quintic_is_the_closed_form(v_max, a_max):
    p0, p1, T = np.array([0.0, 0.0]), np.array([0.6, 0.8]), 4.0  # L = 1 m
    w = WaypointTrajectory([0.0, T], [p0, p1], max_speed=v_max, max_acceleration=a_max)
    lam = _quintic_scale(1.0, T, v_max, a_max)
    assert w.time_scale == pytest.approx(lam, rel=SCALE_RTOL)
    assert w.time_scale >= 1.0
    stretched = w.time_scale * T
    assert w.end_time == pytest.approx(stretched, rel=1e-12)
    t = _dense(w)
    v_pk, a_pk = np.hypot(*w(t, 1).T).max(), np.hypot(*w(t, 2).T).max()
    assert v_pk == pytest.approx(15 / 8 / stretched, rel=SCALE_RTOL)
    assert a_pk == pytest.approx(10 / math.sqrt(3) / stretched**2, rel=SCALE_RTOL)


@pytest.mark.parametrize(("v_max", "a_max"), [(0.1, None), (None, 0.02), (0.1, 0.05), (0.3, 0.02)])
def test_time_scaling_keeps_peaks_within_the_limits_and_one_is_tight(v_max, a_max):
    w = WaypointTrajectory(TIMES, POINTS, stops=STOPS, max_speed=v_max, max_acceleration=a_max)
    assert w.time_scale > 1.0
    t = _dense(w, 40001)
    v_pk, a_pk = np.hypot(*w(t, 1).T).max(), np.hypot(*w(t, 2).T).max()
    tight = []
    if v_max is not None:
        assert v_pk <= v_max * (1 + PEAK_RTOL)
        tight.append(v_pk / v_max)
    if a_max is not None:
        assert a_pk <= a_max * (1 + PEAK_RTOL)
        tight.append(a_pk / a_max)
    assert max(tight) > 1 - TIGHT_RTOL, (v_pk, a_pk)
    # the waypoints are passed at the stretched times, the stops too
    np.testing.assert_allclose(w(w.time_scale * np.array(TIMES)), POINTS, atol=1e-10)
    np.testing.assert_allclose(w(w.time_scale * 8.0, 1), [0.0, 0.0], atol=1e-13)


def test_speed_scales_as_one_over_lambda():
    base = WaypointTrajectory(TIMES, POINTS, stops=STOPS)
    slow = WaypointTrajectory(TIMES, POINTS, stops=STOPS, max_speed=0.05)
    lam = slow.time_scale
    t = np.linspace(0.0, 18.0, 37)
    for order in (0, 1, 2, 3):
        np.testing.assert_allclose(slow(lam * t, order), base(t, order) / lam**order, atol=1e-9)


# --- errors ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("times", "index"), [
    ([0.0, 2.0, 1.0], 2), ([0.0, 0.0, 1.0], 1), ([0.0, 1.0, 2.0, 2.0], 3), ([3.0, 1.0, 5.0], 1),
])  # fmt: skip
def test_times_not_increasing_name_the_waypoint(times, index):
    pts = np.zeros((len(times), 2))
    with pytest.raises(ScenarioError, match=rf"^`trajectory\.points\[{index}\]`: waypoint times must increase strictly"):
        WaypointTrajectory(times, pts)


def test_error_field_prefix_is_configurable():
    with pytest.raises(ScenarioError, match=r"^`route\.points\[1\]`"):
        WaypointTrajectory([1.0, 1.0], np.zeros((2, 2)), field="route")


@pytest.mark.parametrize("stop", [0.0, 18.0, 7.0, -1.0, 30.0], ids=["first", "last", "not-a-waypoint", "before", "after"])
def test_stops_must_be_interior_waypoint_times(stop):
    with pytest.raises(ScenarioError, match=r"^`trajectory\.stops`: must be times of interior waypoints"):
        WaypointTrajectory(TIMES, POINTS, stops=[stop])


@pytest.mark.parametrize(("times", "points"), [
    ([0.0], [[0.0, 0.0]]), ([], np.zeros((0, 2))), ([0.0, 1.0], [[0.0, 0.0]]), ([0.0, 1.0], [[0.0, 0.0, 0.0]] * 2),
])  # fmt: skip
def test_fewer_than_two_waypoints_or_a_bad_shape(times, points):
    with pytest.raises(ScenarioError, match=r"^`trajectory\.points`: needs at least 2 waypoints"):
        WaypointTrajectory(times, points)


def test_non_finite_waypoints():
    with pytest.raises(ScenarioError, match=r"^`trajectory\.points`: waypoints must be finite"):
        WaypointTrajectory([0.0, 1.0], [[0.0, 0.0], [math.nan, 1.0]])


@pytest.mark.parametrize("key", ["max_speed", "max_acceleration"])
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan])
def test_bad_speed_or_acceleration_limit(key, value):
    with pytest.raises(ScenarioError, match=rf"^`trajectory\.{key}`: must be positive and finite"):
        WaypointTrajectory(TIMES, POINTS, **{key: value})


# --- in a scenario -------------------------------------------------------------------------------------------

def _wp_dict(**trajectory):
    return {
        "name": "wp", "model": "kinematic", "duration": 20.0,
        "trajectory": {"type": "waypoints", "points": [[t, *p] for t, p in zip(TIMES, POINTS)], **trajectory},
        "poles": {"x": ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]},
        "initial": {"x": 0.0, "y": 0.0, "theta": 0.0, "v": 0.0},
    }  # fmt: skip


def test_scenario_builds_the_waypoint_trajectory():
    sc = from_dict(_wp_dict(stops=[8.0], max_speed=0.1))
    w = sc.trajectory
    assert isinstance(w, WaypointTrajectory) and w.time_scale > 1.0
    ref = WaypointTrajectory(TIMES, POINTS, stops=STOPS, max_speed=0.1)
    t = np.linspace(0, 20, 41)
    np.testing.assert_allclose(w(t, 1), ref(t, 1), rtol=0, atol=1e-15)


@pytest.mark.parametrize(("trajectory", "key", "rule"), [
    ({"points": [[0, 0, 0], [5, 1, 0], [3, 2, 0]]}, r"trajectory\.points\[2\]", "waypoint times must increase strictly"),
    ({"points": [[0, 0, 0]]}, r"trajectory\.points", "needs at least 2 waypoints"),
    ({"points": []}, r"trajectory\.points", "must be a list of"),
    ({"points": "0,0,0"}, r"trajectory\.points", "must be a list of"),
    ({"points": [[0, 0, 0], [1, 1]]}, r"trajectory\.points\[1\]", r"must be \[t, x, y\]"),
    ({"points": [[0, 0, 0], [1, "a", 0]]}, r"trajectory\.points\[1\]", "must be a number"),
    ({"stops": [0.0]}, r"trajectory\.stops", "must be times of interior waypoints"),
    ({"stops": [7.0]}, r"trajectory\.stops", "must be times of interior waypoints"),
    ({"stops": 8.0}, r"trajectory\.stops", "must be a list of waypoint times"),
    ({"max_speed": 0}, r"trajectory\.max_speed", "must be positive"),
    ({"max_speed": -0.1}, r"trajectory\.max_speed", "must be positive"),
    ({"max_speed": "fast"}, r"trajectory\.max_speed", "must be a number"),
    ({"max_acceleration": math.inf}, r"trajectory\.max_acceleration", "must be positive and finite"),
    ({"speed": 0.1}, r"trajectory\.speed", "unknown key"),
    ({"x": "t"}, r"trajectory\.x", "unknown key"),
])  # fmt: skip
def test_scenario_waypoint_errors_name_the_key(trajectory, key, rule):
    d = _wp_dict()
    d["trajectory"].update(trajectory)
    with pytest.raises(ScenarioError, match=rf"^`{key}`: {rule}"):
        from_dict(d)


def test_scenario_without_points_names_the_key():
    d = _wp_dict()
    del d["trajectory"]["points"]
    with pytest.raises(ScenarioError, match=r"^`trajectory\.points`: must be a list of \[t, x, y\] waypoints"):
        from_dict(d)


@pytest.mark.parametrize("kind", ["spline", "Waypoints", ""])
def test_unknown_trajectory_type(kind):
    d = _wp_dict()
    d["trajectory"]["type"] = kind
    with pytest.raises(ScenarioError, match=r"^`trajectory\.type`: must be 'expression', 'waypoints'"):
        from_dict(d)
