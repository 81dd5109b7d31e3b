"""Tests of varipole.controllers: the flatness laws and the control loop.

Oracles, all independent of the code under test:

* the analytic solution of the designed LTV error equation (METHOD §3-4):
  on the exact model the tracking error is a combination of the fundamental
  solutions ``exp(∫ρ_k)``, written in closed form with sympy and fitted to
  the initial error and its derivatives computed by hand from the initial
  state (``e' = v cos θ - x_d'``, ``e'' = a cos θ - v ω sin θ - x_d''``);
* pointwise, at arbitrary states, the residual of the error equation
  computed from the model equations of METHOD §1-2 written out in the test;
* a zero-order-hold loop integrated exactly (unicycle arcs) or by a fine
  RK4 of hand-written dynamics.
"""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest
import sympy as sp

from varipole._errors import ScenarioError
from varipole.controllers import ControlLoop, DynamicFlatnessController, KinematicFlatnessController
from varipole.models import KinematicPlant, RobotParams
from varipole.poles import ExpressionPoles, PolynomialPoles, paper_poles
from varipole.scenarios import builtin, from_dict
from varipole.simulation import simulate
from varipole.trajectories import ExpressionTrajectory, paper_trajectory

#: Agreement of the tracking error with the designed error equation's solution (m).
ERROR_ODE_TOL = 1e-9
#: Residual of the error equation at an arbitrary state (m/s^n); round-off only.
RESIDUAL_TOL = 1e-9
#: Torque recovery: ū = A + B τ against (a, ū2), relative to the size of ū.
TORQUE_RTOL = 1e-10
#: Position difference between a 1 kHz zero-order-hold loop and the continuous closed loop (m).
ZOH_1KHZ_TOL = 1e-3
#: Accepted range of the fitted convergence order of the zero-order-hold loop (first order expected).
ZOH_ORDER_RANGE = (0.7, 1.3)
#: Finite-difference agreement of v' with a and ω' with ū2 on a sampled run (5-point stencil, h = 0.01 s).
FD_TOL = 1e-4

PAPER_PAIR = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"]
CIRCLE = {"x": "cos(0.2*t)", "y": "sin(0.2*t)"}
OTHER_ROBOT = {"mass": 4.0, "inertia": 0.1, "com_offset": 0.02, "wheel_radius": 0.03, "half_track": 0.12}


def circle_d(t, k):
    """k-th derivatives of (cos 0.2t, sin 0.2t), by hand."""
    w = 0.2
    ph = w * np.asarray(t, float) + k * np.pi / 2
    return w**k * np.cos(ph), w**k * np.sin(ph)


def initial_error_derivatives(init, model, xd, yd, t0=0.0):
    """(e1, e1', [e1'']), (e2, e2', [e2'']) at t0 from the initial state, by hand (METHOD §4)."""
    th, v = init["theta"], init["v"]
    c, s = np.cos(th), np.sin(th)
    e1 = [init["x"] - xd(t0, 0), v * c - xd(t0, 1)]
    e2 = [init["y"] - yd(t0, 0), v * s - yd(t0, 1)]
    if model == "dynamic":
        a, om = init.get("a", 0.0), init.get("omega", 0.0)
        e1.append(a * c - v * om * s - xd(t0, 2))
        e2.append(a * s + v * om * c - yd(t0, 2))
    return e1, e2


# --- 1. the key oracle: the error is the designed LTV solution -----------------------------

RUNS = [
    pytest.param({"method": "rk4", "backend": "numba"}, id="rk4-numba"),
    pytest.param({"method": "rk4", "backend": "numpy"}, id="rk4-numpy"),
    pytest.param({"method": "dop853"}, id="dop853"),
]
#: dop853 is slow in pure Python; its run covers the transient, the first 6 s of the paper's horizon.
DOP853_DURATION = 6.0


@pytest.mark.parametrize("run", RUNS)
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_paper_tracking_error_is_designed_solution(model, run, oracle):
    """The built-in paper scenario; initial state and trajectory of the oracle from METHOD §5."""
    sc = builtin(f"paper-{model}")
    if run["method"] == "dop853":
        sc = from_dict(dict(copy.deepcopy(dict(sc.source)), duration=DOP853_DURATION))
    r = sc.simulate(**run)
    modes = oracle.paper_kinematic_modes if model == "kinematic" else oracle.paper_dynamic_modes
    initial = oracle.paper_dict(model)["initial"]
    d1, d2 = initial_error_derivatives(initial, model, oracle.paper_xd, oracle.paper_yd)
    np.testing.assert_allclose(r.signals["e1"], oracle.designed_error(modes, 0.0, d1, r.t), rtol=0, atol=ERROR_ODE_TOL)
    np.testing.assert_allclose(r.signals["e2"], oracle.designed_error(modes, 0.0, d2, r.t), rtol=0, atol=ERROR_ODE_TOL)


def _other_case(model, t):
    """Circle, other poles per axis, other robot; fundamental sets in closed form (sympy, in ``t``)."""
    if model == "kinematic":
        poles = {"x": ["-1 + 2*I", "-1 - 2*I"], "y": ["-1", "-2 - 0.5*t"]}
        modes_x = [sp.exp(-t) * sp.cos(2 * t), sp.exp(-t) * sp.sin(2 * t)]
        modes_y = [sp.exp(-t), sp.exp(-2 * t - t**2 / 4)]
        initial = {"x": 1.05, "y": -0.05, "theta": 1.4, "v": 0.15}
    else:
        poles = {"x": ["-1", "-2", "-3"], "y": ["-1 + 2*I", "-1 - 2*I", "-0.5 - 0.1*t"]}
        modes_x = [sp.exp(-t), sp.exp(-2 * t), sp.exp(-3 * t)]
        modes_y = [sp.exp(-t) * sp.cos(2 * t), sp.exp(-t) * sp.sin(2 * t), sp.exp(-0.5 * t - 0.05 * t**2)]
        initial = {"x": 1.05, "y": -0.05, "theta": 1.4, "v": 0.15, "a": 0.01, "omega": 0.1}
    d = {"name": f"circle-{model}", "model": model, "duration": 10.0, "trajectory": dict(CIRCLE),
         "poles": poles, "initial": initial, "robot": dict(OTHER_ROBOT)}  # fmt: skip
    return d, modes_x, modes_y


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_other_poles_circle_error_is_designed_solution(model, backend, oracle):
    d, modes_x, modes_y = _other_case(model, oracle.T)
    r = from_dict(d).simulate(backend=backend)
    xd = lambda tt, k: circle_d(tt, k)[0]  # noqa: E731
    yd = lambda tt, k: circle_d(tt, k)[1]  # noqa: E731
    d1, d2 = initial_error_derivatives(d["initial"], model, xd, yd)
    np.testing.assert_allclose(r.signals["e1"], oracle.designed_error(modes_x, 0.0, d1, r.t), rtol=0, atol=ERROR_ODE_TOL)
    np.testing.assert_allclose(r.signals["e2"], oracle.designed_error(modes_y, 0.0, d2, r.t), rtol=0, atol=ERROR_ODE_TOL)


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_error_is_designed_solution_when_starting_later(model, oracle):
    """The gains depend on absolute time: a run started at t0 = 2 s follows the modes fitted at t0."""
    t0 = 2.0
    d = oracle.paper_dict(model)
    d["duration"] = 8.0
    r = from_dict(d).simulate(t0=t0, backend="numpy")
    assert r.t[0] == t0
    modes = oracle.paper_kinematic_modes if model == "kinematic" else oracle.paper_dynamic_modes
    d1, d2 = initial_error_derivatives(d["initial"], model, oracle.paper_xd, oracle.paper_yd, t0=t0)
    np.testing.assert_allclose(r.signals["e1"], oracle.designed_error(modes, t0, d1, r.t), rtol=0, atol=ERROR_ODE_TOL)
    np.testing.assert_allclose(r.signals["e2"], oracle.designed_error(modes, t0, d2, r.t), rtol=0, atol=ERROR_ODE_TOL)


# --- the law, pointwise, against the model equations written here ----------------------------

def _random_states(model, n, seed=1):
    rng = np.random.default_rng(seed)
    t = rng.uniform(0.0, 20.0, n)
    x = rng.uniform(-1, 1, n)
    y = rng.uniform(-1, 1, n)
    th = rng.uniform(-np.pi, np.pi, n)
    v = rng.uniform(0.05, 1.0, n) * rng.choice([-1.0, 1.0], n)
    if model == "kinematic":
        return t, np.stack([x, y, th], -1), v[:, None]
    om = rng.uniform(-1, 1, n)
    a = rng.uniform(-1, 1, n)
    return t, np.stack([x, y, th, v, om], -1), a[:, None]


def hand_accelerations(p: RobotParams, v, om, tau_r, tau_l):
    """ū = A(v, ω) + B τ, METHOD §2, written out."""
    m, inertia, d, r, b = p.mass, p.inertia, p.com_offset, p.wheel_radius, p.half_track
    j = m * d**2 + inertia
    return d * om**2 + (tau_r + tau_l) / (m * r), -d * m * om * v / j + b * (tau_r - tau_l) / (r * j)


def test_kinematic_law_makes_error_equation_hold_at_any_state(oracle):
    t, y, c = _random_states("kinematic", 9)
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    u, c_dot = ctrl(t, y, c)
    th, v = y[:, 2], c[:, 0]
    np.testing.assert_array_equal(u[:, 0], v)  # the commanded speed is the prolonged state
    om, u1 = u[:, 1], c_dot[:, 0]
    a = 1 + t / 4
    alpha1, alpha2 = 2 * a**2, 2 * a - 0.25 / a  # METHOD §3 worked check
    dz1 = (v * np.cos(th), v * np.sin(th))
    ddz = (u1 * np.cos(th) - v * om * np.sin(th), u1 * np.sin(th) + v * om * np.cos(th))
    for i, (zd, pos) in enumerate(((oracle.paper_xd, y[:, 0]), (oracle.paper_yd, y[:, 1]))):
        res = (ddz[i] - zd(t, 2)) + alpha2 * (dz1[i] - zd(t, 1)) + alpha1 * (pos - zd(t, 0))
        np.testing.assert_allclose(res, 0.0, atol=RESIDUAL_TOL, err_msg=f"axis {'xy'[i]}")


def test_dynamic_law_makes_error_equation_hold_at_any_state(oracle):
    t, y, c = _random_states("dynamic", 9)
    params = RobotParams(**OTHER_ROBOT)
    ctrl = DynamicFlatnessController(paper_trajectory(), paper_poles(3), params=params)
    tau, c_dot = ctrl(t, y, c)
    th, v, om, a = y[:, 2], y[:, 3], y[:, 4], c[:, 0]
    dv, dom = hand_accelerations(params, v, om, tau[:, 0], tau[:, 1])
    np.testing.assert_allclose(dv, a, rtol=TORQUE_RTOL, atol=TORQUE_RTOL)  # v' = ū1 = a
    w1 = c_dot[:, 0]
    cs, sn = np.cos(th), np.sin(th)
    # METHOD §2: z''' = C + D [w1, ū2]
    z3 = (-2 * a * om * sn - v * om**2 * cs + cs * w1 - v * sn * dom,
          2 * a * om * cs - v * om**2 * sn + sn * w1 + v * cs * dom)  # fmt: skip
    z2 = (a * cs - v * om * sn, a * sn + v * om * cs)
    z1 = (v * cs, v * sn)
    alpha = oracle.closed_form_gains(oracle.paper_dynamic_modes, t)
    for i, (zd, pos) in enumerate(((oracle.paper_xd, y[:, 0]), (oracle.paper_yd, y[:, 1]))):
        res = ((z3[i] - zd(t, 3)) + alpha[:, 2] * (z2[i] - zd(t, 2)) + alpha[:, 1] * (z1[i] - zd(t, 1))
               + alpha[:, 0] * (pos - zd(t, 0)))  # fmt: skip
        np.testing.assert_allclose(res, 0.0, atol=RESIDUAL_TOL, err_msg=f"axis {'xy'[i]}")


def test_a_robot_turning_at_rest_has_its_turn_damped_as_the_closed_form_says(dynamic_dict):
    """At rest on a resting reference the law sees no error (ū = C = 0): only the guard's damping acts.

    ``ω' = -k ω`` with ``k = LOW_SPEED_DAMPING`` (its full weight at ``v = 0``): ``ω = ω0 exp(-k t)``,
    ``θ = θ0 + ω0 (1 - exp(-k t)) / k``; without it the turn would go on unseen at ``ω0``. Above
    ``v_min`` nothing changes: the error-equation tests above run there.
    """
    from varipole._kernels import LOW_SPEED_DAMPING as k

    dynamic_dict.update(duration=0.5, sample_dt=0.01, trajectory={"x": "0.3", "y": "-0.2"})
    dynamic_dict["initial"] = {"x": 0.3, "y": -0.2, "theta": 0.4, "v": 0.0, "omega": 0.5}
    r = from_dict(dynamic_dict).simulate()
    t, theta, v, omega = r.t, r.y[:, 2], r.y[:, 3], r.y[:, 4]
    np.testing.assert_allclose(v, 0.0, rtol=0, atol=1e-15)  # the torques' rounding: the robot stays put
    np.testing.assert_allclose(r.y[:, :2], np.broadcast_to([0.3, -0.2], (t.size, 2)), rtol=0, atol=1e-15)
    z = -k * r.dt  # RK4 on ω' = -k ω multiplies ω by R(z) = 1 + z + z²/2 + z³/6 + z⁴/24 a step
    steps = np.rint(t / r.dt)
    np.testing.assert_allclose(omega, 0.5 * (1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24) ** steps, rtol=1e-12)
    np.testing.assert_allclose(omega, 0.5 * np.exp(-k * t), rtol=2e-8, atol=1e-15)  # RK4's own error
    np.testing.assert_allclose(theta, 0.4 + 0.5 * (1 - np.exp(-k * t)) / k, rtol=0, atol=1e-9)


def test_dynamic_torques_recover_the_transformed_inputs_at_any_state():
    t, y, c = _random_states("dynamic", 9, seed=2)
    params = RobotParams(**OTHER_ROBOT)
    ctrl = DynamicFlatnessController(paper_trajectory(), paper_poles(3), params=params)
    sig = ctrl.signals(t, y, c)
    dv, dom = hand_accelerations(params, y[:, 3], y[:, 4], sig["tau_r"], sig["tau_l"])
    scale = np.maximum(np.abs(sig["u2bar"]), 1.0)
    np.testing.assert_allclose(dv, sig["a"], rtol=0, atol=TORQUE_RTOL * scale.max())
    np.testing.assert_allclose(dom, sig["u2bar"], rtol=0, atol=TORQUE_RTOL * scale.max())


@pytest.fixture(scope="module")
def dynamic_run():
    d = {"name": "dyn", "model": "dynamic", "duration": 6.0, "trajectory": {"x": "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t",
         "y": "-3e-4*t**3 + 9e-3*t**2"}, "poles": {"x": PAPER_PAIR + ["-2 - 0.25*t"]},
         "initial": {"x": -0.1, "y": 0.1, "theta": -0.5, "v": 0.05}, "robot": dict(OTHER_ROBOT)}  # fmt: skip
    sc = from_dict(d)
    return sc, sc.simulate(backend="numpy")


def test_simulated_torques_give_a_and_u2bar_through_plant_params(dynamic_run):
    sc, r = dynamic_run
    acc = sc.plant().params.accelerations(r.y[..., 3], r.y[..., 4], r.u)
    np.testing.assert_allclose(acc[..., 0], r.signals["a"], rtol=TORQUE_RTOL, atol=TORQUE_RTOL)
    np.testing.assert_allclose(acc[..., 1], r.signals["u2bar"], rtol=TORQUE_RTOL, atol=TORQUE_RTOL)


@pytest.mark.parametrize(("state", "signal"), [("v", "a"), ("omega", "u2bar"), ("theta", "omega")])
def test_simulated_state_derivative_matches_signal_by_finite_differences(dynamic_run, state, signal):
    _, r = dynamic_run
    i = r.state_names.index(state)
    h = r.t[1] - r.t[0]
    q = r.y[:, i]
    fd = (q[:-4] - 8 * q[1:-3] + 8 * q[3:-1] - q[4:]) / (12 * h)  # fourth-order central differences
    np.testing.assert_allclose(fd, r.signals[signal][2:-2], rtol=0, atol=FD_TOL)


# --- shapes --------------------------------------------------------------------------------

def _controller(model):
    if model == "kinematic":
        return KinematicFlatnessController(paper_trajectory(), paper_poles(2)), 3, 1
    return DynamicFlatnessController(paper_trajectory(), paper_poles(3)), 5, 1


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)], ids=["scalar", "batch4", "batch2x3"])
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_controller_call_shapes(model, batch):
    ctrl, ny, nc = _controller(model)
    _, y, c = _random_states(model, int(np.prod(batch, dtype=int)))
    u, c_dot = ctrl(1.5, y.reshape(batch + (ny,)), c.reshape(batch + (nc,)))
    assert u.shape == batch + (2,)
    assert c_dot.shape == batch + (nc,)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)], ids=["scalar", "batch4", "batch2x3"])
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_controller_batch_rows_equal_single_calls(model, batch):
    ctrl, ny, nc = _controller(model)
    n = int(np.prod(batch, dtype=int))
    t, y, c = _random_states(model, n, seed=3)
    u, c_dot = ctrl(t.reshape(batch), y.reshape(batch + (ny,)), c.reshape(batch + (nc,)))
    singles = [ctrl(t[k], y[k], c[k]) for k in range(n)]
    np.testing.assert_allclose(u.reshape(n, 2), [s[0] for s in singles], rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(c_dot.reshape(n, nc), [s[1] for s in singles], rtol=1e-14, atol=1e-14)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)], ids=["scalar", "batch4", "batch2x3"])
@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_controller_signals_shapes_and_errors(model, batch, oracle):
    ctrl, ny, nc = _controller(model)
    n = int(np.prod(batch, dtype=int))
    t, y, c = _random_states(model, n, seed=4)
    t, y, c = t.reshape(batch), y.reshape(batch + (ny,)), c.reshape(batch + (nc,))
    sig = ctrl.signals(t, y, c)
    assert all(np.shape(v) == batch for v in sig.values())
    np.testing.assert_allclose(sig["e1"], y[..., 0] - oracle.paper_xd(t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(sig["e2"], y[..., 1] - oracle.paper_yd(t), rtol=0, atol=1e-15)


# --- number of poles ------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("cls", "poles", "message"),
    [
        (DynamicFlatnessController, PAPER_PAIR, "`poles.x`: must list 3 PD-eigenvalues for the dynamic model; got 2."),
        (KinematicFlatnessController, PAPER_PAIR + ["-2 - 0.25*t"],
         "`poles.x`: must list 2 PD-eigenvalues for the kinematic model; got 3."),
    ],
    ids=["dynamic-2", "kinematic-3"],
)
def test_wrong_number_of_poles_names_key_and_counts(cls, poles, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        cls(paper_trajectory(), ExpressionPoles(poles, field="poles.x"))


def test_wrong_number_of_y_poles_names_poles_y():
    with pytest.raises(ScenarioError, match=re.escape("`poles.y`: must list 2 PD-eigenvalues for the kinematic model; got 3.")):
        KinematicFlatnessController(paper_trajectory(), paper_poles(2), paper_poles(3))


def test_poles_y_defaults_to_poles_x():
    px = PolynomialPoles([[-1.0], [-2.0]])
    ctrl = KinematicFlatnessController(paper_trajectory(), px)
    assert ctrl.poles_y is px


# --- the control loop at a fixed rate with a zero-order hold ------------------------------------



LOOP_DURATION = 2.0
LOOP_RATES = (100, 200, 1000)


@pytest.fixture(scope="module")
def kinematic_loop_runs(oracle):
    """Position difference (max over the run) between the ZOH loop and the continuous closed loop, per rate."""
    ctrl = KinematicFlatnessController(ExpressionTrajectory("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t",
                                                            "-3e-4*t**3 + 9e-3*t**2"), paper_poles(2))  # fmt: skip
    y0, c0 = np.array([-0.1, 0.1, -0.5]), np.array([0.05])
    cont = simulate(KinematicPlant(), ctrl, y0, c0, duration=LOOP_DURATION, dt=1e-3, sample_dt=0.01, backend="numpy")
    diffs = {}
    for rate in LOOP_RATES:
        h = 1.0 / rate
        loop = ControlLoop(ctrl, c0)
        y = y0.copy()
        path = [y]
        for k in range(int(round(LOOP_DURATION * rate))):
            y = oracle.unicycle_arc(y, loop.step(k * h, y), h)
            path.append(y)
        path = np.array(path)[np.round(cont.t * rate).astype(int)]
        diffs[rate] = np.abs(path[:, :2] - cont.y[:, :2]).max()
    return diffs


def test_control_loop_at_1khz_tracks_continuous_closed_loop(kinematic_loop_runs):
    assert kinematic_loop_runs[1000] < ZOH_1KHZ_TOL


def test_control_loop_converges_to_continuous_closed_loop_first_order(kinematic_loop_runs):
    h = 1.0 / np.array(LOOP_RATES, dtype=float)
    err = np.array([kinematic_loop_runs[r] for r in LOOP_RATES])
    assert np.all(np.diff(err) < 0), err
    order = np.polyfit(np.log(h), np.log(err), 1)[0]
    assert ZOH_ORDER_RANGE[0] < order < ZOH_ORDER_RANGE[1], (order, err)


def test_dynamic_control_loop_at_1khz_tracks_continuous_closed_loop(dynamic_run):
    sc, cont = dynamic_run
    duration, rate, sub = 1.0, 1000, 2
    params = sc.robot
    ctrl = sc.controller()
    y0, c0 = sc.initial_state()

    def f(y, tau):
        dv, dom = hand_accelerations(params, y[3], y[4], tau[0], tau[1])
        return np.array([y[3] * np.cos(y[2]), y[3] * np.sin(y[2]), y[4], dv, dom])

    loop = ControlLoop(ctrl, c0)
    y, h = y0.copy(), 1.0 / rate
    path = [y]
    for k in range(int(duration * rate)):
        tau = loop.step(k * h, y)
        for _ in range(sub):  # RK4 with the torque held
            g = h / sub
            k1 = f(y, tau)
            k2 = f(y + 0.5 * g * k1, tau)
            k3 = f(y + 0.5 * g * k2, tau)
            k4 = f(y + g * k3, tau)
            y = y + g / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        path.append(y)
    n = int(round(duration / 0.01)) + 1
    path = np.array(path)[np.round(cont.t[:n] * rate).astype(int)]
    assert np.abs(path[:, :2] - cont.y[:n, :2]).max() < ZOH_1KHZ_TOL


def test_control_loop_holds_the_internal_rate_between_samples():
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    y0, c0 = np.array([-0.1, 0.1, -0.5]), np.array([0.05])
    loop = ControlLoop(ctrl, c0, t0=0.5)
    loop.step(0.5, y0)
    _, rate = ctrl(0.5, y0, c0)
    loop.step(0.53, y0)
    np.testing.assert_allclose(loop.state, c0 + 0.03 * rate, rtol=1e-15, atol=1e-15)
    assert loop.time == 0.53


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)], ids=["scalar", "batch4", "batch2x3"])
def test_control_loop_step_shapes(batch):
    ctrl = KinematicFlatnessController(paper_trajectory(), paper_poles(2))
    _, y, c = _random_states("kinematic", int(np.prod(batch, dtype=int)), seed=5)
    loop = ControlLoop(ctrl, c.reshape(batch + (1,)))
    u = loop.step(0.0, y.reshape(batch + (3,)))
    assert u.shape == batch + (2,)
    assert loop.step(0.01, y.reshape(batch + (3,))).shape == batch + (2,)
    assert loop.state.shape == batch + (1,)


def test_control_loop_rejects_time_going_backwards():
    loop = ControlLoop(KinematicFlatnessController(paper_trajectory(), paper_poles(2)), [0.05])
    loop.step(1.0, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^`t`: must not go backwards; got 0\.5 after 1\."):
        loop.step(0.5, [0.0, 0.0, 0.0])


# --- the compiled law of one robot ----------------------------------------------------------


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
@pytest.mark.parametrize("checked", [True, False])
def test_compiled_law_equals_the_numpy_law(model, checked):
    pytest.importorskip("numba")
    ctrl, ny, _ = _controller(model)
    times, y, c = _random_states(model, 5, seed=4)
    law = ctrl.compiled_law(ny, checked=checked)
    for k, t in enumerate(times):
        ref = ctrl.reference(t)
        u, c_dot = ctrl.law(ref, y[k], c[k])
        np.testing.assert_allclose(law(ref, y[k], c[k]), np.concatenate([u, c_dot]), rtol=1e-14, atol=1e-14)


def test_compiled_law_refuses_wrong_sizes_and_types():
    pytest.importorskip("numba")
    ctrl, ny, _ = _controller("kinematic")
    law = ctrl.compiled_law(ny)
    ref, y, c = ctrl.reference(1.0), np.array([0.1, 0.0, 0.2]), np.array([0.1])
    with pytest.raises(ValueError, match=r"sizes 10, 3 and 1"):
        law(ref, y[:2], c)
    with pytest.raises(TypeError):
        law(ref, y.astype(np.int64), c)


def test_compiled_law_needs_a_kernel():
    from varipole.controllers import Controller

    class Hold(Controller):
        input_names = ("v", "omega")

        def law(self, ref, y, c):
            return np.zeros(y.shape[:-1] + (2,)), c

    with pytest.raises(ScenarioError, match=r"^`controller`: Hold has no kernel"):
        Hold().compiled_law(3)


def test_compiled_law_takes_the_plant_size_the_law_declares():
    pytest.importorskip("numba")
    from varipole.baselines import baseline_suite
    from varipole.scenarios import builtin

    for name, size in (("paper-kinematic", 3), ("paper-dynamic", 5)):
        sc = builtin(name)
        for key, ctrl in baseline_suite(sc).items():
            assert ctrl.plant_state_size == sc.plant().n_state == size, key
            y0, _ = sc.initial_state()
            c0 = ctrl.initial_state(y0)
            ref = ctrl.reference(0.0)
            np.testing.assert_array_equal(ctrl.compiled_law()(ref, y0, np.asarray(c0, dtype=float)),
                                          ctrl.compiled_law(size)(ref, y0, np.asarray(c0, dtype=float)))  # fmt: skip
    with pytest.raises(ScenarioError, match=r"^`n_plant_state`: must be a whole number >= 1; got 0\.$"):
        builtin("paper-kinematic").controller().compiled_law(0)


# --- initial internal state -------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["kinematic", "dynamic"])
def test_initial_state_on_the_desired_motion_is_the_flatness_maps_and_the_error_stays_zero(model):
    from varipole.flatness import dynamic_from_flat, kinematic_from_flat
    from varipole.models import DynamicPlant

    sc = builtin(f"paper-{model}")
    ctrl, t0 = sc.controller(), 3.0
    flag = sc.trajectory.flag(np.asarray(t0), 4)
    if model == "kinematic":
        q, _ = kinematic_from_flat(flag)  # (x, y, theta, v)
        y0, c_exact, plant = q[:3], q[3:], KinematicPlant()
    else:
        q, _ = dynamic_from_flat(flag)  # (x, y, theta, v, omega, a)
        y0, c_exact, plant = q[:5], q[5:], DynamicPlant(sc.robot)
    np.testing.assert_allclose(ctrl.initial_state(y0, t0), c_exact, rtol=1e-12, atol=1e-15)
    res = simulate(plant, ctrl, y0, t0=t0, duration=5.0)  # c0 left out
    assert np.abs(res.position_error).max() < 1e-9  # started on the desired motion, it stays there


def test_initial_state_is_negative_facing_away_from_the_motion_and_batches():
    ctrl = builtin("paper-kinematic").controller()
    v_d = np.hypot(*ctrl.trajectory(0.0, order=1))
    theta_d = np.arctan2(*ctrl.trajectory(0.0, order=1)[::-1])
    y0 = np.array([[0.0, 0.0, theta_d], [0.0, 0.0, theta_d + np.pi], [0.0, 0.0, theta_d + np.pi / 2]])
    np.testing.assert_allclose(ctrl.initial_state(y0)[:, 0], [v_d, -v_d, 0.0], atol=1e-12)


def test_a_static_feedback_starts_from_an_empty_state():
    from varipole.baselines import KanayamaController, KanayamaGains

    ctrl = KanayamaController(paper_trajectory(), KanayamaGains(1.0, 1.0, 1.0))
    assert ctrl.initial_state(np.zeros((4, 3))).shape == (4, 0)


def test_control_loop_without_c0_starts_from_the_first_measurements_initial_state():
    ctrl = builtin("paper-dynamic").controller()
    y0 = np.array([0.1, -0.05, 0.3, 0.2, 0.01])
    a, b = ControlLoop(ctrl, t0=0.5), ControlLoop(ctrl, ctrl.initial_state(y0, 0.5), t0=0.5)
    for t, y in ((0.5, y0), (0.52, y0 + 0.001)):
        np.testing.assert_array_equal(a.step(t, y), b.step(t, y))
    np.testing.assert_array_equal(a.state, b.state)
