"""Tests of varipole.hardware: the settings dataclasses and the actuator limits.

Oracles: brute-force property checks on seeded random commands and states
(every applied command is checked against every limit with the wheel-speed
map ``ω_r,l = (v ± b ω)/r`` and the believed dynamic model ``ū = A + B τ``
written out by hand from METHOD §2); hand-computed closed forms for simple
commands; "a feasible command passes unchanged" and "the ratio exceeds 1
exactly when the command was changed".
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from varipole._errors import ScenarioError
from varipole.hardware import (
    LOW_SPEED_POLICIES,
    ControlSettings,
    Limits,
    SensorNoise,
    apply_limits,
)
from varipole.models import RobotParams

GEOM = RobotParams()  # r = 0.05 m, b = 0.2 m, m = 10 kg, I = 0.5 kg m², d = 0.05 m
R, B = GEOM.wheel_radius, GEOM.half_track
PERIOD = 0.02  # s, 50 Hz
N_RANDOM = 4000

#: Relative slack on a limit (the applied command is computed in floating point).
LIMIT_RTOL = 1e-9
#: "Unchanged" for a command inside all limits (the wheel clip goes (v, ω) -> wheels -> (v, ω),
#: the dynamic path τ -> ū -> τ): relative, and absolute in SI units of commands of order 0.1-1.
PASS_RTOL = 1e-12
PASS_ATOL = 1e-15
#: A command counts as "changed" when a component moved by more than this (relative).
CHANGED_RTOL = 1e-9

W_MAX, A_MAX, AL_MAX, TAU_MAX = 8.0, 0.5, 3.0, 0.15

KINEMATIC_LIMITS = [
    pytest.param(Limits(wheel_speed=W_MAX, linear_acceleration=A_MAX, angular_acceleration=AL_MAX), id="all"),
    pytest.param(Limits(wheel_speed=W_MAX), id="wheel"),
    pytest.param(Limits(linear_acceleration=A_MAX), id="lin-acc"),
    pytest.param(Limits(angular_acceleration=AL_MAX), id="ang-acc"),
    pytest.param(Limits(wheel_speed=W_MAX, linear_acceleration=A_MAX), id="wheel+lin"),
    pytest.param(Limits(wheel_speed=W_MAX, angular_acceleration=AL_MAX), id="wheel+ang"),
]
DYNAMIC_LIMITS = [
    pytest.param(Limits(wheel_torque=TAU_MAX, wheel_speed=W_MAX, linear_acceleration=A_MAX,
                        angular_acceleration=AL_MAX), id="all"),
    pytest.param(Limits(wheel_torque=TAU_MAX), id="torque"),
    pytest.param(Limits(wheel_speed=W_MAX), id="wheel"),
    pytest.param(Limits(linear_acceleration=A_MAX, angular_acceleration=AL_MAX), id="acc"),
    pytest.param(Limits(wheel_torque=TAU_MAX, linear_acceleration=A_MAX), id="torque+lin"),
]


def _lim(limits, name):
    value = getattr(limits, name)
    return math.inf if value is None else value


def wheel_speeds(v, omega):
    """``(ω_r, ω_l) = ((v + b ω)/r, (v - b ω)/r)``, stacked on the last axis."""
    return np.stack([(v + B * omega) / R, (v - B * omega) / R], axis=-1)


def believed_accelerations(v, omega, tau):
    """METHOD §2 by hand: ``v' = d ω² + (τr + τl)/(m r)``, ``ω' = -d m ω v/J + b (τr - τl)/(r J)``."""
    m, d, inertia = GEOM.mass, GEOM.com_offset, GEOM.inertia
    j = m * d**2 + inertia
    a1 = d * omega**2 + (tau[..., 0] + tau[..., 1]) / (m * R)
    a2 = -d * m * omega * v / j + B * (tau[..., 0] - tau[..., 1]) / (R * j)
    return np.stack([a1, a2], axis=-1)


def _changed(u_applied, u):
    return np.any(np.abs(u_applied - u) > CHANGED_RTOL * (1.0 + np.abs(u)), axis=-1)


def _random_kinematic(seed):
    """Previous commands from wheel speeds in ±1.2 w_max (some infeasible), commands near and far from them."""
    rng = np.random.default_rng(seed)
    wr, wl = rng.uniform(-1.2 * W_MAX, 1.2 * W_MAX, size=(2, N_RANDOM))
    u_prev = np.stack([R * (wr + wl) / 2, R * (wr - wl) / (2 * B)], axis=-1)
    step = np.array([A_MAX * PERIOD, AL_MAX * PERIOD])
    near = rng.normal(scale=2.0, size=(N_RANDOM, 2)) * step
    far = rng.normal(scale=[0.3, 2.0], size=(N_RANDOM, 2))
    u = u_prev + np.where(rng.random((N_RANDOM, 1)) < 0.5, near, far)
    y = rng.normal(size=(N_RANDOM, 3))  # the pose does not matter for the kinematic limits
    return y, u, u_prev


def _random_dynamic(seed):
    """States with wheel speeds in ±1.1 w_max, torques around the limit."""
    rng = np.random.default_rng(seed)
    wr, wl = rng.uniform(-1.1 * W_MAX, 1.1 * W_MAX, size=(2, N_RANDOM))
    v, omega = R * (wr + wl) / 2, R * (wr - wl) / (2 * B)
    y = np.stack([rng.normal(size=N_RANDOM), rng.normal(size=N_RANDOM), rng.uniform(-3, 3, N_RANDOM), v, omega], -1)
    tau = rng.normal(scale=1.5 * TAU_MAX, size=(N_RANDOM, 2))
    return y, tau


# --- kinematic model: random commands --------------------------------------------------------------

@pytest.mark.parametrize("limits", KINEMATIC_LIMITS)
@pytest.mark.parametrize("seed", [0, 1])
def test_kinematic_applied_commands_respect_every_limit(limits, seed):
    y, u, u_prev = _random_kinematic(seed)
    ua, ratio = apply_limits(limits, "kinematic", GEOM, y, u, u_prev, PERIOD)
    assert ua.shape == u.shape and ratio.shape == u.shape[:-1]
    w_max, a_max, al_max = (_lim(limits, k) for k in ("wheel_speed", "linear_acceleration", "angular_acceleration"))
    # wheel speeds always within the limit
    assert np.all(np.abs(wheel_speeds(ua[:, 0], ua[:, 1])) <= w_max * (1 + LIMIT_RTOL))
    # acceleration limits against the previous applied command, whenever that one was feasible
    feasible = np.all(np.abs(wheel_speeds(u_prev[:, 0], u_prev[:, 1])) <= w_max, axis=-1)
    assert feasible.mean() > 0.3  # the check below is not vacuous
    dv, dw = np.abs(ua - u_prev)[feasible].T
    assert np.all(dv <= a_max * PERIOD * (1 + LIMIT_RTOL))
    assert np.all(dw <= al_max * PERIOD * (1 + LIMIT_RTOL))


@pytest.mark.parametrize("limits", KINEMATIC_LIMITS)
def test_kinematic_ratio_exceeds_one_exactly_when_the_command_was_cut(limits):
    y, u, u_prev = _random_kinematic(7)
    ua, ratio = apply_limits(limits, "kinematic", GEOM, y, u, u_prev, PERIOD)
    cut = _changed(ua, u)
    assert 0.05 < cut.mean() < 1.0  # both kinds of samples present
    np.testing.assert_array_equal(ratio > 1.0, cut)


@pytest.mark.parametrize("limits", KINEMATIC_LIMITS)
def test_kinematic_command_inside_all_limits_passes_unchanged(limits):
    rng = np.random.default_rng(3)
    w_max, a_max, al_max = (_lim(limits, k) for k in ("wheel_speed", "linear_acceleration", "angular_acceleration"))
    w_lim = min(w_max, 10.0)
    wr, wl = rng.uniform(-0.5 * w_lim, 0.5 * w_lim, size=(2, N_RANDOM))
    u_prev = np.stack([R * (wr + wl) / 2, R * (wr - wl) / (2 * B)], axis=-1)
    # a change within 0.9 of the acceleration limits and a wheel-speed change below 0.5 w_max (see bounds)
    frac = rng.uniform(-0.9, 0.9, size=(N_RANDOM, 2))
    step = np.array([min(a_max * PERIOD, 0.2 * R * w_lim), min(al_max * PERIOD, 0.2 * R * w_lim / B)])
    u = u_prev + frac * step  # |Δω_wheel| <= (|Δv| + b|Δω|)/r <= 0.36 w_lim
    ua, ratio = apply_limits(limits, "kinematic", GEOM, np.zeros((N_RANDOM, 3)), u, u_prev, PERIOD)
    np.testing.assert_allclose(ua, u, rtol=PASS_RTOL, atol=PASS_ATOL)
    assert np.all(ratio <= 1.0)


def test_kinematic_without_limits_is_the_identity():
    y, u, u_prev = _random_kinematic(11)
    ua, ratio = apply_limits(Limits(), "kinematic", GEOM, y, u, u_prev, PERIOD)
    np.testing.assert_array_equal(ua, u)
    np.testing.assert_array_equal(ratio, 0.0)


# --- kinematic model: closed forms ---------------------------------------------------------------------

KINEMATIC_CASES = [
    # acceleration limit only: Δv cut to a T = 0.01 m/s; ratio 0.2/0.01
    pytest.param(Limits(linear_acceleration=0.5), (0.3, 0.0), (0.1, 0.0), (0.11, 0.0), 20.0, id="lin-acc"),
    # angular acceleration only: Δω cut to α T = 0.06 rad/s; ratio 1.0/0.06
    pytest.param(Limits(angular_acceleration=3.0), (0.1, 1.0), (0.1, 0.0), (0.1, 0.06), 1.0 / 0.06, id="ang-acc"),
    # straight ahead at 0.5 m/s: both wheels at 10 rad/s, clipped to 8 -> 0.4 m/s
    pytest.param(Limits(wheel_speed=8.0), (0.5, 0.0), (0.0, 0.0), (0.4, 0.0), 1.25, id="wheel-straight"),
    # (0.3, 1.0): ω_r = 10 -> 8, ω_l = 2 kept: v = r (8 + 2)/2, ω = r (8 - 2)/(2 b)
    pytest.param(Limits(wheel_speed=8.0), (0.3, 1.0), (0.0, 0.0), (0.25, 0.75), 1.25, id="wheel-turn"),
    # inside every limit: unchanged, ratio = largest of |Δv|/aT = 0.5, |Δω|/αT = 0.5, wheels 5/8
    pytest.param(Limits(wheel_speed=8.0, linear_acceleration=0.5, angular_acceleration=3.0),
                 (0.205, 0.03), (0.2, 0.0), (0.205, 0.03), max(0.5, 0.5, (0.205 + 0.2 * 0.03) / 0.05 / 8), id="inside"),
]  # fmt: skip


@pytest.mark.parametrize(("limits", "u", "u_prev", "expected", "expected_ratio"), KINEMATIC_CASES)
def test_kinematic_closed_forms(limits, u, u_prev, expected, expected_ratio):
    ua, ratio = apply_limits(limits, "kinematic", GEOM, np.zeros(3), np.array(u), np.array(u_prev), PERIOD)
    np.testing.assert_allclose(ua, expected, rtol=1e-12, atol=1e-15)
    assert ratio == pytest.approx(expected_ratio, rel=1e-12)


def test_kinematic_wheel_clip_that_breaks_an_acceleration_limit_moves_towards_the_previous_command():
    """Turning hard from straight ahead: clipping ω_r alone would change v by more than a T.

    The fallback moves the command along the line to the previous one until
    both wheels are within the limit: the result lies on that line, keeps the
    acceleration limits, and one wheel sits exactly at its limit.
    """
    limits = Limits(wheel_speed=8.0, linear_acceleration=0.5, angular_acceleration=50.0)
    u_prev, u = np.array([0.39, 0.0]), np.array([0.395, 0.9])  # ω_r: 7.8 -> 11.5
    ua, ratio = apply_limits(limits, "kinematic", GEOM, np.zeros(3), u, u_prev, PERIOD)
    d_cmd, d_app = u - u_prev, ua - u_prev
    lam = d_app[1] / d_cmd[1]
    assert 0 < lam < 1
    np.testing.assert_allclose(d_app, lam * d_cmd, rtol=1e-12)  # on the segment
    assert np.abs(wheel_speeds(*ua)).max() == pytest.approx(8.0, rel=1e-12)  # on the limit
    assert abs(d_app[0]) <= 0.5 * PERIOD * (1 + LIMIT_RTOL)
    assert ratio > 1


# --- dynamic model -------------------------------------------------------------------------------------

@pytest.mark.parametrize("limits", DYNAMIC_LIMITS)
@pytest.mark.parametrize("seed", [0, 1])
def test_dynamic_applied_commands_respect_every_limit(limits, seed):
    y, tau = _random_dynamic(seed)
    ta, _ = apply_limits(limits, "dynamic", GEOM, y, tau, np.zeros_like(tau), PERIOD)
    tau_max, w_max, a_max, al_max = (_lim(limits, k) for k in
                                     ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration"))  # fmt: skip
    assert np.all(np.abs(ta) <= tau_max * (1 + LIMIT_RTOL))
    v, omega = y[:, 3], y[:, 4]
    acc = believed_accelerations(v, omega, ta)
    torque_binds = np.abs(ta).max(axis=-1) >= tau_max * (1 - LIMIT_RTOL)
    ahead = wheel_speeds(v + PERIOD * acc[:, 0], omega + PERIOD * acc[:, 1])
    wheel_binds = np.abs(ahead).max(axis=-1) >= w_max * (1 - LIMIT_RTOL)
    # the wheel speeds one period ahead are within the limit unless the torque limit cut the command further
    assert np.all(np.abs(ahead[~torque_binds]) <= w_max * (1 + LIMIT_RTOL))
    # the believed accelerations are within their limits where neither the torque nor the wheel limit binds
    free = ~torque_binds & ~wheel_binds
    assert free.mean() > 0.2
    assert np.all(np.abs(acc[free, 0]) <= a_max * (1 + LIMIT_RTOL))
    assert np.all(np.abs(acc[free, 1]) <= al_max * (1 + LIMIT_RTOL))


@pytest.mark.parametrize("limits", DYNAMIC_LIMITS)
def test_dynamic_ratio_exceeds_one_exactly_when_the_command_was_cut(limits):
    y, tau = _random_dynamic(5)
    ta, ratio = apply_limits(limits, "dynamic", GEOM, y, tau, np.zeros_like(tau), PERIOD)
    cut = _changed(ta, tau)
    assert 0.05 < cut.mean() < 1.0
    np.testing.assert_array_equal(ratio > 1.0, cut)


@pytest.mark.parametrize("limits", DYNAMIC_LIMITS)
def test_dynamic_command_inside_all_limits_passes_unchanged(limits):
    """At rest the believed accelerations are B τ; torques of at most 0.1 N m stay within every limit here."""
    rng = np.random.default_rng(9)
    tau = rng.uniform(-0.04, 0.04, size=(N_RANDOM, 2))
    # at rest: |v'| <= 0.08/(m r) = 0.16 < 0.5, |ω'| <= b 0.08/(r J) = 0.61 < 3, wheels one period ahead < 8
    y = np.zeros((N_RANDOM, 5))
    ta, ratio = apply_limits(limits, "dynamic", GEOM, y, tau, np.zeros_like(tau), PERIOD)
    np.testing.assert_allclose(ta, tau, rtol=PASS_RTOL, atol=PASS_ATOL)
    assert np.all(ratio <= 1.0)


def test_dynamic_without_limits_is_the_identity():
    y, tau = _random_dynamic(13)
    ta, ratio = apply_limits(Limits(), "dynamic", GEOM, y, tau, np.zeros_like(tau), PERIOD)
    np.testing.assert_allclose(ta, tau, rtol=PASS_RTOL, atol=PASS_ATOL)
    np.testing.assert_array_equal(ratio, 0.0)


DYNAMIC_CASES = [
    # torque limit: both scaled by 0.3/0.15 = 2, the ratio of the torques kept
    pytest.param(Limits(wheel_torque=0.15), (0.3, 0.1), (0.15, 0.05), 2.0, id="torque"),
    # at rest v' = (τr + τl)/(m r) = 0.8 -> 0.5: sum of torques 0.25, difference kept (ω' = 1.52 < 3)
    pytest.param(Limits(linear_acceleration=0.5), (0.3, 0.1), (0.225, 0.025), 1.6, id="lin-acc"),
]


@pytest.mark.parametrize(("limits", "tau", "expected", "expected_ratio"), DYNAMIC_CASES)
def test_dynamic_closed_forms_at_rest(limits, tau, expected, expected_ratio):
    ta, ratio = apply_limits(limits, "dynamic", GEOM, np.zeros(5), np.array(tau), np.zeros(2), PERIOD)
    np.testing.assert_allclose(ta, expected, rtol=1e-12, atol=1e-15)
    assert ratio == pytest.approx(expected_ratio, rel=1e-12)


def test_dynamic_wheel_speed_limit_stops_acceleration_at_the_limit():
    """Driving straight at the wheel-speed limit: any forward torque is cut to the drift-free zero acceleration."""
    v = W_MAX * R  # both wheels at the limit
    y = np.array([0.0, 0.0, 0.0, v, 0.0])
    ta, ratio = apply_limits(Limits(wheel_speed=W_MAX), "dynamic", GEOM, y, np.array([0.1, 0.1]), np.zeros(2), PERIOD)
    np.testing.assert_allclose(believed_accelerations(v, 0.0, ta), [0.0, 0.0], atol=1e-12)
    assert ratio > 1


def test_apply_limits_broadcasts_a_batch_and_rejects_an_unknown_model():
    y = np.zeros((4, 3, 5))
    ta, ratio = apply_limits(Limits(wheel_torque=0.1), "dynamic", GEOM, y, np.array([0.3, 0.0]), np.zeros(2), PERIOD)
    assert ta.shape == (4, 3, 2) and ratio.shape == (4, 3)
    with pytest.raises(ValueError, match="^`model`: must be 'kinematic' or 'dynamic'; got 'boat'"):
        apply_limits(Limits(wheel_torque=0.1), "boat", GEOM, np.zeros(5), np.zeros(2), np.zeros(2), PERIOD)


# --- the settings dataclasses --------------------------------------------------------------------------

LIMIT_FIELDS = ("wheel_torque", "wheel_speed", "linear_acceleration", "angular_acceleration")


@pytest.mark.parametrize("field", LIMIT_FIELDS)
@pytest.mark.parametrize(("value", "rule"), [
    (0.0, "must be positive and finite"), (-1.0, "must be positive and finite"),
    (math.inf, "must be positive and finite"), (math.nan, "must be positive and finite"),
    ("1", "must be a number"), (True, "must be a number"),
])  # fmt: skip
def test_limits_reject_bad_values_naming_the_field(field, value, rule):
    with pytest.raises(ScenarioError, match=rf"^`limits\.{field}`: {rule}"):
        Limits(**{field: value})


def test_limits_active_and_array():
    assert not Limits().active
    np.testing.assert_array_equal(Limits().as_array(), [math.inf] * 4)
    lim = Limits(wheel_speed=8, angular_acceleration=3)
    assert lim.active and lim.wheel_speed == 8.0 and isinstance(lim.wheel_speed, float)
    np.testing.assert_array_equal(lim.as_array(), [math.inf, 8.0, math.inf, 3.0])


@pytest.mark.parametrize(("kwargs", "key", "rule"), [
    ({"rate": 0.5}, "control.rate", "must be at least 1 Hz"),
    ({"rate": 0.0}, "control.rate", "must be positive and finite"),
    ({"rate": -50.0}, "control.rate", "must be positive and finite"),
    ({"rate": math.inf}, "control.rate", "must be positive and finite"),
    ({"rate": "50"}, "control.rate", "must be a number"),
    ({"rate": 50.0, "delay": -1}, "control.delay", "must be a whole number of samples >= 0"),
    ({"rate": 50.0, "delay": 1.5}, "control.delay", "must be a whole number of samples >= 0"),
    ({"rate": 50.0, "delay": True}, "control.delay", "must be a whole number of samples >= 0"),
    ({"delay": 1}, "control.delay", "needs `control.rate`"),
    ({"low_speed": "maybe"}, "control.low_speed", "must be one of 'guard', 'error', 'none'"),
    ({"v_min": 0.0}, "control.v_min", "must be positive and finite"),
    ({"v_min": -0.01}, "control.v_min", "must be positive and finite"),
])  # fmt: skip
def test_control_settings_reject_bad_values_naming_the_key(kwargs, key, rule):
    with pytest.raises(ScenarioError, match=rf"^`{re.escape(key)}`: {re.escape(rule)}"):
        ControlSettings(**kwargs)


def test_control_settings_defaults_and_period():
    c = ControlSettings()
    assert (c.rate, c.delay, c.low_speed, c.v_min, c.period) == (None, 0, "guard", 0.02, None)
    assert ControlSettings(rate=50).period == pytest.approx(0.02, rel=1e-15)
    assert ControlSettings(rate=1.0).period == 1.0  # the lowest rate allowed
    assert LOW_SPEED_POLICIES == ("guard", "error", "none")


@pytest.mark.parametrize("field", ["x", "y", "theta", "v", "omega"])
@pytest.mark.parametrize("value", [-1e-3, math.inf, math.nan, "0.1", True])
def test_sensor_noise_rejects_bad_deviations_naming_the_field(field, value):
    rule = "must be a number" if isinstance(value, (str, bool)) else "must be finite and >= 0"
    with pytest.raises(ScenarioError, match=rf"^`sensors\.{field}`: {rule}"):
        SensorNoise(**{field: value})


@pytest.mark.parametrize("seed", [-1, 1.5, "7", True])
def test_sensor_noise_rejects_bad_seeds(seed):
    with pytest.raises(ScenarioError, match=r"^`sensors\.seed`: must be a whole number >= 0"):
        SensorNoise(x=0.01, seed=seed)


def test_sensor_noise_active_and_layout():
    assert not SensorNoise().active and not SensorNoise(seed=3).active
    s = SensorNoise(x=1e-3, theta=2e-3, omega=5e-3, seed=0)
    assert s.active
    np.testing.assert_array_equal(s.sigma(("x", "y", "theta")), [1e-3, 0.0, 2e-3])
    np.testing.assert_array_equal(s.sigma(("x", "y", "theta", "v", "omega")), [1e-3, 0.0, 2e-3, 0.0, 5e-3])

