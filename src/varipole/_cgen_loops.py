"""Kernels with loops and branches translated into C: the PD-spectral synthesis of :mod:`varipole._synthesis`.

:mod:`varipole._cgen` translates the straight-line kernels of the models and
laws by inlining them. The synthesis is written under looser rules (loops over
``range``, ``if``, arrays indexed by loop variables, writes into arrays its
caller built; see :mod:`varipole._synthesis`), so it is translated function by
function instead: each Python function becomes one ``static`` C function, each
local variable one C variable of the type its first assignment gives (``long``
for integers, ``double`` for reals, ``int`` for truth values), each array an
``arr`` (data, shape and strides, so that a view such as ``tr[:, 0]`` is one
too). A function returning a tuple writes it through pointers.

The arithmetic is the Python source's, operation by operation and in its
order (and compiled without contraction into fused multiply-adds), so the C
synthesis gives the numpy path's bits.
"""

from __future__ import annotations

import ast
import types
from pathlib import Path

__all__ = ["FUNCTIONS", "TranslationError", "translate_module"]

#: numpy functions a kernel may call, and their C twins (numpy's NaN rules kept by the ``np_`` helpers).
FUNCTIONS = {
    "cos": "cos", "sin": "sin", "tan": "tan", "sqrt": "sqrt", "exp": "exp", "log": "log", "tanh": "tanh",
    "arctan": "atan", "arctan2": "atan2", "hypot": "hypot", "abs": "fabs", "absolute": "fabs",
    "copysign": "copysign", "maximum": "np_maximum", "minimum": "np_minimum",
}  # fmt: skip


class TranslationError(ValueError):
    """A kernel uses something the translation to C does not know."""


_DOUBLE, _LONG, _BOOL, _ARRAY = "double", "long", "int", "arr"
_C_TYPES = {_DOUBLE: "double", _LONG: "long", _BOOL: "int", _ARRAY: "arr"}


class _Function:
    """One Python function being translated for one tuple of argument types."""

    def __init__(self, module: "_Module", fn: ast.FunctionDef, arg_types: tuple[str, ...]):
        self.module, self.fn = module, fn
        self.types: dict[str, str] = dict(zip((a.arg for a in fn.args.args), arg_types))
        self.params = [a.arg for a in fn.args.args]
        self.locals: list[str] = []
        self.returns: tuple[str, ...] | None = None
        self.body: list[str] = []
        self.name = f"{fn.name}_{''.join(t[0] for t in arg_types)}"

    def fail(self, node: ast.AST, what: str) -> TranslationError:
        return TranslationError(f"{self.module.path}:{getattr(node, 'lineno', '?')}: {what} cannot be translated to C")

    # --- expressions: (C text, type) -------------------------------------------------------------

    def expr(self, node: ast.AST) -> tuple[str, str]:
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool):
                return str(int(node.value)), _BOOL
            if isinstance(node.value, int):
                return f"{node.value}L", _LONG
            if isinstance(node.value, float):
                return repr(node.value), _DOUBLE
        elif isinstance(node, ast.Name):
            if node.id in self.types:
                return node.id, self.types[node.id]
            value = getattr(self.module.module, node.id, None)
            if isinstance(value, bool):
                return str(int(value)), _BOOL
            if isinstance(value, int):
                return f"{value}L", _LONG
            if isinstance(value, float):  # numpy's float64 too
                return repr(float(value)), _DOUBLE
        elif isinstance(node, ast.BinOp):
            ops = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
            if type(node.op) in ops:
                (a, ta), (b, tb) = self.expr(node.left), self.expr(node.right)
                if isinstance(node.op, ast.Div) or _DOUBLE in (ta, tb):
                    return f"((double){a} {ops[type(node.op)]} (double){b})", _DOUBLE
                return f"({a} {ops[type(node.op)]} {b})", _LONG
        elif isinstance(node, ast.UnaryOp):
            a, ta = self.expr(node.operand)
            if isinstance(node.op, ast.USub):
                return f"(-{a})", ta
            if isinstance(node.op, ast.Not):
                return f"(!{a})", _BOOL
        elif isinstance(node, ast.Compare) and len(node.ops) == 1:
            ops = {ast.Gt: ">", ast.Lt: "<", ast.GtE: ">=", ast.LtE: "<=", ast.Eq: "==", ast.NotEq: "!="}
            if type(node.ops[0]) in ops:
                (a, _), (b, _) = self.expr(node.left), self.expr(node.comparators[0])
                return f"({a} {ops[type(node.ops[0])]} {b})", _BOOL
        elif isinstance(node, ast.BoolOp):
            op = " || " if isinstance(node.op, ast.Or) else " && "
            return "(" + op.join(self.expr(v)[0] for v in node.values) + ")", _BOOL
        elif isinstance(node, ast.Subscript):
            return self.subscript(node)
        elif isinstance(node, ast.Call) and not node.keywords:
            return self.call(node)
        raise self.fail(node, f"the expression {ast.unparse(node)!r}")

    def subscript(self, node: ast.Subscript) -> tuple[str, str]:
        v = node.value
        if (isinstance(v, ast.Attribute) and v.attr == "shape" and isinstance(v.value, ast.Name)
                and self.types.get(v.value.id) == _ARRAY):  # fmt: skip
            d, _ = self.expr(node.slice)
            return f"{v.value.id}.sh[{d}]", _LONG
        if isinstance(v, ast.Name) and self.types.get(v.id) == _ARRAY:
            idx = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
            parts = []
            for d, i in enumerate(idx):
                text, t = self.expr(i)
                if t != _LONG:
                    raise self.fail(node, "an index that is not an integer")
                parts.append(f"({text}) * {v.id}.st[{d}]")
            return f"{v.id}.p[{' + '.join(parts)}]", _DOUBLE
        raise self.fail(node, f"the subscript {ast.unparse(node)!r}")

    def call(self, node: ast.Call) -> tuple[str, str]:
        f = node.func
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in ("np", "numpy"):
            if f.attr not in FUNCTIONS:
                raise self.fail(node, f"np.{f.attr}")
            return f"{FUNCTIONS[f.attr]}({', '.join(self.expr(a)[0] for a in node.args)})", _DOUBLE
        if isinstance(f, ast.Name) and f.id in self.module.defs:
            args = [self.expr(a) for a in node.args]
            callee = self.module.function(f.id, tuple(t for _, t in args))
            if callee.returns is not None and len(callee.returns) > 1:
                raise self.fail(node, f"{f.id}'s tuple result used as a value")
            ret = callee.returns[0] if callee.returns else "void"
            return f"{callee.name}({', '.join(a for a, _ in args)})", ret
        raise self.fail(node, f"the call {ast.unparse(node)!r}")

    # --- statements ---------------------------------------------------------------------------------

    def declare(self, name: str, t: str, node: ast.AST) -> None:
        if name in self.types:
            if self.types[name] != t and not (self.types[name] == _DOUBLE and t in (_LONG, _BOOL)):
                raise self.fail(node, f"{name!r}, given a {t} after a {self.types[name]},")
            return
        self.types[name] = t
        self.locals.append(name)

    def assign(self, targets: list[ast.AST], values: list[tuple[str, str]], node: ast.AST, indent: str) -> None:
        temps = []
        if len(targets) > 1:  # Python evaluates every right-hand side before the first store
            for k, (text, t) in enumerate(values):
                tmp = f"_v{self.module.counter()}"
                self.body.append(f"{indent}const {_C_TYPES[t]} {tmp} = {text};")
                temps.append((tmp, t))
            values = temps
        for target, (text, t) in zip(targets, values):
            if isinstance(target, ast.Name):
                self.declare(target.id, t, node)
                self.body.append(f"{indent}{target.id} = {text};")
            elif isinstance(target, ast.Subscript):
                lhs, _ = self.subscript(target)
                self.body.append(f"{indent}{lhs} = {text};")
            else:
                raise self.fail(node, "an assignment target")

    def statements(self, stmts: list[ast.stmt], indent: str) -> None:
        for st in stmts:
            if isinstance(st, ast.Expr) and isinstance(st.value, ast.Constant):
                continue  # a docstring
            if isinstance(st, ast.Expr) and isinstance(st.value, ast.Call):
                self.body.append(f"{indent}{self.expr(st.value)[0]};")
            elif isinstance(st, ast.Assign) and len(st.targets) == 1:
                self.assignment(st, indent)
            elif isinstance(st, ast.For) and isinstance(st.target, ast.Name) and not st.orelse:
                self.loop(st, indent)
            elif isinstance(st, ast.If):
                cond, _ = self.expr(st.test)
                self.body.append(f"{indent}if ({cond}) {{")
                self.statements(st.body, indent + "    ")
                if st.orelse:
                    self.body.append(f"{indent}}} else {{")
                    self.statements(st.orelse, indent + "    ")
                self.body.append(f"{indent}}}")
            elif isinstance(st, ast.Return):
                self.ret(st, indent)
            else:
                raise self.fail(st, f"the statement {type(st).__name__}")

    def assignment(self, st: ast.Assign, indent: str) -> None:
        target, value = st.targets[0], st.value
        targets = target.elts if isinstance(target, ast.Tuple) else [target]
        if isinstance(value, ast.Tuple):
            if len(value.elts) != len(targets):
                raise self.fail(st, "an unpacking of another size")
            self.assign(targets, [self.expr(v) for v in value.elts], st, indent)
            return
        if len(targets) > 1 and isinstance(value, ast.Call) and isinstance(value.func, ast.Name):
            args = [self.expr(a) for a in value.args]
            callee = self.module.function(value.func.id, tuple(t for _, t in args))
            if callee.returns is None or len(callee.returns) != len(targets):
                raise self.fail(st, f"an unpacking of {value.func.id}'s result")
            outs = [f"_r{self.module.counter()}" for _ in targets]
            for o, t in zip(outs, callee.returns):
                self.body.append(f"{indent}{_C_TYPES[t]} {o};")
            call_args = ", ".join([a for a, _ in args] + [f"&{o}" for o in outs])
            self.body.append(f"{indent}{callee.name}({call_args});")
            self.assign(targets, list(zip(outs, callee.returns)), st, indent)
            return
        self.assign(targets, [self.expr(value)], st, indent)

    def loop(self, st: ast.For, indent: str) -> None:
        call = st.iter
        if not (isinstance(call, ast.Call) and isinstance(call.func, ast.Name) and call.func.id == "range"):
            raise self.fail(st, "a loop not over range()")
        bounds = [self.expr(a) for a in call.args]
        if any(t != _LONG for _, t in bounds) or not 1 <= len(bounds) <= 3:
            raise self.fail(st, "a range() of non-integers")
        start, stop, step = ("0L", bounds[0][0], "1L") if len(bounds) == 1 else (
            bounds[0][0], bounds[1][0], bounds[2][0] if len(bounds) == 3 else "1L")  # fmt: skip
        var = st.target.id
        self.declare(var, _LONG, st)
        step_value = call.args[2] if len(call.args) == 3 else None
        negative = isinstance(step_value, ast.UnaryOp) and isinstance(step_value.op, ast.USub)
        self.body.append(f"{indent}for ({var} = {start}; {var} {'>' if negative else '<'} {stop}; {var} += {step}) {{")
        self.statements(st.body, indent + "    ")
        self.body.append(f"{indent}}}")

    def ret(self, st: ast.Return, indent: str) -> None:
        if st.value is None:
            raise self.fail(st, "a bare return")
        v = st.value
        if isinstance(v, ast.Call) and isinstance(v.func, ast.Name) and v.func.id in self.module.defs:
            args = [self.expr(a) for a in v.args]
            callee = self.module.function(v.func.id, tuple(t for _, t in args))
            if callee.returns is not None and len(callee.returns) > 1:  # pass our own result pointers on
                if self.returns is not None and self.returns != callee.returns:
                    raise self.fail(st, "returns of different types")
                self.returns = callee.returns
                outs = ", ".join(f"_out{k}" for k in range(len(callee.returns)))
                self.body.append(f"{indent}{callee.name}({', '.join(a for a, _ in args)}, {outs});")
                self.body.append(f"{indent}return;")
                return
        values = [self.expr(v) for v in st.value.elts] if isinstance(st.value, ast.Tuple) else [self.expr(st.value)]
        kinds = tuple(t for _, t in values)
        if self.returns is not None and self.returns != kinds:
            raise self.fail(st, "returns of different types")
        self.returns = kinds
        if len(values) == 1:
            self.body.append(f"{indent}return {values[0][0]};")
        else:
            for k, (text, _) in enumerate(values):
                self.body.append(f"{indent}*_out{k} = {text};")
            self.body.append(f"{indent}return;")

    def source(self) -> str:
        self.statements(self.fn.body, "    ")
        params = [f"{_C_TYPES[self.types[p]]} {p}" for p in self.params]
        rets = self.returns or ()
        if len(rets) > 1:
            params += [f"{_C_TYPES[t]} *_out{k}" for k, t in enumerate(rets)]
        ret = _C_TYPES[rets[0]] if len(rets) == 1 else "void"
        decls = [f"    {_C_TYPES[self.types[v]]} {v};" for v in self.locals]
        return f"static inline __attribute__((always_inline)) {ret} {self.name}({', '.join(params) or 'void'}) {{\n" + "\n".join(decls + self.body) + "\n}\n"


class _Module:
    """The functions of one module, translated on demand for the argument types of their calls."""

    def __init__(self, module: types.ModuleType):
        self.module = module
        self.path = Path(module.__file__).name
        tree = ast.parse(Path(module.__file__).read_text(encoding="utf-8"))
        self.defs = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
        self.done: dict[tuple, _Function] = {}
        self.order: list[_Function] = []
        self._count = 0

    def counter(self) -> int:
        self._count += 1
        return self._count

    def function(self, name: str, arg_types: tuple[str, ...]) -> _Function:
        key = (name, arg_types)
        if key not in self.done:
            f = _Function(self, self.defs[name], arg_types)
            self.done[key] = f
            text = f.source()  # callees are translated (and ordered) before their callers
            self.order.append(f)
            f.text = text  # type: ignore[attr-defined]
        return self.done[key]


def translate_module(module: types.ModuleType, entry: str, arg_types: tuple[str, ...]) -> tuple[str, str]:
    """``(C source, C name)`` of ``module.entry`` for the argument types and of every function it calls."""
    m = _Module(module)
    top = m.function(entry, arg_types)
    return "\n".join(f.text for f in m.order), top.name  # type: ignore[attr-defined]
