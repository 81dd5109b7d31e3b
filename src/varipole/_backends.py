"""The named registry of compiled backends, filled when a backend loads.

Code that can run compiled asks :func:`get` for a backend by name instead of
importing it: :mod:`varipole._jit` (numba) registers itself as ``"numba"``
when the simulator imports it, and from then on the PD-spectral synthesis
and the expression trees of long time grids run compiled too. Nothing here
imports numba, so ``import varipole`` and the numpy-only paths stay light.
Tests switch a backend off with :func:`disabled`, without touching
``sys.modules``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

__all__ = ["register", "get", "disabled"]

_REGISTRY: dict[str, ModuleType] = {}
_OFF: set[str] = set()


def register(name: str, module: ModuleType) -> None:
    """Make ``module`` the backend called ``name`` (done by the backend on import)."""
    _REGISTRY[name] = module


def get(name: str) -> ModuleType | None:
    """The backend called ``name`` if it is loaded and not :func:`disabled`, else None."""
    return None if name in _OFF else _REGISTRY.get(name)


@contextmanager
def disabled(name: str) -> Iterator[None]:
    """Within the block, :func:`get` answers None for ``name``, as if it were not loaded."""
    was_off = name in _OFF
    _OFF.add(name)
    try:
        yield
    finally:
        if not was_off:
            _OFF.discard(name)
