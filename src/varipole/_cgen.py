"""The component-form kernels translated into C: the source of the ``_ckernels`` extension.

The kernels of :data:`KERNEL_MODULES` (:mod:`varipole._kernels` and the
baselines') are the single source of truth of the models and laws; numba
compiles them as they are (:mod:`varipole._jit`). This module reads their
*source* with :mod:`ast` and writes the same equations as straight-line C,
so that the built-in pairs also run compiled in a process that never loads
numba (loading numba costs more than a whole single run). Every call of one
kernel by another is inlined, every intermediate value becomes one ``const
double``, tuples are tracked here at translation time: the C code is a flat
list of the kernels' own operations, in their order, with nothing added but
the RK4 loop.

The generated header, ``_ckernels_gen.h``, is committed and included by the
hand-written ``_ckernels.c`` (the RK4 loop and the Python entry points), so
building varipole needs only a C compiler, not this module;
``python -m varipole._cgen`` rewrites it, and a test checks that the
committed header is what this module writes today, so the C cannot drift
from the kernels.

Two kinds of kernel are exported, recognised by their parameters:

* a law ``law(p, r, y, c, cs) -> (u, c', aux)``;
* a plant ``rhs(p, y, u, cs) -> y'``.

A kernel outside the rules of :mod:`varipole._kernels` (a loop, an ``if``, a
numpy function not in :data:`FUNCTIONS`) stops the translation with a
:class:`TranslationError` naming the file, line and construct.
"""

from __future__ import annotations

import ast
import hashlib
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

from ._cgen_loops import FUNCTIONS, LANES, TranslationError, translate_module

__all__ = ["KERNEL_MODULES", "FUNCTIONS", "TranslationError", "Kernel", "translate", "c_source", "OUTPUT"]

#: The modules whose kernels are translated, as paths relative to the package.
KERNEL_MODULES = ("_kernels.py", "baselines/_kernels.py")

#: The generated C header, beside this module.
OUTPUT = Path(__file__).with_name("_ckernels_gen.h")

_LAW_ARGS = ("p", "r", "y", "c", "cs")
_PLANT_ARGS = ("p", "y", "u", "cs")


@dataclass
class _Pointer:
    """An array argument of the exported function; ``used`` is 1 + the largest index read."""

    name: str
    used: int = 0


_Value = Union[str, "_Pointer", tuple]


@dataclass(frozen=True)
class Kernel:
    """One exported kernel: its C name, kind and the sizes it reads and writes.

    Attributes
    ----------
    module, name : str
        Where the kernel lives (``"varipole._kernels"``) and its Python name.
    kind : {"law", "plant"}
    reads : dict of str to int
        For each array argument, how many leading entries the kernel reads.
    writes : tuple of int
        A law's sizes of ``u`` and ``c'``; a plant's size of ``y'``.
    body : str
        The C function.
    """

    module: str
    name: str
    kind: str
    reads: dict
    writes: tuple
    body: str = field(repr=False)

    @property
    def c_name(self) -> str:
        return f"{self.kind}_{self.module.replace('.', '_')}__{self.name}"


class _Translator:
    """Inlines one exported kernel into a list of C statements."""

    def __init__(self, functions: dict[str, tuple], constants: dict, path: str):
        self.functions = functions
        self.constants = constants
        self.path = path
        self.lines: list[str] = []
        self.count = 0

    def fail(self, node: ast.AST, what: str) -> TranslationError:
        return TranslationError(f"{self.path}:{getattr(node, 'lineno', '?')}: {what} cannot be translated to C")

    def temp(self, expr: str) -> str:
        self.count += 1
        name = f"t{self.count}"
        self.lines.append(f"    const double {name} = {expr};")
        return name

    def scalar(self, node: ast.AST, env: dict) -> str:
        value = self.expr(node, env)
        if not isinstance(value, str):
            raise self.fail(node, "a tuple or array where a number is needed")
        return value

    def call(self, name: str, args: list, node: ast.AST) -> _Value:
        fn, functions, constants, path = self.functions[name]
        params = [a.arg for a in fn.args.args]
        if len(params) != len(args) or fn.args.vararg or fn.args.kwonlyargs or fn.args.defaults:
            raise self.fail(node, f"the call of {name} with {len(args)} arguments")
        outer = self.functions, self.constants, self.path
        self.functions, self.constants, self.path = functions, constants, path
        try:
            env = dict(zip(params, args))
            for stmt in fn.body:
                if isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Constant):
                    continue  # the docstring
                if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1:
                    self.bind(stmt.targets[0], self.expr(stmt.value, env), env)
                elif isinstance(stmt, ast.Return) and stmt.value is not None:
                    return self.expr(stmt.value, env)
                else:
                    raise self.fail(stmt, f"the statement {type(stmt).__name__}")
            raise self.fail(fn, f"{name} without a return")
        finally:
            self.functions, self.constants, self.path = outer

    def bind(self, target: ast.AST, value: _Value, env: dict) -> None:
        if isinstance(target, ast.Name):
            env[target.id] = value
        elif isinstance(target, ast.Tuple) and isinstance(value, tuple) and len(value) == len(target.elts):
            for t, v in zip(target.elts, value):
                self.bind(t, v, env)
        else:
            raise self.fail(target, "an assignment whose sizes are not known")

    def expr(self, node: ast.AST, env: dict) -> _Value:
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            return repr(float(node.value))
        if isinstance(node, ast.Name):
            if node.id in env:
                return env[node.id]
            if node.id in self.constants:
                return repr(float(self.constants[node.id]))
            raise self.fail(node, f"the name {node.id!r}")
        if isinstance(node, ast.Tuple):
            return tuple(self.expr(e, env) for e in node.elts)
        if isinstance(node, ast.Subscript):
            return self.subscript(node, env)
        if isinstance(node, ast.BinOp):
            ops = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
            if type(node.op) not in ops:
                raise self.fail(node, f"the operator {type(node.op).__name__}")
            a, b = self.scalar(node.left, env), self.scalar(node.right, env)
            return self.temp(f"{a} {ops[type(node.op)]} {b}")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            a = self.scalar(node.operand, env)
            return self.temp(f"-{a}") if isinstance(node.op, ast.USub) else a
        if isinstance(node, ast.Call) and not node.keywords:
            f = node.func
            if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in ("np", "numpy"):
                if f.attr not in FUNCTIONS:
                    raise self.fail(node, f"np.{f.attr}")
                args = ", ".join(self.scalar(a, env) for a in node.args)
                return self.temp(f"{FUNCTIONS[f.attr]}({args})")
            if isinstance(f, ast.Name) and f.id in self.functions:
                return self.call(f.id, [self.expr(a, env) for a in node.args], node)
        raise self.fail(node, f"the expression {ast.unparse(node)!r}")

    def subscript(self, node: ast.Subscript, env: dict) -> _Value:
        base = self.expr(node.value, env)
        index = self.expr(node.slice, env)
        try:
            i = int(float(index))  # a literal or a module constant, printed as a float literal
        except (TypeError, ValueError):
            raise self.fail(node, "an index that is not a constant") from None
        if i < 0:
            raise self.fail(node, "a negative index")
        if isinstance(base, _Pointer):
            base.used = max(base.used, i + 1)
            return f"{base.name}[{i}]"
        if isinstance(base, tuple) and i < len(base):
            return base[i]
        raise self.fail(node, "an index out of a tuple")


def _module_parts(path: Path, module: str) -> tuple[dict, dict]:
    """``(functions, constants)`` of one kernel module's source, following its ``from ... import`` of kernels."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    functions: dict[str, tuple] = {}  # name -> (definition, its module's functions, constants, path)
    constants: dict[str, float] = {}
    rel = _relative(path)
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            functions[node.name] = (node, functions, constants, rel)
        elif (isinstance(node, (ast.Assign, ast.AnnAssign)) and isinstance(node.value, ast.Constant)
              and isinstance(node.value.value, (int, float))):  # fmt: skip
            for t in node.targets if isinstance(node, ast.Assign) else [node.target]:
                if isinstance(t, ast.Name):
                    constants[t.id] = node.value.value
        elif isinstance(node, ast.ImportFrom) and node.level > 0 and node.module:
            parts = module.split(".")[: -node.level]
            target = _PACKAGE.parent.joinpath(*parts, *node.module.split(".")).with_suffix(".py")
            if target.exists():
                other, _ = _module_parts(target, ".".join(parts + node.module.split(".")))
                for alias in node.names:
                    if alias.name in other:
                        functions[alias.asname or alias.name] = other[alias.name]
    return functions, constants


_PACKAGE = Path(__file__).parent


def translate(path: Path, module: str) -> list[Kernel]:
    """The exported kernels (laws and plants) of the kernel module at ``path``, named ``module``, translated."""
    functions, constants = _module_parts(path, module)
    own = [name for name, entry in functions.items() if entry[3] == _relative(path)]
    kernels = []
    for name in own:
        fn = functions[name][0]
        params = tuple(a.arg for a in fn.args.args)
        if params not in (_LAW_ARGS, _PLANT_ARGS):
            continue
        kind = "law" if params == _LAW_ARGS else "plant"
        tr = _Translator(functions, constants, functions[name][3])
        pointers = {n: _Pointer(n) for n in params if n != "cs"}
        args = [pointers.get(n, ("cs0", "cs1")) for n in params]
        result = tr.call(name, args, fn)
        kernels.append(_export(tr, module, name, kind, pointers, result, fn))
    return kernels


def _relative(path: Path) -> str:
    """``path`` as the messages name it: relative to the folder holding the package, if inside it."""
    try:
        return str(path.relative_to(_PACKAGE.parent))
    except ValueError:
        return str(path)


def _export(tr: _Translator, module: str, name: str, kind: str, pointers: dict, result: _Value, fn) -> Kernel:
    def scalars(value: _Value, what: str) -> tuple:
        if isinstance(value, _Pointer) and value is pointers.get("c") and what == "c'":
            return ()  # a static law returns its (empty) state as its derivative
        if not isinstance(value, tuple) or not all(isinstance(v, str) for v in value):
            raise tr.fail(fn, f"{name}'s {what}, which is not a tuple of numbers,")
        return value

    if kind == "law":
        if not isinstance(result, tuple) or len(result) != 3:
            raise tr.fail(fn, f"{name}'s result, which is not (u, c', aux),")
        outs = {"u": scalars(result[0], "u"), "cd": scalars(result[1], "c'")}
        signature = ("static void {}(const double *p, const double *r, const double *y, const double *c, "
                     "const double cs0, const double cs1, double *u, double *cd)")  # fmt: skip
    else:
        outs = {"dy": scalars(result, "y'")}
        signature = ("static void {}(const double *p, const double *y, const double *u, const double cs0, "
                     "const double cs1, double *dy)")  # fmt: skip
    kernel = Kernel(module, name, kind, {n: p.used for n, p in pointers.items()}, tuple(len(v) for v in outs.values()), "")
    unused = "".join(f"    (void){n};\n" for n, p in pointers.items() if not p.used)
    stores = [f"    {out}[{i}] = {v};" for out, values in outs.items() for i, v in enumerate(values)]
    body = signature.format(kernel.c_name) + " {\n" + unused + "\n".join(tr.lines + stores) + "\n}\n"
    return Kernel(kernel.module, name, kind, kernel.reads, kernel.writes, body)


def kernels() -> list[Kernel]:
    """Every exported kernel of :data:`KERNEL_MODULES`, in a fixed order."""
    return [k for rel in KERNEL_MODULES
            for k in translate(_PACKAGE / rel, "varipole." + rel.removesuffix(".py").replace("/", "."))]  # fmt: skip


def c_source() -> str:
    """The generated header: every kernel as a C function, and the tables ``LAWS`` and ``PLANTS``."""
    ks = kernels()
    laws = [k for k in ks if k.kind == "law"]
    plants = [k for k in ks if k.kind == "plant"]
    law_rows = "\n".join(
        f'    {{"{k.module}.{k.name}", {k.c_name}, {k.reads["p"]}, {k.reads["r"]}, {k.reads["y"]}, {k.reads["c"]}, '
        f"{k.writes[0]}, {k.writes[1]}}}," for k in laws
    )
    plant_rows = "\n".join(
        f'    {{"{k.module}.{k.name}", {k.c_name}, {k.reads["p"]}, {k.reads["y"]}, {k.reads["u"]}, {k.writes[0]}}},'
        for k in plants
    )
    _, constants = _module_parts(_PACKAGE / KERNEL_MODULES[0], "varipole._kernels")
    parts = [
        f"/* Generated by `python -m varipole._cgen` from {', '.join(KERNEL_MODULES)}: do not edit. */",
        f"#define HEADING {int(constants['HEADING'])}",
        f"#define MAX_U {max(k.writes[0] for k in laws)}",
        *(k.body for k in ks),
        f"static const law_entry LAWS[] = {{\n{law_rows}\n}};",
        f"static const plant_entry PLANTS[] = {{\n{plant_rows}\n}};",
        f"#define N_LAWS {len(laws)}\n#define N_PLANTS {len(plants)}",
        *_synthesis_source(),
    ]
    body = "\n".join(p.rstrip("\n") + "\n" for p in parts)
    return body + f'\n#define KERNELS_DIGEST "{digest(body)}"\n'


def digest(body: str) -> str:
    """The SHA-256 of the generated header's text before its digest line: built into the extension, so that
    :func:`varipole._cbackend.load` can tell an extension built from another header (a stale build)."""
    return hashlib.sha256(body.encode("utf-8")).hexdigest()


def _synthesis_source() -> list[str]:
    """:func:`varipole._synthesis.synthesise` in C for ``SYNTHESIS_LANES`` points at once (by
    :mod:`varipole._cgen_loops`), named ``synthesise_lanes``."""
    from . import _synthesis

    text, name = translate_module(_synthesis, "synthesise", ("arr",) * 6, lanes=True)
    return ["/* varipole._synthesis, function by function, for SYNTHESIS_LANES points side by side */",
            f"#define SYNTHESIS_LANES {LANES}",
            "/* Lane `lane` of an array whose entries hold SYNTHESIS_LANES points side by side. */\n"
            "static inline arr lane_view(arr a, int lane) {\n    a.p += lane;\n    return a;\n}",
            text, f"#define synthesise_lanes {name}",
            f"#define SYNTHESIS_SINGULAR {_synthesis.SINGULAR}\n#define SYNTHESIS_COMPLEX {_synthesis.COMPLEX}"]


def main(argv: list[str] | None = None) -> int:
    """Write :data:`OUTPUT` (``--check``: exit 1 if it differs from what would be written)."""
    text = c_source()
    if argv and "--check" in argv:
        same = OUTPUT.exists() and OUTPUT.read_text(encoding="utf-8") == text
        print(f"{OUTPUT.name} is {'up to date' if same else 'out of date: run python -m varipole._cgen'}")
        return 0 if same else 1
    OUTPUT.write_text(text, encoding="utf-8")
    print(f"wrote {OUTPUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
