"""varipole: trajectory tracking of differential-drive robots by differential
flatness and time-varying (PD-spectral) pole assignment.

Importing the package is cheap: the submodules (``models``, ``flatness``,
``spectral``, ``poles``, ``trajectories``, ``expressions``, ``controllers``,
``hardware``, ``simulation``, ``scenarios``, ``baselines``, ``compare``,
``export``, ``plots``, ``cli``) load on first use, e.g. ``varipole.scenarios`` or ``from varipole.simulation import simulate``.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._errors import ExpressionError, OutputError, ScenarioError, SimulationError, SingularityError, VaripoleError

__version__ = "0.1.0"

__all__ = [
    "VaripoleError",
    "ScenarioError",
    "ExpressionError",
    "SingularityError",
    "SimulationError",
    "OutputError",
    "__version__",
]

_SUBMODULES = frozenset(
    {"models", "flatness", "spectral", "poles", "trajectories", "expressions", "controllers", "hardware",
     "simulation", "scenarios", "baselines", "compare", "export", "plots", "cli", "mujoco_plant"}
)  # fmt: skip


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'varipole' has no attribute {name!r}")
