"""Text to tree: the whitelist, checked on the characters, the brackets and Python's syntax tree.

The text is never executed: :func:`ast.parse` reads it, and :func:`_convert`
builds a tree of :mod:`._tree` from the whitelisted nodes only.
"""

from __future__ import annotations

import ast
import itertools
import math
import re
import sys
import unicodedata

from ._tree import (
    _FUNCTIONS,
    _MINUS_ONE,
    _TIME,
    Node,
    _add,
    _Const,
    _const,
    _format_real,
    _func,
    _Invalid,
    _is_zero,
    _mul,  # fmt: skip
    _pow,
)

MAX_LENGTH: int = 1000
"""Maximum length of an expression text, in characters."""
MAX_NODES: int = 500
"""Maximum number of expression nodes in the Python syntax tree."""
MAX_DEPTH: int = 50
"""Maximum nesting depth of brackets and of the syntax tree."""
MAX_EXPONENT: float = 64.0
"""Maximum magnitude of a constant exponent in ``a ** b``."""

#: How a number is written: decimal digits, an optional point and exponent.
_DECIMAL = re.compile(r"(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_ALLOWED = "use t, pi, I and the functions " + ", ".join(_FUNCTIONS)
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
