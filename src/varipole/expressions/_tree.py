"""The expression tree: immutable, interned nodes, simplifying constructors, symbolic derivatives.

The parser (:mod:`._parse`) builds trees from text, :mod:`varipole.expressions`
evaluates them with numpy, and the compiled tape (:mod:`._tape`) records their
evaluation; all three import this module, which imports none of them.
"""

from __future__ import annotations

import cmath
import functools
import math
import operator
import weakref
from collections.abc import Callable
from typing import Any

import numpy as np

MAX_DERIVATIVE_NODES: int = 200_000
"""Maximum size (nodes, counted as a tree) of a derivative; also bounds the work."""
_FUNCTIONS = ("sin", "cos", "tan", "exp", "log", "sqrt")
_NUMPY: dict[str, Callable[[Any], Any]] = {name: getattr(np, name) for name in _FUNCTIONS}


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

    def _eval(self, v: dict, t: np.ndarray) -> Any:
        """The node's value on ``t`` from its children's values ``v`` (each subclass says how)."""
        raise NotImplementedError(type(self).__name__)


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
