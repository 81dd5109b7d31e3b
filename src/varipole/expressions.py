"""Safe text expressions in ``t`` with exact symbolic derivatives.

Scenario files describe time-varying quantities (trajectories, PD-eigenvalues)
as text such as ``"0.5*sin(2*pi*t/20) + exp(-t)*sqrt(1 + t**2)"``.  The text
is never executed: it is parsed with :func:`ast.parse` and the syntax tree is
checked against a strict whitelist while an immutable expression tree of our
own is built.  Derivatives are computed symbolically on that tree and every
tree is evaluated with numpy, vectorised over ``t``; from :data:`TAPE_FROM`
times on, once the simulator's compiled backend is loaded, the same numpy
operations run instead as a flat tape in a numba interpreter
(:mod:`varipole._tape`), with the same results bit for bit.

Whitelist: int/float literals, the name ``t``, the constants ``pi`` and ``I``
(imaginary unit), binary ``+ - * / **``, unary ``+ -``, parentheses and calls
of ``sin cos tan exp log sqrt`` with one positional argument. The text is
printable ASCII without ``#`` (a comment) or ``\\`` (a line continuation),
and numbers are written in decimal, finite and, unless zero, not rounding to 0.

Limits, so that a hostile file can neither hang nor harm the process:

- :data:`MAX_LENGTH` characters of text, checked before anything else;
- :data:`MAX_DEPTH` levels of bracket nesting (checked on the raw text before
  :func:`ast.parse`) and of syntax-tree nesting;
- :data:`MAX_NODES` syntax-tree nodes;
- a constant exponent must satisfy ``|b| <= MAX_EXPONENT``, checked before any
  folding computes the power;
- a derivative tree may hold at most :data:`MAX_DERIVATIVE_NODES` nodes.
"""

from __future__ import annotations

import ast
import cmath
import functools
import itertools
import math
import operator
import re
import sys
import unicodedata
import weakref
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import _backends
from ._errors import ExpressionError

__all__ = ["MAX_LENGTH", "MAX_NODES", "MAX_DEPTH", "MAX_EXPONENT", "MAX_DERIVATIVE_NODES", "TAPE_FROM",
           "Expression", "Node", "Stack", "parse"]

MAX_LENGTH: int = 1000
"""Maximum length of an expression text, in characters."""
MAX_NODES: int = 500
"""Maximum number of expression nodes in the Python syntax tree."""
MAX_DEPTH: int = 50
"""Maximum nesting depth of brackets and of the syntax tree."""
MAX_EXPONENT: float = 64.0
"""Maximum magnitude of a constant exponent in ``a ** b``."""
MAX_DERIVATIVE_NODES: int = 200_000
"""Maximum size (nodes, counted as a tree) of a derivative; also bounds the work."""
TAPE_FROM: int = 1
"""Times from which evaluation runs on the compiled tape (:mod:`varipole._tape`).

Only once ``varipole._jit`` is imported (the simulator imports it to run its
compiled backend, so numba is present and loaded). Measured crossover: a VM
call costs about as much as numpy spends on two nodes of a tree, so the tape
wins from one point on (8 vs 47 µs for a cubic at one point, 84 vs 450 µs
for a trajectory's flag at 4097); empty arrays stay with numpy.
"""

#: How a number is written: decimal digits, an optional point and exponent.
_DECIMAL = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt")
_ALLOWED = "use t, pi, I and the functions " + ", ".join(_FUNCTIONS)
_NUMPY: dict[str, Callable[[Any], Any]] = {name: getattr(np, name) for name in _FUNCTIONS}
_KINDS = {  # plural names of rejected syntax
    ast.Attribute: "attributes", ast.Subscript: "subscripts", ast.Lambda: "lambdas",
    ast.Compare: "comparisons", ast.BoolOp: "boolean operators", ast.Tuple: "tuples",
    ast.IfExp: "conditional expressions", ast.NamedExpr: "assignment expressions",
    ast.Starred: "starred expressions", ast.JoinedStr: "f-strings", ast.List: "lists",
    ast.Set: "sets", ast.Dict: "dicts",
}
_OPERATORS = {
    ast.FloorDiv: "//", ast.Mod: "%", ast.MatMult: "@", ast.LShift: "<<",
    ast.RShift: ">>", ast.BitOr: "|", ast.BitXor: "^", ast.BitAnd: "&",
    ast.Not: "not", ast.Invert: "~",
}


class _Invalid(ValueError):
    """Internal: the text breaks a rule; turned into ExpressionError with the field."""


class _TooLarge(_Invalid):
    """Internal: a derivative exceeds MAX_DERIVATIVE_NODES."""


# --------------------------------------------------------------------------- nodes
class Node:
    """An immutable node of an expression tree; ``str(node)`` gives a readable form.

    Nodes are hash-consed: structurally equal nodes are the same object, so
    ``is`` compares structure and shared subtrees are stored and evaluated once.

    Attributes
    ----------
    children : tuple of Node
        The operands.
    payload : float, complex, str or None
        Value of a constant, coefficient of a product, name of a function.
    size : int
        Number of nodes of the tree, counting a shared subtree once per use.
    """

    __slots__ = ("children", "payload", "size", "__weakref__")
    children: tuple[Node, ...]
    payload: Any
    size: int

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("expression nodes are immutable")

    def __str__(self) -> str:
        return _walk(_plan(self), lambda node, done: node._render(done))[0]

    def __repr__(self) -> str:
        return f"<Node {self}>"


_INTERNED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def _node(cls: type[Node], payload: Any = None, children: tuple[Node, ...] = ()) -> Any:
    """The unique node of this structure (1.0 and 1+0j are kept apart)."""
    key = (cls, type(payload), payload, tuple(map(id, children)))
    node = _INTERNED.get(key)
    if node is None:
        node = object.__new__(cls)
        object.__setattr__(node, "children", children)
        object.__setattr__(node, "payload", payload)
        object.__setattr__(node, "size", 1 + sum(c.size for c in children))
        _INTERNED[key] = node
    return node


class _Const(Node):
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        return self.payload

    def _diff(self, d: dict) -> Node:
        return _ZERO

    def _render(self, s: dict) -> tuple[str, int]:
        return _format_const(self.payload)


class _T(Node):
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        return t

    def _diff(self, d: dict) -> Node:
        return _ONE

    def _render(self, s: dict) -> tuple[str, int]:
        return "t", 5


class _Add(Node):
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        return functools.reduce(operator.add, (v[id(c)] for c in self.children))

    def _diff(self, d: dict) -> Node:
        return _add(*(d[id(c)] for c in self.children))

    def _render(self, s: dict) -> tuple[str, int]:
        first, *rest = (s[id(c)][0] for c in self.children)
        tail = (f" - {p[1:]}" if p.startswith("-") else f" + {p}" for p in rest)
        return first + "".join(tail), 1


class _Mul(Node):  # payload: the numeric coefficient
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        product = functools.reduce(operator.mul, (v[id(c)] for c in self.children))
        return product if self.payload == 1 else self.payload * product

    def _diff(self, d: dict) -> Node:
        fs, coef = self.children, _const(self.payload)
        return _add(*(_mul(coef, *fs[:i], d[id(f)], *fs[i + 1:])
                      for i, f in enumerate(fs) if not _is_zero(d[id(f)])))

    def _render(self, s: dict) -> tuple[str, int]:
        body = "*".join(_wrap(s[id(c)], 3) for c in self.children)
        if self.payload == 1:
            return body, 2
        if self.payload == -1:
            return "-" + body, 2
        return _wrap(_format_const(self.payload), 2) + "*" + body, 2


class _Pow(Node):
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        base, exponent = v[id(self.children[0])], v[id(self.children[1])]
        if isinstance(self.children[1], _Const) and isinstance(exponent, float) \
                and exponent.is_integer():
            # exact and much faster than pow(); also right for negative real bases
            n, result = abs(int(exponent)), None
            while n:
                if n & 1:
                    result = base if result is None else result * base
                n >>= 1
                base = base * base if n else base
            return 1.0 / result if exponent < 0 else result
        return base ** exponent

    def _diff(self, d: dict) -> Node:
        f, g = self.children
        df, dg = d[id(f)], d[id(g)]
        if isinstance(g, _Const):  # (f**n)' = n f**(n-1) f'
            return _mul(g, _pow(f, _const(g.payload - 1)), df)
        if isinstance(f, _Const):  # (c**g)' = c**g log(c) g'
            return _mul(self, _func("log", f), dg)
        # (f**g)' = f**g (g' log f + g f'/f)
        return _mul(self, _add(_mul(dg, _func("log", f)), _mul(g, df, _pow(f, _MINUS_ONE))))

    def _render(self, s: dict) -> tuple[str, int]:
        base, exponent = self.children
        return f"{_wrap(s[id(base)], 5)}**{_wrap(s[id(exponent)], 5)}", 4


class _Func(Node):  # payload: the function name
    __slots__ = ()

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        return _NUMPY[self.payload](v[id(self.children[0])])

    def _diff(self, d: dict) -> Node:
        arg = self.children[0]
        inner = d[id(arg)]
        return _ZERO if _is_zero(inner) else _mul(_OUTER[self.payload](self, arg), inner)

    def _render(self, s: dict) -> tuple[str, int]:
        return f"{self.payload}({s[id(self.children[0])][0]})", 5


# ------------------------------------------------------ simplifying constructors
def _const(value: complex) -> Node:
    if not cmath.isfinite(value):
        raise _Invalid(f"constant {value!r} is not finite")
    return _node(_Const, value)


def _is_zero(node: Node) -> bool:
    return isinstance(node, _Const) and node.payload == 0


def _add(*terms: Node) -> Node:
    """Sum, flattened; like terms c1*x + c2*x are merged, constants folded last."""
    like: dict[tuple, list] = {}  # factors -> [sum of coefficients, the term when alone]
    const: complex = 0.0
    for term in terms:
        for x in term.children if isinstance(term, _Add) else (term,):
            if isinstance(x, _Const):
                const = const + x.payload
                continue
            coef, rest = (x.payload, x.children) if isinstance(x, _Mul) else (1.0, (x,))
            if rest in like:
                like[rest] = [like[rest][0] + coef, None]
            else:
                like[rest] = [coef, x]
    flat = [x or _mul(_const(c), *rest) for rest, (c, x) in like.items() if c != 0]
    if const != 0 or not flat:
        flat.append(_const(const))
    return flat[0] if len(flat) == 1 else _node(_Add, None, tuple(flat))


def _mul(*factors: Node) -> Node:
    """Product, flattened; numbers go to the coefficient, x**a * x**b -> x**(a+b)."""
    like: dict[Node, list] = {}  # base -> [sum of exponents, the factor when it is alone]
    coef: complex = 1.0
    for factor in factors:
        if isinstance(factor, _Mul):
            coef = coef * factor.payload
        for x in factor.children if isinstance(factor, _Mul) else (factor,):
            if isinstance(x, _Const):
                coef = coef * x.payload
                continue
            base, power = x, 1.0
            if isinstance(x, _Pow) and isinstance(x.children[1], _Const):
                base, power = x.children[0], x.children[1].payload
            if base in like:
                like[base] = [like[base][0] + power, None]
            else:
                like[base] = [power, x]
    flat = [x or _pow(base, _const(p)) for base, (p, x) in like.items() if p != 0]
    if coef == 0 or not flat:
        return _const(coef)
    if coef == 1 and len(flat) == 1:
        return flat[0]
    return _node(_Mul, _const(coef).payload, tuple(flat))


def _pow(base: Node, exponent: Node) -> Node:
    if isinstance(exponent, _Const):
        if exponent.payload == 0:
            return _ONE
        if exponent.payload == 1:
            return base
        if isinstance(base, _Const):
            a, b = base.payload, exponent.payload
            try:
                value = a ** b
            except (ZeroDivisionError, OverflowError):
                raise _Invalid(f"constant power {a!r}**{b!r} is undefined or too large") from None
            if isinstance(value, complex) and not isinstance(a, complex) \
                    and not isinstance(b, complex):
                raise _Invalid(f"constant power ({a!r})**{b!r} is not real; write it with I")
            return _const(value)
    elif isinstance(base, _Const) and base.payload == 1:
        return _ONE
    return _node(_Pow, None, (base, exponent))


def _func(name: str, arg: Node) -> Node:
    if isinstance(arg, _Const):
        module: Any = cmath if isinstance(arg.payload, complex) else math
        try:
            return _const(getattr(module, name)(arg.payload))
        except (ValueError, OverflowError, ZeroDivisionError):
            raise _Invalid(f"{name}({arg.payload!r}) is undefined or overflows; "
                           "use I for complex values") from None
    return _node(_Func, name, (arg,))


_ZERO, _ONE, _MINUS_ONE, _TIME = _const(0.0), _const(1.0), _const(-1.0), _node(_T)
_OUTER: dict[str, Callable[[Node, Node], Node]] = {  # d name(u) / du, given node = name(u)
    "sin": lambda node, u: _func("cos", u),
    "cos": lambda node, u: _mul(_MINUS_ONE, _func("sin", u)),
    "tan": lambda node, u: _add(_ONE, _pow(node, _const(2.0))),
    "exp": lambda node, u: node,
    "log": lambda node, u: _pow(u, _MINUS_ONE),
    "sqrt": lambda node, u: _mul(_const(0.5), _pow(node, _MINUS_ONE)),
}


# -------------------------------------------------------------- tree traversal
def _plan(root: Node) -> list[tuple[Node, list[int]]]:
    """Distinct nodes in post-order, each with the ids no longer needed after it."""
    order: list[Node] = []
    seen: set[int] = set()
    stack: list[tuple[Node, bool]] = [(root, False)]
    while stack:  # iterative: derivative trees may be deeper than the recursion limit
        node, expanded = stack.pop()
        if expanded:
            order.append(node)
        elif id(node) not in seen:
            seen.add(id(node))
            stack.append((node, True))
            stack.extend((c, False) for c in node.children if id(c) not in seen)
    last_use = {id(c): i for i, node in enumerate(order) for c in node.children}
    frees: list[list[int]] = [[] for _ in order]
    for key, i in last_use.items():
        frees[i].append(key)
    return list(zip(order, frees))


def _walk(plan: list[tuple[Node, list[int]]], visit: Callable[[Node, dict], Any]) -> Any:
    """``visit(node, results)`` bottom-up over a plan; the root's result is returned."""
    results: dict[int, Any] = {}
    for node, frees in plan:
        results[id(node)] = visit(node, results)
        for key in frees:  # free intermediate arrays as soon as they are consumed
            del results[key]
    return results[id(plan[-1][0])]


def _differentiate(root: Node) -> Node:
    work = 0
    derivatives: dict[int, Node] = {}
    for node, _ in _plan(root):
        n = len(node.children)
        work += n * n if isinstance(node, _Mul) else n + 1  # product rule is quadratic
        if work > MAX_DERIVATIVE_NODES:
            raise _TooLarge()
        derivatives[id(node)] = node._diff(derivatives)
    result = derivatives[id(root)]
    if result.size > MAX_DERIVATIVE_NODES:
        raise _TooLarge()
    return result


def _format_real(x: float) -> str:
    return str(int(x)) if x.is_integer() and abs(x) < 1e15 else repr(x)


def _format_const(value: complex) -> tuple[str, int]:
    """Text and precedence (1 sum, 2 product, 3 unary minus, 4 power, 5 atom)."""
    if not isinstance(value, complex):
        text = _format_real(float(value))
        return text, 3 if text.startswith("-") else 5
    im = {1.0: "I", -1.0: "-I"}.get(value.imag, f"{_format_real(value.imag)}*I")
    if value.real == 0:
        return im, 5 if im == "I" else 3 if im == "-I" else 2
    sep = f" - {im[1:]}" if im.startswith("-") else f" + {im}"
    return _format_real(value.real) + sep, 1


def _wrap(rendered: tuple[str, int], need: int) -> str:
    text, precedence = rendered
    return text if precedence >= need else f"({text})"


# --------------------------------------------------------------------- parsing
def _snippet(text: str, node: ast.AST | None = None) -> str:
    segment = text if node is None else ast.get_source_segment(text, node) or text
    return repr(segment if len(segment) <= 60 else segment[:57] + "...")


def _check_characters(text: str) -> None:
    """Printable ASCII without ``#`` and ``\\``, before Python's tokenizer sees the text.

    The tokenizer would drop a comment, join lines at a backslash and
    NFKC-normalise identifiers (fullwidth ``ｓｉｎ`` would become ``sin``).
    """
    for column, char in enumerate(text, 1):
        if " " <= char <= "~" and char not in "#\\":
            continue
        if char == "#":
            raise _Invalid(f"'#' at column {column}: comments are not allowed in expressions")
        if char == "\\":
            raise _Invalid(f"'\\' at column {column} is not allowed in expressions")
        if char.isascii():
            raise _Invalid(f"control character U+{ord(char):04X} at column {column} is not allowed in expressions")
        name = unicodedata.name(char, "")
        raise _Invalid(f"non-ASCII character {char!r} (U+{ord(char):04X}{' ' + name if name else ''}) at column "
                       f"{column} is not allowed; expressions are ASCII text")


def _check_text(text: str) -> ast.Expression:
    if not isinstance(text, str):
        raise _Invalid(f"expected a string expression, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise _Invalid(f"expression is too long ({len(text)} > {MAX_LENGTH} characters)")
    _check_characters(text)
    stripped = text.strip()
    if not stripped:
        raise _Invalid("expression is empty")
    # ast.parse itself recurses on nested brackets: bound them on the raw text first
    if max(itertools.accumulate((c in "([{") - (c in ")]}") for c in stripped)) > MAX_DEPTH:
        raise _Invalid(f"expression is nested too deeply (more than {MAX_DEPTH} levels)")
    try:
        tree = ast.parse(stripped, mode="eval")
    except SyntaxError as exc:
        raise _Invalid(f"invalid syntax in expression {_snippet(text)}: {exc.msg}") from None
    except (RecursionError, MemoryError, ValueError) as exc:
        raise _Invalid(f"cannot parse expression {_snippet(text)}: {type(exc).__name__}") from None
    count = sum(isinstance(node, ast.expr) for node in ast.walk(tree))
    if count > MAX_NODES:
        raise _Invalid(f"expression has too many nodes ({count} > {MAX_NODES})")
    stack = [(tree.body, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise _Invalid(f"expression is nested too deeply (more than {MAX_DEPTH} levels)")
        stack.extend((child, depth + 1) for child in ast.iter_child_nodes(node)
                     if isinstance(child, ast.expr))
    return tree


def _convert(node: ast.AST, text: str) -> Node:
    """Translate a whitelisted syntax tree (depth already bounded) into a Node."""
    if isinstance(node, ast.Constant):
        value = node.value
        if isinstance(value, complex):
            raise _Invalid(f"complex literal {_snippet(text, node)} is not allowed; "
                           f"write {_format_real(value.imag)}*I")
        if type(value) not in (int, float):
            raise _Invalid(f"literal {_snippet(text, node)} is not allowed; only numbers are")
        written = ast.get_source_segment(text, node) or ""
        if not _DECIMAL.fullmatch(written):
            raise _Invalid(f"number {_snippet(text, node)} must be written in decimal (digits, an optional "
                           "'.' and exponent such as e-3; no '_', 0x, 0o or 0b)")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise _Invalid(f"number {_snippet(text, node)} is too large (beyond {sys.float_info.max:.4g})")
        if number == 0 and any(c in "123456789" for c in written.lower().partition("e")[0]):
            raise _Invalid(f"number {_snippet(text, node)} is too small: it would be 0")
        return _const(number)
    if isinstance(node, ast.Name):
        named = {"t": _TIME, "pi": _const(math.pi), "I": _const(1j)}.get(node.id)
        if named is not None:
            return named
        if node.id in _FUNCTIONS:
            raise _Invalid(f"function {node.id!r} must be called, as in {node.id}(t)")
        raise _Invalid(f"name {node.id!r} is not allowed; {_ALLOWED}")
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
        operand = _convert(node.operand, text)
        return operand if isinstance(node.op, ast.UAdd) else _mul(_MINUS_ONE, operand)
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult,
                                                            ast.Div, ast.Pow)):
        left, right = _convert(node.left, text), _convert(node.right, text)
        if isinstance(node.op, ast.Add):
            return _add(left, right)
        if isinstance(node.op, ast.Sub):
            return _add(left, _mul(_MINUS_ONE, right))
        if isinstance(node.op, ast.Mult):
            return _mul(left, right)
        if isinstance(node.op, ast.Div):
            if _is_zero(right):
                raise _Invalid(f"division by zero in {_snippet(text, node)}")
            return _mul(left, _pow(right, _MINUS_ONE))
        if isinstance(right, _Const) and abs(right.payload) > MAX_EXPONENT:
            raise _Invalid(f"exponent {right.payload:.6g} is too large in {_snippet(text, node)} "
                           f"(|exponent| must be <= {MAX_EXPONENT:g})")
        if isinstance(left, _Const) and not isinstance(right, _Const) and (
                left.payload == 0 or (not isinstance(left.payload, complex) and left.payload < 0)):
            raise _Invalid(f"the base of {_snippet(text, node)} must be positive "
                           "when the exponent depends on t")
        return _pow(left, right)
    if isinstance(node, ast.Call):
        name = node.func.id if isinstance(node.func, ast.Name) else None
        if name not in _FUNCTIONS:
            raise _Invalid(f"call of {_snippet(text, node.func)} is not allowed; {_ALLOWED}")
        if node.keywords or any(isinstance(arg, ast.Starred) for arg in node.args):
            raise _Invalid(f"{name}() takes no keyword or star arguments")
        if len(node.args) != 1:
            raise _Invalid(f"{name}() takes exactly one argument ({len(node.args)} given)")
        return _func(name, _convert(node.args[0], text))
    if isinstance(node, (ast.BinOp, ast.UnaryOp)):
        op = _OPERATORS.get(type(node.op), type(node.op).__name__)
        raise _Invalid(f"operator {op!r} is not allowed; use + - * / **")
    kind = _KINDS.get(type(node), f"{type(node).__name__} nodes")
    raise _Invalid(f"{kind} are not allowed (found {_snippet(text, node)}); {_ALLOWED}")


# ------------------------------------------------------------------ public API
class Expression:
    """A parsed, validated expression in ``t`` with exact derivatives (immutable).

    Parameters
    ----------
    text : str
        The expression, e.g. ``"3.75e-4*t**3 - 1.125e-2*t**2 + 0.15*t"``.
    field : str, optional
        Name of the scenario key the text came from; used in error messages.

    Raises
    ------
    ExpressionError
        When the text breaks the whitelist or a limit (see the module docstring).
    """

    __slots__ = ("_text", "_field", "_is_complex", "_trees", "_plans", "_tapes")

    def __init__(self, text: str, *, field: str = "expression") -> None:
        try:
            tree = _convert(_check_text(text).body, text.strip())
        except _Invalid as exc:
            raise ExpressionError(field, str(exc)) from None
        self._text, self._field = text, field
        self._trees: list[Node] = [tree]  # derivatives of order 0, 1, ... (cached)
        self._plans: dict[int, list[tuple[Node, list[int]]]] = {}  # evaluation order
        self._tapes: dict[int, Any] = {}  # compiled programs (varipole._tape.Tape) per order
        self._is_complex = any(isinstance(node.payload, complex) for node, _ in self._plan(0))

    @property
    def text(self) -> str:
        """The original text."""
        return self._text

    @property
    def field(self) -> str:
        """The scenario key named in error messages."""
        return self._field

    @property
    def is_complex(self) -> bool:
        """True when the folded tree contains a complex constant (uses ``I``)."""
        return self._is_complex

    def _check_order(self, order: int) -> int:
        if isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer)) \
                or order < 0:
            raise ExpressionError(self._field,
                                  f"derivative order must be an integer >= 0, got {order!r}")
        return int(order)

    def derivative(self, order: int) -> Node:
        """The symbolic ``order``-th derivative with respect to ``t`` (cached).

        Parameters
        ----------
        order : int
            Derivative order, ``>= 0``; 0 gives the expression itself.

        Returns
        -------
        Node
            Immutable tree; ``str()`` of it is a readable, re-parsable form.

        Raises
        ------
        ExpressionError
            Bad ``order``, or the derivative exceeds :data:`MAX_DERIVATIVE_NODES`.
        """
        order = self._check_order(order)
        while len(self._trees) <= order:
            last = self._trees[-1]
            if _is_zero(last):
                return last
            try:
                self._trees.append(_differentiate(last))
            except _TooLarge:
                raise ExpressionError(self._field, (
                    f"derivative of order {len(self._trees)} is too large (more than "
                    f"{MAX_DERIVATIVE_NODES} nodes) for {_snippet(self._text)}")) from None
            except _Invalid as exc:
                raise ExpressionError(self._field, (
                    f"derivative of order {len(self._trees)} of {_snippet(self._text)}: {exc}"
                    )) from None
        return self._trees[order]

    def _plan(self, order: int) -> list[tuple[Node, list[int]]]:
        if order not in self._plans:
            self._plans[order] = _plan(self.derivative(order))
        return self._plans[order]

    def __call__(self, t: ArrayLike, order: int = 0) -> np.ndarray:
        """Evaluate the ``order``-th derivative at ``t``.

        Parameters
        ----------
        t : array_like of float, shape (...)
            Times (s).
        order : int, optional
            Derivative order, ``>= 0``.

        Returns
        -------
        numpy.ndarray, shape (...)
            Same shape as ``np.asarray(t)``; float64, or complex128 when
            :attr:`is_complex`.  Real ``log``/``sqrt`` of negative numbers give
            nan (no warning); callers check finiteness.

        Raises
        ------
        ExpressionError
            As :meth:`derivative`.
        """
        dtype = np.complex128 if self._is_complex else np.float64
        times = np.asarray(t, dtype=dtype)
        order = self._check_order(order)
        plan = self._plan(order)
        flat = times.reshape(-1)
        tapes = _tape_module(flat.size, self._is_complex)
        if tapes is not None and order not in self._tapes:
            self._tapes[order] = tapes.Tape.record((plan[-1][0],), dtype)  # None: not reproducible
        if tapes is not None and self._tapes[order] is not None:
            out = np.empty((flat.size, 1), dtype=dtype)
            self._tapes[order].run(np.ascontiguousarray(flat), out, np.zeros(1, dtype=np.int64))
            return out.reshape(times.shape)
        with np.errstate(all="ignore"):
            value = _walk(plan, lambda node, v: node._eval(v, flat))
        out = np.empty(flat.shape, dtype=dtype)
        out[...] = value
        return out.reshape(times.shape)

    def __reduce__(self) -> tuple:  # pickle as text: nodes are interned per process
        return functools.partial(Expression, field=self._field), (self._text,)

    def __str__(self) -> str:
        return str(self._trees[0])

    def __repr__(self) -> str:
        return f"Expression({self._text!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Expression) and other._text == self._text

    def __hash__(self) -> int:
        return hash(self._text)


def parse(text: str, *, field: str = "expression") -> Expression:
    """Parse ``text`` into an :class:`Expression` (see there); raises ExpressionError."""
    return Expression(text, field=field)


class Stack:
    """Derivatives of several expressions, evaluated together at the same times.

    Column ``j`` of a result is ``e(t, k)`` for ``(e, k) = pairs[j]``, cast to
    ``dtype``. Prepared once: on the compiled tape the real columns run as one
    program and the complex ones as another, so work that columns share
    (``t**2`` in ``x`` and in ``y'``) is done once.

    Parameters
    ----------
    pairs : sequence of (Expression, int)
        Expressions and derivative orders.
    dtype : type
        ``float`` or ``complex``: the dtype of the results.

    Raises
    ------
    ExpressionError
        As :meth:`Expression.derivative`, for the first pair that fails.
    """

    __slots__ = ("_pairs", "_dtype", "_groups", "_tapes")

    def __init__(self, pairs: Sequence[tuple[Expression, int]], dtype: type) -> None:
        self._pairs = tuple(pairs)
        self._dtype = np.dtype(dtype)
        roots = [e.derivative(k) for e, k in self._pairs]
        self._groups = []  # (complex?, columns, their trees) of each kind present
        for is_complex in (False, True):
            columns = [j for j, (e, _) in enumerate(self._pairs) if e.is_complex == is_complex]
            if columns:
                self._groups.append((is_complex, np.array(columns, dtype=np.int64), tuple(roots[j] for j in columns)))
        self._tapes: dict[bool, Any] = {}  # varipole._tape.Tape per kind, on first use

    def __call__(self, t: ArrayLike) -> np.ndarray:
        """Evaluate at ``t``.

        Parameters
        ----------
        t : array_like of float, shape (...)
            Times (s).

        Returns
        -------
        numpy.ndarray, shape (..., len(pairs))
        """
        times = np.asarray(t, dtype=float)
        flat = np.ascontiguousarray(times.reshape(-1))
        out = np.empty((flat.size, len(self._pairs)), dtype=self._dtype)
        for is_complex, columns, roots in self._groups:
            tape = self._tape(flat.size, is_complex, roots)
            if tape is not None:
                tape.run(flat, out, columns)  # a complex tape reads real t as t + 0j
                continue
            for j in columns:
                e, k = self._pairs[j]
                out[:, j] = e(flat, k)
        return out.reshape(times.shape + (len(self._pairs),))

    def _tape(self, size: int, is_complex: bool, roots: tuple[Node, ...]) -> Any:
        """The compiled tape of one kind's columns, or None for numpy."""
        # complex columns of a real result stay with numpy: its cast (and warning)
        tapes = _tape_module(size, is_complex) if self._dtype.kind == "c" or not is_complex else None
        if tapes is None:
            return None
        if is_complex not in self._tapes:  # None if not reproducible
            self._tapes[is_complex] = tapes.Tape.record(roots, np.complex128 if is_complex else np.float64)
        return self._tapes[is_complex]


def _tape_module(size: int, is_complex: bool) -> Any:
    """:mod:`varipole._tape` if ``size`` points of a (complex) tree should run on it, else None.

    Never imports numba itself: the tape is used only once ``varipole._jit``
    has been imported (see :data:`TAPE_FROM`).
    """
    if size < TAPE_FROM or _backends.get("numba") is None:
        return None
    tapes = _import_tape()
    return tapes if tapes.COMPLEX or not is_complex else None


@functools.cache
def _import_tape() -> Any:
    from . import _tape

    return _tape
