"""Tests of varipole.baselines: each baseline against a property it is known for.

Oracles, none of them numbers produced by the package:

* constant poles: the closed-form solution of the constant-coefficient
  error equation (modes ``exp(-a t) cos(b t)``, ``exp(-a t) sin(b t)``,
  ``exp(-c t)``, fitted by conftest's ``designed_error``);
* Kanayama: its Lyapunov function ``V = (e_x² + e_y²)/2 + (1 - cos e_θ)/ky``,
  computed here from the pose and the hand-written paper trajectory, must
  not increase (Kanayama et al. 1990);
* Fierro-Lewis: convergence on the paper's trajectory, and the pose of
  Kanayama's law on the unicycle when the robot starts on the velocity command;
* LTV-LQR: ``scipy.linalg.solve_continuous_are`` on the error system
  written out here; the eigenvalues of the linearised closed loop (decay,
  and the Butterworth pattern the tuning rule promises);
* NMPC: tracking of the S-curve at 20 Hz in a zero-order-hold loop written here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp
from scipy.linalg import solve_continuous_are

from varipole._errors import ScenarioError, SingularityError
from varipole.baselines import (
    Bandwidth,
    DynamicLTVLQRController,
    FierroLewisController,
    FierroLewisGains,
    KanayamaController,
    KanayamaGains,
    KinematicLTVLQRController,
    LQRWeights,
    MPCSettings,
    NMPCController,
    baseline_suite,
    constant_pole_controller,
    frozen_poles,
    mean_poles,
    nominal_speed,
)
from varipole.controllers import ControlLoop, DynamicFlatnessController, KinematicFlatnessController
from varipole.models import DynamicPlant, KinematicPlant, RobotParams
from varipole.poles import ConstantPoles, PolynomialPoles, paper_poles
from varipole.scenarios import from_dict
from varipole.simulation import simulate
from varipole.trajectories import paper_trajectory

#: Simulated error against the analytic error equation (RK4, dt = 1 ms).
ANALYTIC_ATOL = 1e-9
#: numba against numpy backends (same arithmetic, different evaluation order).
BACKEND_ATOL = 1e-11
#: Kanayama's V may rise by round-off only.
LYAPUNOV_SLACK = 1e-12
#: Fierro-Lewis with e_c(0) = 0 against Kanayama on the unicycle (two RK4 runs of dt = 1 ms).
REDUCTION_ATOL = 1e-9
#: The gain table at a node against scipy.
NODE_RTOL = 1e-10
#: ... between nodes (linear interpolation, h = 0.01 m/s, at speeds ~0.1 m/s).
INTERPOLATION_RTOL = 2e-3
#: Eigenvalues of the linearised loops (a double or triple root is found to ~sqrt(eps) of it).
EIG_ATOL = 1e-6

KINEMATIC_SIGNALS = {"x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2", "u1", "u2"}
DYNAMIC_SIGNALS = {"x", "y", "theta", "v", "omega", "x_d", "y_d", "e1", "e2", "a", "w1", "u2bar", "tau_r", "tau_l"}

PAPER_Y0_KIN = np.array([-0.1, 0.1, -0.5])
PAPER_Y0_DYN = np.array([-0.1, 0.1, -0.5, 0.05, 0.0])
NO_STATE = np.zeros(0)


@pytest.fixture(scope="module")
def scenarios(oracle):
    return {m: from_dict(oracle.paper_dict(m)) for m in ("kinematic", "dynamic")}


@pytest.fixture(scope="module")
def bands(scenarios):
    speed = nominal_speed(paper_trajectory(), 0.0, 20.0)
    return {m: Bandwidth.of(frozen_poles(s.poles_x), speed) for m, s in scenarios.items()}


def _baselines(bands):
    traj = paper_trajectory()
    k, d = bands["kinematic"], bands["dynamic"]
    kin, dyn = KinematicPlant(), DynamicPlant()
    return {
        "kanayama": (kin, KanayamaController(traj, KanayamaGains.matched(k)), PAPER_Y0_KIN),
        "ltv-lqr-kinematic": (kin, KinematicLTVLQRController(traj, LQRWeights.matched("kinematic", k)), PAPER_Y0_KIN),
        "fierro-lewis": (dyn, FierroLewisController(traj, FierroLewisGains.matched(d)), PAPER_Y0_DYN),
        "ltv-lqr-dynamic": (dyn, DynamicLTVLQRController(traj, LQRWeights.matched("dynamic", d)), PAPER_Y0_DYN),
    }


KERNEL_BASELINES = ["kanayama", "ltv-lqr-kinematic", "fierro-lewis", "ltv-lqr-dynamic"]


def _run(plant, ctrl, y0, c0=NO_STATE, duration=20.0, **kw):
    return simulate(plant, ctrl, y0, c0, duration=duration, dt=1e-3, sample_dt=0.01, **kw)


def _reference_pose(t, oracle):
    """The paper's reference pose, by hand: (x_d, y_d, atan2(y_d', x_d')), and speed."""
    xd, yd = oracle.paper_xd(t), oracle.paper_yd(t)
    dx, dy = oracle.paper_xd(t, 1), oracle.paper_yd(t, 1)
    return xd, yd, np.arctan2(dy, dx), np.hypot(dx, dy)


def _robot_frame_errors(y, t, oracle):
    xd, yd, thd, _ = _reference_pose(t, oracle)
    th = y[..., 2]
    dx, dy = xd - y[..., 0], yd - y[..., 1]
    return np.cos(th) * dx + np.sin(th) * dy, -np.sin(th) * dx + np.cos(th) * dy, thd - th


# --- the common contract --------------------------------------------------------------------


@pytest.mark.slow  # compiles numba loops; the C backend is held to numpy on every baseline in test_cbackend
@pytest.mark.parametrize("name", KERNEL_BASELINES)
def test_numba_and_numpy_backends_agree(name, bands):
    plant, ctrl, y0 = _baselines(bands)[name]
    a = _run(plant, ctrl, y0, duration=5.0, backend="numba")
    b = _run(plant, ctrl, y0, duration=5.0, backend="numpy")
    np.testing.assert_allclose(a.y, b.y, rtol=0, atol=BACKEND_ATOL)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=BACKEND_ATOL)


@pytest.mark.parametrize("name", KERNEL_BASELINES)
def test_law_shapes_with_and_without_batch(name, bands):
    plant, ctrl, y0 = _baselines(bands)[name]
    ref = ctrl.reference(1.0)
    u, c_dot = ctrl.law(ref, y0, NO_STATE)
    assert u.shape == (2,) and c_dot.shape == (0,)
    ys = y0 + np.linspace(0, 0.01, 12).reshape(4, 3, 1)
    u, c_dot = ctrl.law(ctrl.reference(np.linspace(0.0, 1.0, 3)), ys, np.zeros((4, 3, 0)))
    assert u.shape == (4, 3, 2) and c_dot.shape == (4, 3, 0)
    one, _ = ctrl(np.linspace(0.0, 1.0, 3)[1], ys[2, 1], NO_STATE)
    np.testing.assert_array_equal(u[2, 1], one)


@pytest.mark.parametrize("name", KERNEL_BASELINES)
def test_signals_carry_the_model_columns(name, bands):
    plant, ctrl, y0 = _baselines(bands)[name]
    res = _run(plant, ctrl, y0, duration=1.0)
    expected = KINEMATIC_SIGNALS if plant.n_state == 3 else DYNAMIC_SIGNALS
    assert expected <= set(res.signals)
    for key, value in res.signals.items():
        assert value.shape == res.t.shape
        assert key == "w1" or np.all(np.isfinite(value)), key
    np.testing.assert_allclose(res.signals["e1"], res.y[:, 0] - res.signals["x_d"])
    if plant.n_state == 3:
        np.testing.assert_array_equal(res.signals["v"], res.u[:, 0])
    else:
        assert np.all(np.isnan(res.signals["w1"]))


@pytest.mark.parametrize("name", ["kanayama", "ltv-lqr-kinematic"])
def test_logged_u1_is_the_rate_of_the_commanded_speed(name, bands):
    plant, ctrl, y0 = _baselines(bands)[name]
    res = _run(plant, ctrl, y0, duration=4.0)
    v, t = res.signals["v"], res.t
    fd = (v[2:] - v[:-2]) / (t[2:] - t[:-2])  # central differences, error O(h²) ~ 1e-5
    np.testing.assert_allclose(res.signals["u1"][1:-1], fd, rtol=0, atol=2e-4)


def test_dynamic_baselines_log_the_accelerations_their_torques_give(bands):
    for name in ("fierro-lewis", "ltv-lqr-dynamic"):
        plant, ctrl, y0 = _baselines(bands)[name]
        res = _run(plant, ctrl, y0, duration=2.0)
        ub = plant.params.accelerations(res.y[:, 3], res.y[:, 4], res.u)
        np.testing.assert_allclose(res.signals["a"], ub[:, 0], atol=1e-12)
        np.testing.assert_allclose(res.signals["u2bar"], ub[:, 1], atol=1e-12)


def test_control_loop_runs_a_stateless_baseline(bands):
    _, ctrl, y0 = _baselines(bands)["kanayama"]
    loop = ControlLoop(ctrl, NO_STATE)
    u0 = loop.step(0.0, y0)
    u1 = loop.step(0.05, y0)
    assert u0.shape == u1.shape == (2,) and loop.state.shape == (0,)


# --- constant poles ---------------------------------------------------------------------------


def _modes(a, b, c=None):
    T = sp.Symbol("t", real=True)
    modes = [sp.exp(-a * T) * sp.cos(b * T), sp.exp(-a * T) * sp.sin(b * T)]
    return modes + ([sp.exp(-c * T)] if c is not None else []), T


# rule -> (a, b) of the pair -a ± b i and c of the third pole -c, from the paper's poles by hand:
# at t = 0: -1 ± i, -2; mean over [0, 20] of -(1 + t/4)(1 ∓ i), -2 - t/4: -3.5 ± 3.5 i, -4.5.
CONSTANT = {"initial": (1.0, 1.0, 2.0), "mean": (3.5, 3.5, 4.5)}


@pytest.mark.parametrize("rule", ["initial", "mean"])
def test_constant_pole_kinematic_error_is_the_closed_form(rule, oracle, scenarios):
    sc = scenarios["kinematic"]
    ctrl = constant_pole_controller(sc.controller(), rule=rule, horizon=(0.0, 20.0))
    assert isinstance(ctrl, KinematicFlatnessController) and isinstance(ctrl.poles_x, ConstantPoles)
    a, b, _ = CONSTANT[rule]
    modes, T = _modes(a, b)
    res = _run(KinematicPlant(), ctrl, PAPER_Y0_KIN, np.array([0.05]))
    x0, y0, th0, v0 = -0.1, 0.1, -0.5, 0.05
    e1 = oracle.designed_error(modes, 0.0, [x0 - oracle.paper_xd(0.0), v0 * math.cos(th0) - oracle.paper_xd(0.0, 1)], res.t)
    e2 = oracle.designed_error(modes, 0.0, [y0 - oracle.paper_yd(0.0), v0 * math.sin(th0) - oracle.paper_yd(0.0, 1)], res.t)
    np.testing.assert_allclose(res.signals["e1"], e1, rtol=0, atol=ANALYTIC_ATOL)
    np.testing.assert_allclose(res.signals["e2"], e2, rtol=0, atol=ANALYTIC_ATOL)


@pytest.mark.parametrize("rule", ["initial", "mean"])
def test_constant_pole_dynamic_error_is_the_closed_form(rule, oracle, scenarios):
    sc = scenarios["dynamic"]
    ctrl = constant_pole_controller(sc.controller(), rule=rule, horizon=(0.0, 20.0))
    assert isinstance(ctrl, DynamicFlatnessController) and ctrl.params == sc.robot
    modes, T = _modes(*CONSTANT[rule])
    res = _run(DynamicPlant(sc.plant_robot), ctrl, PAPER_Y0_DYN, np.array([0.0]))
    x0, y0, th0, v0 = -0.1, 0.1, -0.5, 0.05  # a(0) = omega(0) = 0, so z''(0) = 0
    e1 = oracle.designed_error(
        modes, 0.0, [x0 - oracle.paper_xd(0.0), v0 * math.cos(th0) - oracle.paper_xd(0.0, 1), -oracle.paper_xd(0.0, 2)], res.t
    )
    e2 = oracle.designed_error(
        modes, 0.0, [y0 - oracle.paper_yd(0.0), v0 * math.sin(th0) - oracle.paper_yd(0.0, 1), -oracle.paper_yd(0.0, 2)], res.t
    )
    np.testing.assert_allclose(res.signals["e1"], e1, rtol=0, atol=ANALYTIC_ATOL)
    np.testing.assert_allclose(res.signals["e2"], e2, rtol=0, atol=ANALYTIC_ATOL)


def test_constant_pole_controller_reuses_the_flatness_kernel(scenarios):
    flat = scenarios["kinematic"].controller()
    const = constant_pole_controller(flat)
    assert const.kernel is flat.kernel and const.trajectory is flat.trajectory
    np.testing.assert_allclose(const.poles_x(np.array([0.0, 7.0])), [[-1 + 1j, -1 - 1j]] * 2)


def test_pole_rules_by_hand():
    np.testing.assert_allclose(frozen_poles(paper_poles(3), 4.0)(0.0), [-2 + 2j, -2 - 2j, -3])
    np.testing.assert_allclose(mean_poles(paper_poles(3), 0.0, 20.0)(0.0), [-3.5 + 3.5j, -3.5 - 3.5j, -4.5], atol=1e-12)


def test_constant_pole_rule_errors(scenarios):
    flat = scenarios["kinematic"].controller()
    with pytest.raises(ScenarioError, match="`rule`: must be one of 'initial', 'mean'; got 'median'"):
        constant_pole_controller(flat, rule="median")
    with pytest.raises(ScenarioError, match="`horizon`: is required by rule 'mean'"):
        constant_pole_controller(flat, rule="mean")
    with pytest.raises(ScenarioError, match="`horizon`: must be finite times t0 < t1"):
        constant_pole_controller(flat, rule="mean", horizon=(5.0, 5.0))
    meeting = KinematicFlatnessController(paper_trajectory(), PolynomialPoles([[-1.0, 1j], [-1.0, -1j]]))
    with pytest.raises(SingularityError):
        constant_pole_controller(meeting)  # at t = 0 both poles are -1


# --- tuning rules -----------------------------------------------------------------------------


def test_bandwidth_of_the_paper_poles():
    speed = nominal_speed(paper_trajectory(), 0.0, 20.0)
    # mean of |z_d'| over the S-curve, by a fine trapezoid rule on the hand-written derivatives
    t = np.linspace(0.0, 20.0, 200_001)
    sp_ = np.hypot(3 * 3.75e-4 * t**2 - 2 * 1.125e-2 * t + 0.15, -9e-4 * t**2 + 1.8e-2 * t)
    assert speed == pytest.approx(np.trapezoid(sp_, t) / 20.0, rel=1e-8)
    b = Bandwidth.of(frozen_poles(paper_poles(3)), speed)
    assert (b.frequency, b.inner) == pytest.approx((math.sqrt(2.0), 2.0))
    b = Bandwidth.of(mean_poles(paper_poles(3), 0.0, 20.0), speed)
    assert (b.frequency, b.inner) == pytest.approx((3.5 * math.sqrt(2.0), 4.5))
    assert Bandwidth.of(frozen_poles(paper_poles(2)), speed).inner is None


def test_kanayama_matched_puts_every_linearised_pole_at_minus_the_bandwidth(bands):
    b = bands["kinematic"]
    g = KanayamaGains.matched(b)
    v = b.speed
    # Kanayama's error dynamics linearised on a straight line (w_r = 0) at speed v, written out here
    A = np.array([[-g.kx, 0.0, 0.0], [0.0, 0.0, v], [0.0, -v * g.ky, -v * g.ktheta]])
    np.testing.assert_allclose(np.poly(A), np.poly([-b.frequency] * 3), rtol=1e-12)
    assert g.ktheta == pytest.approx(2 * math.sqrt(g.ky))  # Kanayama et al.'s critical damping


@pytest.mark.parametrize(
    "build, field",
    [
        (lambda: KanayamaGains(1.0, -2.0, 1.0), "kanayama.ky"),
        (lambda: KanayamaGains(float("nan"), 2.0, 1.0), "kanayama.kx"),
        (lambda: FierroLewisGains(KanayamaGains(1.0, 1.0, 1.0), 0.0), "fierro_lewis.k4"),
        (lambda: Bandwidth(0.0, 0.1), "bandwidth.frequency"),
        (lambda: Bandwidth(1.0, 0.1, inner=-1.0), "bandwidth.inner"),
        (lambda: LQRWeights((0.1, 0.1), (1.0, 1.0)), "lqr.errors"),
        (lambda: LQRWeights((0.1, -0.1, 1.0), (1.0, 1.0)), "lqr.errors[1]"),
        (lambda: LQRWeights((0.1, 0.1, 1.0), (1.0, math.inf)), "lqr.efforts[1]"),
        (lambda: MPCSettings(LQRWeights((0.1, 0.1, 1.0), (1.0, 1.0)), horizon=1.01), "mpc.horizon"),
        (lambda: MPCSettings(LQRWeights((0.1, 0.1, 1.0), (1.0, 1.0)), rate=0.0), "mpc.rate"),
        (lambda: MPCSettings(LQRWeights((0.1, 0.1, 1.0), (1.0, 1.0)), substeps=0), "mpc.substeps"),
        (lambda: MPCSettings(LQRWeights((0.1, 0.1, 1.0), (1.0, 1.0)), max_input=(1.0,)), "mpc.max_input"),
        (lambda: FierroLewisGains.matched(Bandwidth(1.0, 0.1)), "bandwidth.inner"),
        (lambda: LQRWeights.matched("wheeled", Bandwidth(1.0, 0.1)), "model"),
        (lambda: KinematicLTVLQRController(paper_trajectory(), LQRWeights((1.0,) * 5, (1.0, 1.0))), "lqr.errors"),
        (lambda: Bandwidth.of(paper_poles(2), 0.1), "poles"),
    ],
)
def test_bad_tuning_values_name_the_parameter(build, field):
    with pytest.raises(ScenarioError) as info:
        build()
    assert info.value.field == field


# --- Kanayama ---------------------------------------------------------------------------------


def test_kanayama_lyapunov_function_does_not_increase(oracle, bands):
    gains = KanayamaGains.matched(bands["kinematic"])
    res = _run(KinematicPlant(), KanayamaController(paper_trajectory(), gains), PAPER_Y0_KIN)
    ex, ey, eth = _robot_frame_errors(res.y, res.t, oracle)
    V = 0.5 * (ex**2 + ey**2) + (1.0 - np.cos(eth)) / gains.ky
    assert np.all(np.diff(V) <= LYAPUNOV_SLACK * V[0])
    assert V[-1] < 1e-12 * V[0]


def test_kanayama_matches_its_formula(oracle, bands):
    gains = KanayamaGains.matched(bands["kinematic"])
    ctrl = KanayamaController(paper_trajectory(), gains)
    t = np.linspace(0.0, 20.0, 7)
    y = PAPER_Y0_KIN + np.array([0.02, -0.03, 0.4]) * np.sin(t)[:, None]
    ex, ey, eth = _robot_frame_errors(y, t, oracle)
    vr = _reference_pose(t, oracle)[3]
    wr = (oracle.paper_xd(t, 1) * oracle.paper_yd(t, 2) - oracle.paper_xd(t, 2) * oracle.paper_yd(t, 1)) / vr**2
    u, _ = ctrl(t, y, np.zeros((7, 0)))
    np.testing.assert_allclose(u[:, 0], vr * np.cos(eth) + gains.kx * ex, rtol=1e-12)
    np.testing.assert_allclose(u[:, 1], wr + vr * (gains.ky * ey + gains.ktheta * np.sin(eth)), rtol=1e-12)


# --- Fierro-Lewis -------------------------------------------------------------------------------


def test_fierro_lewis_converges_on_the_paper_trajectory(bands):
    ctrl = FierroLewisController(paper_trajectory(), FierroLewisGains.matched(bands["dynamic"]))
    res = _run(DynamicPlant(), ctrl, PAPER_Y0_DYN)
    d = np.hypot(res.signals["e1"], res.signals["e2"])
    windows = d[100:-1].reshape(19, 100).max(axis=1)  # the error's envelope over 1 s windows from t = 1 s
    assert np.all(np.diff(windows) < 0)
    assert d[-1] < 1e-10 and res.max_error(after=10.0) < 1e-5
    assert np.all(np.isfinite(res.u)) and np.abs(res.u).max() < 1.0  # N m


def test_fierro_lewis_reduces_to_kanayama_when_the_dynamics_are_exact(oracle, bands):
    band = bands["dynamic"]
    gains = FierroLewisGains.matched(band)
    traj = paper_trajectory()
    # the robot starts on Kanayama's velocity command, so e_c(0) = 0 and stays 0
    ex, ey, eth = _robot_frame_errors(PAPER_Y0_KIN, 0.0, oracle)
    vr = _reference_pose(0.0, oracle)[3]
    wr = (oracle.paper_xd(0.0, 1) * oracle.paper_yd(0.0, 2) - oracle.paper_xd(0.0, 2) * oracle.paper_yd(0.0, 1)) / vr**2
    k = gains.kinematic
    v0 = vr * math.cos(eth) + k.kx * ex
    w0 = wr + vr * (k.ky * ey + k.ktheta * math.sin(eth))
    dyn = _run(DynamicPlant(), FierroLewisController(traj, gains), np.append(PAPER_Y0_KIN, [v0, w0]))
    kin = _run(KinematicPlant(), KanayamaController(traj, k), PAPER_Y0_KIN)
    np.testing.assert_allclose(dyn.y[:, :3], kin.y, rtol=0, atol=REDUCTION_ATOL)
    np.testing.assert_allclose(dyn.y[:, 3:], kin.u, rtol=0, atol=REDUCTION_ATOL)


# --- LTV-LQR ----------------------------------------------------------------------------------------


def _error_system_by_hand(model, v):
    if model == "kinematic":
        return np.array([[0, 0, 0], [0, 0, v], [0, 0, 0.0]]), np.array([[1, 0], [0, 0], [0, 1.0]])
    A = np.zeros((5, 5))
    A[0, 3], A[1, 2], A[2, 4] = 1.0, v, 1.0
    B = np.zeros((5, 2))
    B[3, 0] = B[4, 1] = 1.0
    return A, B


def _lqr_by_hand(model, weights, v):
    A, B = _error_system_by_hand(model, v)
    Q = np.diag([0.0 if math.isinf(e) else e**-2 for e in weights.errors])
    R = np.diag([u**-2 for u in weights.efforts])
    return np.linalg.solve(R, B.T @ solve_continuous_are(A, B, Q, R))


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("speed, rtol", [(0.12, NODE_RTOL), (-0.3, NODE_RTOL), (0.1234, INTERPOLATION_RTOL)])
def test_lqr_gain_is_scipys(model, speed, rtol, bands):
    weights = LQRWeights.matched(model, bands[model])
    cls = KinematicLTVLQRController if model == "kinematic" else DynamicLTVLQRController
    ctrl = cls(paper_trajectory(), weights)
    K = ctrl.table.gain(speed)
    np.testing.assert_allclose(K, _lqr_by_hand(model, weights, speed), rtol=rtol, atol=rtol * np.abs(K).max())


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_lqr_linearised_closed_loop_decays(model, bands):
    weights = LQRWeights.matched(model, bands[model])
    cls = KinematicLTVLQRController if model == "kinematic" else DynamicLTVLQRController
    table = cls(paper_trajectory(), weights).table
    for v in (-1.0, -0.05, 0.03, 0.1, 0.5, 2.0):
        A, B = _error_system_by_hand(model, v)
        assert np.linalg.eigvals(A - B @ table.gain(v)).real.max() < 0, v


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_lqr_matched_weights_give_butterworth_poles_of_the_bandwidth(model, bands):
    b = bands[model]
    w = b.frequency
    K = _lqr_by_hand(model, LQRWeights.matched(model, b), b.speed)
    A, B = _error_system_by_hand(model, b.speed)
    pair = w * np.exp(1j * np.array([3, -3]) * np.pi / 4)
    if model == "kinematic":  # e_x: order 1; (e_y, e_theta): order 2
        expected = np.concatenate([[-w], pair])
    else:  # (e_x, e_v): order 2; (e_y, e_theta, e_omega): order 3
        expected = np.concatenate([pair, [-w], w * np.exp(1j * np.array([2, -2]) * np.pi / 3)])
    got = np.linalg.eigvals(A - B @ K)
    np.testing.assert_allclose(np.sort_complex(got), np.sort_complex(expected), atol=EIG_ATOL)


@pytest.mark.parametrize("name", ["ltv-lqr-kinematic", "ltv-lqr-dynamic"])
def test_lqr_tracks_the_paper_trajectory(name, bands):
    plant, ctrl, y0 = _baselines(bands)[name]
    res = _run(plant, ctrl, y0)
    assert res.max_error(after=10.0) < 1e-3 and np.hypot(*res.position_error[-1]) < 1e-6


# --- the suite ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_baseline_suite_for_a_scenario(model, scenarios):
    suite = baseline_suite(scenarios[model], rule="mean")
    others = {"kinematic": {"kanayama"}, "dynamic": {"fierro-lewis"}}[model]
    assert set(suite) == {"variable-poles", "constant-poles", "ltv-lqr"} | others
    y0, _ = scenarios[model].initial_state()
    for name, ctrl in suite.items():
        assert ctrl.initial_state(y0).shape == (ctrl.n_state,), name
    np.testing.assert_allclose(suite["constant-poles"].poles_x(0.0)[:2], [-3.5 + 3.5j, -3.5 - 3.5j], atol=1e-12)


# --- NMPC -------------------------------------------------------------------------------------------


def _sampled_run(plant, ctrl, y0, rate, duration, substeps=20):
    """Zero-order hold: the command of sample k is held over [k/rate, (k+1)/rate] (RK4 substeps)."""
    h = 1.0 / rate
    y, out = np.array(y0, dtype=float), []
    for k in range(round(duration * rate)):
        u, _ = ctrl(k * h, y, NO_STATE)
        d = h / substeps
        for _ in range(substeps):
            k1 = plant.rhs(y, u)
            k2 = plant.rhs(y + 0.5 * d * k1, u)
            k3 = plant.rhs(y + 0.5 * d * k2, u)
            k4 = plant.rhs(y + d * k3, u)
            y = y + d / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(y)
    return (1 + np.arange(len(out))) * h, np.array(out)


def test_nmpc_tracks_the_s_curve_at_20_hz(oracle, bands):
    pytest.importorskip("casadi")
    settings = MPCSettings(LQRWeights.matched("kinematic", bands["kinematic"]), rate=20.0, horizon=1.5)
    ctrl = NMPCController(paper_trajectory(), settings)
    t, y = _sampled_run(KinematicPlant(), ctrl, PAPER_Y0_KIN, settings.rate, 20.0)
    d = np.hypot(y[:, 0] - oracle.paper_xd(t), y[:, 1] - oracle.paper_yd(t))
    assert d.max() < 0.15  # the initial error is 0.14 m
    assert d[t >= 3.0].max() < 0.02 and d[t >= 10.0].max() < 1e-3


def test_nmpc_dynamic_model_and_signals(bands):
    pytest.importorskip("casadi")
    settings = MPCSettings(LQRWeights.matched("dynamic", bands["dynamic"]), rate=20.0, horizon=1.0)
    ctrl = NMPCController(paper_trajectory(), settings, params=RobotParams())
    t, y = _sampled_run(DynamicPlant(), ctrl, PAPER_Y0_DYN, settings.rate, 1.0)
    sig = ctrl.signals(t[-3:], y[-3:], np.zeros((3, 0)))
    assert DYNAMIC_SIGNALS <= set(sig) and all(v.shape == (3,) for v in sig.values())
    assert np.all(np.isfinite(sig["tau_r"])) and np.all(np.isnan(sig["w1"]))
    # the first samples reduce the initial error (0.14 m)
    assert np.hypot(sig["e1"][-1], sig["e2"][-1]) < 0.1


def test_nmpc_respects_input_bounds(bands):
    pytest.importorskip("casadi")
    settings = MPCSettings(LQRWeights.matched("kinematic", bands["kinematic"]), horizon=1.0, max_input=(0.2, 0.5))
    u, c_dot = NMPCController(paper_trajectory(), settings)(0.0, PAPER_Y0_KIN, NO_STATE)
    assert c_dot.shape == (0,) and abs(u[0]) <= 0.2 + 1e-8 and abs(u[1]) <= 0.5 + 1e-8
    assert np.max(np.abs(u) / np.array([0.2, 0.5])) > 0.99  # the unbounded command is larger: a bound is active
