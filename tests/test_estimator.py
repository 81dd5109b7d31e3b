"""The flat-output Kalman filter (varipole.estimator) and bounded pole growth (varipole.bandwidth).

Oracles: the filter's consistency on data simulated independently of it
(an integrator chain driven by piecewise-constant white noise on a fine
grid, its covariance converging to the continuous one): the normalised
estimation error squared (NEES) must lie within its chi-square bounds, and
a filter told the wrong process noise must fail the same test; the bounded
poles' derivatives against sympy's symbolic ones; the noise figures against
the same run without the filter.
"""

from __future__ import annotations

import re
from math import factorial

import numpy as np
import pytest
import sympy as sp
from scipy import stats

from varipole._errors import ScenarioError
from varipole.bandwidth import BoundedPoles
from varipole.estimator import EstimatorSettings, FlatKalman
from varipole.poles import ExpressionPoles
from varipole.scenarios import builtin, from_dict

PERIOD, SIGMA, Q = 0.02, 0.002, 50.0
RUNS, SAMPLES, SUB = 200, 100, 40


def simulated_chain(rng, m, q, x0, P0):
    """Truth of ``RUNS`` robots x 2 axes: an m-fold integrator chain under white noise of density q.

    Fine grid of ``SUB`` steps per period, the top derivative's noise held over each step with variance
    ``q / h`` and integrated exactly (a polynomial over the step); returns the truth at the samples
    ``(SAMPLES, RUNS, 2, m)`` and the measured positions ``(SAMPLES, RUNS, 2)``.
    """
    h = PERIOD / SUB
    x = x0 + rng.multivariate_normal(np.zeros(m), P0, size=(RUNS, 2))
    truth, meas = [], []
    for k in range(SAMPLES):
        if k:
            for _ in range(SUB):
                w = rng.normal(0.0, np.sqrt(q / h), size=(RUNS, 2))
                new = np.empty_like(x)
                for i in range(m):  # Taylor polynomial of the chain with the top derivative's rate w held
                    new[..., i] = sum(x[..., j] * h ** (j - i) / factorial(j - i) for j in range(i, m))
                    new[..., i] += w * h ** (m - i) / factorial(m - i)
                x = new
        truth.append(x.copy())
        meas.append(x[..., 0] + rng.normal(0.0, SIGMA, size=(RUNS, 2)))
    return np.array(truth), np.array(meas)


def nees(m, q_filter, seed=5, model=None):
    rng = np.random.default_rng(seed)
    model = model or ("kinematic" if m == 3 else "dynamic")
    kf = FlatKalman(model, EstimatorSettings(process_noise=q_filter, order=m), sigma=SIGMA)
    assert kf.m == m
    kf.reset(PERIOD)
    x0 = np.array([0.0, 0.1, 0.0, 0.0][:m])
    P0 = np.diag([SIGMA**2] + [0.05**2] * (m - 1))
    truth, meas = simulated_chain(rng, m, Q, x0, P0)
    kf.x = np.broadcast_to(x0, (RUNS, 2, m)) @ np.linalg.inv(kf.F).T  # so that the first update predicts x0, P0
    kf.P = np.linalg.solve(kf.F, np.linalg.solve(kf.F, (P0 - kf.Q).T).T)  # F P F' + Q = P0 at the first update
    out = []
    for k in range(SAMPLES):
        y = np.zeros((RUNS, 5 if model == "dynamic" else 3))
        y[:, :2] = meas[k]
        kf.update(y, np.zeros((RUNS, 1)))
        err = truth[k] - kf.x
        out.append(np.einsum("...i,ij,...j->...", err, np.linalg.inv(kf.P), err).mean())
    return np.array(out)


@pytest.mark.parametrize("model, m", [("kinematic", 3), ("dynamic", 3), ("dynamic", 4)])
def test_filter_is_consistent_on_data_of_its_own_model(model, m):
    value = nees(m, Q, model=model)
    dof = m * RUNS * 2
    low, high = stats.chi2.ppf([0.005, 0.995], dof) / (RUNS * 2)
    inside = np.mean((value > low) & (value < high))
    assert inside > 0.95, (inside, value.mean())
    assert abs(value.mean() / m - 1.0) < 0.05


def test_a_filter_told_too_little_process_noise_is_inconsistent():
    value = nees(3, Q / 100.0)
    low, high = stats.chi2.ppf([0.005, 0.995], 3 * RUNS * 2) / (RUNS * 2)
    assert np.mean((value > low) & (value < high)) < 0.5


def test_discretisation_is_the_exact_one_of_the_integrator_chain():
    from scipy.linalg import expm

    from varipole.estimator import discretised

    m, q, T = 4, 3.0, 0.1
    A = np.diag(np.ones(m - 1), 1)
    G = np.zeros((m, 1))
    G[-1] = 1.0
    # Van Loan: expm([[-A, G q G'], [0, A']] T) gives Q = F' block ... , independent of the closed form
    M = np.zeros((2 * m, 2 * m))
    M[:m, :m], M[:m, m:], M[m:, m:] = -A, q * G @ G.T, A.T
    E = expm(M * T)
    F_ref = E[m:, m:].T
    Q_ref = F_ref @ E[:m, m:]
    F, Qd = discretised(m, q, T)
    assert np.allclose(F, F_ref, rtol=1e-12, atol=1e-14)
    assert np.allclose(Qd, Q_ref, rtol=1e-10, atol=1e-16)


# --- in the loop ---------------------------------------------------------------------------

NOISE = {"x": 0.002, "y": 0.002, "theta": 0.005, "v": 0.005, "omega": 0.01}


def noisy(name, *, estimator=None, **poles):
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in builtin(name).source.items()}
    keys = ("x", "y", "theta") + (("v", "omega") if d["model"] == "dynamic" else ())
    d.update(control={"rate": 50.0}, sensors={"seed": 3, **{k: NOISE[k] for k in keys}})
    d["poles"].update(poles)
    if estimator is not None:
        d["estimator"] = {"kind": "flat-kalman", **estimator}
    return from_dict(d)


def effort_and_late_rms(sc):
    res = sc.simulate(backend="numpy")
    u = np.stack([res.signals[n] for n in sc.controller().input_names], axis=-1)
    err = np.hypot(res.signals["e1"], res.signals["e2"])[res.t >= sc.duration / 2]
    return np.mean(np.sum(u**2, axis=-1)), np.sqrt(np.mean(err**2)), res


def test_estimator_cuts_the_dynamic_laws_effort_under_noise_without_losing_accuracy():
    raw = effort_and_late_rms(noisy("paper-dynamic"))
    est = effort_and_late_rms(noisy("paper-dynamic", estimator={}))
    assert est[0] < 0.1 * raw[0]
    assert est[1] < raw[1]
    assert est[2].info["seed"] == 3


def test_order_three_estimate_in_the_dynamic_loop_is_within_its_own_covariance():
    """In the closed loop under the suite's noise, the (z, z') errors against the true state (the plant's own
    x, y and v (cos θ, sin θ)) are of the size the filter's covariance says: its model of the held torques holds."""
    from varipole.simulation import simulate

    out = {}
    for order in (3, 4):
        sc = noisy("paper-dynamic", estimator={"order": order})
        sc = from_dict({**sc.source, "sample_dt": 0.02})  # a record row per control sample
        ctrl = ctrl_of(sc)
        y0, c0 = sc.initial_state()
        res = simulate(sc.plant(), ctrl, y0, c0, duration=sc.duration, dt=sc.dt, sample_dt=sc.sample_dt,
                       hardware=sc.hardware)  # fmt: skip
        est = ctrl.estimator.estimates()
        y = res.y[: len(est)]
        truth = np.stack([y[:, :2], y[:, 3:4] * np.stack([np.cos(y[:, 2]), np.sin(y[:, 2])], axis=-1)], axis=-1)
        err = (truth - est[..., :2])[len(est) // 2 :]
        P = ctrl.estimator.P[:2, :2]
        out[order] = np.einsum("kai,ij,kaj->ka", err, np.linalg.inv(P), err).mean(), np.sqrt(np.mean(err[..., 0] ** 2))
        assert ctrl.estimator.m == order
    assert 0.5 < out[3][0] < 2.0  # 2 degrees of freedom
    assert out[3][1] < NOISE["x"] / 4 and out[3][1] < out[4][1]


def ctrl_of(sc):
    ctrl = sc.controller()
    assert ctrl.estimator is not None
    return ctrl


@pytest.mark.parametrize("model, order, fragment", [("paper-kinematic", 4, "must be 3 for the kinematic"),
                                                     ("paper-dynamic", 5, "must be 3 (z, z', z'') or 4"),
                                                     ("paper-dynamic", True, "must be 3 (z, z', z'') or 4")])  # fmt: skip
def test_estimator_order_is_checked(model, order, fragment):
    with pytest.raises(ScenarioError, match=re.escape(fragment)) as info:
        noisy(model, estimator={"order": order}).controller()
    assert info.value.field == "estimator.order"


@pytest.mark.parametrize("speed", [0.1, -0.1, 1e-4])
def test_estimated_heading_is_the_flatness_map_of_z_dot_blended_in_by_speed(speed):
    """``θ = atan2(ẑ')`` (the direction ``±ẑ'`` nearer the measured heading), weight ``s²/(s² + v_h²)``."""
    from varipole.estimator import HEADING_SPEED

    kf = FlatKalman("dynamic", EstimatorSettings(), sigma=SIGMA)
    theta_meas, offset = 2.5, 0.03
    x = np.zeros((2, 3))
    x[:, 0] = (0.4, -0.2)
    x[:, 1] = speed * np.array([np.cos(theta_meas + offset), np.sin(theta_meas + offset)])
    meas = np.array([0.41, -0.19, theta_meas, 0.07, 0.3])
    out = kf.plant_state(x, meas)
    w = speed**2 / (speed**2 + HEADING_SPEED**2)
    assert out[2] == pytest.approx(theta_meas + w * offset, abs=1e-12)
    assert out[3] == pytest.approx(speed * np.cos(offset * (1 - w)), abs=1e-12)
    assert list(out[[0, 1, 4]]) == [0.4, -0.2, 0.3]
    measured = FlatKalman("dynamic", EstimatorSettings(heading="measured"), sigma=SIGMA).plant_state(x, meas)
    assert measured[2] == theta_meas and measured[3] == pytest.approx(speed * np.cos(offset), abs=1e-15)


@pytest.mark.parametrize("model, heading, fragment", [("paper-kinematic", "estimated", "dynamic model only"),
                                                       ("paper-dynamic", "flat", "must be one of")])  # fmt: skip
def test_estimator_heading_is_checked(model, heading, fragment):
    with pytest.raises(ScenarioError, match=fragment) as info:
        noisy(model, estimator={"heading": heading}).controller()
    assert info.value.field == "estimator.heading"


def test_estimator_needs_a_sampled_loop_and_a_noise_level():
    d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in builtin("paper-kinematic").source.items()}
    d["estimator"] = {"kind": "flat-kalman"}
    with pytest.raises(ScenarioError, match="sampled loop") as info:
        from_dict(d)
    assert info.value.field == "estimator"
    d["control"] = {"rate": 50.0}
    with pytest.raises(ScenarioError) as info:
        from_dict(d)
    assert info.value.field == "estimator.measurement_noise"
    d["estimator"] = {"kind": "kalman"}
    with pytest.raises(ScenarioError) as info:
        from_dict(d)
    assert info.value.field == "estimator.kind"


# --- bounded pole growth -------------------------------------------------------------------


def test_bounded_poles_derivatives_are_the_symbolic_ones():
    texts = ["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I", "-2 - 0.25*t", "-3 - 0.5*t"]
    B = 5.0
    bounded = BoundedPoles(ExpressionPoles(texts), B)
    t = sp.Symbol("t", real=True)
    rho = [-(1 + t / 4) * (1 - sp.I), -(1 + t / 4) * (1 + sp.I), -2 - t / 4, -3 - t / 2]
    u = sum(sp.expand(r * sp.conjugate(r)) for r in rho) / 4
    sigma = B / sp.sqrt(B**2 + u)
    times = np.array([0.0, 3.0, 17.0])
    for order in range(4):
        exact = sp.lambdify(t, [sp.diff(sigma * r, t, order) for r in rho], "numpy")(times)
        exact = np.stack([np.broadcast_to(np.asarray(e, dtype=complex), times.shape) for e in exact], axis=-1)
        assert np.allclose(bounded(times, order=order), exact, rtol=1e-12, atol=1e-14), order


def test_bounded_poles_keep_their_rms_magnitude_under_the_bound():
    sc = noisy("paper-dynamic", max_bandwidth=4.0)
    mags = np.abs(sc.poles_x(np.linspace(0.0, 1000.0, 50)))
    assert np.all(np.sqrt(np.mean(mags**2, axis=-1)) < 4.0)
    assert np.sqrt(np.mean(mags[-1] ** 2)) > 3.9


# --- the suite's variants ------------------------------------------------------------------


def test_the_variants_join_the_suite_when_named():
    from varipole.compare import CONDITIONS, SUITE_TRAJECTORIES, run_suite
    noise = [c for c in CONDITIONS if c.name == "noise"]
    suite = run_suite(trajectories=SUITE_TRAJECTORIES[:1], conditions=noise, models=("kinematic",),
                      controllers=("variable-poles", "integral", "flat-kalman"), quick=True, jobs=1)  # fmt: skip
    runs = {r.controller: r for r in suite.runs}
    assert set(runs) == {"variable-poles", "integral", "flat-kalman"}
    assert all(r.status == "ok" and r.seed == runs["variable-poles"].seed for r in runs.values())
    assert runs["flat-kalman"].effort != runs["variable-poles"].effort  # the filter is in the loop
