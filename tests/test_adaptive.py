"""Tests of varipole.poles.PoleScale and LimitAwarePoles (``[poles.adaptive]``): limit-aware poles.

Oracles: the filter restated from its docstring, a critically damped
third-order filter with triple pole at ``-k`` (``σ''' = k³(target - σ) -
3k² σ'' - 3k σ'``, ``k = min(bandwidth, 0.5/T)``) whose jerk is held over a
period, so consecutive states must be one constant-jerk Taylor step apart;
sympy derivatives of ``σ(t) ρ(t)``; the closed-form gains of a complex pair
``ρ = b(t)(-1 ± i)``, ``α1 = 2b²``, ``α2 = 2b - b'/b`` (METHOD §3 order-2
formulas), and of the order-3 set through the Wronskian system of its
closed-form fundamental solutions (conftest); bitwise equality with the
fixed poles when the limits never bind.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import sympy as sp

from varipole._errors import ScenarioError
from varipole.poles import LimitAwarePoles, PoleScale, paper_poles
from varipole.scenarios import builtin, from_dict
from varipole.spectral import gains

#: Consecutive filter states against one constant-jerk Taylor step (relative to the state's size).
STEP_RTOL = 1e-12
#: LimitAwarePoles against sympy (relative).
SYMPY_RTOL = 1e-12
#: Gains against the closed forms (relative).
GAINS_RTOL = 1e-9
#: Discrete filter (jerk held over 2 ms) against its continuous step response, absolute on σ.
STEP_RESPONSE_TOL = 1e-2
#: "Within a few per cent of the targets' range" (the PoleScale docstring), absolute on σ.
RANGE_SLACK = 0.05


def _scale_with_state(state, *, t0=0.0, **kwargs):
    s = PoleScale(**kwargs)
    s.reset((), t0)
    s.state = np.array(state, dtype=float)
    return s


def _expected_jerk(s, ratio, period):
    """The docstring's filter, triple pole at -k: σ''' = k³(target - σ) - 3k σ'' - 3k² σ'."""
    sigma, d1, d2 = s.state[0], s.state[1], s.state[2]
    target = 1.0 if ratio <= s.margin else sigma * math.sqrt(s.margin / ratio)
    target = min(max(target, s.min_scale), 1.0)
    k = min(s.bandwidth, 0.5 / period)
    return k**3 * (target - sigma) - 3 * k * d2 - 3 * k**2 * d1


STATES = [
    pytest.param((1.0, 0.0, 0.0), id="rest-at-1"),
    pytest.param((0.35, 0.0, 0.0), id="rest-at-0.35"),
    pytest.param((0.6, -0.3, 0.5), id="moving-1"),
    pytest.param((0.35, 0.2, -1.0), id="moving-2"),
]


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("ratio", [0.0, 0.95, 2.0, 10.0])
@pytest.mark.parametrize("period", [0.02, 0.2])  # 0.2 s: k capped at 0.5/T = 2.5 < bandwidth
def test_observe_is_one_constant_jerk_step_of_the_critically_damped_filter(state, ratio, period):
    s = _scale_with_state((*state, 0.0), t0=3.0)
    j = _expected_jerk(s, ratio, period)
    sig, d1, d2 = state
    T = period
    s.observe(ratio, period)
    expected = [sig + d1 * T + d2 * T**2 / 2 + j * T**3 / 6, d1 + d2 * T + j * T**2 / 2, d2 + j * T]
    np.testing.assert_allclose(s.state[:3], expected, rtol=STEP_RTOL, atol=STEP_RTOL)
    assert s.time == pytest.approx(3.0 + period, rel=1e-15)
    assert s.state[3] == 0.0  # no jerk until the next observation


@pytest.mark.parametrize("bandwidth", [
    pytest.param(1.0, id="k=1"),  # the swap is invisible at k = 1
    pytest.param(2.0, id="k=2"),
    pytest.param(4.0, id="k=4-default"),
])  # fmt: skip
def test_return_to_one_is_the_critically_damped_step_response(bandwidth):
    """From σ0 at rest without saturation: σ(t) = 1 - (1 - σ0) e^{-kt} (1 + kt + (kt)²/2), monotone, no overshoot."""
    T, sigma0 = 0.002, 0.4
    s = _scale_with_state((sigma0, 0.0, 0.0, 0.0), bandwidth=bandwidth)
    sig = []
    for _ in range(round(5.0 / T)):
        s.observe(0.0, T)
        sig.append(s.state[0])
    kt = bandwidth * T * np.arange(1, len(sig) + 1)
    closed = 1 - (1 - sigma0) * np.exp(-kt) * (1 + kt + kt**2 / 2)
    np.testing.assert_allclose(sig, closed, rtol=0, atol=STEP_RESPONSE_TOL)  # jerk held over 2 ms
    assert max(sig) <= 1.0 + 1e-9


def test_sigma_and_its_derivatives_are_continuous_across_periods():
    """Over a run of observations, each state is a constant-jerk extrapolation of the previous one."""
    rng = np.random.default_rng(1)
    s = PoleScale(min_scale=0.3, bandwidth=4.0, margin=0.9)
    s.reset(())
    T = 0.02
    for ratio in rng.choice([0.0, 0.5, 1.2, 3.0], size=300):
        before = s.state[:3].copy()
        s.observe(ratio, T)
        after = s.state[:3]
        j = (after[2] - before[2]) / T  # the only jerk consistent with σ''
        taylor = [before[0] + before[1] * T + before[2] * T**2 / 2 + j * T**3 / 6,
                  before[1] + before[2] * T + j * T**2 / 2]  # fmt: skip
        np.testing.assert_allclose(after[:2], taylor, rtol=1e-12, atol=1e-13)
        # the poles of the next period start from exactly that state
        for order in range(3):
            assert s.derivative(s.time, order) == after[order]


def test_derivative_is_the_taylor_polynomial_of_the_state():
    s = _scale_with_state((0.7, -0.2, 0.4, 1.5), t0=2.0)
    for tau in np.linspace(0.0, 0.05, 11):
        t = 2.0 + tau
        assert s.derivative(t, 0) == pytest.approx(0.7 - 0.2 * tau + 0.2 * tau**2 + 0.25 * tau**3, rel=1e-13)
        assert s.derivative(t, 1) == pytest.approx(-0.2 + 0.4 * tau + 0.75 * tau**2, rel=1e-12, abs=1e-15)
        assert s.derivative(t, 2) == pytest.approx(0.4 + 1.5 * tau, rel=1e-13)
        assert s.derivative(t, 3) == pytest.approx(1.5, rel=1e-13)
        assert s.derivative(t, 4) == 0.0
    assert np.shape(s.derivative(2.01, 0)) == ()


@pytest.mark.parametrize("batch", [(), (3,)], ids=["single", "batch3"])
def test_derivative_accepts_an_array_of_times(batch):
    s = PoleScale()
    s.reset(batch, 2.0)
    s.state[...] = [0.7, -0.2, 0.4, 1.5]
    out = s.derivative(np.array([2.0, 2.01, 2.02]), 1)
    assert out.shape == batch + (3,)
    np.testing.assert_allclose(out[..., 1], -0.2 + 0.4 * 0.01 + 0.75 * 0.01**2, rtol=1e-12)


def test_cli_gains_of_the_adaptive_builtin(capsys):
    from varipole.cli import main

    assert main(["gains", "paper-dynamic-limits-adaptive", "--at", "0", "10"]) == 0
    assert "alpha1" in capsys.readouterr().out


def test_saturation_lowers_sigma_and_its_absence_brings_it_back_towards_one():
    s = PoleScale(min_scale=0.2, bandwidth=4.0, margin=0.9)
    s.reset(())
    T = 0.02
    s.observe(1.5, T)
    assert s.state[0] < 1.0 and s.state[1] < 0.0 and s.state[2] < 0.0
    sig = [s.state[0]]
    for _ in range(10):
        s.observe(1.5, T)
        sig.append(s.state[0])
    assert np.all(np.diff(sig) < 0), sig
    # from a lowered factor at rest, no saturation: σ rises (over the first half second)
    s = _scale_with_state((0.4, 0.0, 0.0, 0.0))
    sig = []
    for _ in range(25):
        s.observe(0.0, T)
        sig.append(s.state[0])
    assert np.all(np.diff(sig) > 0) and s.state[1] > 0


def test_ratio_below_the_margin_keeps_sigma_at_one_exactly():
    s = PoleScale(margin=0.9)
    s.reset((3,))
    for _ in range(50):
        s.observe(np.array([0.0, 0.5, 0.9]), 0.02)
    np.testing.assert_array_equal(s.state[..., 0], 1.0)
    np.testing.assert_array_equal(s.state[..., 1:], 0.0)


def test_persistent_saturation_keeps_sigma_above_min_scale():
    s = PoleScale(min_scale=0.2, bandwidth=4.0, margin=0.9)
    s.reset(())
    sig = []
    for _ in range(200):
        s.observe(2.0, 0.02)
        sig.append(s.state[0])
    assert min(sig) >= 0.2 - RANGE_SLACK, min(sig)


def test_recovery_after_saturation_does_not_overshoot_one_by_more_than_a_few_percent():
    s = PoleScale(min_scale=0.2, bandwidth=4.0, margin=0.9)
    s.reset(())
    sig = []
    for ratio in [2.0] * 200 + [0.0] * 400:
        s.observe(ratio, 0.02)
        sig.append(s.state[0])
    assert max(sig) <= 1.0 + RANGE_SLACK, max(sig)


@pytest.mark.parametrize(("kwargs", "key", "rule"), [
    ({"min_scale": 0.0}, "min_scale", r"must be in \(0, 1\]"),
    ({"min_scale": 1.5}, "min_scale", r"must be in \(0, 1\]"),
    ({"min_scale": math.nan}, "min_scale", "must be finite"),
    ({"margin": 0.0}, "margin", r"must be in \(0, 1\]"),
    ({"margin": 1.01}, "margin", r"must be in \(0, 1\]"),
    ({"bandwidth": 0.0}, "bandwidth", "must be positive and finite"),
    ({"bandwidth": math.inf}, "bandwidth", "must be positive and finite"),
])  # fmt: skip
def test_pole_scale_rejects_bad_parameters(kwargs, key, rule):
    with pytest.raises(ScenarioError, match=rf"^`poles\.adaptive\.{key}`: {rule}"):
        PoleScale(**kwargs)


# --- LimitAwarePoles ---------------------------------------------------------------------------------------

SIGMA_STATE = (0.7, -0.2, 0.4, 1.5)  # σ, σ', σ'', σ''' at t0
T0 = 2.0


def _sympy_sigma():
    t = sp.Symbol("t", real=True)
    tau = t - T0
    s0, s1, s2, s3 = (sp.Rational(x).limit_denominator(1000) for x in SIGMA_STATE)
    return t, s0 + s1 * tau + s2 * tau**2 / 2 + s3 * tau**3 / 6


@pytest.mark.parametrize("order", [0, 1, 2, 3])
def test_limit_aware_poles_derivatives_match_sympy(order):
    poles = LimitAwarePoles(paper_poles(3), _scale_with_state(SIGMA_STATE, t0=T0))
    t, sigma = _sympy_sigma()
    a = 1 + t / 4
    nominal = [a * (-1 + sp.I), a * (-1 - sp.I), -2 - t / 4]
    for tk in np.linspace(T0, T0 + 0.04, 5):  # one time at a time
        expected = [complex(sp.diff(sigma * r, t, order).subs(t, tk)) for r in nominal]
        got = poles(tk, order)
        assert got.shape == (3,)
        np.testing.assert_allclose(got, expected, rtol=SYMPY_RTOL, atol=1e-14)
    assert poles.n == 3


def test_limit_aware_gains_of_the_paper_pair_are_the_closed_form():
    """ρ = b(-1 ± i), b = σ(t)(1 + t/4): α1 = 2b², α2 = 2b - b'/b."""
    scale = _scale_with_state(SIGMA_STATE, t0=T0)
    poles = LimitAwarePoles(paper_poles(2), scale)
    for tk in np.linspace(T0, T0 + 0.04, 5):
        alpha = gains(poles, tk)
        assert alpha.dtype == np.float64 and np.all(np.isfinite(alpha))
        a = 1 + tk / 4
        b = scale.derivative(tk, 0) * a
        db = scale.derivative(tk, 1) * a + scale.derivative(tk, 0) / 4
        np.testing.assert_allclose(alpha, [2 * b**2, 2 * b - db / b], rtol=GAINS_RTOL)


def test_limit_aware_gains_of_order_three_match_the_wronskian_of_closed_form_modes(oracle):
    """Modes exp(∫ρ): exp(-S) cos S, exp(-S) sin S with S = ∫σ(1 + t/4), and exp(∫σ(-2 - t/4))."""
    t = oracle.T
    tau = t - T0
    s0, s1, s2, s3 = (sp.Rational(x).limit_denominator(1000) for x in SIGMA_STATE)
    sigma = s0 + s1 * tau + s2 * tau**2 / 2 + s3 * tau**3 / 6
    S = sp.integrate(sigma * (1 + t / 4), t)
    modes = [sp.exp(-S) * sp.cos(S), sp.exp(-S) * sp.sin(S), sp.exp(sp.integrate(sigma * (-2 - t / 4), t))]
    times = np.linspace(T0, T0 + 0.04, 3)
    expected = oracle.closed_form_gains(modes, times)
    poles = LimitAwarePoles(paper_poles(3), _scale_with_state(SIGMA_STATE, t0=T0))
    got = np.array([gains(poles, tk) for tk in times])
    np.testing.assert_allclose(got, expected, rtol=GAINS_RTOL)


@pytest.mark.parametrize("seed", range(3))
def test_limit_aware_gains_stay_finite_and_real_for_factors_in_range(seed):
    rng = np.random.default_rng(seed)
    scale = PoleScale(min_scale=0.2)
    scale.reset((50,), 0.0)
    scale.state[..., 0] = rng.uniform(0.2, 1.0, 50)
    scale.state[..., 1] = rng.normal(scale=0.5, size=50)
    scale.state[..., 2] = rng.normal(scale=2.0, size=50)
    poles = LimitAwarePoles(paper_poles(3), scale)
    alpha = gains(poles, 5.0)
    assert alpha.shape == (50, 3) and alpha.dtype == np.float64
    assert np.all(np.isfinite(alpha))


# --- in scenarios ---------------------------------------------------------------------------------------------

def _adaptive_dict(limits, duration, **adaptive):
    d = copy.deepcopy(dict(builtin("paper-dynamic-limits-adaptive").source))
    d.update(duration=duration, limits=limits)
    d["poles"]["adaptive"] = {**d["poles"]["adaptive"], **adaptive}
    return d


def test_adaptive_poles_with_limits_that_never_bind_are_the_fixed_poles():
    loose = {"wheel_torque": 10.0, "wheel_speed": 100.0}
    adaptive = from_dict(_adaptive_dict(loose, 4.0))
    d = _adaptive_dict(loose, 4.0)
    del d["poles"]["adaptive"]
    fixed = from_dict(d)
    ra, rf = adaptive.simulate(), fixed.simulate()
    assert ra.info["peak_limit_ratio"] < 0.9  # below the margin throughout
    np.testing.assert_array_equal(ra.signals["pole_scale"], 1.0)
    np.testing.assert_array_equal(ra.y, rf.y)
    np.testing.assert_array_equal(ra.u, rf.u)


def test_adaptive_run_is_reproducible_and_the_scale_restarts_each_run():
    sc = from_dict(_adaptive_dict({"wheel_torque": 0.15, "wheel_speed": 8.0, "linear_acceleration": 0.5}, 3.0))
    a, b = sc.simulate(), sc.simulate()
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.signals["pole_scale"], b.signals["pole_scale"])
    assert a.signals["pole_scale"][0] == 1.0 and a.signals["pole_scale"].min() < 1.0


@pytest.fixture(scope="module")
def limits_pair():
    return {name: (builtin(name), builtin(name).simulate())
            for name in ("paper-dynamic-limits", "paper-dynamic-limits-adaptive")}  # fmt: skip


@pytest.mark.parametrize("name", ["paper-dynamic-limits", "paper-dynamic-limits-adaptive"])
def test_fixed_and_adaptive_poles_both_keep_the_commands_within_the_limits(limits_pair, name, record_property):
    sc, r = limits_pair[name]
    lim, g = sc.limits, sc.robot
    assert np.abs(r.u).max() <= lim.wheel_torque * (1 + 1e-12)
    v, om = r.y[:, 3], r.y[:, 4]
    wheels = np.maximum(np.abs(v + g.half_track * om), np.abs(v - g.half_track * om)) / g.wheel_radius
    assert wheels.max() <= lim.wheel_speed * (1 + 1e-3)  # predicted one period ahead on the exact model
    err = np.linalg.norm(r.y[:, :2] - sc.trajectory(r.t), axis=-1)
    assert err[r.t >= 10.0].max() < 1e-3  # tracking resumes once the limits let go
    assert 0 < r.info["saturated_fraction"] < 0.5
    record_property("saturated_fraction", float(r.info["saturated_fraction"]))
    record_property("peak_limit_ratio", float(r.info["peak_limit_ratio"]))
    print(f"{name}: saturated fraction {r.info['saturated_fraction']:.3f}, "
          f"peak command/limit {r.info['peak_limit_ratio']:.3f}")


def test_adaptive_scale_moves_and_stays_positive_in_the_builtin(limits_pair):
    sc, r = limits_pair["paper-dynamic-limits-adaptive"]
    sigma = r.signals["pole_scale"]
    assert sigma[0] == 1.0 and sigma.min() < 0.99  # it reacted to the limits
    assert sigma.min() >= sc.poles_x.scale.min_scale - RANGE_SLACK
    assert sigma.max() <= 1.0 + 2 * RANGE_SLACK
    assert abs(sigma[-1] - 1.0) < 1e-2  # and came back
    assert "pole_scale" not in limits_pair["paper-dynamic-limits"][1].signals


def test_adaptive_poles_survive_a_persistently_binding_limit():
    sc = from_dict(_adaptive_dict({"wheel_speed": 3.0}, 20.0))
    r = sc.simulate()
    assert r.signals["pole_scale"].min() >= 0.2 - RANGE_SLACK
