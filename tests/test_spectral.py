"""Tests of varipole.spectral: PD-spectral synthesis of time-varying gains.

Oracles, all independent of the code under test:

* METHOD §3's closed forms for n = 2 and n = 3 (written out here, with the
  derivatives of the PD-eigenvalues and of the V_k determinants taken by
  sympy);
* the defining property: ``y_k = exp(∫ ρ_k)`` solves the designed error
  equation, with ``y_k^(j)`` differentiated exactly by sympy;
* numerical integration of the error equation (scipy) against the analytic
  fundamental solutions;
* numpy.linalg for the small linear solver;
* the vectorised numpy path for the compiled one (numba), which must give
  the same numbers.
"""

from __future__ import annotations

import functools
import math
import subprocess
import sys

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from varipole import spectral
from varipole._errors import ScenarioError, SingularityError, VaripoleError
from varipole.poles import ConstantPoles, ExpressionPoles, PolynomialPoles, paper_poles
from varipole.spectral import (
    check_stability,
    gains,
    gains_from_spectrum,
    sd_eigenvalues,
    solve_small,
)

#: Agreement of gains with closed forms evaluated in floating point.
GAIN_RTOL = 1e-10
GAIN_ATOL = 1e-12
#: Imaginary part of a closed-form gain of a real or conjugate spectrum (rounding only).
IMAG_ATOL = 1e-11
#: Relative residual of the error equation (residual / sum of term magnitudes).
RESIDUAL_RTOL = 1e-10
#: Integration of the error equation against its analytic solution.
ODE_SOLVER_RTOL = 1e-12
ODE_SOLVER_ATOL = 1e-14
ODE_MATCH_ATOL = 1e-8
#: Central finite differences of the SD-eigenvalues.
FD_STEP = 1e-5
FD_RTOL = 1e-7
#: numpy.linalg comparisons.
LINALG_RTOL = 1e-10
#: Trapezoidal quadrature in check_stability, for the closed-form means.
MEAN_RTOL = 1e-6
#: Compiled against vectorised synthesis: both run the kernels of
#: varipole._synthesis, IEEE operations in the same order, so they agree
#: exactly today; four ulps of slack still accept a compiler that rounds one
#: operation differently, and reject anything that changes the arithmetic.
COMPILED_RTOL = 4 * np.finfo(float).eps

T = sp.Symbol("t", real=True)
TIMES = np.array([0.0, 0.35, 1.0, 1.7, 2.5])
SHORT_TIMES = np.array([0.0, 0.4, 0.9, 1.5])


# --------------------------------------------------------------------- helpers
def _spectrum(exprs, times, count=None):
    """``rho[i, k, j] = ρ_k^(j)(times[i])`` from sympy expressions, exactly differentiated."""
    n = len(exprs)
    count = n if count is None else count
    out = np.empty((len(times), n, count), dtype=complex)
    for k, e in enumerate(exprs):
        for j in range(count):
            f = sp.lambdify(T, sp.diff(e, T, j), "numpy")
            out[:, k, j] = np.broadcast_to(np.asarray(f(times), dtype=complex), times.shape)
    return out


def _lambdify(expr, times):
    f = sp.lambdify(T, expr, "numpy")
    return np.broadcast_to(np.asarray(f(times), dtype=complex), times.shape)


A_PAPER = 1 + T / 4
PAPER_PAIR = [-A_PAPER + A_PAPER * sp.I, -A_PAPER - A_PAPER * sp.I]
PAPER_TRIPLE = PAPER_PAIR + [-2 - T / 4]

# Spectra of order 2 and 3: real, complex-conjugate, polynomial and not.
ORDER2_SPECTRA = {
    "paper": PAPER_PAIR,
    "real_linear": [-1 - T, -4 + sp.Rational(1, 2) * T],
    "real_nonpolynomial": [-2 - sp.sin(T), -sp.Rational(1, 2) - sp.exp(-T)],
    "conjugate_nonpolynomial": [
        -(1 + T**2 / 2) + (2 + sp.sin(T)) * sp.I,
        -(1 + T**2 / 2) - (2 + sp.sin(T)) * sp.I,
    ],
}
ORDER3_SPECTRA = {
    "paper": PAPER_TRIPLE,
    "real": [-1 - T / 2, -3 + T / 5, -5 - T**2 / 10],
    "conjugate_nonpolynomial": [
        -(2 + sp.sin(T)) + (1 + sp.cos(T) / 2) * sp.I,
        -(2 + sp.sin(T)) - (1 + sp.cos(T) / 2) * sp.I,
        -1 - sp.exp(-T),
    ],
}


# ------------------------------------------------------- closed forms, n = 2
def _order2_closed_form(exprs, times):
    r = _spectrum(exprs, times, 2)
    r1, r2, d1, d2 = r[:, 0, 0], r[:, 1, 0], r[:, 0, 1], r[:, 1, 1]
    alpha1 = r1 * r2 + (r1 * d2 - r2 * d1) / (r2 - r1)
    alpha2 = -r1 - r2 - (d2 - d1) / (r2 - r1)
    return np.stack([alpha1, alpha2], axis=-1)


@pytest.mark.parametrize("name", sorted(ORDER2_SPECTRA))
def test_order2_gains_match_closed_form(name):
    exprs = ORDER2_SPECTRA[name]
    expected = _order2_closed_form(exprs, SHORT_TIMES)
    assert np.max(np.abs(expected.imag)) < IMAG_ATOL  # real spectra or conjugate pairs
    got = gains_from_spectrum(_spectrum(exprs, SHORT_TIMES))
    np.testing.assert_allclose(got, expected.real, rtol=GAIN_RTOL, atol=GAIN_ATOL)


def test_paper_kinematic_worked_check():
    t = np.linspace(0.0, 20.0, 41)
    a = 1 + t / 4
    expected = np.stack([2 * a**2, 2 * a - 0.25 / a], axis=-1)
    np.testing.assert_allclose(gains(paper_poles(2), t), expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


def test_paper_kinematic_worked_check_from_raw_spectrum():
    a = 1 + TIMES / 4
    expected = np.stack([2 * a**2, 2 * a - 0.25 / a], axis=-1)
    got = gains_from_spectrum(_spectrum(PAPER_PAIR, TIMES))
    np.testing.assert_allclose(got, expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


# ------------------------------------------------------- closed forms, n = 3
def _order3_lambdas(exprs):
    r1, r2, r3 = exprs
    V2 = r2 - r1
    V3 = sp.Matrix(
        [[1, 1, 1], [r1, r2, r3], [r1**2 + sp.diff(r1, T), r2**2 + sp.diff(r2, T), r3**2 + sp.diff(r3, T)]]
    ).det()
    lam1 = r1
    lam2 = r2 + sp.diff(V2, T) / V2
    lam3 = r3 + sp.diff(V3, T) / V3 - sp.diff(V2, T) / V2
    return lam1, lam2, lam3


def _order3_closed_form(exprs, times):
    l1, l2, l3 = _order3_lambdas(exprs)
    d = lambda e, k=1: sp.diff(e, T, k)  # noqa: E731
    alpha1 = -l3 * l2 * l1 + l3 * d(l1) + d(l2) * l1 + l2 * d(l1) - d(l1, 2)
    alpha2 = l3 * l2 + l3 * l1 + l2 * l1 - d(l2) - 2 * d(l1)
    alpha3 = -l3 - l2 - l1
    return np.stack([_lambdify(a, times) for a in (alpha1, alpha2, alpha3)], axis=-1)


@pytest.mark.parametrize("name", sorted(ORDER3_SPECTRA))
def test_order3_gains_match_closed_form(name):
    exprs = ORDER3_SPECTRA[name]
    expected = _order3_closed_form(exprs, SHORT_TIMES)
    got = gains_from_spectrum(_spectrum(exprs, SHORT_TIMES))
    np.testing.assert_allclose(got, expected.real, rtol=GAIN_RTOL, atol=GAIN_ATOL)


def test_paper_dynamic_gains_match_closed_form():
    t = np.linspace(0.0, 20.0, 21)
    expected = _order3_closed_form(PAPER_TRIPLE, t).real
    np.testing.assert_allclose(gains(paper_poles(3), t), expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


# --------------------------------------------------- ODE residual, n = 1 .. 6
_P1 = [
    (-1 + 2 * sp.I) + (-sp.Rational(3, 10) + sp.I / 10) * T + T**2 / 20,
    (-1 - 2 * sp.I) + (-sp.Rational(3, 10) - sp.I / 10) * T + T**2 / 20,
]
_P2 = [(-2 + sp.I / 2) - T / 5, (-2 - sp.I / 2) - T / 5]
_P3 = [(-sp.Rational(1, 2) + 3 * sp.I) + T / 10, (-sp.Rational(1, 2) - 3 * sp.I) + T / 10]
_R1 = [-sp.Rational(3, 2) - T / 4]
_R2 = [-4 + T**2 / 10]
RESIDUAL_SPECTRA = {
    "n1_real": _R1,
    "n2_pair": _P1,
    "n2_real": _R1 + _R2,
    "n3_pair_real": _P1 + _R1,
    "n4_two_pairs": _P1 + _P2,
    "n4_real": [-1 - T / 4, -2 + T**2 / 10, -3 - T / 2, -sp.Rational(9, 2) + 3 * T / 10],
    "n5_two_pairs_real": _P1 + _P2 + _R1,
    "n6_three_pairs": _P1 + _P2 + _P3,
    "n6_mixed": _P1 + _P3 + _R1 + _R2,
}


@functools.lru_cache(maxsize=None)
def _solution_derivatives(rho, count):
    """``t -> [y^(0)(t) … y^(count-1)(t)]`` (stacked last) for ``y = exp(∫_0^t ρ)``, by sympy."""
    y = sp.exp(sp.integrate(rho, (T, 0, T)))
    derivs = [y]
    for _ in range(count - 1):
        derivs.append(sp.diff(derivs[-1], T))
    funcs = [sp.lambdify(T, d, "numpy") for d in derivs]
    return lambda times: np.stack(
        [np.broadcast_to(np.asarray(f(times), dtype=complex), times.shape) for f in funcs], axis=-1)


@pytest.mark.parametrize("name", sorted(RESIDUAL_SPECTRA))
def test_fundamental_solutions_satisfy_error_equation(name):
    exprs = RESIDUAL_SPECTRA[name]
    n = len(exprs)
    alpha = gains_from_spectrum(_spectrum(exprs, TIMES[:4]))  # (time, n)
    assert alpha.shape == (4, n)
    # derivs[i, k, j] = y_k^(j)(t_i), one fundamental solution per PD-eigenvalue
    derivs = np.stack([_solution_derivatives(rho, n + 1)(TIMES[:4]) for rho in exprs], axis=1)
    terms = alpha[:, None, :] * derivs[..., :n]
    residual = derivs[..., n] + terms.sum(axis=-1)
    size = np.abs(derivs[..., n]) + np.abs(terms).sum(axis=-1)
    np.testing.assert_array_less(np.abs(residual) / size, RESIDUAL_RTOL)


@pytest.mark.parametrize("name", sorted(RESIDUAL_SPECTRA))
def test_gains_are_real_float(name):
    alpha = gains_from_spectrum(_spectrum(RESIDUAL_SPECTRA[name], TIMES[:2]))
    assert alpha.dtype == np.float64


# ---------------------------------------------------- integration oracle
def _integrate_error_equation(schedule, y0, t_eval):
    n = schedule.n

    def rhs(t, y):
        alpha = gains(schedule, t)
        return np.concatenate([y[1:], [-np.dot(alpha, y)]])

    sol = solve_ivp(rhs, (t_eval[0], t_eval[-1]), y0, t_eval=t_eval, method="DOP853",
                    rtol=ODE_SOLVER_RTOL, atol=ODE_SOLVER_ATOL)
    assert sol.success and sol.y.shape == (n, len(t_eval))
    return sol.y


def _paper_fundamental(order, coeffs):
    s = T + T**2 / 8
    basis = [sp.exp(-s) * sp.cos(s), sp.exp(-s) * sp.sin(s)]
    if order == 3:
        basis.append(sp.exp(-2 * T - T**2 / 8))
    return sum(c * b for c, b in zip(coeffs, basis))


@pytest.mark.parametrize(
    "order, coeffs",
    [(2, (0.7, -0.4)), (2, (0.0, 1.0)), (3, (0.7, -0.4, 0.25)), (3, (-1.0, 0.5, 2.0))],
)
def test_integrated_error_matches_paper_fundamental_solutions(order, coeffs):
    y = _paper_fundamental(order, coeffs)
    y0 = [float(sp.diff(y, T, j).subs(T, 0)) for j in range(order)]
    t_eval = np.linspace(0.0, 6.0, 31)
    got = _integrate_error_equation(paper_poles(order), y0, t_eval)
    expected = np.stack([_lambdify(sp.diff(y, T, j), t_eval).real for j in range(order)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=ODE_MATCH_ATOL)


def test_integrated_error_matches_fundamental_solutions_order4():
    # four real, slowly varying, well separated PD-eigenvalues
    exprs = [-1 - T / 10, -2 - T / 10, -3 + T / 20, -4 - T / 5]
    schedule = PolynomialPoles([[-1, -0.1], [-2, -0.1], [-3, 0.05], [-4, -0.2]])
    coeffs = (1.0, -2.0, 0.5, 1.5)
    y = sum(c * sp.exp(sp.integrate(r, (T, 0, T))) for c, r in zip(coeffs, exprs))
    y0 = [float(sp.diff(y, T, j).subs(T, 0)) for j in range(4)]
    t_eval = np.linspace(0.0, 4.0, 11)
    got = _integrate_error_equation(schedule, y0, t_eval)
    expected = np.stack([_lambdify(sp.diff(y, T, j), t_eval).real for j in range(4)])
    np.testing.assert_allclose(got, expected, rtol=0, atol=ODE_MATCH_ATOL)


# -------------------------------------------------------- SD-eigenvalues
@pytest.mark.parametrize("name", sorted(ORDER2_SPECTRA))
def test_sd_eigenvalues_order2_closed_form(name):
    r = _spectrum(ORDER2_SPECTRA[name], SHORT_TIMES)
    r1, r2, d1, d2 = r[:, 0, 0], r[:, 1, 0], r[:, 0, 1], r[:, 1, 1]
    expected = np.stack([r1, r2 + (d2 - d1) / (r2 - r1)], axis=-1)
    np.testing.assert_allclose(sd_eigenvalues(r), expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


@pytest.mark.parametrize("name", sorted(ORDER3_SPECTRA))
def test_sd_eigenvalues_order3_closed_form(name):
    exprs = ORDER3_SPECTRA[name]
    expected = np.stack([_lambdify(l, SHORT_TIMES) for l in _order3_lambdas(exprs)], axis=-1)
    got = sd_eigenvalues(_spectrum(exprs, SHORT_TIMES))
    np.testing.assert_allclose(got, expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


@pytest.mark.parametrize("name", sorted(ORDER2_SPECTRA))
def test_sd_factorisation_reproduces_gains_order2(name):
    r = _spectrum(ORDER2_SPECTRA[name], SHORT_TIMES)
    lam = sd_eigenvalues(r)
    l1, l2, dl1 = lam[:, 0], lam[:, 1], r[:, 0, 1]  # λ1 = ρ1, so λ1' = ρ1'
    expected = np.stack([l2 * l1 - dl1, -l1 - l2], axis=-1)
    np.testing.assert_allclose(gains_from_spectrum(r), expected.real, rtol=GAIN_RTOL, atol=GAIN_ATOL)


@pytest.mark.parametrize("name", sorted(ORDER3_SPECTRA))
def test_sd_factorisation_reproduces_gains_order3(name):
    exprs = ORDER3_SPECTRA[name]
    t = SHORT_TIMES[1:]  # central differences
    lam = sd_eigenvalues(_spectrum(exprs, t))
    dlam = (sd_eigenvalues(_spectrum(exprs, t + FD_STEP))
            - sd_eigenvalues(_spectrum(exprs, t - FD_STEP))) / (2 * FD_STEP)
    r = _spectrum(exprs, t, 3)
    l1, l2, l3 = lam[:, 0], lam[:, 1], lam[:, 2]
    dl1, ddl1, dl2 = r[:, 0, 1], r[:, 0, 2], dlam[:, 1]
    expected = np.stack([
        -l3 * l2 * l1 + l3 * dl1 + dl2 * l1 + l2 * dl1 - ddl1,
        l3 * l2 + l3 * l1 + l2 * l1 - dl2 - 2 * dl1,
        -l3 - l2 - l1,
    ], axis=-1)
    np.testing.assert_allclose(gains_from_spectrum(r), expected.real, rtol=FD_RTOL, atol=FD_RTOL)


def test_sd_eigenvalues_of_constant_spectrum_are_the_poles():
    poles = np.array([-1.0, -2.5 + 1j, -2.5 - 1j, -4.0])
    rho = ConstantPoles(poles).derivatives(0.3, 4)
    np.testing.assert_allclose(sd_eigenvalues(rho), poles, rtol=GAIN_RTOL)


# --------------------------------------------------------- constant poles
@pytest.mark.parametrize(
    "poles",
    [[-3.0], [-1.0, -2.0], [-1 + 2j, -1 - 2j], [-1.0, -2.0, -3.0], [-1 + 1j, -1 - 1j, -0.5, -2.0],
     [-1.0, -1.5, -2.0, -2.5 + 0.5j, -2.5 - 0.5j], [-1.0, -1.4, -1.8, -2.2, -2.6, -3.0]],
)
def test_constant_poles_give_characteristic_polynomial(poles):
    # time-invariant case: y^(n) + Σ α_j y^(j-1) has characteristic polynomial Π (s - ρ_k)
    expected = np.poly(poles)[::-1][:-1].real  # coefficients of s^0 .. s^(n-1)
    np.testing.assert_allclose(gains(ConstantPoles(poles), 1.0), expected, rtol=GAIN_RTOL, atol=GAIN_ATOL)


@pytest.mark.parametrize("poles", [[-2.0, -4.0, -6.0, -8.0, -10.0, -12.0],
                                   [-5.0, -10.0, -15.0, -20.0, -25.0]])
def test_well_separated_fast_constant_poles_are_not_singular(poles):
    expected = np.poly(poles)[::-1][:-1]
    np.testing.assert_allclose(gains(ConstantPoles(poles), 0.0), expected, rtol=1e-9)


# ------------------------------------------------------------------ errors
def test_repeated_poles_raise_singularity_naming_time():
    schedule = PolynomialPoles([[-1.0, -1.0], [-3.0, 1.0]])  # equal (-2) at t = 1
    with pytest.raises(SingularityError, match=r"repeated.* at t = 1 s") as info:
        gains(schedule, np.linspace(0.0, 2.0, 5))
    assert info.value.time == 1.0


def test_repeated_poles_error_names_first_singular_time():
    schedule = ConstantPoles([-1.0, -1.0])
    with pytest.raises(SingularityError, match=r"at t = 0\.5 s") as info:
        gains(schedule, np.array([[2.0, 0.5], [1.5, 3.0]]))
    assert info.value.time == 0.5


def test_repeated_poles_error_names_field():
    with pytest.raises(SingularityError, match=r"`poles\.y`"):
        gains(ConstantPoles([-2.0, -2.0]), 0.0, field="poles.y")


def test_repeated_poles_without_times_have_no_time():
    rho = ConstantPoles([-2.0, -2.0]).derivatives(np.zeros(3), 2)
    with pytest.raises(SingularityError, match=r"repeated") as info:
        gains_from_spectrum(rho)
    assert info.value.time is None
    assert " at t = " not in str(info.value)


def test_non_conjugate_spectrum_raises_scenario_error_naming_field():
    schedule = PolynomialPoles([[-1 + 1j, 0.0], [-3.0, 1.0]])
    with pytest.raises(ScenarioError, match=r"`poles\.x`.*conjugate") as info:
        gains(schedule, np.linspace(0.0, 1.0, 3), field="poles.x")
    assert info.value.field == "poles.x"


def test_non_conjugate_spectrum_error_names_time():
    # conjugate at t < 1, not afterwards: ρ = -1 ± i + (0, 0.5 i) t
    schedule = PolynomialPoles([[-1 + 1j, 0.0], [-1 - 1j, 0.5j]])
    with pytest.raises(ScenarioError, match=r"at t = 0 s"):
        gains(schedule, np.array([0.0, 1.0]), field="poles.x")


@pytest.mark.parametrize("shape", [(), (3,), (2, 3), (4, 2, 3), (3, 2)])
def test_bad_spectrum_shape_raises_value_error(shape):
    with pytest.raises(ValueError, match=r"`rho`: must have shape \(\.\.\., n, n\)"):
        gains_from_spectrum(np.ones(shape))


# ---------------------------------------------------------- shapes, dtypes
@pytest.mark.parametrize("tshape", [(), (5,), (2, 3)])
@pytest.mark.parametrize("order", [2, 3])
def test_gains_shape_and_dtype(tshape, order):
    t = np.full(tshape, 1.25)
    alpha = gains(paper_poles(order), t)
    assert alpha.shape == tshape + (order,)
    assert alpha.dtype == np.float64
    np.testing.assert_allclose(alpha, np.broadcast_to(gains(paper_poles(order), 1.25), alpha.shape),
                               rtol=GAIN_RTOL)


@pytest.mark.parametrize("tshape", [(), (5,), (2, 3)])
def test_sd_eigenvalues_shape(tshape):
    rho = paper_poles(3).derivatives(np.full(tshape, 0.5), 3)
    lam = sd_eigenvalues(rho)
    assert lam.shape == tshape + (3,)
    assert lam.dtype == np.complex128


# --------------------------------------------------------------- solve_small
def _well_conditioned(rng, batch, n, dtype):
    M = rng.standard_normal(batch + (n, n)) + n * np.eye(n)
    b = rng.standard_normal(batch + (n,))
    if dtype is complex:
        M = M + 1j * rng.standard_normal(batch + (n, n))
        b = b + 1j * rng.standard_normal(batch + (n,))
    return M, b


@pytest.mark.parametrize("dtype", [float, complex])
@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_solve_small_matches_numpy(n, batch, dtype):
    rng = np.random.default_rng(100 * n + len(batch))
    M, b = _well_conditioned(rng, batch, n, dtype)
    x, det = solve_small(M, b)
    assert x.shape == batch + (n,) and det.shape == batch
    np.testing.assert_allclose(x, np.linalg.solve(M, b[..., None])[..., 0], rtol=LINALG_RTOL, atol=LINALG_RTOL)
    np.testing.assert_allclose(det, np.linalg.det(M), rtol=LINALG_RTOL)


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6])
def test_solve_small_needs_pivoting(n):
    # zero leading entry: elimination without row exchange would divide by zero
    rng = np.random.default_rng(n)
    M = rng.standard_normal((n, n))
    M[0, 0] = 0.0
    b = rng.standard_normal(n)
    x, det = solve_small(M, b)
    np.testing.assert_allclose(M @ x, b, rtol=LINALG_RTOL, atol=LINALG_RTOL)
    np.testing.assert_allclose(det, np.linalg.det(M), rtol=LINALG_RTOL)


def test_solve_small_singular_gives_zero_det_and_non_finite_solution():
    M = np.array([[1.0, 2.0], [2.0, 4.0]])
    x, det = solve_small(M, np.array([1.0, 0.0]))
    assert det == 0.0
    assert not np.all(np.isfinite(x))


def test_solve_small_does_not_modify_inputs():
    rng = np.random.default_rng(7)
    M, b = _well_conditioned(rng, (3,), 4, float)
    M0, b0 = M.copy(), b.copy()
    solve_small(M, b)
    np.testing.assert_array_equal(M, M0)
    np.testing.assert_array_equal(b, b0)


# ------------------------------------------------------ compiled synthesis
@pytest.fixture(params=["c", pytest.param("numba", marks=pytest.mark.slow)])  # numba: compiles per order
def jit(request, monkeypatch):
    """A compiled synthesis (the C extension's, or numba's with C switched off), and a spy on the loops handed out."""
    from varipole import _backends, _cbackend

    if request.param == "c":
        if _cbackend.load() is None:
            pytest.skip("the C extension was not built")
    else:
        pytest.importorskip("numba")
        from varipole import _jit  # noqa: F401 (registers numba)

        monkeypatch.setattr(_backends, "_OFF", _backends._OFF | {"c"})
    runner = spectral._runner
    orders: list[int] = []
    monkeypatch.setattr(spectral, "_runner", lambda n: orders.append(n) or runner(n))
    return orders


def _on_both_paths(monkeypatch, fn):
    """``fn()`` on the vectorised path, then on the compiled one (``jit`` must be loaded)."""
    monkeypatch.setattr(spectral, "COMPILED_FROM", sys.maxsize)
    vectorised = fn()
    monkeypatch.setattr(spectral, "COMPILED_FROM", 1)
    return vectorised, fn()


def _error(fn):
    with pytest.raises(VaripoleError) as info:
        fn()
    return info.value


def _random_spectrum(seed, batch, n, pairs):
    """``batch + (n, n)`` PD-spectra: ``pairs`` complex-conjugate pairs, the rest real; distinct."""
    rng = np.random.default_rng(seed)
    rho = rng.normal(scale=0.3, size=batch + (n, n)) + 0j
    rho[..., 0] = -np.arange(1.0, n + 1) - rng.uniform(0.0, 0.5, batch + (n,))
    for k in range(0, 2 * pairs, 2):
        rho[..., k, :] += 1j * rng.normal(scale=0.3, size=batch + (n,))
        rho[..., k, 0] = rho[..., k, 0].real + 1j * rng.uniform(0.5, 2.0, batch)
        rho[..., k + 1, :] = rho[..., k, :].conj()
    return rho


@pytest.mark.parametrize("batch", [(), (7,), (3, 5)])
@pytest.mark.parametrize("n, pairs", [(1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (4, 2), (5, 1), (6, 0), (6, 3)])
def test_compiled_synthesis_matches_vectorised(monkeypatch, jit, n, pairs, batch):
    rho = _random_spectrum(10 * n + pairs, batch, n, pairs)
    vectorised, compiled = _on_both_paths(monkeypatch, lambda: gains_from_spectrum(rho))
    assert jit == [n]
    assert compiled.shape == vectorised.shape == batch + (n,)
    assert compiled.dtype == np.float64 and compiled.flags.c_contiguous
    np.testing.assert_allclose(compiled, vectorised, rtol=COMPILED_RTOL, atol=0)


@pytest.mark.parametrize("count", [4097, 40001])
@pytest.mark.parametrize("order", [2, 3])
def test_compiled_gains_of_the_paper_runs_are_bitwise_those_of_numpy(monkeypatch, jit, order, count):
    t = np.linspace(0.0, 20.0, count)  # a chunk of stage times, and a 20 s run at 1 ms
    vectorised, compiled = _on_both_paths(monkeypatch, lambda: gains(paper_poles(order), t))
    assert jit == [order]
    np.testing.assert_array_equal(compiled, vectorised)


@pytest.mark.parametrize("t", [np.linspace(0.0, 2.0, 5), np.linspace(0.0, 2.0, 4097),
                               np.linspace(2.0, 0.0, 4097).reshape(17, 241)])
def test_compiled_synthesis_names_the_same_singular_time(monkeypatch, jit, t):
    schedule = PolynomialPoles([[-1.0, -1.0], [-3.0, 1.0]])  # equal (-2) at t = 1
    errors = _on_both_paths(monkeypatch, lambda: _error(lambda: gains(schedule, t, field="poles.y")))
    assert jit == [2]
    assert all(type(e) is SingularityError and e.time == 1.0 for e in errors)
    assert str(errors[0]) == str(errors[1])


def test_compiled_synthesis_raises_the_same_complex_gains_error(monkeypatch, jit):
    schedule = PolynomialPoles([[-1 + 1j, 0.0, 0.0], [-1 - 1j, 0.0, 0.0], [-2.0, 0.0, 0.1j]])  # ρ3 without a twin
    t = np.linspace(1.0, 0.02, 50)  # the first time is the earliest, not the first row
    errors = _on_both_paths(monkeypatch, lambda: _error(lambda: gains(schedule, t, field="poles.x")))
    assert jit == [3]
    assert all(type(e) is ScenarioError and e.field == "poles.x" for e in errors)
    assert "at t = 0.02 s" in str(errors[0])
    assert str(errors[0]) == str(errors[1])


def test_compiled_synthesis_reports_singular_before_complex(monkeypatch, jit):
    rho = np.stack([ConstantPoles([-1 + 1j, -1 + 2j]).derivatives(0.0, 2),  # complex gains
                    ConstantPoles([-2.0, -2.0]).derivatives(0.0, 2)])  # singular, later
    errors = _on_both_paths(monkeypatch, lambda: _error(lambda: gains_from_spectrum(rho, t=[0.0, 1.0])))
    assert all(type(e) is SingularityError and e.time == 1.0 for e in errors)


@pytest.mark.parametrize("value", [math.nan, math.inf, complex(math.inf, math.inf)])
def test_compiled_synthesis_treats_non_finite_poles_as_singular(monkeypatch, jit, value):
    rho = paper_poles(3).derivatives(np.linspace(0.0, 1.0, 64), 3)
    rho[40, 2, 0] = value
    errors = _on_both_paths(monkeypatch, lambda: _error(lambda: gains_from_spectrum(rho, t=np.arange(64.0))))
    assert all(type(e) is SingularityError and e.time == 40.0 for e in errors)


def test_compiled_synthesis_passes_non_finite_derivatives_through(monkeypatch, jit):
    # for n = 2 the matrix holds no derivative: an infinite ρ' gives NaN gains, not an error
    rho = paper_poles(2).derivatives(np.linspace(0.0, 1.0, 64), 2)
    rho[40, 1, 1] = math.inf
    vectorised, compiled = _on_both_paths(monkeypatch, lambda: gains_from_spectrum(rho))
    np.testing.assert_array_equal(compiled, vectorised)
    assert np.all(np.isnan(compiled[40])) and np.all(np.isfinite(np.delete(compiled, 40, axis=0)))


def test_compiled_synthesis_waits_for_the_threshold(monkeypatch, jit):
    monkeypatch.setattr(spectral, "COMPILED_FROM", 10)
    gains(paper_poles(2), np.linspace(0.0, 1.0, 9))
    assert jit == []
    gains(paper_poles(2), np.linspace(0.0, 1.0, 10).reshape(2, 5))  # counts time points, not rows
    assert jit == [2]


def test_compiled_synthesis_only_with_a_compiled_backend(jit):
    from varipole import _backends

    with _backends.disabled("numba"), _backends.disabled("c"):  # no extension built, numba not loaded yet
        gains(paper_poles(3), np.linspace(0.0, 20.0, 40001))
    assert jit == []
    gains(paper_poles(3), np.linspace(0.0, 20.0, 40001))
    assert jit == [3]


def test_gains_do_not_import_numba():
    code = ("import sys, numpy as np; from varipole.spectral import gains; from varipole.poles import paper_poles; "
            "gains(paper_poles(2), np.linspace(0.0, 20.0, 40001)); "
            "assert not {'numba', 'varipole._jit'} & set(sys.modules), sorted(sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


# ------------------------------------------------------------ check_stability
@pytest.mark.parametrize("order, separation", [(2, 2.0), (3, math.sqrt(2.0))])
def test_paper_poles_are_stable(order, separation):
    report = check_stability(paper_poles(order), 0.0, 20.0)
    assert report.stable
    assert report.polynomial_order and report.negative_mean and report.distinct
    # min |ρ_k - ρ_l| at t = 0: |2a i| = 2 for the pair, |-1 ± a i| = sqrt(2) to ρ3
    assert report.min_separation == pytest.approx(separation, rel=MEAN_RTOL)
    assert report.verdict().startswith("stable on [0, 20] s")


@pytest.mark.parametrize("t0, t1", [(0.0, 20.0), (2.0, 10.0)])
def test_paper_poles_extended_means_closed_form(t0, t1):
    report = check_stability(paper_poles(3), t0, t1)
    # mean of -(1 + t/4) over [t0, t1] is -(1 + (t0 + t1)/8); of -2 - t/4, -(2 + (t0 + t1)/8)
    c = (t0 + t1) / 8
    np.testing.assert_allclose(report.extended_mean, [-(1 + c), -(1 + c), -(2 + c)], rtol=MEAN_RTOL)


def test_paper_poles_worst_window_is_the_first():
    report = check_stability(paper_poles(3), 0.0, 20.0, window=4.0)
    # Re ρ decreases, so the largest window mean is on [0, 4]: -(1 + 4/8), -(2 + 4/8)
    np.testing.assert_allclose(report.worst_window_mean, [-1.5, -1.5, -2.5], rtol=MEAN_RTOL)
    assert report.window == 4.0


def test_paper_poles_growth_at_most_linear():
    report = check_stability(paper_poles(3), 0.0, 20.0)
    assert np.all(report.growth_exponent > 0.0)
    assert np.all(report.growth_exponent <= 1.0)


def test_constant_poles_have_zero_growth():
    report = check_stability(ConstantPoles([-1.0, -2.0]), 0.0, 10.0)
    np.testing.assert_allclose(report.growth_exponent, 0.0, atol=1e-12)


def test_positive_mean_fails_condition_ii():
    report = check_stability(PolynomialPoles([[0.1, 0.0]]), 0.0, 20.0)
    assert not report.negative_mean
    assert report.polynomial_order
    assert not report.stable
    np.testing.assert_allclose(report.extended_mean, [0.1], rtol=MEAN_RTOL)


def test_negative_mean_but_positive_window_fails_condition_ii():
    # Re ρ = 1 - t/2 on [0, 20]: overall mean -4 < 0, but positive on the first window
    report = check_stability(PolynomialPoles([[1.0, -0.5]]), 0.0, 20.0, window=2.0)
    assert report.extended_mean[0] == pytest.approx(-4.0, rel=MEAN_RTOL)
    assert report.worst_window_mean[0] == pytest.approx(0.5, rel=MEAN_RTOL)
    assert not report.negative_mean


def test_exponential_pole_fails_condition_i():
    report = check_stability(ExpressionPoles(["-exp(t)"]), 0.0, 20.0)
    assert report.growth_exponent[0] > report.max_growth
    assert not report.polynomial_order
    assert not report.stable
    # the mean itself is still negative: -(e^20 - 1)/20
    assert report.extended_mean[0] == pytest.approx(-(math.exp(20.0) - 1) / 20, rel=1e-4)


def test_repeated_constant_poles_are_not_distinct():
    report = check_stability(ConstantPoles([-1.0, -1.0]), 0.0, 20.0)
    assert report.min_separation == 0.0
    assert not report.distinct
    assert not report.stable


def test_crossing_poles_are_not_distinct():
    report = check_stability(PolynomialPoles([[-1.0, -1.0], [-3.0, 1.0]]), 0.0, 2.0)
    assert report.min_separation < 1e-12
    assert not report.distinct


def test_single_pole_is_distinct():
    report = check_stability(ConstantPoles([-1.0]), 0.0, 5.0)
    assert report.min_separation == math.inf
    assert report.distinct


def test_verdict_reports_the_numbers():
    report = check_stability(ExpressionPoles(["-exp(t)"]), 0.0, 20.0)
    text = report.verdict()
    assert text.startswith("NOT shown stable on [0, 20] s")
    assert f"{report.growth_exponent[0]:.3g}" in text
    assert f"{report.extended_mean[0]:.3g}" in text
    assert f"{report.worst_window_mean[0]:.3g}" in text
    assert "(≤ 8: no)" in text


def test_verdict_reports_separation_and_window():
    report = check_stability(paper_poles(2), 0.0, 20.0, window=5.0)
    text = report.verdict()
    assert "worst 5 s window" in text
    assert f"min |ρ_k - ρ_l| {report.min_separation:.3g}" in text
    assert "(< 0: yes)" in text


@pytest.mark.parametrize("t0, t1", [(1.0, 1.0), (2.0, 1.0), (0.0, math.inf), (math.nan, 1.0), (-math.inf, 0.0)])
def test_bad_horizon_raises(t0, t1):
    with pytest.raises(ScenarioError, match=r"`horizon`: must satisfy t0 < t1") as info:
        check_stability(paper_poles(2), t0, t1)
    assert info.value.field == "horizon"


@pytest.mark.parametrize("window", [0.0, -1.0, 20.5, math.nan])
def test_bad_window_raises(window):
    with pytest.raises(ScenarioError, match=r"`window`: must be in \(0, 20\]") as info:
        check_stability(paper_poles(2), 0.0, 20.0, window=window)
    assert info.value.field == "window"


def test_default_window_is_a_quarter_of_the_horizon():
    assert check_stability(paper_poles(2), 2.0, 10.0).window == 2.0


def test_report_arrays_have_one_entry_per_pole():
    report = check_stability(paper_poles(3), 0.0, 20.0)
    assert report.growth_exponent.shape == (3,)
    assert report.extended_mean.shape == (3,)
    assert report.worst_window_mean.shape == (3,)


def test_verdict_names_the_horizon():
    report = check_stability(paper_poles(2), 0.5, 7.5)
    assert "on [0.5, 7.5] s" in report.verdict()
