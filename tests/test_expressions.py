"""Tests of varipole.expressions: safe parsing, exact derivatives, evaluation.

Oracles are independent of the code under test: sympy differentiates a
separately written sympy expression, and finite differences check first
derivatives numerically.
"""

from __future__ import annotations

import copy
import math
import pickle
import re
import subprocess
import sys
import time
from fractions import Fraction

import numpy as np
import pytest

from varipole import expressions
from varipole._errors import ExpressionError
from varipole.expressions import (
    MAX_DEPTH,
    MAX_EXPONENT,
    MAX_LENGTH,
    MAX_NODES,
    Expression,
    Stack,
    parse,
)

FIELD = "poles.x[0]"

# (our text, the same function written independently for sympy, times)
SYMPY_CASES = [
    ("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t",
     "Rational(3, 8000)*t**3 - Rational(9, 800)*t**2 + Rational(3, 20)*t",
     [-3.0, -0.5, 0.0, 1.7, 20.0, 40.0]),
    ("0.5*sin(2*pi*t/20) + exp(-t)*sqrt(1+t**2)",
     "sin(pi*t/10)/2 + sqrt(t**2 + 1)/exp(t)",
     [-2.0, 0.0, 0.3, 1.0, 5.0]),
    ("tan(t/3) - cos(t)**2/(1 + t**2)",
     "sin(t/3)/cos(t/3) - cos(t)**2/(t**2 + 1)",
     [-1.0, 0.0, 0.5, 2.0]),
    ("log(1 + t**2) * sqrt(t + 2)",
     "log(t**2 + 1)*(t + 2)**Rational(1, 2)",
     [-1.5, 0.0, 0.7, 3.0]),
    ("(t**2 + 1)/(t**3 + 2*t + 5)",
     "(1 + t**2)*(5 + 2*t + t**3)**(-1)",
     [0.0, 0.5, 1.0, 3.0]),
    ("2**t - 3*t**-2", "exp(t*log(2)) - 3/t**2", [-2.0, -0.5, 1.0, 3.0]),
    ("t**t", "exp(t*log(t))", [0.3, 1.0, 2.5]),
    ("-(1 + 0.25*t) + (1 + 0.25*t)*I", "(I - 1)*(1 + t/4)", [0.0, 1.0, 3.0]),
    ("exp(I*t)*(t + 2*I)**2/(1 + t**2)",
     "(cos(t) + I*sin(t))*(t**2 + 4*I*t - 4)/(t**2 + 1)",
     [-1.0, 0.0, 2.0]),
    ("sqrt(t + I) * log(t - 2*I)", "sqrt(t + I)*log(t - 2*I)", [-3.0, 0.0, 1.5]),
]


def _sympy_derivatives(sympy_text, times, orders):
    sympy = pytest.importorskip("sympy")
    t = sympy.Symbol("t", real=True)
    names = {"t": t, "I": sympy.I, "pi": sympy.pi, "Rational": sympy.Rational}
    f = sympy.parse_expr(sympy_text, local_dict=names)
    out = []
    for k in orders:
        d = sympy.diff(f, t, k)
        out.append([complex(d.evalf(30, subs={t: sympy.Float(v)})) for v in times])
    return np.array(out)


@pytest.mark.parametrize(("text", "sympy_text", "times"), SYMPY_CASES)
def test_derivatives_match_sympy(text, sympy_text, times):
    orders = range(6)
    expected = _sympy_derivatives(sympy_text, times, orders)
    expr = Expression(text)
    assert expr.is_complex == bool(np.any(expected.imag != 0))
    for k in orders:
        got = expr(np.array(times), k)
        assert got.dtype == (np.complex128 if expr.is_complex else np.float64)
        want = expected[k] if expr.is_complex else expected[k].real
        scale = np.max(np.abs(want))
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-12 * scale,
                                   err_msg=f"order {k} of {text!r}")


@pytest.mark.parametrize("text", [case[0] for case in SYMPY_CASES] + [
    "sin(cos(t))**3 / (2 + sin(t))", "1/sqrt(1 + t**2) - t**5/7", "exp(sin(t))*log(2 + cos(t))"])
def test_derivatives_match_finite_differences(text):
    expr = Expression(text)
    times = np.array([0.4, 1.1, 2.3])
    h = 1e-5
    for k in range(1, 4):
        central = (expr(times + h, k - 1) - expr(times - h, k - 1)) / (2 * h)
        np.testing.assert_allclose(expr(times, k), central, rtol=1e-6, atol=1e-6)


def test_polynomial_fourth_derivative_is_exactly_zero_with_small_trees():
    expr = Expression("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t")
    times = np.linspace(-50.0, 50.0, 7)
    for k in (4, 5, 6):
        out = expr(times, k)
        assert out.shape == times.shape and np.all(out == 0.0)
    assert expr.derivative(1).size <= 10
    assert expr.derivative(2).size <= 5
    assert str(expr.derivative(4)) == "0"
    np.testing.assert_allclose(expr(times, 3), np.full(7, 6 * 3.75e-4), rtol=1e-14)


def test_paper_examples_have_small_derivative_trees():
    expr = Expression("0.5*sin(2*pi*t/20) + exp(-t)*sqrt(1+t**2)")
    assert expr.derivative(6).size < 2000


@pytest.mark.parametrize("shape", [(), (5,), (2, 3), (0,)])
@pytest.mark.parametrize("text", ["t**3 - t", "2*pi", "I*t + 1", "3*I"])
def test_shapes_are_preserved_and_constants_broadcast(shape, text):
    expr = Expression(text)
    times = np.arange(int(np.prod(shape)), dtype=float).reshape(shape)
    for k in range(3):
        out = expr(times, k)
        assert out.shape == shape
        assert out.dtype == (np.complex128 if expr.is_complex else np.float64)
    if text == "2*pi":
        assert np.all(expr(times) == 2 * np.pi) and np.all(expr(times, 1) == 0)


def test_scalar_and_list_inputs():
    expr = Expression("t**3")
    assert expr(2.0).shape == ()
    assert float(expr(-2.0)) == -8.0  # integer powers of negative real bases
    np.testing.assert_array_equal(expr([1, -1, 3]), [1.0, -1.0, 27.0])


def test_dtype_real_and_complex():
    real, cplx = Expression("sin(t) + 1"), Expression("-(1 + 0.25*t) + (1 + 0.25*t)*I")
    assert not real.is_complex and real(np.ones(3)).dtype == np.float64
    assert cplx.is_complex and cplx(np.ones(3)).dtype == np.complex128
    assert cplx(np.ones(3), 1).dtype == np.complex128  # even where the derivative is real
    np.testing.assert_allclose(cplx(2.0), -1.5 + 1.5j)


def test_real_domain_errors_give_nan_without_warnings():
    with np.errstate(all="raise"):
        out = Expression("log(t) + sqrt(t)")(np.array([-1.0, 4.0]))
    assert np.isnan(out[0]) and np.isclose(out[1], np.log(4) + 2)
    # the same functions of a complex expression use the principal branch
    np.testing.assert_allclose(Expression("sqrt(t) + 2*I")(-4.0), 4j)


def test_round_trip_of_printed_derivatives():
    expr = Expression("exp(-t)*sqrt(1+t**2) + 2**t/(1 + t) - I*tan(t/4)")
    times = np.array([0.2, 1.3, 2.9])
    for k in range(4):
        printed = str(expr.derivative(k))
        again = Expression(printed)
        np.testing.assert_allclose(again(times), expr(times, k), rtol=1e-12)
    assert str(expr) == str(expr.derivative(0))


def test_public_attributes_and_api():
    expr = parse(" 1 + t ", field="trajectory.x")
    assert expr.text == " 1 + t " and expr.field == "trajectory.x"
    assert repr(expr) == "Expression(' 1 + t ')"
    assert expr == Expression(" 1 + t ") and hash(expr) == hash(Expression(" 1 + t "))
    assert expr.derivative(1) is expr.derivative(1)
    with pytest.raises(AttributeError):
        expr.text = "t"  # type: ignore[misc]
    with pytest.raises(AttributeError):
        expr.derivative(1).payload = 2.0  # type: ignore[misc]
    clone = pickle.loads(pickle.dumps(expr))
    assert clone == expr and clone.field == "trajectory.x" and clone(2.0, 1) == 1.0
    assert MAX_LENGTH == 1000 and MAX_NODES == 500 and MAX_DEPTH == 50 and MAX_EXPONENT == 64


@pytest.mark.parametrize("order", [-1, 1.5, True, "2"])
def test_bad_derivative_order(order):
    expr = Expression("t", field=FIELD)
    with pytest.raises(ExpressionError, match=re.escape(f"`{FIELD}`") + ".*order"):
        expr(1.0, order)
    with pytest.raises(ExpressionError, match="order"):
        expr.derivative(order)


ERRORS = [
    ("os + t", r"name 'os' is not allowed; use t, pi, I and the functions sin"),
    ("t.__class__", r"attributes are not allowed \(found 't.__class__'\)"),
    ("__import__('os')", r"call of '__import__' is not allowed"),
    ("np.sin(t)", r"call of 'np.sin' is not allowed"),
    ("sin(x=t)", r"sin\(\) takes no keyword"),
    ("sin(*t)", r"sin\(\) takes no keyword or star arguments"),
    ("sin(t, t)", r"exactly one argument \(2 given\)"),
    ("cos()", r"exactly one argument \(0 given\)"),
    ("sin + t", r"function 'sin' must be called"),
    ("2j*t", r"complex literal '2j' is not allowed; write 2\*I"),
    ("'abc'", r"literal .*'abc'.* is not allowed"),
    ("True*t", r"literal 'True' is not allowed"),
    ("t // 2", r"operator '//' is not allowed"),
    ("t % 2", r"operator '%' is not allowed"),
    ("t < 2", r"comparisons are not allowed"),
    ("t[0]", r"subscripts are not allowed"),
    ("lambda: t", r"lambdas are not allowed"),
    ("t if t else 1", r"conditional expressions are not allowed"),
    ("x" * (MAX_LENGTH + 1), r"too long \(1001 > 1000 characters\)"),
    ("(" * 60 + "t" + ")" * 60, r"nested too deeply"),
    ("-" * 60 + "t", r"nested too deeply"),
    ("+".join(["t"] * 300), r"too many nodes \(599 > 500\)"),
    ("10**10**10", r"exponent 1e\+10 is too large"),
    ("t**1000", r"exponent 1000 is too large"),
    ("t**-65", r"exponent -65 is too large"),
    ("", r"expression is empty"),
    ("   ", r"expression is empty"),
    ("1 +", r"invalid syntax in expression '1 \+'"),
    ("(-2)**t", r"must be positive when the exponent depends on t"),
    ("1/(t - t)", r"division by zero"),
    ("log(-1)*t", r"log\(-1.0\) is undefined"),
    ("(-8)**(1/3)", r"is not real; write it with I"),
    ("1e308*10", r"not finite"),
    ("(10**60)**60", r"too large"),
]


@pytest.mark.parametrize(("text", "pattern"), ERRORS)
def test_error_messages(text, pattern):
    with pytest.raises(ExpressionError, match=pattern) as info:
        Expression(text, field=FIELD)
    assert str(info.value).startswith(f"`{FIELD}`: ")
    assert info.value.field == FIELD
    assert isinstance(info.value, ValueError)


def test_non_string_text():
    with pytest.raises(ExpressionError, match="expected a string"):
        Expression(3.0, field=FIELD)  # type: ignore[arg-type]


# Text Python's tokenizer would silently change (drop, join, normalise) or read in a non-decimal base
TEXT_RULES = [
    ("t # + 1", r"'#' at column 3: comments are not allowed in expressions$"),
    ("ｓｉｎ(ｔ)", r"non-ASCII character 'ｓ' \(U\+FF53 FULLWIDTH LATIN SMALL LETTER S\) at column 1 is not allowed"),
    ("sin(t)*tа", r"non-ASCII character 'а' \(U\+0430 CYRILLIC SMALL LETTER A\) at column 9"),
    ("t\u00a0+ 1", r"non-ASCII character '\\xa0' \(U\+00A0 NO-BREAK SPACE\) at column 2"),
    ("t²", r"non-ASCII character '²' \(U\+00B2 SUPERSCRIPT TWO\) at column 2"),
    ("t +\\\n1", r"'\\' at column 4 is not allowed in expressions$"),
    ("(t\n+ 1)", r"control character U\+000A at column 3 is not allowed in expressions$"),
    ("t\t+ 1", r"control character U\+0009 at column 2"),
    ("t\0", r"control character U\+0000 at column 2"),
    ("t\x7f", r"control character U\+007F at column 2"),
    ("\x0ct", r"control character U\+000C at column 1"),
    ("1_000*t", r"number '1_000' must be written in decimal"),
    ("0x10*t", r"number '0x10' must be written in decimal"),
    ("0o7 + t", r"number '0o7' must be written in decimal"),
    ("0b1 + t", r"number '0b1' must be written in decimal"),
    ("1e999*t", r"number '1e999' is too large \(beyond 1\.798e\+308\)$"),
    ("1" * 999, r"number '1{57}\.\.\.' is too large"),
    ("t + 1e-999", r"number '1e-999' is too small: it would be 0$"),
]


@pytest.mark.parametrize(("text", "pattern"), TEXT_RULES)
def test_text_the_tokenizer_would_change_is_refused(text, pattern):
    with pytest.raises(ExpressionError, match=rf"^`{re.escape(FIELD)}`: {pattern}"):
        Expression(text, field=FIELD)


@pytest.mark.parametrize(("text", "value"), [(".5", 0.5), ("5.", 5.0), ("1E5", 1e5), ("2.5e-3", 2.5e-3),
                                             ("0e5", 0.0), ("0.000", 0.0), ("1" * 300, float("1" * 300))])
def test_decimal_numbers_are_read(text, value):
    assert Expression(f"{text} + 0*t")(0.0) == value


@pytest.mark.parametrize("text", [
    "(" * 499 + "t" + ")" * 499,
    "(" * 999 + "t",
    "9**9**9**9",
    "-" * 999 + "t",
    "t**" * 333 + "t",
    "sin(" * 199 + "t" + ")" * 199,
    "+".join(["t"] * 500),
])
def test_hostile_text_is_refused_quickly(text):
    start = time.perf_counter()
    with pytest.raises(ExpressionError, match=re.escape(f"`{FIELD}`")):
        Expression(text, field=FIELD)
    assert time.perf_counter() - start < 10.0  # a guard against a hang, not a speed figure (about 1 ms here)


def test_derivative_blow_up_is_refused_quickly():
    expr = Expression("*".join(f"sin({k}*t)" for k in range(1, 41)), field=FIELD)
    start = time.perf_counter()
    pattern = r"`poles.x\[0\]`: derivative of order \d is too large"
    with pytest.raises(ExpressionError, match=pattern):
        expr(1.0, 6)
    assert time.perf_counter() - start < 30.0  # a guard against a hang, not a speed figure


def test_evaluation_reuses_the_derivatives_and_plans_it_built(monkeypatch):
    """Evaluating again differentiates and plans nothing (speed itself is for the benchmarks)."""
    x = Expression("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t")
    times = np.linspace(0.0, 40.0, 100_000)
    first = [x(times, k) for k in range(3)]  # build and cache the derivatives

    def refuse(*args):
        raise AssertionError("planned again")

    monkeypatch.setattr(expressions, "_plan", refuse)
    for k in range(3):
        np.testing.assert_array_equal(x(times, k), first[k])


# ------------------------------------------------------------ the compiled tape
# varipole.expressions._tape records the numpy path's own operations, in its order, and runs
# them with the kernels numpy uses (IEEE arithmetic, the C library's functions),
# refusing what it cannot reproduce. So its oracle is the numpy path and the
# agreement is exact, bit for bit (signed zeros included); only NaN payloads are
# free, as numpy does not define them. A tolerance would hide a changed order of
# operations, which can move results by far more than an ulp (cancellation).

FD_TEXTS = ["sin(cos(t))**3 / (2 + sin(t))", "1/sqrt(1 + t**2) - t**5/7", "exp(sin(t))*log(2 + cos(t))"]
TAPE_CORPUS = [case[0] for case in SYMPY_CASES] + FD_TEXTS + [
    "t**3 - t", "2*pi", "I*t + 1", "3*I", "t", "log(t) + sqrt(t)", "sqrt(t) + 2*I", "t**0.5 - t**-0.5",
    "2**t + t**t", "(t + I)**-3 - 1/(t - 3)", "t**(2 + 0*I) + t**I", "tan(t)**2 - cos(t/3 + I)",
    "exp(-t)*(t - 1)**-4", "(1 - 2*I)**t + sqrt(t - I)", "-(1 + 0.25*t) - (1 + 0.25*t)*I", "-2 - 0.25*t",
    "3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t", "0*t + 1", "-0.0*t", "sin(3*t) + 3*t", "exp(2*I*t) + 2*I*t - 1",
]
TAPE_ORDERS = range(5)


@pytest.fixture(scope="module", params=["c", "numba"])
def tape(request):
    """varipole.expressions._tape with the compiled path on, on each interpreter: the C extension's, and
    numba's (with the simulator's backend, varipole._jit, loaded)."""
    from varipole.expressions import _tape

    if request.param == "c" and _tape._c_extension() is None:
        pytest.skip("the C extension varipole.expressions._ctape was not built")
    if request.param == "numba":
        pytest.importorskip("numba")
        import varipole._jit  # noqa: F401
    saved, _tape.VM = _tape.VM, request.param
    yield _tape
    _tape.VM = saved


def _tape_times(tape):
    """Times of every test shape: scalar, (7,), (3, 5) and a length crossing blocks (not a multiple)."""
    long = np.linspace(-2.5, 3.5, 3 * tape.BLOCK + 17)
    long[[5, 400]] = 0.0, -0.0
    return [np.array(0.7), np.linspace(-1.5, 2.0, 7), np.linspace(-3.0, 3.0, 15).reshape(3, 5), long]


def _numpy_path(monkeypatch, f, *args):
    """``f(*args)`` with the tape off."""
    with monkeypatch.context() as m:
        m.setattr(expressions, "TAPE_FROM", sys.maxsize)
        return f(*args)


def _assert_same_bits(got, want):
    assert got.dtype == want.dtype and got.shape == want.shape
    g, w = (np.ascontiguousarray(a).reshape(-1).view(np.float64) for a in (got, want))
    nan = np.isnan(w)
    np.testing.assert_array_equal(np.isnan(g), nan)
    np.testing.assert_array_equal(g[~nan].view(np.int64), w[~nan].view(np.int64))


def _check_tape_against_numpy(expr, tape, monkeypatch):
    """Every order and shape; returns the orders checked and those that ran on the tape."""
    checked, taped = set(), set()
    for k in TAPE_ORDERS:
        try:
            expr.derivative(k)
        except ExpressionError:  # too large: refused alike on both paths
            continue
        for t in _tape_times(tape):
            got = expr(t, k)
            want = _numpy_path(monkeypatch, expr, t, k)
            _assert_same_bits(got, want)
        checked.add(k)
        if expr._tapes[k] is not None:
            taped.add(k)
        assert (expr._tapes[k] is not None) == _taped_here(tape, monkeypatch, expr, k), f"order {k}"
    return checked, taped


def _kernels_of(tape, monkeypatch, roots, dtype):
    """The checked kernels (names of ``tape._CHECKED``) a tape of ``roots`` runs, every kernel allowed."""
    names = set()
    record_op = tape._Recorder.op

    def op(rec, code, a, b=None):
        names.add(tape._NAMES.get(code))
        return record_op(rec, code, a, b)

    with monkeypatch.context() as m:
        m.setattr(tape, "reproduced", lambda kind: frozenset(tape._CHECKED))
        m.setattr(tape._Recorder, "op", op)
        assert tape.Tape.record(roots, dtype) is not None
    return names - {None}


def _taped_here(tape, monkeypatch, expr, order):
    """The contract on this CPU: a tree runs on the tape exactly when every kernel it needs is reproduced here.

    ``tape.reproduced`` is whatever this machine (or a test's monkeypatch) says: on AMD EPYC every
    real kernel is, on Intel with AVX-512 numpy's own SIMD ``exp``, ``log``, ``tan`` and ``pow`` are not.
    """
    dtype = np.complex128 if expr.is_complex else np.float64
    if expr.is_complex and not tape.runs(True):
        return False
    return _kernels_of(tape, monkeypatch, (expr._plan(order)[-1][0],), dtype) <= tape.reproduced(dtype)


@pytest.mark.parametrize("text", TAPE_CORPUS)
def test_tape_equals_numpy_bit_for_bit_on_the_corpus(text, tape, monkeypatch):
    checked, taped = _check_tape_against_numpy(Expression(text), tape, monkeypatch)
    assert checked == set(TAPE_ORDERS)


def _random_text(rng, depth, with_i):
    """A random whitelisted expression: sums, products, quotients, powers, functions, constants."""
    if depth == 0 or rng.random() < 0.2:
        return str(rng.choice(["t", "t", "2", "0.5", "pi", "1.5", "3"] + ["I", "(1 - 2*I)"] * with_i))
    a, b = _random_text(rng, depth - 1, with_i), _random_text(rng, depth - 1, with_i)
    kind = rng.integers(7)
    if kind == 0:
        return f"({a} + {b})"
    if kind == 1:
        return f"({a} - {b})"
    if kind == 2:
        return f"{a}*{b}"
    if kind == 3:
        return f"{a}/({b} + 3)"
    if kind == 4:
        return f"({a})**{rng.choice(['2', '3', '-1', '-2', '5', '0.5', '1.5', '-0.5', '2.5'])}"
    if kind == 5:
        return f"2**({a})" if rng.random() < 0.5 else f"t**({a})"
    return f"{rng.choice(['sin', 'cos', 'tan', 'exp', 'log', 'sqrt'])}({a})"


@pytest.mark.parametrize("with_i", [False, True], ids=["real", "complex"])
@pytest.mark.parametrize("seed", range(4))
def test_tape_equals_numpy_bit_for_bit_on_random_expressions(seed, with_i, tape, monkeypatch):
    rng = np.random.default_rng(seed + 10 * with_i)
    checked = 0
    while checked < 8:
        text = _random_text(rng, 3, with_i) + (" + I*t" if with_i else "")
        try:
            expr = Expression(text)
        except ExpressionError:  # e.g. log(-2) folded, (-x)**t
            continue
        assert expr.is_complex == with_i
        _check_tape_against_numpy(expr, tape, monkeypatch)
        checked += 1


@pytest.mark.parametrize("text", ["t**(2 + 0*I)", "t**(3 + 0*I)", "t**(-3 + 0*I)", "t**(7 + 0*I)", "t**(0.5 + 0*I)",
                                  "t**(1.5 + 0*I)", "t**I", "I/t + t**-2", "(2*I)**t", "log(t) + sqrt(t)*exp(t) + I",
                                  "tan(t) + sin(t)/cos(t) + I"])
def test_tape_equals_numpy_at_special_complex_points(text, tape, monkeypatch):
    """numpy's special cases of complex powers, quotients and functions: signed zeros, inf, nan, 0**b."""
    inf, nan = np.inf, np.nan
    t = np.array([2 - 0j, complex(-0.0, 0.0), 0j, complex(-0.0, -0.0), -2 + 0j, 1e200 - 1e200j, 1e-200 - 1e-200j,
                  complex(3, inf), complex(inf, -0.0), complex(nan, 1), 0.5 - 0j, -1.5 - 2j] * 3)
    expr = Expression(text)
    for k in range(3):
        _assert_same_bits(expr(t, k), _numpy_path(monkeypatch, expr, t, k))
        assert (expr._tapes[k] is not None) == _taped_here(tape, monkeypatch, expr, k)


@pytest.mark.parametrize("claim", ["this CPU's kernels", "every kernel"])
def test_tape_real_log_and_sqrt_of_negatives_are_nan_without_warnings(tape, monkeypatch, claim):
    """On the tape where this CPU's kernels allow it, and on the VM's own log and sqrt whatever the CPU."""
    if claim == "every kernel":  # results not compared bit for bit here: only nan, -inf and no warning
        monkeypatch.setattr(tape, "reproduced", lambda kind: frozenset(tape._CHECKED))
    expr = Expression("log(t) + sqrt(t)")
    t = np.linspace(-2.0, 4.0, 1000)
    with np.errstate(all="raise"):
        out = expr(t)
        zero = expr(np.array([0.0] * 3))
    assert (expr._tapes[0] is not None) == ({"log", "sqrt"} <= tape.reproduced(np.float64))
    if claim == "every kernel":
        assert expr._tapes[0] is not None
    np.testing.assert_array_equal(np.isnan(out), t < 0)
    np.testing.assert_allclose(out[t > 0], np.log(t[t > 0]) + np.sqrt(t[t > 0]), rtol=1e-14, atol=1e-14)
    assert np.isneginf(zero).all()


def test_tape_runs_every_order_and_shape_with_the_same_contract(tape):
    real, cplx = Expression("sin(t)*t**2"), Expression("(1 + 2*I)*t")
    for t in _tape_times(tape):
        for k in range(3):
            assert real(t, k).shape == t.shape and real(t, k).dtype == np.float64
            assert cplx(t, k).shape == t.shape and cplx(t, k).dtype == np.complex128
    assert set(real._tapes) == set(cplx._tapes) == {0, 1, 2}
    assert cplx(np.array([1.0 + 2.0j] * 3))[0] == (1 + 2j) ** 2  # complex times are kept
    for order in (-1, 1.5, True):
        with pytest.raises(ExpressionError, match="order"):
            real(np.ones(100), order)


def test_the_c_interpreter_refuses_programs_that_would_leave_its_registers():
    """``_ctape.run`` checks every slot, column and opcode before it runs: no tape can read or write out of bounds."""
    from varipole.expressions import _tape

    ext = _tape._c_extension()
    if ext is None:
        pytest.skip("the C extension varipole.expressions._ctape was not built")
    t, out = np.linspace(0.0, 1.0, 5), np.empty((5, 1))
    good = np.array([[1, 2, 0, 1, 1]], dtype=np.int64)  # slot 2 = t * 3.0
    consts, roots, cols = np.array([3.0]), np.array([2], dtype=np.int64), np.array([0], dtype=np.int64)
    ext.run(good, consts, 3, roots, cols, t, out, False)
    np.testing.assert_array_equal(out[:, 0], 3.0 * t)
    for row in ([99, 2, 0, 1, 1], [1, 3, 0, 1, 1], [1, 1, 0, 1, 1], [1, 2, 0, -1, 1], [1, 2, 0, 1, 7]):
        with pytest.raises(ValueError, match="opcode or a slot"):
            ext.run(np.array([row], dtype=np.int64), consts, 3, roots, cols, t, out, False)
    with pytest.raises(ValueError, match="root slot or column"):
        ext.run(good, consts, 3, roots, np.array([1], dtype=np.int64), t, out, False)
    with pytest.raises(ValueError, match="root slot or column"):
        ext.run(good, consts, 3, np.array([3], dtype=np.int64), cols, t, out, False)
    with pytest.raises(TypeError, match="code must be"):
        ext.run(good.astype(np.int32), consts, 3, roots, cols, t, out, False)
    with pytest.raises(TypeError, match="complex tape writes complex128"):
        ext.run(good, consts.astype(complex), 3, roots, cols, t, out, False)
    with pytest.raises(TypeError, match="real tape takes float64"):
        ext.run(good, consts, 3, roots, cols, t.astype(complex), out, False)
    with pytest.raises(ValueError, match="out \\(len\\(t\\), c\\)"):
        ext.run(good, consts, 3, roots, cols, t, np.empty((4, 1)), False)


def test_tape_threshold(tape, monkeypatch):
    expr = Expression("t**2 + 3*t")  # products and sums: reproduced everywhere
    expr(np.ones(0), 1)  # an empty array stays with numpy
    assert 1 not in expr._tapes
    monkeypatch.setattr(expressions, "TAPE_FROM", 10)
    expr(np.ones(9))
    stack = Stack([(expr, 2)], float)
    stack(np.ones(9))
    assert 0 not in expr._tapes and stack._tapes == {}
    expr(np.ones(10))
    stack(np.ones(10))
    assert expr._tapes[0] is not None and stack._tapes[False] is not None


@pytest.mark.parametrize(
    "text, needs",
    [("sin(t) + t", {"sin"}), ("t**1.5", {"pow"}), ("exp(t)*t**2 + sqrt(t) + 1/t", {"exp", "mul", "sqrt", "div"}),
     ("t**2*sqrt(t) + 1/t", {"mul", "sqrt", "div"})],
)  # fmt: skip
def test_tape_leaves_to_numpy_what_it_cannot_reproduce(tape, monkeypatch, text, needs):
    """Trees needing a kernel not reproduced (numpy's own SIMD exp, log … on AVX-512) stay with numpy.

    The claim is narrowed, never widened: only kernels this CPU really reproduces are claimed,
    so wherever the tape runs its bits must equal numpy's.
    """
    claim = tape.reproduced(np.float64) & {"mul", "div", "exp", "sqrt"}
    monkeypatch.setattr(tape, "reproduced", lambda dtype: claim)
    t = np.linspace(0.1, 3.0, 300)
    expr = Expression(text)
    assert _kernels_of(tape, monkeypatch, (expr._plan(0)[-1][0],), np.float64) == needs
    _assert_same_bits(expr(t), _numpy_path(monkeypatch, expr, t))
    assert (expr._tapes[0] is not None) == (needs <= claim)
    stack = Stack([(expr, 0), (Expression("t + 1"), 1)], float)
    _assert_same_bits(stack(t), _numpy_path(monkeypatch, stack, t))
    assert (stack._tapes[False] is not None) == (needs <= claim)


def test_kernels_rounded_by_ieee_are_reproduced_on_every_cpu(tape):
    """Products, quotients and square roots are correctly rounded: the tape must take them everywhere."""
    assert {"mul", "div", "sqrt"} <= tape.reproduced(np.float64)
    expr = Expression("t**2*sqrt(t) + 1/t")
    expr(np.linspace(0.1, 3.0, 300))
    assert expr._tapes[0] is not None


def test_the_probe_accepts_the_kernels_numpy_shares_with_libm(tape):
    """Where numpy's float64 function is the C library's (as Python's math is), the VM's passes too."""
    import numba

    if numba.config.USING_SVML:
        pytest.skip("numba vectorises with SVML, not libm")
    x = tape._probe_values(np.float64)
    x = x[np.isfinite(x) & (x > 0) & (x < 700)]
    for name in ("sin", "cos", "tan", "exp", "log", "pow"):
        ours = np.power(x, 1.37) if name == "pow" else getattr(np, name)(x)
        libm = [math.pow(v, 1.37) if name == "pow" else getattr(math, name)(v) for v in x.tolist()]
        assert name in tape.reproduced(np.float64) or ours.tolist() != libm
    assert {"mul", "div", "sqrt"} <= tape.reproduced(np.float64)
    if tape.runs(True) and tape._complex_products() is not None:
        assert {"mul", "div"} <= tape.reproduced(np.complex128)


def test_numpy_multiplies_complex_numbers_as_the_tape_assumes(tape):
    """FUSED says whether numpy rounds a product's real part once (FMA): checked with exact rationals."""
    x = 1.0 + 2.0**-30
    ar, ai, br, bi = x, 1.0, x, x * x  # ai*bi is exactly the rounded ar*br: the real part cancels
    real = (np.full(20, complex(ar, ai)) * np.full(20, complex(br, bi))).real
    fused = float(Fraction(ar) * Fraction(br) - Fraction(ai * bi))
    plain = ar * br - ai * bi
    assert fused != plain
    assert np.all(real == (fused if tape.FUSED else plain))


def test_stack_equals_its_columns_evaluated_one_by_one(tape, monkeypatch):
    x, y = Expression("3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"), Expression("-3e-4*t**3 + 9e-3*t**2")
    rho, sigma = Expression("-(1 + 0.25*t) + (1 + 0.25*t)*I"), Expression("-2 - 0.25*t")
    t = np.linspace(0.0, 20.0, 1001).reshape(7, 143)
    shared = [(Expression("2*t"), 0), (Expression("2*t + 1"), 0)]  # a product both a result and a term
    for pairs, dtype in [([(x, 0), (y, 0), (x, 2), (y, 1), (x, 7)], float),
                         ([(rho, 0), (sigma, 0), (rho, 1), (sigma, 1), (x, 3)], complex), (shared, float)]:
        stack = Stack(pairs, dtype)
        got = stack(t)
        assert got.shape == t.shape + (len(pairs),) and got.dtype == np.dtype(dtype)
        for j, (e, k) in enumerate(pairs):
            _assert_same_bits(got[..., j], _numpy_path(monkeypatch, e, t, k).astype(dtype))
        _assert_same_bits(got, _numpy_path(monkeypatch, stack, t))
    with pytest.raises(ExpressionError, match="order"):
        Stack([(x, 0), (y, -1)], float)


def test_trajectory_flag_and_pole_derivatives_equal_the_generic_stacking(tape, monkeypatch):
    from varipole.poles import ExpressionPoles, PoleSchedule
    from varipole.trajectories import ExpressionTrajectory, Trajectory

    traj = ExpressionTrajectory("0.5*sin(2*pi*t/20) + t", "exp(-t)*sqrt(1 + t**2)")
    poles = ExpressionPoles(["-(1 + 0.25*t) + (1 + 0.25*t)*I", "-(1 + 0.25*t) - (1 + 0.25*t)*I", "-2 - t/4"])
    for t in [np.array(1.3), np.linspace(0.0, 20.0, 4097)]:
        _assert_same_bits(traj.flag(t, 4), _numpy_path(monkeypatch, Trajectory.flag, traj, t, 4))
        _assert_same_bits(poles.derivatives(t, 3),
                          _numpy_path(monkeypatch, PoleSchedule.derivatives, poles, t, 3))
        assert traj(t, 2).shape == t.shape + (2,) and poles(t, 1).shape == t.shape + (3,)
    clone = pickle.loads(pickle.dumps(traj))  # the prepared stacks (interned nodes) are rebuilt
    _assert_same_bits(clone.flag(t, 3), traj.flag(t, 3))
    _assert_same_bits(copy.deepcopy(poles)(t, 1), poles(t, 1))


def test_tape_recording_is_linear_in_the_plan(tape, monkeypatch):
    expr = Expression("*".join(f"sin({k}*t + {k})" for k in range(1, 17)))
    root = expr.derivative(4)  # 155 281 nodes as a tree, 2022 distinct
    plan = expressions._plan(root)
    operands = sum(len(node.children) for node, _ in plan)
    start = time.perf_counter()
    program = tape.Tape.record((root,), np.float64)
    elapsed = time.perf_counter() - start
    assert len(plan) > 2000 and root.size > 150_000
    # at most one instruction per operand, or 2 log2|n| + 1 for x**n (|n| <= 70)
    assert len(program.code) <= operands + 13 * len(plan)
    assert elapsed < 1e-3 * operands + 5.0  # a guard against quadratic work, not a speed figure (5 us per operand)
    t = np.linspace(0.0, 1.0, 300)
    _assert_same_bits(expr(t, 4), _numpy_path(monkeypatch, expr, t, 4))


def test_evaluating_does_not_import_numba():
    """Importing and evaluating stay cheap: the C interpreter runs the tape where it was built, and numba's
    waits for the simulator's backend."""
    from varipole.expressions import _tape

    taped = "is not None" if _tape._c_extension() is not None else "is None"
    code = ("import sys, numpy as np, varipole, varipole.expressions as ex; "
            "e = ex.Expression('sin(t)**2 + 3*I*t'); e(np.linspace(0, 1, 5000), 2); "
            "ex.Stack([(e, 0)], complex)(np.ones(5000)); "
            f"assert 'numba' not in sys.modules and e._tapes.get(2) {taped}")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_numba_tape_runs_once_the_simulators_backend_is_loaded():
    pytest.importorskip("numba")
    code = ("import sys, numpy as np, varipole._jit, varipole.expressions as ex, varipole.expressions._tape as tp; "
            "tp._c_extension.cache_clear(); tp._c_extension = lambda: None; "  # as where the extension was not built
            "e = ex.Expression('sin(t)**2'); e(np.linspace(0, 1, 5000)); "
            "assert tp.vm_kind() == 'numba' and e._tapes[0] is not None and 'numba' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=600)
