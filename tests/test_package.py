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
