"""Tests of varipole.trajectories: desired flat-output curves and their flags.

Oracles: the paper's S-curve and its derivatives written out by hand here,
numpy.polynomial for polynomial derivatives, sympy for expression
trajectories, and central finite differences.
"""

from __future__ import annotations

import numpy as np
import numpy.polynomial.polynomial as npoly
import pytest
import sympy as sp

from varipole._errors import ExpressionError, ScenarioError
from varipole.trajectories import ExpressionTrajectory, PolynomialTrajectory, paper_trajectory

#: Exact polynomial arithmetic up to rounding.
EXACT_RTOL = 1e-13
EXACT_ATOL = 1e-15
#: Symbolic derivatives evaluated in floating point.
SYMPY_RTOL = 1e-12
SYMPY_ATOL = 1e-13
#: Central differences.
FD_STEP = 1e-5
FD_RTOL = 1e-7
FD_ATOL = 1e-9

TIMES = np.array([0.0, 0.5, 3.0, 10.0, 17.25, 20.0])

PAPER_X = "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"
PAPER_Y = "-3e-4*t**3 + 9e-3*t**2"

CURVE_X = "0.5*sin(2*pi*t/20) + exp(-t/5)*sqrt(1 + t**2)"
CURVE_Y = "log(2 + t**2) - cos(t/3)**2"
CURVE_X_SYMPY = "sin(pi*t/10)/2 + sqrt(t**2 + 1)*exp(-t/5)"
CURVE_Y_SYMPY = "log(t**2 + 2) - cos(t/3)**2"

TRAJECTORIES = {
    "paper_polynomial": paper_trajectory,
    "paper_expression": lambda: ExpressionTrajectory(PAPER_X, PAPER_Y),
    "polynomial": lambda: PolynomialTrajectory([1.0, -0.5, 0.25, 0.0, -0.01], [0.0, 2.0]),
    "curve": lambda: ExpressionTrajectory(CURVE_X, CURVE_Y),
}


def _paper_closed_form(t, order):
    """The S-curve of METHOD §5 and its derivatives, differentiated by hand."""
    x = [
        3.75e-4 * t**3 - 1.125e-2 * t**2 + 0.15 * t,
        1.125e-3 * t**2 - 2.25e-2 * t + 0.15,
        2.25e-3 * t - 2.25e-2,
        np.full_like(t, 2.25e-3),
    ]
    y = [
        -3e-4 * t**3 + 9e-3 * t**2,
        -9e-4 * t**2 + 1.8e-2 * t,
        -1.8e-3 * t + 1.8e-2,
        np.full_like(t, -1.8e-3),
    ]
    if order >= 4:
        return np.zeros(t.shape + (2,))
    return np.stack([x[order], y[order]], axis=-1)


# --------------------------------------------------------- paper trajectory
@pytest.mark.parametrize("order", range(0, 6))
def test_paper_trajectory_closed_form(order):
    np.testing.assert_allclose(paper_trajectory()(TIMES, order), _paper_closed_form(TIMES, order),
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_paper_trajectory_endpoints():
    # z(0) = 0; z(20) = (3 - 4.5 + 3, -2.4 + 3.6) = (1.5, 1.2)
    np.testing.assert_allclose(paper_trajectory()(np.array([0.0, 20.0])), [[0.0, 0.0], [1.5, 1.2]],
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize("order", range(0, 6))
def test_polynomial_and_expression_forms_agree(order):
    poly, expr = paper_trajectory(), ExpressionTrajectory(PAPER_X, PAPER_Y)
    np.testing.assert_allclose(expr(TIMES, order), poly(TIMES, order), rtol=EXACT_RTOL, atol=EXACT_ATOL)


# ------------------------------------------------------ polynomial trajectory
@pytest.mark.parametrize("order", range(0, 6))
def test_polynomial_trajectory_matches_polyder(order):
    cx, cy = [1.0, -0.5, 0.25, 0.0, -0.01], [0.0, 2.0]
    expected = np.stack([npoly.polyval(TIMES, npoly.polyder(c, order)) for c in (cx, cy)], axis=-1)
    np.testing.assert_allclose(PolynomialTrajectory(cx, cy)(TIMES, order), expected,
                               rtol=EXACT_RTOL, atol=EXACT_ATOL)


def test_polynomial_trajectory_pads_shorter_axis():
    traj = PolynomialTrajectory([1.0], [0.0, 0.0, 3.0])
    np.testing.assert_allclose(traj(TIMES), np.stack([np.ones_like(TIMES), 3 * TIMES**2], -1),
                               rtol=EXACT_RTOL)


def test_polynomial_trajectory_scalar_coefficient():
    traj = PolynomialTrajectory(2.0, -1.0)  # constants
    np.testing.assert_array_equal(traj(TIMES), np.broadcast_to([2.0, -1.0], (len(TIMES), 2)))
    np.testing.assert_array_equal(traj(TIMES, 1), np.zeros((len(TIMES), 2)))


@pytest.mark.parametrize("x, y", [([0.0, np.nan], [1.0]), ([0.0], [np.inf, 1.0])])
def test_polynomial_trajectory_rejects_non_finite(x, y):
    with pytest.raises(ScenarioError, match=r"`trajectory`: polynomial coefficients must be finite"):
        PolynomialTrajectory(x, y)


def test_polynomial_trajectory_rejects_row_matrix():
    with pytest.raises(ScenarioError, match=r"`trajectory`: polynomial coefficients must be 1-D"):
        PolynomialTrajectory([[0.0, 1.0]], [1.0])


def test_polynomial_trajectory_rejects_square_matrix():
    with pytest.raises(ScenarioError, match=r"`trajectory`"):
        PolynomialTrajectory([[0.0, 1.0], [2.0, 3.0]], [1.0])


# ------------------------------------------------------ expression trajectory
def _sympy_curve(order, times):
    t = sp.Symbol("t", real=True)
    out = []
    for text in (CURVE_X_SYMPY, CURVE_Y_SYMPY):
        f = sp.lambdify(t, sp.diff(sp.parse_expr(text, local_dict={"t": t}), t, order), "numpy")
        out.append(np.broadcast_to(np.asarray(f(times), dtype=float), times.shape))
    return np.stack(out, axis=-1)


@pytest.mark.parametrize("order", range(0, 5))
def test_expression_trajectory_matches_sympy(order):
    got = ExpressionTrajectory(CURVE_X, CURVE_Y)(TIMES, order)
    np.testing.assert_allclose(got, _sympy_curve(order, TIMES), rtol=SYMPY_RTOL, atol=SYMPY_ATOL)


def test_expression_trajectory_is_real():
    assert ExpressionTrajectory(CURVE_X, CURVE_Y)(TIMES).dtype == np.float64


@pytest.mark.parametrize("x, y, field", [("t*I", "t", "trajectory.x"), ("t", "exp(I*t)", "trajectory.y")])
def test_complex_expression_rejected(x, y, field):
    with pytest.raises(ScenarioError, match=rf"^`{field}`: a trajectory must be real") as info:
        ExpressionTrajectory(x, y)
    assert info.value.field == field


def test_complex_expression_rejected_with_custom_field():
    with pytest.raises(ScenarioError, match=r"^`robots\[2\]\.path\.x`: a trajectory must be real"):
        ExpressionTrajectory("1 + I", "t", field="robots[2].path")


@pytest.mark.parametrize("x, y, field", [("t +", "t", "trajectory.x"), ("t", "os.system", "trajectory.y")])
def test_malformed_expression_names_axis(x, y, field):
    with pytest.raises(ExpressionError, match=rf"^`{field}`: "):
        ExpressionTrajectory(x, y)


# ------------------------------------------------------ finite differences
@pytest.mark.parametrize("order", [0, 1, 2, 3])
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_derivative_matches_finite_difference(name, order):
    traj = TRAJECTORIES[name]()
    t = TIMES
    fd = (traj(t + FD_STEP, order) - traj(t - FD_STEP, order)) / (2 * FD_STEP)
    np.testing.assert_allclose(traj(t, order + 1), fd, rtol=FD_RTOL, atol=FD_ATOL)


# ---------------------------------------------------------------- flag, shapes
@pytest.mark.parametrize("tshape", [(), (6,), (2, 3)])
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_flag_layout(name, tshape):
    traj = TRAJECTORIES[name]()
    t = np.linspace(0.0, 20.0, int(np.prod(tshape))).reshape(tshape)
    count = 4
    flag = traj.flag(t, count)
    assert flag.shape == tshape + (count, 2)
    expected = np.stack([traj(t, order=0), traj(t, order=1), traj(t, order=2), traj(t, order=3)], axis=-2)
    np.testing.assert_array_equal(flag, expected)


def test_paper_flag_closed_form():
    flag = paper_trajectory().flag(TIMES, 4)
    expected = np.stack([_paper_closed_form(TIMES, k) for k in range(4)], axis=-2)
    np.testing.assert_allclose(flag, expected, rtol=EXACT_RTOL, atol=EXACT_ATOL)


@pytest.mark.parametrize("tshape", [(), (6,), (2, 3)])
@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_call_shape(name, tshape):
    got = TRAJECTORIES[name]()(np.full(tshape, 1.5), order=2)
    assert got.shape == tshape + (2,)
    assert got.dtype == np.float64


def test_scalar_time_matches_batched():
    traj = ExpressionTrajectory(CURVE_X, CURVE_Y)
    np.testing.assert_array_equal(traj(3.0, 2), traj(np.array([3.0]), 2)[0])


@pytest.mark.parametrize("name", ["paper_polynomial", "paper_expression"])
def test_bad_order_rejected(name):
    with pytest.raises(ValueError, match=r"^`order`: must be a whole number"):
        TRAJECTORIES[name]()(TIMES, order=-1)


@pytest.mark.parametrize("shape", [(5,), (4097,), (17, 241)])
def test_flag_into_writes_the_flag_into_the_leading_columns_and_nothing_else(shape):
    t = np.linspace(-1.0, 20.0, int(np.prod(shape))).reshape(shape)
    for traj in (ExpressionTrajectory("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "sin(t/3) + 0.1*t"), paper_trajectory()):
        out = np.full(shape + (11,), 7.0)
        traj.flag_into(t, 4, out)
        np.testing.assert_array_equal(out[..., :8], traj.flag(t, 4).reshape(shape + (8,)))
        assert np.all(out[..., 8:] == 7.0)


def test_a_stack_fills_the_columns_it_is_given():
    from varipole.expressions import Expression, Stack

    pairs = [(Expression("t**2 + 1"), 0), (Expression("sin(2*t)"), 1), (Expression("exp(-t)"), 2)]
    t = np.linspace(0.0, 5.0, 4097)
    alone = Stack(pairs, float)(t)
    table = np.full((t.size, 7), -1.0)
    assert Stack(pairs, float)(t, out=table, first=3) is table
    np.testing.assert_array_equal(table[:, 3:6], alone)
    assert np.all(table[:, :3] == -1.0) and np.all(table[:, 6] == -1.0)
