"""Tests of the package's face: cheap import, flat re-exports, one error hierarchy."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import varipole


def test_import_varipole_loads_no_heavy_package():
    code = ("import sys, varipole; heavy = {'numpy', 'scipy', 'numba', 'matplotlib', 'mujoco', 'casadi'}; "
            "assert not heavy & set(sys.modules), sorted(heavy & set(sys.modules))")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_a_core_name_loads_only_its_own_module():
    code = ("import sys; from varipole import simulate, RobotParams; "
            "assert not {'numba', 'matplotlib', 'scipy.integrate', 'varipole.plots', 'varipole.compare'} "
            "& set(sys.modules), sorted(sys.modules)")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.parametrize("name", sorted(varipole._HOME))
def test_every_re_export_is_its_modules_object(name):
    module = importlib.import_module(f"varipole.{varipole._HOME[name]}")
    assert getattr(varipole, name) is getattr(module, name)
    assert name in module.__all__ and name in varipole.__all__ and name in dir(varipole)


def test_unknown_names_raise_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        varipole.simulat  # noqa: B018


def test_missing_dependency_is_an_import_error_naming_the_extra():
    err = varipole.MissingDependency("the NMPC", "casadi", "mpc")
    assert isinstance(err, ImportError) and isinstance(err, varipole.VaripoleError)
    assert err.name == "casadi" and str(err) == (
        "the NMPC needs the casadi package, which is not installed: pip install 'varipole[mpc]'.")


def test_a_disabled_backend_is_absent_within_the_block_only():
    from varipole import _backends

    marker = object()
    _backends.register("test-backend", marker)
    try:
        assert _backends.get("test-backend") is marker
        with _backends.disabled("test-backend"):
            assert _backends.get("test-backend") is None
            with _backends.disabled("test-backend"):
                pass
            assert _backends.get("test-backend") is None  # the outer block still holds it off
        assert _backends.get("test-backend") is marker
        assert _backends.get("no-such-backend") is None
    finally:
        _backends._REGISTRY.pop("test-backend")


def test_the_compiled_simulator_registers_itself():
    pytest.importorskip("numba")
    from varipole import _backends, _jit

    assert _backends.get("numba") is _jit


def _imports(path, package: str, modules: set[str]) -> set[str]:
    """The varipole modules a file imports anywhere (functions included), TYPE_CHECKING blocks excepted."""
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"))
    hidden = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
              and getattr(node.test, "id", "") == "TYPE_CHECKING" for n in ast.walk(node)}  # fmt: skip
    found = set()
    for node in ast.walk(tree):
        if id(node) in hidden:
            continue
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            found |= {m for m in [target, *(f"{target}.{a.name}" for a in node.names)] if m in modules}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name in modules}
    return found


def test_the_module_picture_has_no_import_circle():
    """No module imports, even lazily, one that imports it back (a package's own __init__ aside)."""
    from pathlib import Path

    root = Path(varipole.__file__).parent
    names = {}
    for path in root.rglob("*.py"):
        parts = path.relative_to(root.parent).with_suffix("").parts
        names[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in names.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        graph[name] = {m for m in _imports(path, package, set(names)) if m != name and not name.startswith(m + ".")}
    seen: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(name: str, path: list[str]) -> None:
        seen[name] = 1
        for dep in sorted(graph[name]):
            assert seen.get(dep) != 1, "import circle: " + " -> ".join(path[path.index(dep):] + [dep])
            if dep not in seen:
                visit(dep, path + [dep])
        seen[name] = 2

    for name in sorted(graph):
        if name not in seen:
            visit(name, [name])
    assert len(graph) > 20
