"""Tests of varipole.poles: pole schedules and their derivatives.

Oracles: closed forms written here (the paper's poles), numpy's own
polynomial derivative (``numpy.polynomial.polynomial.polyder``), sympy for
expression schedules, and central finite differences of the schedule's own
values (complex).
"""

from __future__ import annotations

import numpy as np
import numpy.polynomial.polynomial as npoly
import pytest
import sympy as sp

from varipole._errors import ExpressionError, ScenarioError
from varipole.poles import ConstantPoles, ExpressionPoles, PolynomialPoles, paper_poles

#: Exact arithmetic on small polynomials, up to rounding.
EXACT_RTOL = 1e-13
EXACT_ATOL = 1e-13
#: Central differences of step FD_STEP (error O(h^2) times the third derivative).
FD_STEP = 1e-5
FD_RTOL = 1e-7
FD_ATOL = 1e-8

TIMES = np.array([-1.5, 0.0, 0.4, 2.0, 7.5])

POLY_COEFFS = np.array([
    [-1 + 2j, 0.3 - 0.1j, 0.05 + 0.02j, -0.01j],
    [-1 - 2j, 0.3 + 0.1j, 0.05 - 0.02j, 0.01j],
    [-3.0, 0.5, 0.0, 0.002],
])

EXPRESSION_TEXTS = [
    "-(2 + sin(t)) + (1 + cos(t)/2)*I",
    "-(2 + sin(t)) - (1 + cos(t)/2)*I",
    "-1 - exp(-t)*sqrt(1 + t**2)",
]
EXPRESSION_SYMPY = [
    "-(2 + sin(t)) + (1 + cos(t)/2)*I",
    "-(2 + sin(t)) - (1 + cos(t)/2)*I",
    "-1 - sqrt(t**2 + 1)/exp(t)",
]

SCHEDULES = {
    "polynomial": lambda: PolynomialPoles(POLY_COEFFS),
    "constant": lambda: ConstantPoles([-1 + 1j, -1 - 1j, -2.5]),
    "expression": lambda: ExpressionPoles(EXPRESSION_TEXTS),
    "paper2": lambda: paper_poles(2),
    "paper3": lambda: paper_poles(3),
}


# -------------------------------------------------------- polynomial poles
@pytest.mark.parametrize("order", range(0, 6))
def test_polynomial_derivatives_match_polyder(order):
    schedule = PolynomialPoles(POLY_COEFFS)
    expected = np.stack([npoly.polyval(TIMES, npoly.polyder(c, order)) for c in POLY_COEFFS], axis=-1)
    np.testing.assert_allclose(schedule(TIMES, order=order), expected, rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize("order", [4, 5, 9])
def test_polynomial_derivatives_beyond_degree_are_zero(order):
    got = PolynomialPoles(POLY_COEFFS)(TIMES, order=order)  # degree 3
    assert got.shape == (len(TIMES), 3)
    assert np.all(got == 0)


def test_polynomial_third_derivative_is_constant():
    got = PolynomialPoles(POLY_COEFFS)(TIMES, order=3)
    np.testing.assert_allclose(got, np.broadcast_to(6 * POLY_COEFFS[:, 3], got.shape), rtol=EXACT_RTOL)


def test_polynomial_values_are_complex():
    assert PolynomialPoles([[-1.0, 0.5]])(0.0).dtype == np.complex128


@pytest.mark.parametrize("bad", [[[np.nan, 1.0]], [[-1.0, np.inf]], np.zeros((2, 0)), np.zeros((2, 2, 2))])
def test_polynomial_bad_coefficients_raise(bad):
    with pytest.raises(ScenarioError, match=r"`poles`: coefficients must be a finite \(n, deg\+1\) array"):
        PolynomialPoles(bad)


def test_polynomial_one_dimensional_coefficients_are_one_pole():
    schedule = PolynomialPoles([-1.0, -0.5])  # ndmin=2: a single pole -1 - t/2
    assert schedule.n == 1
    np.testing.assert_allclose(schedule(TIMES)[:, 0], -1 - TIMES / 2, rtol=EXACT_RTOL)


# ---------------------------------------------------------- constant poles
def test_constant_poles_values():
    values = [-1 + 1j, -1 - 1j, -2.5]
    got = ConstantPoles(values)(TIMES)
    np.testing.assert_array_equal(got, np.broadcast_to(np.array(values), (len(TIMES), 3)))


@pytest.mark.parametrize("order", [1, 2, 5])
def test_constant_poles_derivatives_vanish(order):
    got = ConstantPoles([-1.0, -2.0])(TIMES, order=order)
    assert got.shape == (len(TIMES), 2)
    assert np.all(got == 0)


def test_constant_poles_n():
    assert ConstantPoles([-1.0, -2.0, -3.0]).n == 3


def test_constant_poles_reject_non_finite():
    with pytest.raises(ScenarioError, match=r"`poles`"):
        ConstantPoles([-1.0, np.nan])


# -------------------------------------------------------------- paper poles
def test_paper_poles_order2_closed_form():
    a = 1 + TIMES / 4
    np.testing.assert_allclose(paper_poles(2)(TIMES), np.stack([-a + 1j * a, -a - 1j * a], -1),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_paper_poles_order3_closed_form():
    a = 1 + TIMES / 4
    expected = np.stack([-a + 1j * a, -a - 1j * a, -2 - TIMES / 4 + 0j], -1)
    np.testing.assert_allclose(paper_poles(3)(TIMES), expected, rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_paper_poles_first_derivative_closed_form():
    got = paper_poles(3)(TIMES, order=1)
    np.testing.assert_allclose(got, np.broadcast_to([-0.25 + 0.25j, -0.25 - 0.25j, -0.25], got.shape),
                               rtol=EXACT_RTOL)


def test_paper_poles_are_conjugate_pair():
    p = paper_poles(3)(TIMES)
    np.testing.assert_array_equal(p[:, 0], np.conj(p[:, 1]))
    assert np.all(p[:, 2].imag == 0)


@pytest.mark.parametrize("order", [0, 1, 4, 5])
def test_paper_poles_unsupported_order(order):
    with pytest.raises(ValueError, match=rf"order 2 and 3; got {order}"):
        paper_poles(order)


# -------------------------------------------------------- expression poles
def _sympy_poles(order, times):
    t = sp.Symbol("t", real=True)
    out = np.empty((len(times), len(EXPRESSION_SYMPY)), dtype=complex)
    for k, text in enumerate(EXPRESSION_SYMPY):
        f = sp.lambdify(t, sp.diff(sp.parse_expr(text, local_dict={"t": t, "I": sp.I}), t, order), "numpy")
        out[:, k] = np.broadcast_to(np.asarray(f(times), dtype=complex), times.shape)
    return out


@pytest.mark.parametrize("order", range(0, 4))
def test_expression_poles_match_sympy(order):
    got = ExpressionPoles(EXPRESSION_TEXTS)(TIMES, order=order)
    np.testing.assert_allclose(got, _sympy_poles(order, TIMES), rtol=1e-12, atol=1e-12)


def test_expression_poles_real_text_gives_complex_dtype():
    got = ExpressionPoles(["-1 - t", "-2"])(TIMES)
    assert got.dtype == np.complex128
    np.testing.assert_allclose(got, np.stack([-1 - TIMES, np.full_like(TIMES, -2.0)], -1) + 0j)


@pytest.mark.parametrize("order", range(0, 4))
def test_expression_poles_match_polynomial_form(order):
    expr = ExpressionPoles(["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I"])
    np.testing.assert_allclose(expr(TIMES, order), paper_poles(2)(TIMES, order),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize(
    "texts, index",
    [(["-1", "t +"], 1), (["import os", "-2"], 0), (["-1", "-2", "foo(t)"], 2), (["-1", "x"], 1)],
)
def test_expression_poles_errors_name_the_entry(texts, index):
    with pytest.raises(ExpressionError, match=rf"^`poles\.x\[{index}\]`: ") as info:
        ExpressionPoles(texts, field="poles.x")
    assert info.value.field == f"poles.x[{index}]"


def test_expression_poles_default_field():
    with pytest.raises(ExpressionError, match=r"^`poles\[0\]`: "):
        ExpressionPoles(["t +"])


def test_expression_poles_n_and_texts():
    schedule = ExpressionPoles(EXPRESSION_TEXTS)
    assert schedule.n == 3
    assert schedule.texts == tuple(EXPRESSION_TEXTS)


# ------------------------------------------------------ finite differences
@pytest.mark.parametrize("order", [0, 1, 2])
@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_derivative_matches_finite_difference(name, order):
    schedule = SCHEDULES[name]()
    t = TIMES
    fd = (schedule(t + FD_STEP, order) - schedule(t - FD_STEP, order)) / (2 * FD_STEP)
    np.testing.assert_allclose(schedule(t, order + 1), fd, rtol=FD_RTOL, atol=FD_ATOL)


# ------------------------------------------------------------------ shapes
@pytest.mark.parametrize("tshape", [(), (5,), (2, 3)])
@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_call_shape(name, tshape):
    schedule = SCHEDULES[name]()
    got = schedule(np.full(tshape, 0.7), order=1)
    assert got.shape == tshape + (schedule.n,)
    assert got.dtype == np.complex128


@pytest.mark.parametrize("tshape", [(), (5,), (2, 3)])
@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_derivatives_layout(name, tshape):
    schedule = SCHEDULES[name]()
    t = np.linspace(0.1, 3.0, int(np.prod(tshape))).reshape(tshape)
    count = 4
    d = schedule.derivatives(t, count)
    assert d.shape == tshape + (schedule.n, count)
    expected = np.stack([schedule(t, order=0), schedule(t, order=1), schedule(t, order=2),
                         schedule(t, order=3)], axis=-1)
    np.testing.assert_array_equal(d, expected)


def test_call_accepts_python_scalar():
    got = paper_poles(2)(1.0)
    assert got.shape == (2,)
    np.testing.assert_allclose(got, [-1.25 + 1.25j, -1.25 - 1.25j], rtol=EXACT_RTOL)


@pytest.mark.parametrize("order", [-1, 1.5, True])
@pytest.mark.parametrize("name", ["polynomial", "constant"])
def test_bad_order_rejected(name, order):
    with pytest.raises(ValueError, match=r"^`order`: must be a whole number"):
        SCHEDULES[name]()(TIMES, order=order)


@pytest.mark.parametrize("order", [-1, 1.5])
def test_expression_bad_order_rejected(order):
    with pytest.raises(ValueError, match=r"order"):
        ExpressionPoles(EXPRESSION_TEXTS)(TIMES, order=order)
