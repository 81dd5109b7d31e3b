"""Kernels with loops and branches translated into C: the PD-spectral synthesis of :mod:`varipole._synthesis`.

:mod:`varipole._cgen` translates the straight-line kernels of the models and
laws by inlining them. The synthesis is written under looser rules (loops over
``range``, ``if``, arrays indexed by loop variables, writes into arrays its
caller built; see :mod:`varipole._synthesis`), so it is translated function by
function instead: each Python function becomes one ``static`` C function, each
local variable one C variable of the type its first assignment gives (``long``
for integers, ``double`` for reals, ``long`` for truth values: on Linux and
macOS as wide as a ``double``, so that a loop mixing both vectorises), each array an
``arr`` (data, shape and strides, so that a view such as ``tr[:, 0]`` is one
too). A function returning a tuple writes it through pointers.

The arithmetic is the Python source's, operation by operation and in its
order (and compiled without contraction into fused multiply-adds), so the C
synthesis gives the numpy path's bits.

``translate_module(..., lanes=True)`` translates the same functions for
:data:`LANES` time points at once (:class:`_LaneFunction`): every operation a
loop over the points, which the compiler turns into vector instructions (the
synthesis of the third order 2.2 times faster than point by point, the same
bits), the C extension's synthesis.
"""

from __future__ import annotations

import ast
import types
from pathlib import Path

__all__ = ["FUNCTIONS", "LANES", "TranslationError", "translate_module"]

#: numpy functions a kernel may call, and their C twins (numpy's NaN rules kept by the ``np_`` helpers).
FUNCTIONS = {
    "cos": "cos", "sin": "sin", "tan": "tan", "sqrt": "sqrt", "exp": "exp", "log": "log", "tanh": "tanh",
    "arctan": "atan", "arctan2": "atan2", "hypot": "hypot", "abs": "fabs", "absolute": "fabs",
    "copysign": "copysign", "maximum": "np_maximum", "minimum": "np_minimum",
}  # fmt: skip


class TranslationError(ValueError):
    """A kernel uses something the translation to C does not know."""


_DOUBLE, _LONG, _BOOL, _ARRAY = "double", "long", "int", "arr"
_C_TYPES = {_DOUBLE: "double", _LONG: "long", _BOOL: "long", _ARRAY: "arr"}


def _targets(st: ast.Assign) -> list[ast.expr]:
    """The names or entries an assignment ``a, b = ...`` (or ``a = ...``) stores into."""
    target = st.targets[0]
    return list(target.elts) if isinstance(target, ast.Tuple) else [target]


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

    def variable(self, name: str) -> str:
        """The C spelling of the declared local ``name`` as an assignment's target."""
        return name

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
                self.body.append(f"{indent}{self.variable(target.id)} = {text};")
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
        value, targets = st.value, _targets(st)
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


#: Points one call of a lane translation (:class:`_LaneFunction`) works on together.
LANES = 8

_LANE = "lane "  # prefix of the type of a value that differs between the lanes: "lane double", ...
_LANE_LOOP = "_Pragma(\"omp simd\") for (int _ln = 0; _ln < SYNTHESIS_LANES; _ln++)"


class _LaneFunction(_Function):
    """One Python function translated for :data:`LANES` points at once, in C loops the compiler vectorises.

    Each array holds every point's entry side by side: the entry ``[k, j]`` of lane ``_ln`` at
    ``p[k * st[0] + j * st[1] + _ln]`` (the strides count lanes). Values that may differ between the
    points (every real and truth value, the integers computed from them) are C arrays of one entry per
    lane; the integers that cannot (loop variables, sizes) stay single. Each statement becomes one loop
    over the lanes, in which each lane does the scalar translation's operations in its order (the same
    bits); an ``if`` on a value that differs between lanes runs its body lane by lane, and a function of
    arrays called there runs in its scalar translation on the lane's view of the arrays (``lane_view``:
    the pivot's row exchange). Functions of numbers only (``cmul``) are the scalar translation's, inlined
    in the loop. Results are written through pointers to lane arrays.
    """

    def __init__(self, module: "_Module", fn: ast.FunctionDef, arg_types: tuple[str, ...]):
        super().__init__(module, fn, arg_types)
        letters = {_ARRAY: "a", _LONG: "l", _LANE + _DOUBLE: "D", _LANE + _LONG: "L", _LANE + _BOOL: "I"}
        self.name = f"{fn.name}_lanes_{''.join(letters[t] for t in arg_types)}"
        self.uniform = self._uniform_names()
        self.in_lane = False  # inside a loop over the lanes (or a lane's if): names read as name[_ln]
        self._closed_lane: tuple[int, str] | None = None  # (lines, indent) just after a lane loop's closing brace

    # which names hold one value for every lane
    def _uniform_expr(self, node: ast.AST, uniform: set[str]) -> bool:
        if isinstance(node, ast.Constant):
            return isinstance(node.value, int) and not isinstance(node.value, bool)
        if isinstance(node, ast.Name):
            if node.id in self.types:
                return self.types[node.id] == _LONG
            return node.id in uniform or isinstance(getattr(self.module.module, node.id, None), int)
        if isinstance(node, ast.Subscript):
            v = node.value
            return isinstance(v, ast.Attribute) and v.attr == "shape"
        if isinstance(node, ast.BinOp) and not isinstance(node.op, ast.Div):
            return self._uniform_expr(node.left, uniform) and self._uniform_expr(node.right, uniform)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            return self._uniform_expr(node.operand, uniform)
        if isinstance(node, ast.Compare) and len(node.ops) == 1:
            return self._uniform_expr(node.left, uniform) and self._uniform_expr(node.comparators[0], uniform)
        return False

    def _uniform_names(self) -> set[str]:
        """Locals assigned only integers that are the same in every lane, outside ifs on lane values."""
        assigned: dict[str, list] = {}
        loops: set[str] = set()

        def walk(stmts: list[ast.stmt], varying: list[ast.AST]) -> None:
            for st in stmts:
                if isinstance(st, ast.Assign):
                    targets = _targets(st)
                    if isinstance(st.value, ast.Tuple) and len(st.value.elts) == len(targets):
                        values = list(st.value.elts)
                    else:  # one value, or a tuple a call returns (which differs between lanes)
                        values = [st.value] if len(targets) == 1 else [None] * len(targets)
                    for t, v in zip(targets, values):
                        if isinstance(t, ast.Name):
                            assigned.setdefault(t.id, []).append((v, tuple(varying)))
                elif isinstance(st, ast.For):
                    loops.add(st.target.id)
                    walk(st.body, varying)
                elif isinstance(st, ast.If):
                    walk(st.body, varying + [st.test])
                    walk(st.orelse, varying + [st.test])

        walk(self.fn.body, [])
        uniform = set(assigned) | loops
        while True:
            keep = loops | {name for name in assigned if name in uniform and all(
                v is not None and self._uniform_expr(v, uniform) and all(self._uniform_expr(c, uniform) for c in conds)
                for v, conds in assigned[name])}  # fmt: skip
            if keep == uniform:
                return uniform
            uniform = keep

    def lane_type(self, name: str) -> str | None:
        t = self.types.get(name)
        return t[len(_LANE):] if t is not None and t.startswith(_LANE) else None

    # --- expressions ---------------------------------------------------------------------------------

    def expr(self, node: ast.AST) -> tuple[str, str]:
        if isinstance(node, ast.Name) and self.lane_type(node.id) is not None:
            if not self.in_lane:
                raise self.fail(node, f"{node.id!r}, a value per lane, read outside a loop over the lanes,")
            return f"{node.id}[_ln]", self.lane_type(node.id)
        if isinstance(node, ast.BoolOp) and self.in_lane:  # no short cut: both sides are pure, and | vectorises
            op = " | " if isinstance(node.op, ast.Or) else " & "
            return "(" + op.join(f"({self.expr(v)[0]} != 0)" for v in node.values) + ")", _BOOL
        return super().expr(node)

    def subscript(self, node: ast.Subscript) -> tuple[str, str]:
        text, t = super().subscript(node)
        if t == _DOUBLE:  # an array's entry: this lane's
            if not self.in_lane:
                raise self.fail(node, "an array entry read outside a loop over the lanes")
            return f"{text[:-1]} + _ln]", t
        return text, t

    def call(self, node: ast.Call) -> tuple[str, str]:
        f = node.func
        if isinstance(f, ast.Name) and f.id in self.module.defs:
            args = [self.expr(a) for a in node.args]
            if any(t == _ARRAY for _, t in args):  # a lane's call of a function of arrays, on its views
                if not self.in_lane:
                    raise self.fail(node, f"{f.id}'s result used as a value")
                callee = self.module.function(f.id, tuple(t for _, t in args))
                views = [f"lane_view({a}, _ln)" if t == _ARRAY else a for a, t in args]
                if callee.returns:
                    raise self.fail(node, f"{f.id}'s result used in a lane's if")
                return f"{callee.name}({', '.join(views)})", "void"
        return super().call(node)

    # --- statements -------------------------------------------------------------------------------------

    def declare(self, name: str, t: str, node: ast.AST) -> None:
        if name not in self.types and name not in self.uniform:
            t = _LANE + t
        elif name in self.types and self.lane_type(name) is not None:
            if self.lane_type(name) != t and not (self.lane_type(name) == _DOUBLE and t in (_LONG, _BOOL)):
                raise self.fail(node, f"{name!r}, given a {t} after a {self.lane_type(name)},")
            return
        super().declare(name, t, node)

    def variable(self, name: str) -> str:
        return f"{name}[_ln]" if self.lane_type(name) is not None else name

    def lanes(self, emit, indent: str) -> None:
        """``emit(indent)`` inside a loop over the lanes (unless already in one).

        Right after another lane loop at the same indent, inside that one: each lane's operations keep their
        order (a lane reads and writes only its own entries), and the compiler can keep what one statement
        leaves for the next in registers instead of a lane array in memory.
        """
        if self.in_lane:
            emit(indent)
            return
        if self._closed_lane == (len(self.body), indent):
            self.body.pop()  # reopen the loop just closed
        else:
            self.body.append(f"{indent}{_LANE_LOOP} {{")
        self.in_lane = True
        try:
            emit(indent + "    ")
        finally:
            self.in_lane = False
        self.body.append(f"{indent}}}")
        self._closed_lane = (len(self.body), indent)

    def _is_uniform(self, targets: list[ast.AST]) -> bool:
        return all(isinstance(t, ast.Name) and t.id in self.uniform for t in targets)

    def _array_call(self, value: ast.AST) -> bool:
        return (isinstance(value, ast.Call) and isinstance(value.func, ast.Name) and value.func.id in self.module.defs
                and any(self._is_array(a) for a in value.args))  # fmt: skip

    def _is_array(self, node: ast.AST) -> bool:
        return isinstance(node, ast.Name) and self.types.get(node.id) == _ARRAY

    def lane_call(self, value: ast.Call, indent: str) -> tuple["_Function", list[str]]:
        """Call the lane translation of a function of arrays; returns the callee and its result arrays."""
        args, kinds = [], []
        for a in value.args:
            if isinstance(a, ast.Name) and self.lane_type(a.id) is not None:
                args.append(a.id)
                kinds.append(self.types[a.id])
            else:
                if not self._uniform_expr(a, self.uniform) and not self._is_array(a):
                    raise self.fail(a, "an argument that differs between lanes and is not a name")
                text, t = _Function.expr(self, a)
                args.append(text)
                kinds.append(t)
        callee = self.module.function(value.func.id, tuple(kinds), lanes=True)
        outs = [f"_r{self.module.counter()}" for _ in callee.returns or ()]
        for o, t in zip(outs, callee.returns or ()):
            self.body.append(f"{indent}{_C_TYPES[t]} {o}[SYNTHESIS_LANES];")
        self.body.append(f"{indent}{callee.name}({', '.join(args + outs)});")
        return callee, outs

    def statements(self, stmts: list[ast.stmt], indent: str) -> None:
        for st in stmts:
            if isinstance(st, ast.Expr) and isinstance(st.value, ast.Constant):
                continue
            if self.in_lane or isinstance(st, (ast.For, ast.Return)):
                super().statements([st], indent)
            elif isinstance(st, ast.If):
                if self._uniform_expr(st.test, self.uniform):
                    super().statements([st], indent)
                else:  # lane by lane
                    self.lanes(lambda ind, st=st: super(_LaneFunction, self).statements([st], ind), indent)
            elif isinstance(st, ast.Expr) and self._array_call(st.value):
                self.lane_call(st.value, indent)
            elif isinstance(st, ast.Assign) and self._array_call(st.value):
                targets = _targets(st)
                callee, outs = self.lane_call(st.value, indent)
                if len(outs) != len(targets):
                    raise self.fail(st, f"an unpacking of {st.value.func.id}'s result")
                rets = callee.returns or ()
                self.lanes(lambda ind: self.assign(targets, [(f"{o}[_ln]", t) for o, t in zip(outs, rets)], st, ind),
                           indent)  # fmt: skip
            elif isinstance(st, ast.Assign) and self._is_uniform(_targets(st)):
                super().statements([st], indent)
            else:
                self.lanes(lambda ind, st=st: super(_LaneFunction, self).statements([st], ind), indent)

    def ret(self, st: ast.Return, indent: str) -> None:
        if self.in_lane:  # a C return there would end every lane's function
            raise self.fail(st, "a return inside an if on values that differ between lanes")
        v = st.value
        if v is not None and self._array_call(v):
            callee, outs = self.lane_call(v, indent)
            self._set_returns(callee.returns or (), st)
            self.lanes(lambda ind: self.body.extend(
                f"{ind}_out{k}[_ln] = {o}[_ln];" for k, o in enumerate(outs)), indent)  # fmt: skip
            self.body.append(f"{indent}return;")
            return
        if v is None:
            raise self.fail(st, "a bare return")
        values: list[tuple[str, str]] = []

        def emit(ind: str) -> None:
            values[:] = [self.expr(e) for e in (v.elts if isinstance(v, ast.Tuple) else [v])]
            self.body.extend(f"{ind}_out{k}[_ln] = {text};" for k, (text, _) in enumerate(values))

        self.lanes(emit, indent)
        self._set_returns(tuple(t for _, t in values), st)
        self.body.append(f"{indent}return;")

    def _set_returns(self, kinds: tuple[str, ...], st: ast.AST) -> None:
        if self.returns is not None and self.returns != kinds:
            raise self.fail(st, "returns of different types")
        self.returns = kinds

    def source(self) -> str:
        self.statements(self.fn.body, "    ")
        params = []
        copies = []
        for p in self.params:
            t = self.types[p]
            if t.startswith(_LANE):  # the caller's array is read, never written: a local copy
                base = _C_TYPES[t[len(_LANE):]]
                params.append(f"const {base} *_in_{p}")
                copies.append(f"    {base} {p}[SYNTHESIS_LANES];\n    {_LANE_LOOP} {p}[_ln] = _in_{p}[_ln];")
            else:
                params.append(f"{_C_TYPES[t]} {p}")
        params += [f"{_C_TYPES[t]} *_out{k}" for k, t in enumerate(self.returns or ())]
        decls = [f"    {_C_TYPES[self.types[v][len(_LANE):]]} {v}[SYNTHESIS_LANES];" if self.types[v].startswith(_LANE)
                 else f"    {_C_TYPES[self.types[v]]} {v};" for v in self.locals]  # fmt: skip
        return (f"static inline __attribute__((always_inline)) void {self.name}({', '.join(params)}) {{\n"
                + "\n".join(copies + decls + self.body) + "\n}\n")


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

    def function(self, name: str, arg_types: tuple[str, ...], lanes: bool = False) -> _Function:
        key = (name, arg_types, lanes)
        if key not in self.done:
            f = (_LaneFunction if lanes else _Function)(self, self.defs[name], arg_types)
            self.done[key] = f
            text = f.source()  # callees are translated (and ordered) before their callers
            self.order.append(f)
            f.text = text  # type: ignore[attr-defined]
        return self.done[key]


def translate_module(module: types.ModuleType, entry: str, arg_types: tuple[str, ...], *,
                     lanes: bool = False) -> tuple[str, str]:
    """``(C source, C name)`` of ``module.entry`` for the argument types and of every function it calls.

    ``lanes``: the translation for :data:`LANES` points at once (:class:`_LaneFunction`).
    """
    m = _Module(module)
    top = m.function(entry, arg_types, lanes=lanes)
    return "\n".join(f.text for f in m.order), top.name  # type: ignore[attr-defined]
