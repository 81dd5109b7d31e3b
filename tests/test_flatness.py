"""Tests of varipole.flatness: flat output and derivatives ↔ states and inputs.

Oracles: round trips (state → flag → state and flag → state → flag), the
flag of a state computed here by differentiating ``(v cos θ, v sin θ)`` by
hand (METHOD §1-2), and central finite differences along smooth
trajectories for the relations θ' = ω, v' = u1 (= a), a' = w1, ω' = ū2.
"""

from __future__ import annotations

import numpy as np
import pytest

from varipole.flatness import dynamic_from_flat, dynamic_to_flat, kinematic_from_flat, kinematic_to_flat
from varipole.trajectories import ExpressionTrajectory, paper_trajectory

#: Round trips through trigonometry and atan2.
ROUND_TRIP_RTOL = 1e-12
ROUND_TRIP_ATOL = 1e-12
#: Central differences along a trajectory.
FD_STEP = 1e-5
FD_RTOL = 1e-6
FD_ATOL = 1e-9

RNG_SEED = 20240611
N_RANDOM = 200

TRAJECTORIES = {
    "paper": paper_trajectory,
    "loop": lambda: ExpressionTrajectory("2*sin(t/3) + 0.1*t", "1 - cos(t/2)*(1 + 0.05*t)"),
}
# the "loop" curve never stops: speed^2 >= 0.01 on the grid (checked in a test below)
FD_TIMES = np.linspace(0.3, 19.7, 25)


def _random_states(kind, size, rng, theta=None):
    theta = rng.uniform(-np.pi, np.pi, size) if theta is None else theta
    v = rng.uniform(0.05, 3.0, size)  # flatness returns the speed |z'|: v > 0 to get the state back
    xy = rng.normal(size=size + (2,))
    if kind == "kinematic":
        return np.concatenate([xy, theta[..., None], v[..., None]], axis=-1)
    omega = rng.normal(size=size)
    a = rng.normal(size=size)
    return np.concatenate([xy, theta[..., None], v[..., None], omega[..., None], a[..., None]], axis=-1)


def _kinematic_flag(q, u):
    """(z, z', z'') of (x, y, θ, v) with inputs (u1 = v', ω), differentiated by hand."""
    x, y, th, v = np.moveaxis(q, -1, 0)
    u1, om = np.moveaxis(u, -1, 0)
    c, s = np.cos(th), np.sin(th)
    z0 = np.stack([x, y], -1)
    z1 = np.stack([v * c, v * s], -1)
    z2 = np.stack([u1 * c - v * om * s, u1 * s + v * om * c], -1)
    return np.stack([z0, z1, z2], -2)


def _dynamic_flag(q, w):
    """(z, z', z'', z''') of (x, y, θ, v, ω, a) with inputs (w1 = a', ū2 = ω'), by hand."""
    x, y, th, v, om, a = np.moveaxis(q, -1, 0)
    w1, u2 = np.moveaxis(w, -1, 0)
    c, s = np.cos(th), np.sin(th)
    z0 = np.stack([x, y], -1)
    z1 = np.stack([v * c, v * s], -1)
    z2 = np.stack([a * c - v * om * s, a * s + v * om * c], -1)
    # d/dt (a c - v ω s) = w1 c - a ω s - a ω s - v u2 s - v ω^2 c
    z3 = np.stack([
        w1 * c - 2 * a * om * s - v * u2 * s - v * om**2 * c,
        w1 * s + 2 * a * om * c + v * u2 * c - v * om**2 * s,
    ], -1)
    return np.stack([z0, z1, z2, z3], -2)


# ------------------------------------------------------ kinematic round trips
@pytest.mark.parametrize("size", [(), (N_RANDOM,), (4, 5)])
def test_kinematic_state_flag_state_round_trip(size):
    rng = np.random.default_rng(RNG_SEED)
    q = _random_states("kinematic", size, rng)
    u = rng.normal(size=size + (2,))
    q_back, u_back = kinematic_from_flat(_kinematic_flag(q, u))
    np.testing.assert_allclose(q_back, q, rtol=ROUND_TRIP_RTOL, atol=ROUND_TRIP_ATOL)
    np.testing.assert_allclose(u_back, u, rtol=ROUND_TRIP_RTOL, atol=ROUND_TRIP_ATOL)


@pytest.mark.parametrize("size", [(), (N_RANDOM,), (4, 5)])
def test_kinematic_to_flat_inverts_from_flat(size):
    rng = np.random.default_rng(RNG_SEED + 1)
    q = _random_states("kinematic", size, rng)
    flag = _kinematic_flag(q, rng.normal(size=size + (2,)))
    np.testing.assert_allclose(kinematic_to_flat(kinematic_from_flat(flag)[0]), flag[..., :2, :],
                               rtol=ROUND_TRIP_RTOL, atol=ROUND_TRIP_ATOL)


def test_kinematic_to_flat_closed_form():
    q = np.array([1.0, -2.0, np.pi / 6, 2.0])
    np.testing.assert_allclose(kinematic_to_flat(q), [[1.0, -2.0], [np.sqrt(3.0), 1.0]],
                               rtol=ROUND_TRIP_RTOL)


def test_kinematic_from_flat_closed_form():
    # straight up the y axis at speed 2, speeding up by 0.5, turning: z'' = (-2 ω, 0.5)
    flag = np.array([[0.5, 0.25], [0.0, 2.0], [-2.0 * 0.3, 0.5]])
    q, u = kinematic_from_flat(flag)
    np.testing.assert_allclose(q, [0.5, 0.25, np.pi / 2, 2.0], rtol=ROUND_TRIP_RTOL)
    np.testing.assert_allclose(u, [0.5, 0.3], rtol=ROUND_TRIP_RTOL, atol=ROUND_TRIP_ATOL)


def test_kinematic_from_flat_omega_formula():
    # ω = (z1' z2'' - z1'' z2') / (z1'^2 + z2'^2), eq. (3), on random flags
    rng = np.random.default_rng(RNG_SEED + 2)
    flag = rng.normal(size=(N_RANDOM, 3, 2))
    d1, d2 = flag[:, 1], flag[:, 2]
    q, u = kinematic_from_flat(flag)
    speed2 = (d1**2).sum(-1)
    np.testing.assert_allclose(u[:, 1], (d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]) / speed2,
                               rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(u[:, 0], (d1 * d2).sum(-1) / np.sqrt(speed2), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(q[:, 3], np.sqrt(speed2), rtol=ROUND_TRIP_RTOL)


# -------------------------------------------------------- dynamic round trips
@pytest.mark.parametrize("size", [(), (N_RANDOM,), (4, 5)])
def test_dynamic_state_flag_state_round_trip(size):
    rng = np.random.default_rng(RNG_SEED + 3)
    q = _random_states("dynamic", size, rng)
    w = rng.normal(size=size + (2,))
    q_back, w_back = dynamic_from_flat(_dynamic_flag(q, w))
    np.testing.assert_allclose(q_back, q, rtol=ROUND_TRIP_RTOL, atol=1e-11)
    np.testing.assert_allclose(w_back, w, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("size", [(), (N_RANDOM,), (4, 5)])
def test_dynamic_to_flat_inverts_from_flat(size):
    rng = np.random.default_rng(RNG_SEED + 4)
    q = _random_states("dynamic", size, rng)
    flag = _dynamic_flag(q, rng.normal(size=size + (2,)))
    np.testing.assert_allclose(dynamic_to_flat(dynamic_from_flat(flag)[0]), flag[..., :3, :],
                               rtol=ROUND_TRIP_RTOL, atol=1e-11)


def test_dynamic_to_flat_matches_hand_derivative():
    rng = np.random.default_rng(RNG_SEED + 5)
    q = _random_states("dynamic", (N_RANDOM,), rng)
    np.testing.assert_allclose(dynamic_to_flat(q), _dynamic_flag(q, np.zeros((N_RANDOM, 2)))[:, :3],
                               rtol=ROUND_TRIP_RTOL, atol=ROUND_TRIP_ATOL)


def test_dynamic_and_kinematic_maps_agree_on_shared_state():
    rng = np.random.default_rng(RNG_SEED + 6)
    flag = rng.normal(size=(N_RANDOM, 4, 2))
    qk, uk = kinematic_from_flat(flag[:, :3])
    qd, _ = dynamic_from_flat(flag)
    np.testing.assert_array_equal(qd[:, :4], qk)  # (x, y, θ, v)
    np.testing.assert_allclose(qd[:, 4], uk[:, 1], rtol=ROUND_TRIP_RTOL)  # ω
    np.testing.assert_allclose(qd[:, 5], uk[:, 0], rtol=ROUND_TRIP_RTOL)  # a = u1 = v'


# ------------------------------------------------------ quadrants of the heading
@pytest.mark.parametrize(
    "theta",
    [np.pi - 1e-3, -np.pi + 1e-3, np.pi - 0.4, -np.pi + 0.4, 2.0, -2.0, 0.3, -0.3, np.pi / 2, -np.pi / 2],
)
@pytest.mark.parametrize("kind", ["kinematic", "dynamic"])
def test_heading_keeps_quadrant(kind, theta):
    rng = np.random.default_rng(RNG_SEED + 7)
    q = _random_states(kind, (3,), rng, theta=np.full(3, theta))
    w = rng.normal(size=(3, 2))
    if kind == "kinematic":
        q_back, _ = kinematic_from_flat(_kinematic_flag(q, w))
    else:
        q_back, _ = dynamic_from_flat(_dynamic_flag(q, w))
    np.testing.assert_allclose(q_back[:, 2], theta, rtol=0, atol=ROUND_TRIP_ATOL)


def test_heading_backwards_along_x_is_pi():
    q, _ = kinematic_from_flat(np.array([[0.0, 0.0], [-1.5, 0.0], [0.0, 0.0]]))
    assert q[2] == pytest.approx(np.pi, abs=ROUND_TRIP_ATOL)
    assert q[3] == pytest.approx(1.5, rel=ROUND_TRIP_RTOL)


def test_heading_negative_x_velocity_not_folded_by_arctan():
    # (z1', z2') = (-1, -1): atan2 gives -3π/4; the quotient arctan(z2'/z1') would give π/4
    q, _ = kinematic_from_flat(np.array([[0.0, 0.0], [-1.0, -1.0], [0.0, 0.0]]))
    assert q[2] == pytest.approx(-3 * np.pi / 4, abs=ROUND_TRIP_ATOL)


# ------------------------------------------------ finite differences in time
def _central(f, t):
    return (f(t + FD_STEP) - f(t - FD_STEP)) / (2 * FD_STEP)


def _unwrapped_heading_rate(heading, t):
    d = heading(t + FD_STEP) - heading(t - FD_STEP)
    return (np.mod(d + np.pi, 2 * np.pi) - np.pi) / (2 * FD_STEP)


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_trajectories_keep_moving(name):
    speed = np.hypot(*TRAJECTORIES[name]()(FD_TIMES, 1).T)
    assert speed.min() > 0.05


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_kinematic_from_flat_theta_rate_is_omega(name):
    traj = TRAJECTORIES[name]()
    heading = lambda t: kinematic_from_flat(traj.flag(t, 3))[0][..., 2]  # noqa: E731
    omega = kinematic_from_flat(traj.flag(FD_TIMES, 3))[1][..., 1]
    np.testing.assert_allclose(omega, _unwrapped_heading_rate(heading, FD_TIMES), rtol=FD_RTOL, atol=FD_ATOL)


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_kinematic_from_flat_speed_rate_is_u1(name):
    traj = TRAJECTORIES[name]()
    speed = lambda t: kinematic_from_flat(traj.flag(t, 3))[0][..., 3]  # noqa: E731
    u1 = kinematic_from_flat(traj.flag(FD_TIMES, 3))[1][..., 0]
    np.testing.assert_allclose(u1, _central(speed, FD_TIMES), rtol=FD_RTOL, atol=FD_ATOL)


@pytest.mark.parametrize("component, rate", [(2, ("q", 4)), (3, ("q", 5)), (5, ("w", 0)), (4, ("w", 1))],
                         ids=["theta'=omega", "v'=a", "a'=w1", "omega'=u2bar"])
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_dynamic_from_flat_rates(name, component, rate):
    traj = TRAJECTORIES[name]()
    state = lambda t: dynamic_from_flat(traj.flag(t, 4))[0][..., component]  # noqa: E731
    q, w = dynamic_from_flat(traj.flag(FD_TIMES, 4))
    expected = (q if rate[0] == "q" else w)[..., rate[1]]
    fd = _unwrapped_heading_rate(state, FD_TIMES) if component == 2 else _central(state, FD_TIMES)
    np.testing.assert_allclose(expected, fd, rtol=FD_RTOL, atol=FD_ATOL)


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_position_passes_through(name):
    traj = TRAJECTORIES[name]()
    q, _ = dynamic_from_flat(traj.flag(FD_TIMES, 4))
    np.testing.assert_array_equal(q[..., :2], traj(FD_TIMES))


# ------------------------------------------------------------------ shapes
@pytest.mark.parametrize("batch", [(), (7,), (2, 3)])
def test_from_flat_shapes(batch):
    flag = paper_trajectory().flag(np.full(batch, 2.0), 4)
    qk, uk = kinematic_from_flat(flag)  # extra rows are ignored
    qd, wd = dynamic_from_flat(flag)
    assert qk.shape == batch + (4,) and uk.shape == batch + (2,)
    assert qd.shape == batch + (6,) and wd.shape == batch + (2,)


@pytest.mark.parametrize("batch", [(), (7,), (2, 3)])
def test_to_flat_shapes(batch):
    assert kinematic_to_flat(np.ones(batch + (4,))).shape == batch + (2, 2)
    assert dynamic_to_flat(np.ones(batch + (6,))).shape == batch + (3, 2)


@pytest.mark.parametrize("shape", [(3,), (2, 2), (3, 3), (5, 3, 1)])
def test_kinematic_from_flat_bad_flag(shape):
    with pytest.raises(ValueError, match=r"`flag`: must have shape \(\.\.\., K >= 3, 2\)"):
        kinematic_from_flat(np.ones(shape))


@pytest.mark.parametrize("shape", [(3, 2), (4,), (4, 3), (5, 3, 2)])
def test_dynamic_from_flat_bad_flag(shape):
    with pytest.raises(ValueError, match=r"`flag`: must have shape \(\.\.\., K >= 4, 2\)"):
        dynamic_from_flat(np.ones(shape))


def test_zero_speed_gives_non_finite_inputs():
    with np.errstate(all="ignore"):
        _, u = kinematic_from_flat(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.5]]))
    assert not np.isfinite(u[1])
